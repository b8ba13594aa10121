"""deploy/k8s runs for real, pod by pod: the manifests are rendered with `kubectl kustomize` (a test
overlay of deploy/k8s that only sets PROCTOR_STEPS=1500 in the run's ConfigMap), and every container
of every pod is run with podman as the kubelet would run it (tests/deploy/containers.py: KubePods):
its command and args, env (ConfigMap, fieldRef, $(VAR)), Secret items as files, claims as podman
volumes, Service names resolving on one bridge network.

Not `podman kube play`: Debian's podman 4.3 panics in VolumeFromSecret on the manifests' secret
volumes. Nothing of a cluster beyond the pods is emulated (scheduling, probes, restarts). The images
are those of test_compose_run.py: the project's image from the real Dockerfile, and stand-ins for
the two public images no registry here serves (a Debian-built python:3.11-slim, and an
eclipse/zenoh:1.10.2 running the project's router with the manifests' config file).

The system (router, learner, two actors, supervisor, evaluator, dashboard) trains its 1500 steps: the
learner exits 0, the evaluator writes its row at the last step to its claim, `proctor watch` from the
host logged in as `watcher` reads metrics through the router's pod address, and the dashboard answers.
Restarted as its Deployment restarts it (restartPolicy Always, after exit 0 too), the learner resumes
from its checkpoint on its claim and stops again, exit 0, without training more.
The experiment Job's cell 0 starts against the image: its training starts and logs to its run directory
on the Job's claim (then it is stopped: a whole cell is hours)."""
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.deploy import containers
from tests.deploy.containers import ROOT, http_status, KubePods, render_kustomize, wait_for

# slow; and a cold build of the images (debootstrap, torch from local wheels) can take 5-15 minutes on a busy
# 2-core machine, longer than the suite's per-test timeout
pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]
STEPS = 1500


@pytest.fixture(scope="module")
def images():
    containers.require_engine()
    if not (shutil.which("kubectl") or shutil.which("kustomize")):
        if os.environ.get("CI") == "true":
            pytest.fail("needs kubectl (Debian package kubernetes-client)")
        pytest.skip("needs kubectl (Debian package kubernetes-client)")
    t0 = time.monotonic()
    report = containers.ensure_images()
    print(f"\n[images] {json.dumps(report)} ({time.monotonic() - t0:.1f} s)")
    return report


def host_env(**extra) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PROCTOR_")}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def tcp_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2):
            return True
    except OSError:
        return False


def overlay(tmp_path: Path, base: Path, steps: int) -> Path:
    """A kustomize overlay of a copy of `base` (with fresh secrets) that only sets PROCTOR_STEPS."""
    k8s = tmp_path / "k8s"
    shutil.copytree(base, k8s)
    subprocess.run([sys.executable, "-m", "proctor.cli", "secure", "init", "--dir", str(k8s / "secrets")], cwd=ROOT,
                   env=host_env(), check=True, capture_output=True, timeout=120)
    test = tmp_path / "test-overlay"
    test.mkdir()
    (test / "kustomization.yaml").write_text(yaml.safe_dump({
        "apiVersion": "kustomize.config.k8s.io/v1beta1", "kind": "Kustomization", "resources": ["../k8s"],
        "configMapGenerator": [{"name": "proctor-run", "behavior": "merge", "literals": [f"PROCTOR_STEPS={steps}"]}]}))
    return test


