"""A harness that runs the project's image, compose.yaml and the Kubernetes manifests' containers for
real with Debian's container packages: podman with runc, and docker-compose against podman's
Docker-compatible socket.

No image registry is reachable from the machines the tests run on, so the two public images the
deployment names are stood in by local builds, and nothing in compose.yaml or deploy/k8s changes:
- `docker.io/library/python:3.11-slim` (the Dockerfile's base): Debian's own python3 (3.11, with
  venv and pip), made with debootstrap from the machine's apt mirror, with `python`/`pip` links and
  without Debian's EXTERNALLY-MANAGED marker (the official image has neither);
- `eclipse/zenoh:1.10.2` (compose's and the manifests' router): the project's image with an entrypoint
  that turns zenohd's `-c FILE` into the project's router with that config (stand-ins/zenoh/). It
  proves the config in zenoh-python's router, not in zenohd 1.10.2.
A user's machine pulls the real images.

The project's image is built from the real Dockerfile. pip inside the build reaches packages only
through this machine's pip configuration (its config files, CA bundle, constraints, find-links and
file:// indexes), found at run time with `pip config` and mounted read-only into the build; none of
those paths is written anywhere in the repository.

Nothing global is changed: podman reads a containers.conf the harness writes (CONTAINERS_CONF: runc,
no default ulimits; podman's default crun fails on these machines), and docker-compose talks to a
`podman system service` on a private socket (DOCKER_HOST). Images are cached in podman's storage
between runs and rebuilt only when their inputs change (a label holds a hash of them).

`python -m tests.deploy.containers build` builds (or checks) the three images and prints the
timings as JSON; the tests call the same functions.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

from tests.deploy.dockerfile import dockerfile_sources

ROOT = Path(__file__).resolve().parents[2]
STAND_INS = Path(__file__).resolve().parent / "stand-ins"
BASE_IMAGE = "docker.io/library/python:3.11-slim"
PROJECT_IMAGES = ("localhost/proctor:latest", "docker.io/library/proctor:latest")
ROUTER_IMAGES = ("docker.io/eclipse/zenoh:1.10.2", "localhost/eclipse/zenoh:1.10.2")
INPUTS_LABEL = "org.proctor.test.inputs"
#: the Debian packages this harness needs (all of Debian 12's main); the dnsname CNI plugin gives
#: podman's bridge networks (Debian's podman 4.3 uses CNI) the service-name DNS compose relies on
DEBIAN_PACKAGES = ("podman", "runc", "docker-compose", "debootstrap", "golang-github-containernetworking-plugin-dnsname")
BASE_PACKAGES = ("python3", "python3-venv", "python3-pip", "ca-certificates")
#: the recipe of the base stand-in: bump when make_base changes what it does
BASE_RECIPE = "debootstrap-minbase-v1"
STATE_DIR = Path(os.environ.get("PROCTOR_CONTAINERS_STATE", Path(tempfile.gettempdir()) / f"proctor-containers-{os.getuid()}"))
CONTAINERS_CONF = """\
# written by tests/deploy/containers.py (CONTAINERS_CONF): podman's default runtime (crun) cannot
# set RLIMIT_NOFILE on these machines; runc works
[containers]
default_ulimits = []
[engine]
runtime = "runc"
"""


def missing_packages() -> list[str]:
    """The Debian packages of DEBIAN_PACKAGES whose commands are not on PATH."""
    commands = {"podman": "podman", "runc": "runc", "docker-compose": "docker-compose", "debootstrap": "debootstrap"}
    missing = [pkg for pkg, cmd in commands.items() if shutil.which(cmd) is None and not Path(f"/usr/sbin/{cmd}").exists()]
    if not any(Path(d, "dnsname").exists() for d in ("/usr/lib/cni", "/usr/libexec/cni", "/opt/cni/bin")):
        missing.append("golang-github-containernetworking-plugin-dnsname")
    return missing


def require_engine() -> None:
    """Skip the calling test when a package is missing (fail instead under CI=true, where .ci/run
    installs them), or when not root (the harness runs rootful podman and debootstrap)."""
    import pytest

    problems = [f"needs {p} (Debian package {p})" for p in missing_packages()]
    if os.geteuid() != 0:
        problems.append("needs root (rootful podman, debootstrap)")
    if problems:
        if os.environ.get("CI") == "true":
            pytest.fail("; ".join(problems))
        pytest.skip("; ".join(problems))


# --- the engine ---------------------------------------------------------------------------------

def engine_env() -> dict[str, str]:
    """The environment every podman call gets: the harness's own containers.conf."""
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    conf = STATE_DIR / "containers.conf"
    if not conf.exists() or conf.read_text() != CONTAINERS_CONF:
        conf.write_text(CONTAINERS_CONF)
    return {**os.environ, "CONTAINERS_CONF": str(conf)}


