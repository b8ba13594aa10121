"""compose.yaml runs for real: podman (with runc) runs every service of the unchanged file through
docker-compose on podman's Docker-compatible socket (tests/deploy/containers.py).

The two public images it names are stood in, because no image registry is reachable from the
machines the tests run on: `python:3.11-slim` (the Dockerfile's base) by a base of Debian's own
Python 3.11 made with debootstrap, and `eclipse/zenoh:1.10.2` by the project's image running the
project's router with the same config file (`-c /etc/zenoh/secrets/router-secure.json5`), so the
router's authentication and access control are zenoh-python's here, not zenohd's. The project's
image is built from the real Dockerfile. A user's machine pulls the real images.

The run: `proctor secure init` makes the credentials in a temporary project directory, then
`docker-compose up` starts the router, learner, two actors, supervisor, evaluator and dashboard with
PROCTOR_STEPS=1500. From the host, through the published port 7447, `proctor watch` logged in as
`watcher` reads the evaluator's metrics and a wrong password is refused; the dashboard answers on the
published 8080; `docker-compose run station` (compose's own station command: a scripted station
driving actor-0) takes over an actor, as the supervisor's records show; the learner trains its steps
and exits 0. Then `docker-compose down -v`.
"""
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.deploy import containers
from tests.deploy.containers import ROOT, http_status, ComposeSocket, podman, wait_for

# slow; and a cold build of the images (debootstrap, torch from local wheels) can take 5-15 minutes on a busy
# 2-core machine, longer than the suite's per-test timeout
pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]
STEPS = 1500
STATION_ATTEMPTS = 3
SERVICES = ["zenoh-router", "learner", "actor-0", "actor-1", "supervisor", "evaluator", "dashboard"]


@pytest.fixture(scope="module")
def images():
    containers.require_engine()
    t0 = time.monotonic()
    report = containers.ensure_images()
    print(f"\n[images] {json.dumps(report)} ({time.monotonic() - t0:.1f} s)")
    return report


def proctor_cmd() -> list[str]:
    return [sys.executable, "-m", "proctor.cli"]


def host_env(**extra) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PROCTOR_")}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def container_state(cid: str) -> dict:
    out = podman("inspect", "--format", "{{json .State}}", cid)
    return json.loads(out.stdout)


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # a torn last line while it is being written
    return rows


