"""deploy/k8s/: the Kubernetes manifests, validated offline. They are rendered with kustomize
(`kubectl kustomize`, where installed) and with a small reader of our own kustomization files (always),
after `proctor secure init` has made the secrets, and every reference is checked: images, the Secret
and ConfigMap and their keys, volumes and claims, environment variables the code reads, commands that
the real `proctor` parsers accept, Services whose selectors and ports meet a container's, the router
endpoint, and the indexed Job's cells against the experiment's grid."""
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from common.security import SERVICE_USERS, write_deployment_secrets

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
PROCTOR_IMAGE = "proctor:latest"
#: values the tests give to $(VAR) references that Kubernetes fills in at run time
RUNTIME_VALUES = {"POD_NAME": "actor-0", "CELL_INDEX": "0"}


def kustomize_binary() -> list[str] | None:
    if shutil.which("kustomize"):
        return ["kustomize", "build"]
    if shutil.which("kubectl"):
        return ["kubectl", "kustomize"]
    return None


def render_with_kustomize(directory: Path) -> list[dict]:
    out = subprocess.run([*kustomize_binary(), str(directory)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return [d for d in yaml.safe_load_all(out.stdout) if d]


def render_ourselves(directory: Path) -> list[dict]:
    """What kustomize does with the features our kustomizations use: resources, namespace, labels,
    images, configMapGenerator literals and secretGenerator files (names without the hash suffix)."""
    k = yaml.safe_load((directory / "kustomization.yaml").read_text())
    allowed = {"apiVersion", "kind", "namespace", "labels", "resources", "images", "configMapGenerator",
               "secretGenerator"}
    assert set(k) <= allowed, f"the kustomization uses {set(k) - allowed}: teach render_ourselves"
    docs = [d for r in k["resources"] for d in yaml.safe_load_all((directory / r).read_text()) if d]
    for g in k.get("configMapGenerator", []):
        docs.append({"apiVersion": "v1", "kind": "ConfigMap", "metadata": {"name": g["name"]},
                     "data": dict(item.split("=", 1) for item in g.get("literals", []))})
    for g in k.get("secretGenerator", []):
        data = {}
        for f in g.get("files", []):
            path = (directory / f).resolve()
            assert directory.resolve() in path.parents, f"{f}: kustomize loads only files below the kustomization"
            data[path.name] = path.read_text()
        docs.append({"apiVersion": "v1", "kind": "Secret", "metadata": {"name": g["name"]}, "stringData": data})
    images = {i["name"]: f"{i.get('newName', i['name'])}:{i['newTag']}" for i in k.get("images", [])}
    for d in docs:
        if d["kind"] != "Namespace" and "namespace" in k:
            d["metadata"]["namespace"] = k["namespace"]
        for c in containers(d):
            c["image"] = images.get(c["image"], c["image"])
    return docs


def pod_spec(doc: dict) -> dict | None:
    if doc["kind"] in ("Deployment", "StatefulSet", "Job"):
        return doc["spec"]["template"]["spec"]
    return None


def containers(doc: dict) -> list[dict]:
    spec = pod_spec(doc)
    return [*spec.get("initContainers", []), *spec["containers"]] if spec else []


def by_kind(docs: list[dict], kind: str) -> dict[str, dict]:
    return {d["metadata"]["name"]: d for d in docs if d["kind"] == kind}


def secret_keys(secret: dict) -> set[str]:
    return set(secret.get("data") or {}) | set(secret.get("stringData") or {})


def code_environment_variables() -> set[str]:
    """Every PROCTOR_* name that appears in the code (a variable the manifests set must be read)."""
    names = set()
    for path in [*ROOT.glob("common/**/*.py"), *ROOT.glob("services/**/*.py"), *ROOT.glob("proctor/**/*.py")]:
        names |= set(re.findall(r"PROCTOR_[A-Z0-9_]+", path.read_text()))
    return names


def expand(arg: str, env_names: set[str]) -> str:
    """$(VAR) as Kubernetes expands it; the variable must be defined in the container."""
    def sub(m):
        assert m.group(1) in env_names, f"$({m.group(1)}) is not defined in the container's env"
        return RUNTIME_VALUES[m.group(1)]
    return re.sub(r"\$\((\w+)\)", sub, arg)


def parse_proctor_command(argv: list[str]):
    """Parse a `proctor ...` command with the real parsers (SystemExit: a flag or value it refuses)."""
    import argparse
    import importlib

    from proctor.cli import build_parser
    from services.run import SERVICE_COMMANDS

    assert argv[0] == "proctor", argv
    name = argv[1]
    if name in SERVICE_COMMANDS:
        parser = argparse.ArgumentParser(prog=f"proctor {name}")
        importlib.import_module(SERVICE_COMMANDS[name][0]).add_arguments(parser)
        return parser.parse_args(argv[2:])
    return build_parser().parse_args(argv[1:])


@pytest.fixture(scope="module")
def k8s_dir(tmp_path_factory) -> Path:
    """A copy of deploy/k8s with the secrets of `proctor secure init --dir deploy/k8s/secrets`."""
    d = tmp_path_factory.mktemp("deploy") / "k8s"
    shutil.copytree(K8S, d, ignore=shutil.ignore_patterns("*.password", "*.txt", "*.json5", "*.pem"))
    write_deployment_secrets(d / "secrets")
    return d


if kustomize_binary() is None and os.environ.get("CI"):
    raise RuntimeError("the Kubernetes manifests are rendered with kubectl kustomize in CI (.ci/run installs kubectl)")
RENDERERS = ["ours", pytest.param("kustomize", marks=pytest.mark.skipif(
    kustomize_binary() is None, reason="neither kustomize nor kubectl is installed"))]


def render(directory: Path, renderer: str) -> list[dict]:
    return render_ourselves(directory) if renderer == "ours" else render_with_kustomize(directory)


@pytest.mark.parametrize("renderer", RENDERERS)
def test_the_system_renders_and_every_reference_resolves(k8s_dir, renderer):
    docs = render(k8s_dir, renderer)
    deployments, services = by_kind(docs, "Deployment"), by_kind(docs, "Service")
    assert set(deployments) == {"zenoh-router", "learner", "supervisor", "evaluator", "dashboard"}
    assert set(by_kind(docs, "StatefulSet")) == {"actor"} and {"zenoh-router", "dashboard", "actor"} <= set(services)
    (secret,) = by_kind(docs, "Secret").values()
    config_maps, claims = by_kind(docs, "ConfigMap"), by_kind(docs, "PersistentVolumeClaim")
    known_env = code_environment_variables()
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    router_image = compose["services"]["zenoh-router"]["image"]
    for doc in docs:
        assert doc["kind"] == "Namespace" or doc["metadata"].get("namespace") == "proctor", doc["metadata"]
        spec = pod_spec(doc)
        if spec is None:
            continue
        name = doc["metadata"]["name"]
        labels = doc["spec"]["template"]["metadata"]["labels"]
        if doc["kind"] != "Job":
            assert doc["spec"]["selector"]["matchLabels"].items() <= labels.items(), name
        volumes = {v["name"]: v for v in spec.get("volumes", [])}
        templates = {t["metadata"]["name"] for t in doc["spec"].get("volumeClaimTemplates", [])}
        for v in volumes.values():
            if "secret" in v:
                assert v["secret"]["secretName"] == secret["metadata"]["name"], (name, v)
                missing = {i["key"] for i in v["secret"].get("items", [])} - secret_keys(secret)
                assert not missing, (name, missing)
            if "persistentVolumeClaim" in v:
                assert v["persistentVolumeClaim"]["claimName"] in claims, (name, v)
        for c in containers(doc):
            assert c["image"] in (PROCTOR_IMAGE, router_image), (name, c["image"])
            env = {e["name"]: e for e in c.get("env", [])}
            for ref in c.get("envFrom", []):
                cm = config_maps[ref["configMapRef"]["name"]]  # KeyError: no such ConfigMap
                env.update({k: {"name": k, "value": v} for k, v in cm["data"].items()})
            unknown = {n for n in env if n.startswith("PROCTOR_")} - known_env
            assert not unknown, f"{name}: the code reads no {unknown}"
            mounts = {m["mountPath"]: m for m in c.get("volumeMounts", [])}
            for m in mounts.values():
                assert m["name"] in volumes or m["name"] in templates, (name, m)
            if c["image"] == router_image:
                config = c["args"][c["args"].index("-c") + 1]
                assert mounted_item(config, mounts, volumes) == "router-secure.json5", name
                continue
            argv = [expand(a, set(env)) for a in c["command"] + c.get("args", [])]
            parse_proctor_command(argv)  # SystemExit if a flag, value or sub-command is not real
            if "PROCTOR_ROUTER" in env or argv[1] != "experiment":
                host, port = env["PROCTOR_ROUTER"]["value"].split("/", 1)[1].rsplit(":", 1)
                router_ports = [p["port"] for p in services[host]["spec"]["ports"]]
                assert int(port) in router_ports, (name, host, port)
                user = env["PROCTOR_ZENOH_USER"]["value"]
                assert user in SERVICE_USERS, (name, user)
                key = mounted_item(env["PROCTOR_ZENOH_PASSWORD_FILE"]["value"], mounts, volumes)
                assert key == f"{user}.password", f"{name} logs in as {user} with {key}"
    for svc in services.values():
        pods = [d for d in docs if pod_spec(d) and svc["spec"]["selector"].items()
                <= d["spec"]["template"]["metadata"]["labels"].items()]
        assert len(pods) == 1, (svc["metadata"]["name"], [p["metadata"]["name"] for p in pods])
        ports = {p.get("name"): p["containerPort"] for c in containers(pods[0]) for p in c.get("ports", [])}
        for p in svc["spec"].get("ports", []):
            target = p.get("targetPort", p["port"])
            assert target in ports or target in ports.values(), (svc["metadata"]["name"], target, ports)
    dashboard = deployments["dashboard"]["spec"]["template"]["spec"]["containers"][0]
    listen = parse_proctor_command(dashboard["command"]).listen
    assert int(listen.rsplit(":", 1)[1]) == dashboard["ports"][0]["containerPort"] == services["dashboard"]["spec"]["ports"][0]["port"]
    learner = deployments["learner"]["spec"]["template"]["spec"]
    gpu = learner["affinity"]["nodeAffinity"]["preferredDuringSchedulingIgnoredDuringExecution"][0]
    assert gpu["preference"]["matchExpressions"][0]["key"] == "nvidia.com/gpu.present"
    assert any(t["key"] == "nvidia.com/gpu" for t in learner["tolerations"])
    actor = by_kind(docs, "StatefulSet")["actor"]["spec"]["template"]["spec"]["containers"][0]
    assert parse_proctor_command([expand(a, {"POD_NAME"}) for a in actor["command"]]).actor_id == "actor-0"


def mounted_item(path: str, mounts: dict, volumes: dict) -> str:
    """The Secret key mounted at `path` (through a mount of a secret volume with items)."""
    directory, filename = path.rsplit("/", 1)
    mount = mounts[directory]  # KeyError: nothing is mounted there
    items = volumes[mount["name"]]["secret"]["items"]
    (key,) = [i["key"] for i in items if i["path"] == filename]
    return key


@pytest.mark.parametrize("renderer", RENDERERS)
def test_experiment_cells_are_an_indexed_job_over_the_whole_grid(k8s_dir, renderer):
    from proctor.experiments import PROFILES, cells

    docs = render(k8s_dir / "experiment", renderer)
    (job,) = by_kind(docs, "Job").values()
    spec = job["spec"]
    assert spec["completionMode"] == "Indexed" and spec["template"]["spec"]["restartPolicy"] == "Never"
    (container,) = spec["template"]["spec"]["containers"]
    assert container["image"] == PROCTOR_IMAGE
    env = {e["name"]: e for e in container["env"]}
    assert env["CELL_INDEX"]["valueFrom"]["fieldRef"]["fieldPath"] == \
        "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    args = parse_proctor_command([expand(a, set(env)) for a in container["command"]])
    profile = "quick" if args.quick else "full"
    assert spec["completions"] == len(cells(PROFILES[(args.name, profile)]))  # one pod per cell
    assert args.cell_index == 0 and args.jobs == 1
    claims = by_kind(docs, "PersistentVolumeClaim")
    (volume,) = spec["template"]["spec"]["volumes"]
    claim = claims[volume["persistentVolumeClaim"]["claimName"]]
    assert claim["spec"]["accessModes"] == ["ReadWriteMany"]  # the cells' pods share it
    (mount,) = container["volumeMounts"]
    assert args.results.startswith(mount["mountPath"] + "/") and args.runs.startswith(mount["mountPath"] + "/")


def test_a_cell_index_past_the_grid_is_refused(tmp_path):
    from proctor.cli import main
    from proctor.experiments import PROFILES, cells

    n = len(cells(PROFILES[("active-track", "full")]))
    assert main(["experiment", "active-track", "--cell-index", str(n), "--results", str(tmp_path)]) == 2


def test_no_secret_is_committed():
    tracked = subprocess.run(["git", "ls-files", "deploy/k8s"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert "deploy/k8s/secrets/.gitignore" in tracked
    assert not [f for f in tracked if f.startswith("deploy/k8s/secrets/") and not f.endswith(".gitignore")]