def test_k8s_manifests_run_for_real(images, tmp_path):
    record: dict = {"steps": STEPS}
    t0 = time.monotonic()
    test = overlay(tmp_path, ROOT / "deploy" / "k8s", STEPS)
    docs = render_kustomize(test)
    kinds = sorted(f"{d['kind']}/{d['metadata']['name']}" for d in docs)
    run = KubePods(docs, f"proctork8s{os.getpid()}", tmp_path / "pods")
    pods = {p["pod"]: p for p in run.pods()}
    assert set(pods) == {"zenoh-router-pod", "learner-pod", "actor-0", "actor-1", "supervisor-pod", "evaluator-pod",
                         "dashboard-pod"}, (kinds, sorted(pods))
    secrets = test.parent / "k8s" / "secrets"
    try:
        router = run.start(pods["zenoh-router-pod"])[0]
        address = run.address(router)
        wait_for(lambda: tcp_open(address, 7447), 60, 0.5, "the router pod's port 7447 (its readiness probe)")
        for name in ("learner-pod", "supervisor-pod", "evaluator-pod", "actor-0", "actor-1", "dashboard-pod"):
            run.start(pods[name])
        c = {p: f"{run.name}-{p}-{pods[p]['spec']['containers'][0]['name']}" for p in pods}
        watch_env = host_env(PROCTOR_ZENOH_USER="watcher", PROCTOR_ZENOH_PASSWORD_FILE=str(secrets / "watcher.password"))
        watch = subprocess.Popen([sys.executable, "-m", "proctor.cli", "watch", "--router", f"tcp/{address}:7447", "--once",
                                  "--json", "--timeout", "600"], cwd=ROOT, env=watch_env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        dashboard = run.address(c["dashboard-pod"])
        wait_for(lambda: http_status(f"http://{dashboard}:8080/") is not None, 120, 1, "the dashboard pod on 8080")
        record["dashboard_status"] = http_status(f"http://{dashboard}:8080/")

        def exited(container):
            state = run.state(container)
            return state if state["Status"] in ("exited", "stopped") else None

        state = wait_for(lambda: exited(c["learner-pod"]), 900, 2, f"the learner pod's {STEPS} steps")
        learner_log = run.logs(c["learner-pod"])
        assert state["ExitCode"] == 0, learner_log[-3000:]
        done = [line for line in learner_log.splitlines() if "[learner] done:" in line]
        assert done and int(done[-1].split("done:")[1].split()[0]) >= STEPS, learner_log[-3000:]
        out, err = watch.communicate(timeout=600)
        assert watch.returncode == 0, err[-2000:]
        metric = json.loads(out.splitlines()[0])
        assert metric["task"] == "active_track" and "return_mean" in metric  # the ConfigMap's task
        metrics = run.volume_path(f"{run.name}-evaluator-runs") / "evaluator" / "metrics.jsonl"

        def last_row():
            rows = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.exists() else []
            return [r for r in rows if r["env_steps"] >= STEPS]

        final = wait_for(last_row, 300, 2, "the evaluator's row at the last step")[-1]
        # a Deployment's pod restarts when its container exits, 0 included (restartPolicy Always): the
        # learner restarted on its claim resumes from its checkpoint and stops again without training more
        restarted_at = time.monotonic()
        containers.podman("start", c["learner-pod"])
        state = wait_for(lambda: exited(c["learner-pod"]), 300, 1, "the restarted learner stopping")
        both = run.logs(c["learner-pod"])
        assert state["ExitCode"] == 0, both[-3000:]
        assert both.count("[learner] config") == 2 and "[learner] resumed from" in both, both[-3000:]
        record["learner_restart"] = {"seconds": round(time.monotonic() - restarted_at, 1),
                                     "log": [line[:100] for line in both.splitlines()
                                             if line.startswith(("[learner] done", "[learner] resumed"))]}
        assert (final["task"], final["method"]) == ("active_track", "gail_sac")  # the ConfigMap's settings
        for p in ("supervisor-pod", "actor-0", "actor-1", "dashboard-pod", "zenoh-router-pod"):
            state = run.state(c[p])
            assert state["Status"] == "running" or state["ExitCode"] == 0, (p, run.logs(c[p])[-2000:])
        assert (run.volume_path(f"{run.name}-supervisor-runs") / "supervisor" / "interventions.jsonl").exists()
        assert (run.volume_path(f"{run.name}-runs-actor-1") / "actors" / "actor-1").is_dir()  # $(POD_NAME), its own claim
        record.update(final_return=final["return_mean"], final_env_steps=final["env_steps"])
        record["system_seconds"] = round(time.monotonic() - t0, 1)
    except BaseException:
        for name in run.started.values():
            print(f"--- {name}\n{run.logs(name)[-3000:]}")
        raise
    finally:
        run.down()

    # the experiment's indexed Job: cell 0 starts against the image and writes under its claim
    t1 = time.monotonic()
    job_docs = render_kustomize(ROOT / "deploy" / "k8s" / "experiment")
    job = KubePods(job_docs, f"proctorjob{os.getpid()}", tmp_path / "job")
    (pod,) = job.pods()
    try:
        (cell,) = job.start(pod)
        data = job.volume_path(f"{job.name}-experiment-data")

        def progress():
            state = job.state(cell)
            assert state["Status"] == "running" or state["ExitCode"] == 0, job.logs(cell)[-3000:]
            logs = list((data / "runs").rglob("train.log")) if (data / "runs").exists() else []
            return [line for f in logs for line in f.read_text().splitlines() if "[train]" in line and "started" in line]

        started = wait_for(progress, 300, 2, "experiment cell 0's training started in its run directory")
        record["job_cell"] = started[0][:160]
        record["job_cell_seconds"] = round(time.monotonic() - t1, 1)
    except BaseException:
        print(job.logs(f"{job.name}-{pod['pod']}-cell")[-3000:])
        raise
    finally:
        job.down()
    print(f"\n[k8s run] {json.dumps(record)}")