def test_compose_yaml_runs_for_real(images, tmp_path):
    compose_file = ROOT / "compose.yaml"
    compose_before = compose_file.read_bytes()
    project = tmp_path / "project"
    (project / "deploy").mkdir(parents=True)
    shutil.copytree(ROOT / "deploy" / "zenoh", project / "deploy" / "zenoh")
    (project / "runs").mkdir()
    secrets = project / "deploy" / "secrets"
    subprocess.run([*proctor_cmd(), "secure", "init", "--dir", str(secrets)], cwd=ROOT, env=host_env(), check=True,
                   capture_output=True, timeout=120)
    for port in (7447, 8080):  # compose publishes these fixed ports; another run on this machine may hold them
        wait_for(lambda: containers.port_free(port), 180, 2, f"host port {port} free for compose's published port")

    name = f"proctortest{os.getpid()}"
    timings: dict[str, float] = {}
    record: dict = {"steps": STEPS, "actors": 2}
    with ComposeSocket() as sock:
        env = {**host_env(), **{k: v for k, v in sock.env.items() if k in ("DOCKER_HOST", "CONTAINERS_CONF")},
               "PROCTOR_STEPS": str(STEPS), "COMPOSE_HTTP_TIMEOUT": "300"}
        dc = ["docker-compose", "-f", str(compose_file), "--project-directory", str(project), "-p", name]

        def compose(*args, timeout=300, check=True):
            out = subprocess.run([*dc, *args], env=env, capture_output=True, text=True, timeout=timeout)
            if check:
                assert out.returncode == 0, f"docker-compose {' '.join(args)}: {out.stderr[-3000:]}"
            return out

        watcher = wrong = None
        t_run = time.monotonic()
        try:
            with containers.timed(timings, "up"):
                compose("up", "-d", "--no-build", *SERVICES, timeout=600)
            cid = {s: compose("ps", "-q", s).stdout.strip() for s in ("learner", "evaluator", "zenoh-router")}
            assert all(cid.values()), cid
            # from the host, through the published port, logged in as watcher
            watch_env = host_env(PROCTOR_ZENOH_USER="watcher", PROCTOR_ZENOH_PASSWORD_FILE=str(secrets / "watcher.password"))
            watch_log = open(tmp_path / "watch.jsonl", "w")
            watcher = subprocess.Popen([*proctor_cmd(), "watch", "--router", "tcp/127.0.0.1:7447", "--json"], cwd=ROOT,
                                       env=watch_env, stdout=watch_log, stderr=subprocess.PIPE, text=True)
            # the station of compose.yaml, as `docker-compose run` starts it: scripted, on actor-0. The actor
            # holds when commands come later than its 0.1 s deadline (a starved machine: the station re-engages
            # 3 times, then exits 3); then the operator attaches again, up to STATION_ATTEMPTS times
            station_runs: list[subprocess.CompletedProcess] = []

            def stations():
                for _ in range(STATION_ATTEMPTS):
                    out = subprocess.run([*dc, "run", "--rm", "station"], env=env, capture_output=True, text=True,
                                         timeout=300)
                    station_runs.append(out)
                    if out.returncode != 3:
                        return

            station = threading.Thread(target=stations, daemon=True)
            station.start()
            wait_for(lambda: http_status("http://127.0.0.1:8080/") is not None, 120, 1, "the dashboard on port 8080")
            record["dashboard_status"] = http_status("http://127.0.0.1:8080/")

            def learner_exited():
                state = container_state(cid["learner"])
                return state if state["Status"] in ("exited", "stopped") else None

            with containers.timed(timings, "learner"):
                state = wait_for(learner_exited, 900, 2, f"the learner's {STEPS} steps")
            assert state["ExitCode"] == 0, compose("logs", "--no-color", "--tail", "50", "learner").stdout
            learner_log = compose("logs", "--no-color", "learner").stdout
            done = [line for line in learner_log.splitlines() if "[learner] done:" in line]
            assert done, learner_log[-3000:]
            env_steps = int(done[-1].split("done:")[1].split()[0])
            assert env_steps >= STEPS, done
            assert "[learner] config" in learner_log and learner_log.count("[learner] config") == 1  # never restarted

            station.join(timeout=STATION_ATTEMPTS * 300)
            assert station_runs and station_runs[-1].returncode == 0, \
                "\n".join(f"exit {r.returncode}: {r.stdout[-1500:]} {r.stderr[-500:]}" for r in station_runs)
            record["station_attempts"] = len(station_runs)

            metrics_path = project / "runs" / "evaluator" / "metrics.jsonl"
            rows = wait_for(lambda: [r for r in read_jsonl(metrics_path) if r["env_steps"] >= STEPS], 300, 2,
                            "the evaluator's row at the last step")
            wait_for(lambda: sum(1 for line in (tmp_path / "watch.jsonl").read_text().splitlines()
                                 if json.loads(line).get("topic") == "metrics") >= 1, 120, 1,
                     "a metrics message at the watcher")
            watcher.terminate()
            watcher.wait(30)
            watch_log.close()
            seen = [json.loads(line) for line in (tmp_path / "watch.jsonl").read_text().splitlines() if line.strip()]
            metrics = [m for m in seen if m.get("topic") == "metrics"]
            assert metrics and all(m["task"] == "active_track" and "return_mean" in m for m in metrics)
            assert {m["policy_version"] for m in metrics} <= {r["policy_version"] for r in read_jsonl(metrics_path)}

            # the same from the host with a wrong password: refused, nothing read
            bad = secrets.parent / "wrong.password"
            bad.write_text("not-the-password\n")
            wrong = subprocess.run([*proctor_cmd(), "watch", "--router", "tcp/127.0.0.1:7447", "--once", "--json",
                                    "--timeout", "20"], cwd=ROOT, capture_output=True, text=True, timeout=120,
                                   env=host_env(PROCTOR_ZENOH_USER="watcher", PROCTOR_ZENOH_PASSWORD_FILE=str(bad)))
            assert wrong.returncode != 0 and wrong.stdout == "", (wrong.stdout, wrong.stderr[-2000:])

            # the station took over actor-0: a human lease of scripted-station, ended with its steps counted
            events = read_jsonl(project / "runs" / "supervisor" / "interventions.jsonl")
            ours = [e for e in events if e.get("station") == "scripted-station" and e.get("actor") == "actor-0"]
            assert any(e["event"] == "start" and e["kind"] == "human" for e in ours), events[-20:]
            ended = [e for e in ours if e["event"] != "start"]
            assert ended and max(e.get("steps", 0) for e in ended) > 0, ours
            assert any(m.get("topic") == "leases" and any(r.get("station") == "scripted-station"
                                                          for r in m.get("leases", [])) for m in seen), \
                "the watcher saw the station's lease"

            final = max(rows, key=lambda r: r["env_steps"])
            record.update(final_return=final["return_mean"], final_env_steps=final["env_steps"],
                          evaluator_rows=len(read_jsonl(metrics_path)), watcher_metrics=len(metrics),
                          learner_env_steps=env_steps, human_lease_steps=max(e.get("steps", 0) for e in ended),
                          wrong_password=wrong.stderr.strip().splitlines()[-1][:200] if wrong.stderr.strip() else "")
        except BaseException:
            logs = compose("logs", "--no-color", "--tail", "40", check=False)
            print(logs.stdout[-12000:], logs.stderr[-2000:])
            raise
        finally:
            for proc in (watcher,):
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
            timings["run"] = round(time.monotonic() - t_run, 1)
            with containers.timed(timings, "down"):
                compose("down", "-v", "--remove-orphans", timeout=300, check=False)
    assert compose_file.read_bytes() == compose_before  # the test never touched compose.yaml
    record["seconds"] = timings
    record["images"] = {k: v["seconds"] for k, v in images.items()}
    print(f"\n[compose run] {json.dumps(record)}")
