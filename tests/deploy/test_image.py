"""The image holds the whole product: what the Dockerfile copies, built into the wheel its
`pip install .` makes, runs every command that compose.yaml and deploy/k8s/ give the image.

No container engine is used here: the image is stood in by a fresh venv holding only that wheel.
Its dependencies come from the running test's venv (a `.pth` naming that venv's site-packages:
such a path is added to sys.path, but the `.pth` files inside it, among them the editable install's
finder of this checkout, are not processed), and nothing comes from the working tree: every process
runs with its cwd in a scratch directory and the container's environment (the Dockerfile's ENV and
the service's own), never this process's.

Then the services start for real from that wheel, with their commands and environment parsed from
compose.yaml (${VAR:-default} as compose substitutes it) and from the rendered manifests ($(POD_NAME)
and the other run-time values as Kubernetes fills them in): credentials from a real `proctor secure
init`, a router from the wheel with its secure config (the stand-in for the eclipse/zenoh image),
container paths (volumes, secrets) mapped to scratch directories and service host names to the
loopback router. Each long-running service must show it is alive (what its deployment's dashboard,
logged in for real, receives from it on Zenoh: a learner's stats, an actor's state, the supervisor's
leases, an evaluation of the learner's weights; the dashboard's own page behind its login), then it
is terminated (SIGTERM, as a container's stop) and must exit 0 without a traceback; the
station's scripted attach runs to completion; the experiment Job's cell runs until its training log
has its first evaluation row (a whole cell is a full training run of its task's steps: minutes). Only the first pod of
the StatefulSet runs (actor-0: its replicas differ in $(POD_NAME) only), and the station's attach
starts once its actor and a supervisor are seen (compose starts it with the others, and its
--start-delay gives them the time they need on a lab machine, not on a loaded test machine).
"""
from __future__ import annotations

import base64
import contextlib
import fnmatch
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import tomllib
import urllib.error
import urllib.request
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from common.transport import free_tcp_endpoint
from services.up import interpolate
from tests.deploy.test_k8s import K8S, PROCTOR_IMAGE, RUNTIME_VALUES, by_kind, containers, expand, pod_spec, \
    render_ourselves
from tests.services.processes import wait_for
from tests.deploy.dockerfile import Image, read_dockerfile

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "Dockerfile"


class ImageIncomplete(AssertionError):
    """The wheel built from what a Dockerfile copies lacks part of the product."""


# ---------------------------------------------------------------------------------------------------
# the Dockerfile, and the wheel it makes

def stage_build(dockerfile: Path, context: Path, stage: Path) -> Path:
    """Copy exactly what the Dockerfile's COPY lines copy from `context` into `stage` (a stand-in for
    the image's filesystem); returns the WORKDIR there."""
    image = read_dockerfile(dockerfile)
    ignored = []
    if (context / ".dockerignore").exists():
        ignored = [p.strip() for p in (context / ".dockerignore").read_text().splitlines()
                   if p.strip() and not p.startswith("#")]
    workdir = stage / image.workdir.lstrip("/")
    workdir.mkdir(parents=True, exist_ok=True)
    for sources, destination in image.copies:
        target = workdir / destination if not destination.startswith("/") else stage / destination.lstrip("/")
        into = destination.endswith("/") or len(sources) > 1
        for source in sources:
            src = context / source
            assert src.exists(), f"{dockerfile}: COPY {source}: no such file in the build context"
            if src.is_dir():  # the directory's contents, into the destination
                shutil.copytree(src, target, dirs_exist_ok=True,
                                ignore=lambda d, names: [n for n in names if n == "__pycache__" or any(
                                    fnmatch.fnmatch(os.path.relpath(os.path.join(d, n), context), p) for p in ignored)])
            else:
                (target if into else target.parent).mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, target / src.name if into else target)
    return workdir


