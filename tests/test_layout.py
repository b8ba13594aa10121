"""The source tree's layering, read from the source with `ast` (nothing is imported).

Every .py file under common/, services/ and proctor/ is a module; each `import x`, `import x.y`,
`from x import y` (y a submodule counts as importing it) and relative `from . import y`, at module
level or inside a function, is an edge of the import graph. Importing `a.b.c` also runs the
packages `a` and `a.b`, so those are edges too, except packages the importer itself is inside (they
are already being imported when it runs).

Asserted:
- no import cycle anywhere (a function-level import that closes a cycle counts too);
- common/ imports neither services.* nor proctor.*;
- services/ does not import proctor.*.

The checker is itself tested on small trees written to tmp_path, so that these tests can fail.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "services", "proctor")


@dataclass(frozen=True)
class Import:
    """One imported module name, where it is imported (file and line)."""

    importer: str
    target: str
    path: Path
    line: int

    def where(self) -> str:
        return f"{self.path}:{self.line} {self.importer} -> {self.target}"


def module_name(path: Path, root: Path) -> str:
    """Dotted module name of `path` (a package's __init__.py is the package)."""
    parts = path.relative_to(root).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def find_modules(root: Path, packages=PACKAGES) -> dict[str, Path]:
    """Module name -> file, for every .py file under the top-level `packages` of `root`."""
    mods = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            mods[module_name(path, root)] = path
    return mods


def _base_of_relative(importer: str, is_package: bool, level: int) -> str:
    """The package a relative import of `level` dots in module `importer` is relative to."""
    parts = importer.split(".") if is_package else importer.split(".")[:-1]
    if level - 1 > len(parts):
        raise ValueError(f"relative import beyond the top-level package in {importer}")
    return ".".join(parts[: len(parts) - (level - 1)])


def imported_names(tree: ast.AST, importer: str, is_package: bool) -> list[tuple[str, int]]:
    """(module name, line) for each name an import statement anywhere in `tree` may import.

    `from x import y` yields both x and x.y (x.y is a module only if y is a submodule; the caller
    keeps the names that are modules)."""
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                base = _base_of_relative(importer, is_package, node.level)
                module = f"{base}.{module}" if module and base else (module or base)
            names.append((module, node.lineno))
            names += [(f"{module}.{alias.name}", node.lineno) for alias in node.names if alias.name != "*"]
    return [(name, line) for name, line in names if name]


def with_parent_packages(target: str, importer: str) -> list[str]:
    """`target` and the packages above it that importing it runs, minus the importer's own."""
    parts = target.split(".")
    own = {".".join(importer.split(".")[:i]) for i in range(1, importer.count(".") + 1)}
    chain = [".".join(parts[:i]) for i in range(1, len(parts) + 1)]
    return [name for name in chain if name not in own]


def collect_imports(mods: dict[str, Path]) -> list[Import]:
    """Every import statement of every module, as `Import`s (names outside `mods` included)."""
    imports = []
    for importer, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for name, line in imported_names(tree, importer, path.name == "__init__.py"):
            imports.append(Import(importer, name, path, line))
    return imports


def build_graph(mods: dict[str, Path], imports: list[Import]) -> dict[str, dict[str, Import]]:
    """importer -> {imported module in `mods` -> the first import statement that imports it}."""
    graph: dict[str, dict[str, Import]] = {m: {} for m in mods}
    for imp in imports:
        for target in with_parent_packages(imp.target, imp.importer):
            if target in mods and target != imp.importer:
                graph[imp.importer].setdefault(target, imp)
    return graph


def strongly_connected(graph: dict[str, dict[str, Import]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            for succ in successors:
                if succ not in index:
                    index[succ] = low[succ] = len(index)
                    stack.append(succ)
                    on_stack.add(succ)
                    work.append((succ, iter(sorted(graph[succ]))))
                    break
                if succ in on_stack:
                    low[node] = min(low[node], index[succ])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))
    return components


def cycle_in(component: list[str], graph: dict[str, dict[str, Import]]) -> list[tuple[str, Import]]:
    """One shortest cycle through the component's first module: (module it reaches, import) pairs."""
    members = set(component)
    start = component[0]
    came_from: dict[str, tuple[str, Import]] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for succ, imp in sorted(graph[node].items()):
                if succ not in members or succ in came_from:
                    continue
                came_from[succ] = (succ, imp)
                if succ == start:
                    path = [came_from[start]]
                    while path[0][1].importer != start:
                        path.insert(0, came_from[path[0][1].importer])
                    return path
                nxt.append(succ)
        frontier = nxt
    raise AssertionError(f"no cycle through {start} in {component}")  # a component always has one


def find_cycles(root: Path, packages=PACKAGES) -> list[list[tuple[str, Import]]]:
    """One cycle ((module reached, import statement), in order) per strongly connected component."""
    mods = find_modules(root, packages)
    graph = build_graph(mods, collect_imports(mods))
    return [cycle_in(component, graph) for component in strongly_connected(graph)]


def layer_violations(root: Path, lower: str, forbidden: tuple[str, ...], packages=PACKAGES) -> list[Import]:
    """Import statements in modules under `lower` of a module in (or under) a `forbidden` package.

    One per statement: `from proctor.cli import main` is reported once, as proctor.cli."""
    mods = find_modules(root, packages)
    bad: dict[tuple[str, int], Import] = {}
    for imp in collect_imports(mods):
        if imp.importer.split(".")[0] == lower and any(
                imp.target == f or imp.target.startswith(f + ".") for f in forbidden):
            bad.setdefault((imp.importer, imp.line), imp)
    return list(bad.values())


def describe_cycles(cycles: list[list[tuple[str, Import]]]) -> str:
    return "\n".join(
        "cycle " + " -> ".join([c[0][1].importer] + [reached for reached, _ in c]) + ":\n  "
        + "\n  ".join(imp.where() for _, imp in c)
        for c in cycles)


def describe(imports: list[Import]) -> str:
    return "\n".join(imp.where() for imp in imports)


# --------------------------------------------------------------------------- the project's tree


def test_the_tree_has_modules_in_every_layer():
    mods = find_modules(ROOT)
    for package in PACKAGES:
        assert package in mods and any(m.startswith(package + ".") for m in mods), package
    assert "services.teleop.registry" in mods


def test_no_import_cycle():
    cycles = find_cycles(ROOT)
    assert not cycles, "import cycles:\n" + describe_cycles(cycles)


def test_common_imports_neither_services_nor_proctor():
    bad = layer_violations(ROOT, "common", ("services", "proctor"))
    assert not bad, "common/ must not import services.* or proctor.*:\n" + describe(bad)


def test_services_do_not_import_proctor():
    bad = layer_violations(ROOT, "services", ("proctor",))
    assert not bad, "services/ must not import proctor.*:\n" + describe(bad)


def test_teleop_device_modules_do_not_import_the_registry():
    """The cycle this layout broke: devices.py held the registry and imported the device modules."""
    mods = find_modules(ROOT)
    graph = build_graph(mods, collect_imports(mods))
    for device in ("devices", "human", "joystick", "keyboard", "mtm"):
        targets = set(graph[f"services.teleop.{device}"])
        assert "services.teleop.registry" not in targets, device
    assert {"services.teleop.joystick", "services.teleop.keyboard", "services.teleop.mtm",
            "services.teleop.devices"} <= set(graph["services.teleop.registry"])


# --------------------------------------------------------------------------- the checker itself


def write_tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_checker_finds_a_cycle_closed_by_a_function_level_import(tmp_path):
    root = write_tree(tmp_path, {
        "services/__init__.py": "",
        "services/a.py": "from services.b import thing\n",
        "services/b.py": "import os\n\nthing = 1\n\ndef late():\n    from services import a\n    return a\n",
        "services/c.py": "import services.a\n",
    })
    cycles = find_cycles(root, ("services",))
    assert len(cycles) == 1
    assert [(imp.importer, reached, imp.line) for reached, imp in cycles[0]] == [
        ("services.a", "services.b", 1), ("services.b", "services.a", 6)]
    assert "services.a -> services.b -> services.a" in describe_cycles(cycles)


def test_checker_finds_cycles_through_relative_and_dotted_imports(tmp_path):
    root = write_tree(tmp_path, {
        "common/__init__.py": "",
        "common/pkg/__init__.py": "from .x import X\n",
        "common/pkg/x.py": "import common.y\nX = 1\n",
        "common/y.py": "def f():\n    import common.pkg.x\n",
    })
    cycles = find_cycles(root, ("common",))
    assert len(cycles) == 1
    assert {imp.importer for _, imp in cycles[0]} >= {"common.pkg.x", "common.y"}
    assert "common.y" in describe_cycles(cycles)


def test_checker_accepts_a_package_that_imports_its_submodules(tmp_path):
    root = write_tree(tmp_path, {
        "common/__init__.py": "",
        "common/pkg/__init__.py": "from common.pkg.x import X\nfrom common.pkg import y\n",
        "common/pkg/x.py": "from common.pkg.y import Y\nX = 1\n",
        "common/pkg/y.py": "Y = 2\n",
        "common/z.py": "from common.pkg import X\n",
    })
    assert find_cycles(root, ("common",)) == []


def test_checker_finds_layer_violations_in_functions(tmp_path):
    root = write_tree(tmp_path, {
        "common/__init__.py": "",
        "common/a.py": "import json\n\ndef f():\n    from proctor.cli import main\n",
        "common/b.py": "import services\n",
        "services/__init__.py": "",
        "services/s.py": "from common import a\nimport proctorless\n",
        "proctor/__init__.py": "",
        "proctor/cli.py": "from services import s\nmain = 1\n",
    })
    bad = layer_violations(root, "common", ("services", "proctor"))
    assert [(imp.importer, imp.target, imp.line) for imp in bad] == [
        ("common.a", "proctor.cli", 4), ("common.b", "services", 1)]
    assert layer_violations(root, "services", ("proctor",)) == []