def podman(*args: str, check: bool = True, capture: bool = True, timeout: float | None = 600,
           input: bytes | None = None, stdin=None) -> subprocess.CompletedProcess:
    """Run `podman --runtime runc ARGS` with the harness's containers.conf."""
    out = subprocess.run(["podman", "--runtime", "runc", *args], env=engine_env(), capture_output=capture,
                         timeout=timeout, input=input, stdin=stdin)
    if check and out.returncode != 0:
        err = out.stderr.decode(errors="replace") if capture else ""
        raise RuntimeError(f"podman {' '.join(args[:3])} ... exited {out.returncode}: {err[-3000:]}")
    return out


def image_label(image: str, label: str = INPUTS_LABEL) -> str | None:
    """A label of a local image, or None when the image is absent (or has no such label)."""
    out = podman("image", "inspect", "--format", "{{json .Labels}}", image, check=False)
    if out.returncode != 0:
        return None
    labels = json.loads(out.stdout or b"null") or {}
    return labels.get(label)


def image_id(image: str) -> str:
    return podman("image", "inspect", "--format", "{{.Id}}", image).stdout.decode().strip()


def present_id(image: str) -> str | None:
    out = podman("image", "inspect", "--format", "{{.Id}}", image, check=False)
    return out.stdout.decode().strip() if out.returncode == 0 else None


def drop_replaced(old: str | None, image: str) -> None:
    """Remove the image a rebuild replaced (and its untagged parents), unless something still uses it."""
    if old and old != present_id(image):
        podman("rmi", old, check=False)