def expected_files(context: Path) -> set[str]:
    """Every file of the packages pyproject.toml declares (`packages.find` include patterns), modules
    and any data beside them, as a path inside a wheel: the files git tracks in a checkout (a file
    being written beside is not expected yet), else every one there."""
    project = tomllib.loads((context / "pyproject.toml").read_text())
    patterns = project["tool"]["setuptools"]["packages"]["find"]["include"]
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=context, capture_output=True, text=True)
    if tracked.returncode == 0 and tracked.stdout:
        files = [f for f in tracked.stdout.split("\0") if f and (context / f).is_file()]
    else:
        files = [str(f.relative_to(context)) for f in context.rglob("*") if f.is_file()]
    out = {f for f in files if "/" in f and any(fnmatch.fnmatch(f.split("/")[0], p) for p in patterns)
           and "__pycache__" not in f and not f.endswith(".pyc")}
    assert out, f"no package of {patterns} in {context}"
    return out


def build_image_wheel(dockerfile: Path, work: Path, context: Path = ROOT, check: bool = True) -> Path:
    """The wheel that the Dockerfile's `pip install .` installs, built from what its COPY lines copy
    (with `check`, refused by `check_image_wheel` when it lacks part of the product)."""
    image = read_dockerfile(dockerfile)
    assert any(re.search(r"pip install( --?[\w-]+)* \.(\s|$)", run) for run in image.installs), \
        f"{dockerfile}: no `pip install .` of the WORKDIR: teach build_image_wheel how the image installs"
    workdir = stage_build(dockerfile, context, work / "image")
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-cache-dir",
                          "-q", "-w", str(work / "dist"), str(workdir)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"the wheel does not build from what {dockerfile} copies:\n{out.stderr[-3000:]}"
    (wheel,) = (work / "dist").glob("*.whl")
    if check:
        check_image_wheel(wheel, context, dockerfile)
    return wheel


def check_image_wheel(wheel: Path, context: Path = ROOT, dockerfile: Path = DOCKERFILE) -> None:
    """ImageIncomplete if the wheel lacks any file of the project's packages or the `proctor` command."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        entry_points = next((z.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt")), "")
    missing = expected_files(context) - names
    if missing:
        tops = sorted({m.split("/")[0] for m in missing})
        raise ImageIncomplete(f"the image built by {dockerfile} lacks {len(missing)} file(s) of {tops}, e.g. "
                              f"{sorted(missing)[:5]}")
    script = re.search(r"^proctor\s*=\s*([\w.]+):", entry_points, re.M)
    if not script or f"{script.group(1).replace('.', '/')}.py" not in names:
        raise ImageIncomplete(f"the image built by {dockerfile} has no `proctor` command from its own modules")


def image_venv(wheel: Path, where: Path) -> Path:
    """A fresh venv with `wheel` installed and the test venv's site-packages for its dependencies
    (without running that venv's .pth files: no editable finder of the working tree)."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True, timeout=120)
    python = where / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    deps = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "zz-dependencies.pth").write_text("".join(f"{d}\n" for d in deps))
    out = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                          "-q", str(wheel)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return where



# ---------------------------------------------------------------------------------------------------
# the containers compose.yaml and deploy/k8s/ give the image

@dataclass
class Container:
    """One container of the image: its command and environment as the file gives them, the container
    paths mounted from the host (volumes, secrets) and the ports it listens on."""

    name: str
    argv: list
    env: dict
    mounts: dict = field(default_factory=dict)
    """container path -> host path"""
    ports: list = field(default_factory=list)
    """container ports it serves"""

    def localized(self, hosts: dict, listen: dict) -> "Container":
        """The container as a process of this machine: container paths -> host paths, `host:port` of
        a service -> its loopback address (`hosts`), a listened port -> a free loopback one (`listen`)."""
        def local(value: str) -> str:
            for path in sorted(self.mounts, key=len, reverse=True):
                if value == path or value.startswith(path.rstrip("/") + "/"):
                    return str(self.mounts[path]) + value[len(path):]
            for address, here in hosts.items():
                value = value.replace(address, here)
            for port, here in listen.items():
                value = re.sub(rf"^(0\.0\.0\.0)?:{port}$", here, value)
            return value

        return Container(self.name, [local(a) for a in self.argv], {k: local(v) for k, v in self.env.items()},
                         self.mounts, self.ports)