class ComposeSocket:
    """`podman system service` on a private unix socket, for docker-compose (DOCKER_HOST)."""

    def __init__(self, path: Path | None = None):
        self.path = path or STATE_DIR / f"podman-{os.getpid()}.sock"
        self.proc: subprocess.Popen | None = None
        self.log = STATE_DIR / f"podman-service-{os.getpid()}.log"

    def __enter__(self) -> "ComposeSocket":
        self.path.unlink(missing_ok=True)
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(["podman", "--runtime", "runc", "system", "service", "--time=0",
                                          f"unix://{self.path}"], env=engine_env(), stdout=log,
                                         stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if self.path.exists() and self.ping():
                return self
            if self.proc.poll() is not None:
                raise RuntimeError(f"podman system service exited {self.proc.returncode}: {self.log.read_text()[-2000:]}")
            time.sleep(0.2)
        raise RuntimeError("podman system service did not answer within 30 s")

    def ping(self) -> bool:
        import socket

        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(2)
            try:
                s.connect(str(self.path))
                s.sendall(b"GET /_ping HTTP/1.0\r\nHost: d\r\n\r\n")
                return b"OK" in s.recv(4096)
            except OSError:
                return False

    @property
    def env(self) -> dict[str, str]:
        """The environment for docker-compose: DOCKER_HOST on this socket."""
        return {**engine_env(), "DOCKER_HOST": f"unix://{self.path}"}

    def __exit__(self, *exc) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.path.unlink(missing_ok=True)
        if exc[0] is None:
            self.log.unlink(missing_ok=True)


# --- the base stand-in: python:3.11-slim from Debian's packages ----------------------------------

def apt_mirror() -> tuple[str, str]:
    """(mirror URL, suite) of this machine's Debian apt sources (deb822 or one-line format)."""
    suite = None
    for line in Path("/etc/os-release").read_text().splitlines():
        if line.startswith("VERSION_CODENAME="):
            suite = line.split("=", 1)[1].strip().strip('"')
    candidates = []
    sources = [Path("/etc/apt/sources.list"), *sorted(Path("/etc/apt/sources.list.d").glob("*.sources")),
               *sorted(Path("/etc/apt/sources.list.d").glob("*.list"))]
    for path in sources:
        if not path.is_file():
            continue
        text = path.read_text()
        if path.suffix == ".sources":
            for stanza in re.split(r"\n\s*\n", text):
                fields = dict(re.findall(r"^(\w[\w-]*):\s*(.*)$", stanza, re.M))
                if "deb" in fields.get("Types", "").split() and fields.get("Enabled", "yes") != "no":
                    for uri in fields.get("URIs", "").split():
                        candidates.append((uri, fields.get("Suites", "").split()))
        else:
            for line in text.splitlines():
                m = re.match(r"^\s*deb\s+(?:\[[^]]*\]\s+)?(\S+)\s+(\S+)", line)
                if m:
                    candidates.append((m.group(1), [m.group(2)]))
    for uri, suites in candidates:
        if suite in suites and "security" not in uri:
            return uri.rstrip("/"), suite
    raise RuntimeError(f"no Debian mirror for suite {suite!r} in the apt sources: {candidates}")


def base_inputs() -> str:
    mirror, suite = apt_mirror()
    return hashlib.sha256(json.dumps([BASE_RECIPE, mirror, suite, BASE_PACKAGES]).encode()).hexdigest()[:16]


def make_base(force: bool = False) -> dict:
    """The python:3.11-slim stand-in: debootstrap minbase of this machine's Debian suite with python3,
    venv and pip, imported as BASE_IMAGE. Skipped when the image exists with the same inputs."""
    inputs = base_inputs()
    if not force and image_label(BASE_IMAGE) == inputs:
        return {"image": BASE_IMAGE, "built": False, "seconds": 0.0}
    mirror, suite = apt_mirror()
    t0, old = time.monotonic(), present_id(BASE_IMAGE)
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=STATE_DIR, prefix="rootfs-") as tmp:
        rootfs = Path(tmp) / "rootfs"
        try:
            out = subprocess.run(["debootstrap", "--variant=minbase", f"--include={','.join(BASE_PACKAGES)}", suite,
                                  str(rootfs), mirror], capture_output=True, text=True, timeout=1200)
        finally:  # a failed debootstrap leaves its mounts behind
            for sub in ("dev/pts", "proc", "sys"):
                if os.path.ismount(rootfs / sub):
                    subprocess.run(["umount", "-l", str(rootfs / sub)], check=False)
        if out.returncode != 0:
            raise RuntimeError(f"debootstrap {suite} {mirror} exited {out.returncode}: {out.stderr[-2000:]}"
                               f"{out.stdout[-2000:]}")
        # what the official image has and Debian's python3 lacks: `python` and `pip` on PATH, and
        # pip allowed to install into the system (no PEP 668 marker)
        for name, target in (("python", "/usr/bin/python3"), ("pip", "/usr/bin/pip3")):
            link = rootfs / "usr/local/bin" / name
            link.unlink(missing_ok=True)
            link.symlink_to(target)
        for marker in rootfs.glob("usr/lib/python3*/EXTERNALLY-MANAGED"):
            marker.unlink()
        (rootfs / "etc/apt/sources.list").write_text(f"deb {mirror} {suite} main\n")
        shutil.rmtree(rootfs / "var/cache/apt/archives", ignore_errors=True)
        (rootfs / "var/cache/apt/archives/partial").mkdir(parents=True, exist_ok=True)
        for lists in (rootfs / "var/lib/apt/lists").glob("*"):
            if lists.is_file():
                lists.unlink()
        tar = subprocess.Popen(["tar", "-C", str(rootfs), "--numeric-owner", "-c", "."], stdout=subprocess.PIPE)
        podman("import", "--change", "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
               "--change", "ENV LANG=C.UTF-8", "--change", 'CMD ["python3"]',
               "--change", f"LABEL {INPUTS_LABEL}={inputs}",
               "--change", "LABEL org.proctor.test.stand-in=python:3.11-slim from Debian packages (debootstrap)",
               "-", BASE_IMAGE, stdin=tar.stdout, timeout=600)
        tar.wait()
    drop_replaced(old, BASE_IMAGE)
    return {"image": BASE_IMAGE, "built": True, "seconds": round(time.monotonic() - t0, 1)}


# --- the project's image, from the real Dockerfile ----------------------------------------------

def tree_digest(paths: list[Path], root: Path = ROOT) -> str:
    """A hash of the files under these paths (names and contents), caches and bytecode left out."""
    h = hashlib.sha256()
    for top in paths:
        files = [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file())
        for f in files:
            rel = f.relative_to(root)
            if "__pycache__" in rel.parts or f.suffix in (".pyc", ".pyo") or ".egg-info" in str(rel):
                continue
            h.update(str(rel).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def pip_mounts() -> list[tuple[str, str]]:
    """(host path, container path) of this machine's pip configuration, for a build's RUN steps:
    one pip.conf holding the effective settings (`pip config list`, environment included) mounted
    at /etc/pip.conf, and every file or directory those settings name (cert, constraint,
    find-links, file:// indexes), each at its own path. Found at run time, never stored."""
    out = subprocess.run([sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True, check=True)
    settings: dict[str, str] = {}
    for line in out.stdout.splitlines():
        m = re.match(r"^(?::env:|global|install)\.([\w-]+)='(.*)'$", line)
        if m:
            settings[m.group(1)] = m.group(2)  # later scopes (env) override earlier ones
    mounts: dict[str, str] = {}
    for key in ("cert", "client-cert", "constraint", "requirement"):
        if key in settings and Path(settings[key]).exists():
            mounts[settings[key]] = settings[key]
    for key in ("find-links", "index-url", "extra-index-url"):
        for value in settings.get(key, "").split():
            path = value[len("file://"):] if value.startswith("file://") else value
            if path.startswith("/") and Path(path).exists():
                top = local_index_root(Path(path)) if "index" in key else Path(path)
                mounts[str(top)] = str(top)
    for path in list(mounts):  # a directory's symlinks may point out of it
        if Path(path).is_dir():
            for link in (p for p in Path(path).rglob("*") if p.is_symlink()):
                target = str(link.resolve().parent)
                if not any(target == m or target.startswith(m + "/") for m in mounts):
                    mounts[target] = target
    for path in sorted(mounts, key=len):  # no mount inside another
        if any(path.startswith(m + "/") for m in mounts if m != path):
            del mounts[path]
    conf = STATE_DIR / "pip.conf"
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    keep = {k: v for k, v in settings.items() if k not in ("disable-pip-version-check",)}
    conf.write_text("[global]\n" + "".join(f"{k} = {v}\n" for k, v in sorted(keep.items())))
    return [(str(conf), "/etc/pip.conf"), *sorted(mounts.items())]


def local_index_root(index: Path) -> Path:
    """The directory holding a file:// simple index and every file its pages link to (pages often
    link up and out, `../../files/x.whl`): the common ancestor of the index and its links' targets."""
    paths = [index.resolve()]
    for page in index.glob("*/index.html"):
        for href in re.findall(r'href="([^"#]+)', page.read_text(errors="replace")):
            if "://" not in href:
                paths.append((page.parent / href).resolve())
    return Path(os.path.commonpath([str(p) for p in paths]))


def project_inputs() -> str:
    paths = [ROOT / "Dockerfile", *(ROOT / s for s in dockerfile_sources(ROOT / "Dockerfile"))]
    return hashlib.sha256(f"{tree_digest(paths)} {image_id(BASE_IMAGE)}".encode()).hexdigest()[:16]


def make_project_image(force: bool = False) -> dict:
    """The project's image from the real Dockerfile (context: exactly what its COPY lines copy),
    tagged proctor:latest under both the names podman and docker-compose look it up by."""
    inputs = project_inputs()
    if not force and all(image_label(i) == inputs for i in PROJECT_IMAGES):
        return {"image": PROJECT_IMAGES[0], "built": False, "seconds": 0.0}
    t0, old = time.monotonic(), present_id(PROJECT_IMAGES[0])
    with tempfile.TemporaryDirectory(dir=STATE_DIR, prefix="context-") as tmp:
        context = Path(tmp)
        shutil.copy2(ROOT / "Dockerfile", context / "Dockerfile")
        for source in dockerfile_sources(ROOT / "Dockerfile"):
            src = ROOT / source
            if src.is_dir():
                shutil.copytree(src, context / source, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
            else:
                shutil.copy2(src, context / source)
        volumes = [arg for host, guest in pip_mounts() for arg in ("-v", f"{host}:{guest}:ro")]
        out = podman("build", "--network", "host", *(["--no-cache"] if force else []), *volumes, "--label", f"{INPUTS_LABEL}={inputs}",
                     "-t", PROJECT_IMAGES[0], "-f", str(context / "Dockerfile"), str(context), check=False, timeout=3000)
        if out.returncode != 0:
            raise RuntimeError(f"podman build of the Dockerfile failed: {out.stdout.decode(errors='replace')[-4000:]}"
                               f"{out.stderr.decode(errors='replace')[-2000:]}")
    for name in PROJECT_IMAGES[1:]:
        podman("tag", PROJECT_IMAGES[0], name)
    drop_replaced(old, PROJECT_IMAGES[0])
    return {"image": PROJECT_IMAGES[0], "built": True, "seconds": round(time.monotonic() - t0, 1)}


# --- the router stand-in: eclipse/zenoh:1.10.2 running the project's router ----------------------

def router_inputs() -> str:
    digest = tree_digest([STAND_INS / "zenoh"], root=STAND_INS)
    return hashlib.sha256(f"{digest} {image_id(PROJECT_IMAGES[1])}".encode()).hexdigest()[:16]


def make_router_image(force: bool = False) -> dict:
    inputs = router_inputs()
    if not force and all(image_label(i) == inputs for i in ROUTER_IMAGES):
        return {"image": ROUTER_IMAGES[0], "built": False, "seconds": 0.0}
    t0, old = time.monotonic(), present_id(ROUTER_IMAGES[0])
    podman("build", *(["--no-cache"] if force else []), "--build-arg", f"PROCTOR_IMAGE={PROJECT_IMAGES[1]}", "--label", f"{INPUTS_LABEL}={inputs}",
           "--label", "org.proctor.test.stand-in=eclipse/zenoh:1.10.2 running proctor router",
           "-t", ROUTER_IMAGES[0], "-f", str(STAND_INS / "zenoh" / "Containerfile"), str(STAND_INS / "zenoh"),
           timeout=600)
    for name in ROUTER_IMAGES[1:]:
        podman("tag", ROUTER_IMAGES[0], name)
    drop_replaced(old, ROUTER_IMAGES[0])
    return {"image": ROUTER_IMAGES[0], "built": True, "seconds": round(time.monotonic() - t0, 1)}


def ensure_images(force: bool = False) -> dict:
    """Build (or find cached) the base stand-in, the project's image and the router stand-in."""
    lock = STATE_DIR / "build.lock"
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    import fcntl

    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # two tests (or a test and the CI's prebuild) never build at once
        before = {i: present_id(i) for i in (ROUTER_IMAGES[0], PROJECT_IMAGES[0], BASE_IMAGE)}
        report = {"base": make_base(force), "project": make_project_image(force), "router": make_router_image(force)}
        for image, old in before.items():  # the router's replaced image held the project's old one
            drop_replaced(old, image)
        return report


# --- helpers for the tests ----------------------------------------------------------------------

def port_free(port: int, host: str = "0.0.0.0") -> bool:
    import socket

    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
            return True
        except OSError:
            return False


def http_status(url: str) -> int | None:
    """The HTTP status a GET of `url` answers, None while nothing answers."""
    try:
        with urllib.request.urlopen(url, timeout=3) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code
    except OSError:
        return None


def wait_for(predicate, timeout: float, interval: float = 0.5, what: str = "condition"):
    """Poll predicate() until it returns something truthy; raise TimeoutError after timeout seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what}: not within {timeout:.0f} s")
        time.sleep(interval)


@contextlib.contextmanager
def timed(record: dict, key: str):
    t0 = time.monotonic()
    try:
        yield
    finally:
        record[key] = round(time.monotonic() - t0, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.deploy.containers",
                                     description="build the images the container tests run (cached)")
    parser.add_argument("command", choices=["build", "check"])
    parser.add_argument("--force", action="store_true", help="rebuild even when cached")
    args = parser.parse_args(argv)
    if missing_packages():
        print(f"missing Debian packages: {' '.join(missing_packages())}", file=sys.stderr)
        return 2
    if args.command == "check":
        print(json.dumps({"base": image_label(BASE_IMAGE) == base_inputs(),
                          "project": all(image_label(i) == project_inputs() for i in PROJECT_IMAGES)
                          if image_label(BASE_IMAGE) else False}))
        return 0
    t0 = time.monotonic()
    report = ensure_images(args.force)
    report["seconds"] = round(time.monotonic() - t0, 1)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())


# --- the Kubernetes manifests' pods, run with podman ---------------------------------------------

def render_kustomize(directory: Path) -> list[dict]:
    """`kubectl kustomize DIR` (or `kustomize build DIR`), parsed."""
    import yaml

    binary = ["kustomize", "build"] if shutil.which("kustomize") else ["kubectl", "kustomize"]
    out = subprocess.run([*binary, str(directory)], capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(binary)} {directory}: {out.stderr[-2000:]}")
    return [d for d in yaml.safe_load_all(out.stdout) if d]


def expand_k8s(text: str, env: dict[str, str]) -> str:
    """Kubernetes' $(VAR) expansion in command, args and env values ($$ escapes; unknown stays)."""
    return re.sub(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_]*)\)",
                  lambda m: "$" if m.group(0) == "$$" else env.get(m.group(1), m.group(0)), text)