def compose_containers(compose: Path, variables: dict, project: Path) -> tuple[dict, dict]:
    """(containers of the proctor image, router services) of a compose file, `${VAR:-default}`
    substituted from `variables` as compose does, host paths of volumes relative to `project`."""
    spec = yaml.safe_load(compose.read_text())
    image_containers, routers = {}, {}
    for name, svc in spec["services"].items():
        sub = lambda v: interpolate(str(v), variables)  # noqa: E731
        mounts = {}
        for volume in svc.get("volumes", []):
            assert isinstance(volume, str), f"{name}: the long volume syntax: teach compose_containers"
            host, path = sub(volume).split(":")[:2]
            mounts[path] = (project / host).resolve() if host.startswith(".") else Path(host)
        ports = [int(sub(p).split(":")[-1].split("/")[0]) for p in svc.get("ports", [])]
        c = Container(name, [sub(a) for a in svc.get("command", [])],
                      {k: sub(v) for k, v in (svc.get("environment") or {}).items()}, mounts, ports)
        (image_containers if svc.get("image") == PROCTOR_IMAGE else routers)[name] = c
    return image_containers, routers


def k8s_containers(docs: list[dict], volumes_dir: Path) -> tuple[dict, dict]:
    """(containers of the proctor image, other containers) of rendered manifests, as a kubelet would
    run their first pod (`RUNTIME_VALUES` for $(POD_NAME) and the other values filled in at run time):
    ConfigMaps as environment, Secret items as files under `volumes_dir`, each claim a directory there."""
    config_maps, secrets = by_kind(docs, "ConfigMap"), by_kind(docs, "Secret")
    image_containers, others = {}, {}
    for doc in docs:
        spec = pod_spec(doc)
        if spec is None:
            continue
        pod = doc["metadata"]["name"]
        if doc["kind"] == "StatefulSet":
            pod = RUNTIME_VALUES["POD_NAME"]  # its first replica's name
        volumes = {}
        for v in spec.get("volumes", []):
            where = volumes_dir / pod / v["name"]
            if "secret" in v:  # projected as files, as the kubelet does
                data = secrets[v["secret"]["secretName"]]["stringData"]
                where.mkdir(parents=True, exist_ok=True)
                for item in v["secret"].get("items") or [{"key": k, "path": k} for k in data]:
                    (where / item["path"]).write_text(data[item["key"]])
                    os.chmod(where / item["path"], 0o600)
            elif "persistentVolumeClaim" in v:
                where = volumes_dir / "claims" / v["persistentVolumeClaim"]["claimName"]
            volumes[v["name"]] = where
        for t in doc["spec"].get("volumeClaimTemplates", []):
            volumes[t["metadata"]["name"]] = volumes_dir / "claims" / f"{t['metadata']['name']}-{pod}"
        for c in containers(doc):
            env = {}
            for ref in c.get("envFrom", []):
                env.update(config_maps[ref["configMapRef"]["name"]]["data"])
            for e in c.get("env", []):
                env[e["name"]] = e["value"] if "value" in e else RUNTIME_VALUES[e["name"]]
            argv = [expand(a, set(env)) for a in c.get("command", []) + c.get("args", [])]
            mounts = {m["mountPath"]: volumes[m["name"]] for m in c.get("volumeMounts", [])}
            for path in mounts.values():
                path.mkdir(parents=True, exist_ok=True)
            container = Container(f"{doc['kind']}/{doc['metadata']['name']}", argv, env, mounts,
                                  [p["containerPort"] for p in c.get("ports", [])])
            (image_containers if c["image"] == PROCTOR_IMAGE else others)[container.name] = container
    return image_containers, others


# ---------------------------------------------------------------------------------------------------
# running them from the image's venv