class KubePods:
    """The pods of rendered Kubernetes manifests, each container run with `podman run` as the kubelet
    would run it: its command (entrypoint) and args, its env (values, ConfigMap envFrom, fieldRef
    metadata.name/annotations, Secret and ConfigMap key refs, $(VAR) expansion), its volumes (Secret
    and ConfigMap items as read-only files, each PersistentVolumeClaim and volumeClaimTemplate as a
    podman volume, emptyDir as an anonymous one) on one bridge network where every Service's name
    resolves to the pods it selects. Deployments and Jobs run one pod, StatefulSets `replicas` pods
    named NAME-0, NAME-1, ...; an indexed Job's pod gets completion index 0. Nothing is published on
    the host: a pod is reached at its address on the network (`address`). Probes, resources,
    affinity and restarts are the cluster's and are not emulated."""

    def __init__(self, docs: list[dict], name: str, workdir: Path, env_overrides: dict[str, str] | None = None):
        self.docs, self.name, self.workdir = docs, name, Path(workdir)
        self.env_overrides = env_overrides or {}
        self.config_maps = {d["metadata"]["name"]: d.get("data", {}) for d in docs if d["kind"] == "ConfigMap"}
        self.secrets = {}
        for d in docs:
            if d["kind"] == "Secret":
                import base64

                data = {k: base64.b64decode(v) for k, v in (d.get("data") or {}).items()}
                data.update({k: v.encode() for k, v in (d.get("stringData") or {}).items()})
                self.secrets[d["metadata"]["name"]] = data
        self.network = f"{name}-net"
        self.started: dict[str, str] = {}  # pod/container name -> container name
        self.volumes: list[str] = []

    # the pods the workloads make
    def pods(self) -> list[dict]:
        """[{pod, workload, kind, spec, labels, annotations, claims}] for every pod the workloads run."""
        out = []
        for d in self.docs:
            kind, meta = d["kind"], d["metadata"]
            if kind not in ("Deployment", "StatefulSet", "Job"):
                continue
            template = d["spec"]["template"]
            labels = template.get("metadata", {}).get("labels", {})
            annotations = dict(template.get("metadata", {}).get("annotations", {}) or {})
            if kind == "StatefulSet":
                names = [f"{meta['name']}-{i}" for i in range(int(d["spec"].get("replicas", 1)))]
            else:
                names = [f"{meta['name']}-pod"]
            if kind == "Job" and d["spec"].get("completionMode") == "Indexed":
                annotations["batch.kubernetes.io/job-completion-index"] = "0"
            for pod in names:
                claims = {}
                for t in d["spec"].get("volumeClaimTemplates", []) if kind == "StatefulSet" else []:
                    claims[t["metadata"]["name"]] = f"{self.name}-{t['metadata']['name']}-{pod}"
                out.append({"pod": pod, "workload": meta["name"], "kind": kind, "spec": template["spec"],
                            "labels": labels, "annotations": annotations, "claims": claims,
                            "namespace": meta.get("namespace", "default")})
        return out

    def aliases(self, labels: dict) -> list[str]:
        """The names of the (non-headless) Services whose selector picks a pod with these labels."""
        names = []
        for d in self.docs:
            if d["kind"] == "Service" and d["spec"].get("clusterIP") != "None":
                selector = d["spec"].get("selector") or {}
                if selector and all(labels.get(k) == v for k, v in selector.items()):
                    names.append(d["metadata"]["name"])
        return names

    def container_env(self, pod: dict, c: dict) -> dict[str, str]:
        env: dict[str, str] = {}
        for src in c.get("envFrom", []):
            if "configMapRef" in src:
                env.update({src.get("prefix", "") + k: str(v) for k, v in self.config_maps[src["configMapRef"]["name"]].items()})
            if "secretRef" in src:
                env.update({src.get("prefix", "") + k: v.decode() for k, v in self.secrets[src["secretRef"]["name"]].items()})
        for item in c.get("env", []):
            if "value" in item:
                env[item["name"]] = expand_k8s(str(item["value"]), env)
            elif "valueFrom" in item:
                ref = item["valueFrom"]
                if "fieldRef" in ref:
                    path = ref["fieldRef"]["fieldPath"]
                    values = {"metadata.name": pod["pod"], "metadata.namespace": pod["namespace"]}
                    m = re.match(r"metadata\.annotations\['(.+)'\]", path)
                    env[item["name"]] = pod["annotations"].get(m.group(1), "") if m else values[path]
                elif "configMapKeyRef" in ref:
                    env[item["name"]] = str(self.config_maps[ref["configMapKeyRef"]["name"]][ref["configMapKeyRef"]["key"]])
                elif "secretKeyRef" in ref:
                    env[item["name"]] = self.secrets[ref["secretKeyRef"]["name"]][ref["secretKeyRef"]["key"]].decode()
                else:
                    raise RuntimeError(f"{pod['pod']}: env {item['name']}: {ref} not emulated")
        env.update(self.env_overrides)
        return env

    def volume_args(self, pod: dict, c: dict) -> list[str]:
        volumes = {v["name"]: v for v in pod["spec"].get("volumes", [])}
        args = []
        for m in c.get("volumeMounts", []):
            ro = ":ro" if m.get("readOnly") else ""
            if m["name"] in pod["claims"]:
                args += ["-v", f"{self._volume(pod['claims'][m['name']])}:{m['mountPath']}{ro}"]
                continue
            v = volumes[m["name"]]
            if "secret" in v or "configMap" in v:
                source = v.get("secret") or v.get("configMap")
                data = (self.secrets[source["secretName"]] if "secret" in v
                        else {k: str(x).encode() for k, x in self.config_maps[source["name"]].items()})
                d = self.workdir / "volumes" / pod["pod"] / m["name"]
                d.mkdir(parents=True, exist_ok=True)
                items = source.get("items") or [{"key": k, "path": k} for k in data]
                for item in items:
                    (d / item["path"]).parent.mkdir(parents=True, exist_ok=True)
                    (d / item["path"]).write_bytes(data[item["key"]])
                target = m["mountPath"]
                if m.get("subPath"):
                    args += ["-v", f"{d / m['subPath']}:{target}:ro"]
                else:
                    args += ["-v", f"{d}:{target}:ro"]
            elif "persistentVolumeClaim" in v:
                args += ["-v", f"{self._volume(self.name + '-' + v['persistentVolumeClaim']['claimName'])}:{m['mountPath']}{ro}"]
            elif "emptyDir" in v:
                args += ["-v", m["mountPath"]]
            elif "hostPath" in v:
                args += ["-v", f"{v['hostPath']['path']}:{m['mountPath']}{ro}"]
            else:
                raise RuntimeError(f"{pod['pod']}: volume {m['name']} {v} not emulated")
        return args

    def _volume(self, name: str) -> str:
        if name not in self.volumes:
            podman("volume", "create", name)
            self.volumes.append(name)
        return name

    def run_args(self, pod: dict, c: dict) -> list[str]:
        """`podman run` arguments for one container of one pod (detached, not started on the host)."""
        env = self.container_env(pod, c)
        container = f"{self.name}-{pod['pod']}-{c['name']}"
        args = ["run", "-d", "--pull", "never", "--name", container, "--network", self.network,
                "--hostname", pod["pod"], "--network-alias", pod["pod"]]
        for alias in self.aliases(pod["labels"]):
            args += ["--network-alias", alias]
        env_file = self.workdir / "env" / f"{container}.env"
        env_file.parent.mkdir(parents=True, exist_ok=True)
        for key, value in env.items():
            if "\n" in value:
                raise RuntimeError(f"{container}: env {key} spans lines")
        env_file.write_text("".join(f"{k}={v}\n" for k, v in env.items()))
        args += ["--env-file", str(env_file), *self.volume_args(pod, c)]
        if c.get("workingDir"):
            args += ["--workdir", c["workingDir"]]
        command = [expand_k8s(x, env) for x in c.get("command", [])]
        cargs = [expand_k8s(x, env) for x in c.get("args", [])]
        if command:
            args += ["--entrypoint", json.dumps(command)]
        return [*args, c["image"], *cargs]

    def start(self, pod: dict) -> list[str]:
        """Run the init containers to completion, then start the pod's containers; their names."""
        if not self.started:
            podman("network", "create", self.network)
        for c in pod["spec"].get("initContainers", []):
            name = f"{self.name}-{pod['pod']}-{c['name']}"
            podman(*self.run_args(pod, c))
            code = podman("wait", name, timeout=600).stdout.decode().strip()
            if code != "0":
                raise RuntimeError(f"init container {name} exited {code}: {self.logs(name)[-2000:]}")
        names = []
        for c in pod["spec"]["containers"]:
            name = f"{self.name}-{pod['pod']}-{c['name']}"
            podman(*self.run_args(pod, c))
            self.started[f"{pod['pod']}/{c['name']}"] = name
            names.append(name)
        return names

    def logs(self, container: str) -> str:
        out = podman("logs", container, check=False)
        return out.stdout.decode(errors="replace") + out.stderr.decode(errors="replace")

    def state(self, container: str) -> dict:
        return json.loads(podman("inspect", "--format", "{{json .State}}", container).stdout)

    def address(self, container: str) -> str:
        out = podman("inspect", "--format", "{{json .NetworkSettings.Networks}}", container)
        return json.loads(out.stdout)[self.network]["IPAddress"]

    def volume_path(self, name: str) -> Path:
        return Path(podman("volume", "inspect", "--format", "{{.Mountpoint}}", name).stdout.decode().strip())

    def down(self) -> None:
        """Remove every container, the network and the volumes this run made."""
        for container in list(self.started.values())[::-1]:
            podman("rm", "-f", "-v", "-t", "5", container, check=False, timeout=120)
        out = podman("ps", "-a", "--format", "{{.Names}}", check=False)
        for container in out.stdout.decode().split():
            if container.startswith(self.name + "-"):
                podman("rm", "-f", "-v", "-t", "5", container, check=False, timeout=120)
        podman("network", "rm", "-f", self.network, check=False)
        for volume in self.volumes:
            podman("volume", "rm", "-f", volume, check=False)