@dataclass(eq=False)
class Process:
    """A container's command running from the image's venv; its output in `log`."""

    name: str
    container: Container
    popen: subprocess.Popen
    log: Path
    stopped_in: float | None = None
    """seconds from SIGTERM to its exit"""

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def cpu_s(self) -> float | None:
        """CPU seconds it used so far (user + system; None once it is gone)."""
        try:
            fields = Path(f"/proc/{self.popen.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def tail(self, n: int = 3000) -> str:
        return f"--- {self.name} ({shlex.join(self.container.argv)}), exit {self.popen.poll()}:\n{self.text()[-n:]}"


class ImageRunner:
    """Starts containers' commands as processes of the image (its venv, its ENV, a scratch cwd, no
    environment of this process) and stops every one it started."""

    def __init__(self, image: Image, venv: Path, work: Path):
        self.image, self.venv, self.work = image, venv, work
        self.processes: list[Process] = []
        (work / "logs").mkdir(parents=True, exist_ok=True)

    def env(self, environment: dict) -> dict:
        """A container's environment: the image's ENV and the service's, the venv's bin first on PATH."""
        (self.work / "home").mkdir(exist_ok=True)
        return {"PATH": f"{self.venv / 'bin'}:/usr/local/bin:/usr/bin:/bin", "HOME": str(self.work / "home"),
                "LANG": "C.UTF-8", **self.image.env, **environment}

    def run(self, argv: list, cwd: Path, timeout: float = 120, **env) -> subprocess.CompletedProcess:
        """Run a command of the image to completion."""
        return subprocess.run(argv, cwd=cwd, env=self.env(env), capture_output=True, text=True, timeout=timeout)

    def start(self, name: str, container: Container) -> Process:
        env = self.env(container.env)
        assert shutil.which(container.argv[0], path=env["PATH"]).startswith(str(self.venv)), container.argv
        cwd = self.work / "cwd" / name.replace("/", "-")
        cwd.mkdir(parents=True, exist_ok=True)
        log = self.work / "logs" / f"{name.replace('/', '-')}.log"
        with log.open("w") as out:
            popen = subprocess.Popen(container.argv, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.processes.append(Process(name, container, popen, log))
        return self.processes[-1]

    def stop(self, *processes: Process, group: bool = False, grace: float = 30.0) -> dict:
        """SIGTERM to each (to its process group with `group`, as a container's stop reaches every
        process of it), SIGKILL to what is left after `grace` s; {name: exit code}."""
        for p in processes:
            if p.popen.poll() is None:
                (os.killpg if group else os.kill)(p.popen.pid, signal.SIGTERM)
        end, codes = time.monotonic() + grace, {}
        while len(codes) < len(processes) and time.monotonic() < end:
            for p in processes:
                if p.name not in codes and p.popen.poll() is not None:
                    codes[p.name] = p.popen.returncode
                    p.stopped_in = round(time.monotonic() + grace - end, 1)
            time.sleep(0.05)
        for p in processes:
            if p.name not in codes:
                os.killpg(p.popen.pid, signal.SIGKILL)
                codes[p.name] = p.popen.wait(10)
        return codes

    def close(self) -> None:
        for p in self.processes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.popen.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(10)


def loopback() -> tuple[str, str]:
    """(tcp endpoint, HOST:PORT) of a free loopback port."""
    endpoint = free_tcp_endpoint()
    return endpoint, endpoint.split("/", 1)[1]


def dashboard_state(address: str, password: str | None) -> dict | int:
    """GET /api/state of a dashboard (HTTP Basic as `researcher` with `password`): the JSON, or the
    HTTP status of a refusal (0: nothing answers)."""
    request = urllib.request.Request(f"http://{address}/api/state")
    if password is not None:
        token = base64.b64encode(f"researcher:{password}".encode()).decode()
        request.add_header("Authorization", f"Basic {token}")
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code
    except (OSError, ValueError):
        return 0


@pytest.fixture(scope="module")
def image_install(tmp_path_factory):
    """(Image, venv) of the repository's Dockerfile: its wheel installed in a fresh venv."""
    work = tmp_path_factory.mktemp("image")
    started = time.monotonic()
    wheel = build_image_wheel(DOCKERFILE, work)
    venv = image_venv(wheel, work / "venv")
    print(f"wheel and venv of the image: {time.monotonic() - started:.1f} s")
    return read_dockerfile(DOCKERFILE), venv


@dataclass
class Deployment:
    """One deployment's containers, localized to run from the image on this machine: its router (the
    image's `proctor router` with the secure config, standing in for the eclipse/zenoh image), its
    credentials and the loopback address of its dashboard."""

    name: str
    containers: dict
    router: Container
    secrets: Path
    dashboard: str
    state: dict = field(default_factory=dict)
    """what its dashboard showed last (GET /api/state)"""

    def web_password(self) -> str:
        return (self.secrets / "dashboard-web.password").read_text().strip()


def secure_init(runner: ImageRunner, project: Path, directory: str, endpoint: str) -> Path:
    """`proctor secure init --dir DIRECTORY` from the image, in `project`; the router listens on
    `endpoint` and reads the credentials where they were written."""
    out = runner.run(["proctor", "secure", "init", "--dir", directory, "--listen", endpoint,
                      "--credentials-path", str(project / directory / "credentials.txt")], cwd=project)
    assert out.returncode == 0, out.stdout + out.stderr
    return project / directory


def localized_deployment(name: str, image_containers: dict, router: Container, router_names: list, secrets: Path,
                         endpoint: str) -> Deployment:
    """The deployment's containers with the router's service names (`host:port`) pointing at `endpoint`
    and every listened port moved to a free loopback one."""
    address = endpoint.split("/", 1)[1]
    hosts = {n: address for n in router_names}
    local, dashboards = {}, []
    for cname, c in image_containers.items():
        listen = {port: loopback()[1] for port in c.ports}
        local[cname] = c.localized(hosts, listen)
        dashboards += [listen[p] for p in c.ports if c.argv[1] == "dashboard"]
    (dashboard,) = dashboards
    config = router.localized(hosts, {}).argv
    argv = ["proctor", "router", "--config", config[config.index("-c") + 1], "--listen", endpoint]
    return Deployment(name, local, Container(f"{name}:router", argv, {}), secrets, dashboard)


def compose_deployment(runner: ImageRunner, work: Path, variables: dict) -> Deployment:
    """compose.yaml's services of the image, in a project directory with fresh credentials."""
    project = work / "compose"
    project.mkdir()
    endpoint = loopback()[0]
    secrets = secure_init(runner, project, "deploy/secrets", endpoint)  # as compose.yaml says to
    image_containers, routers = compose_containers(ROOT / "compose.yaml", variables, project)
    ((router_name, router),) = routers.items()
    return localized_deployment("compose", image_containers, router, [f"{router_name}:{p}" for p in router.ports],
                                secrets, endpoint)


def k8s_deployment(runner: ImageRunner, work: Path) -> Deployment:
    """deploy/k8s/'s and deploy/k8s/experiment/'s containers of the image (first pod of each)."""
    project = work / "k8s"
    shutil.copytree(K8S, project / "deploy" / "k8s", ignore=shutil.ignore_patterns("*.password", "*.txt", "*.json5",
                                                                                    "*.pem"))
    endpoint = loopback()[0]
    secrets = secure_init(runner, project, "deploy/k8s/secrets", endpoint)  # as the kustomization says to
    docs = [*render_ourselves(project / "deploy" / "k8s"), *render_ourselves(project / "deploy" / "k8s" / "experiment")]
    image_containers, others = k8s_containers(docs, work / "k8s-volumes")
    ((router_name, router),) = others.items()
    labels = by_kind(docs, "Deployment")[router_name.split("/", 1)[1]]["spec"]["template"]["metadata"]["labels"]
    names = [f"{s}:{p['port']}" for s, svc in by_kind(docs, "Service").items()
             if svc["spec"].get("selector") and svc["spec"]["selector"].items() <= labels.items()
             for p in svc["spec"]["ports"]]
    return localized_deployment("k8s", image_containers, router, names, secrets, endpoint)


def flag(c: Container, name: str) -> str:
    return c.argv[c.argv.index(name) + 1]


def came_up(p: Process, state: dict) -> bool:
    """Whether a long-running container's process shows it is up: its own start line, and what its
    deployment's dashboard (logged in to the router as `dashboard`) receives from it."""
    c, log = p.container, p.text()
    role = c.argv[1]
    if role == "learner":  # its stats on P/learner/stats
        return "[learner] config" in log and bool(state.get("learner"))
    if role == "actor":  # its state on P/actor/ID/state
        return any(a["actor"] == flag(c, "--actor-id") and not a["stale"] for a in state.get("actors", []))
    if role == "supervisor":  # its lease table and budget on P/supervisor/leases
        return bool(state.get("budget"))
    if role == "evaluator":  # an evaluation of the learner's weights on P/evaluator/metrics
        return state.get("metrics") is not None
    if role == "dashboard":  # serves its page, answers the researcher's login
        return "[dashboard] serving" in log and "actors" in state
    if role == "experiment":  # its cell trains: the first evaluation row of its training log
        logs = [f.read_text() for f in Path(flag(c, "--runs")).rglob("train.log")]
        return "cell(s) to run" in log and any(re.search(r"\[train\] step +\d+/\d+ return", t) for t in logs)
    raise AssertionError(f"{c.name}: no check of `proctor {role}`: teach came_up")


#: the commands that run to completion; every other command of the image is a long-running service
RUNS_TO_COMPLETION = ("attach",)
#: a service's process is stopped as soon as it came up (the others stay: what came up later needs them)
STOPPED_ONCE_UP = ("experiment",)


@pytest.mark.timeout(420)  # in make test: 35-60 s (every service of both deployments from the wheel)
def test_every_command_of_compose_and_k8s_starts_from_the_image(image_install, tmp_path):
    image, venv = image_install
    runner = ImageRunner(image, venv, tmp_path)
    t0 = time.monotonic()
    try:
        deployments = [compose_deployment(runner, tmp_path, {}), k8s_deployment(runner, tmp_path)]
        routers = [runner.start(d.router.name, d.router) for d in deployments]
        for r in routers:
            wait_for(lambda: "[router] listening" in r.text() or r.popen.poll() is not None, f"{r.name} to listen", 60)
            assert r.popen.poll() is None, r.tail()
        processes, stations = {}, []
        for d in deployments:
            for name, c in d.containers.items():
                if c.argv[1] == "attach":
                    stations.append((d, name, c))  # once its actor and a supervisor are up
                else:
                    processes[runner.start(f"{d.name}:{name}", c)] = d
        up, stopped, deadline = {}, {}, time.monotonic() + 300
        while len(up) < len(processes) or stations:
            for d in deployments:
                state = dashboard_state(d.dashboard, d.web_password())
                d.state = state if isinstance(state, dict) else {}
            for p, d in processes.items():
                if p in up:
                    continue
                role, code = p.container.argv[1], p.popen.poll()
                if role in RUNS_TO_COMPLETION:
                    if code is not None:
                        assert code == 0, p.tail()
                        up[p] = time.monotonic() - t0
                    continue
                assert code is None, f"{p.name} exited before it came up\n{p.tail()}"
                if came_up(p, d.state):
                    up[p] = time.monotonic() - t0
                    if role in STOPPED_ONCE_UP:
                        stopped.update(runner.stop(p, group=True))
            for s in list(stations):
                d, name, c = s
                mine = [p.container for p in processes if processes[p] is d and p in up]
                if any(m.argv[1] == "supervisor" for m in mine) and any(
                        m.argv[1] == "actor" and flag(m, "--actor-id") == flag(c, "--actor") for m in mine):
                    processes[runner.start(f"{d.name}:{name}", c)] = d
                    stations.remove(s)
            if time.monotonic() > deadline:
                late = [p for p in processes if p not in up]
                raise AssertionError(f"not up after {deadline - t0:.0f} s: {[p.name for p in late]}\n"
                                     + "\n".join(p.tail() for p in late))
            time.sleep(0.25)
        all_up = time.monotonic() - t0
        for d in deployments:  # the dashboards' logins are real: no page without the password
            assert dashboard_state(d.dashboard, None) == 401
            assert dashboard_state(d.dashboard, d.web_password() + "x") == 401
        services = [p for p in processes if p.container.argv[1] not in RUNS_TO_COMPLETION and p.name not in stopped]
        cpu = {p.name: p.cpu_s() for p in [*services, *routers]}
        codes = {**runner.stop(*services), **runner.stop(*routers)}
        print(f"up (s after the start): { {p.name: round(t, 1) for p, t in up.items()} }; all up {all_up:.1f} s; "
              f"stopped {time.monotonic() - t0:.1f} s; CPU s {cpu}; stopped in "
              f"{ {p.name: p.stopped_in for p in [*services, *routers]} }; stopped once up: {stopped}")
        assert all(code == 0 for code in codes.values()), (codes, "\n".join(p.tail() for p in services if codes[p.name]))
        for p in processes:
            assert "Traceback" not in p.text(), p.tail()
        station = next(p for p in processes if p.container.argv[1] == "attach")
        assert "granted actor-0" in station.text() and "[attach] done" in station.text(), station.tail()
    finally:
        runner.close()


IMPORTS = """
import importlib, json, sys
from services.run import SERVICE_COMMANDS
for name in ["proctor.cli", "proctor.experiments", *(module for module, _ in SERVICE_COMMANDS.values())]:
    importlib.import_module(name)
files = {name: getattr(m, "__file__", None) for name, m in list(sys.modules.items())}
print(json.dumps({"path": sys.path, "files": {k: v for k, v in files.items() if v}}))
"""


def test_the_image_runs_its_own_modules_only(image_install, tmp_path):
    """proctor, common and services (and every service's module) import from the image's venv,
    nothing from the working tree; the image's default command runs."""
    image, venv = image_install
    runner = ImageRunner(image, venv, tmp_path)
    out = runner.run(["python", "-c", IMPORTS], cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout)
    site = next(Path(p) for p in seen["path"] if p.startswith(str(venv)) and p.endswith("site-packages"))
    for package in ("proctor", "common", "services"):
        assert Path(seen["files"][package]).parent == site / package, seen["files"][package]
    dependencies = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    tree = [p for p in seen["path"] if p and Path(p).is_relative_to(ROOT) and p not in dependencies]
    assert not tree, f"the working tree is on the image's sys.path: {tree}"
    leaked = {name: f for name, f in seen["files"].items()
              if Path(f).is_relative_to(ROOT) and not any(Path(f).is_relative_to(d) for d in dependencies)}
    assert not leaked, f"modules from the working tree: {leaked}"
    ours = {name for name, f in seen["files"].items() if name.split(".")[0] in ("proctor", "common", "services")}
    assert all(Path(seen["files"][name]).is_relative_to(site) for name in ours)
    default = runner.run([*image.entrypoint, *image.cmd], cwd=tmp_path)
    assert default.returncode == 0 and "experiment" in default.stdout, default.stdout + default.stderr


def test_the_builder_refuses_a_dockerfile_missing_a_package(tmp_path):
    """Without its `COPY proctor` line the Dockerfile's wheel lacks the `proctor` package: the builder
    says so, and the image it makes fails at the first command as every service did."""
    lines = DOCKERFILE.read_text().splitlines(keepends=True)
    scratch = tmp_path / "Dockerfile"
    scratch.write_text("".join(line for line in lines if not re.match(r"COPY\s+proctor\b", line)))
    assert len(scratch.read_text().splitlines()) == len(lines) - 1, "the Dockerfile has no `COPY proctor` line"
    wheel = build_image_wheel(scratch, tmp_path, check=False)
    with pytest.raises(ImageIncomplete, match=r"\['proctor'\]"):
        check_image_wheel(wheel, ROOT, scratch)
    venv = image_venv(wheel, tmp_path / "venv")
    out = ImageRunner(read_dockerfile(scratch), venv, tmp_path).run(["proctor", "--help"], cwd=tmp_path)
    assert out.returncode != 0 and "No module named 'proctor'" in out.stderr, out.stderr
