"""`proctor up`: the whole system as local processes over a real embedded Zenoh router."""
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.protocol import SCHEMAS, Keys, decode
from common.transport import TransportConfig, free_tcp_endpoint, open_session

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(420)
def test_up_with_two_actors_yields_metrics_and_a_run_directory(tmp_path):
    endpoint = free_tcp_endpoint()
    run_dir = tmp_path / "run"
    up = subprocess.Popen(
        [sys.executable, "-m", "services.run", "up", "--actors", "2", "--steps", "800", "--router", endpoint,
         "--run-dir", str(run_dir), "--compose", str(ROOT / "compose.yaml")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    password = run_dir / "secrets" / "watcher.password"  # up makes fresh credentials for every run
    for _ in range(100):
        if password.exists():
            break
        time.sleep(0.1)
    time.sleep(1.0)
    view = {}  # a station's view of actor-1, meanwhile
    viewer = threading.Thread(target=lambda: view.update(
        look_at_actor(endpoint, run_dir / "secrets" / "station.password", "actor-1")), daemon=True)
    viewer.start()
    env = {**os.environ, "PROCTOR_ZENOH_USER": "watcher", "PROCTOR_ZENOH_PASSWORD_FILE": str(password)}
    watch = subprocess.run(
        [sys.executable, "-m", "services.run", "watch", "--once", "--json", "--router", endpoint, "--timeout", "240"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    out, _ = up.communicate(timeout=400)
    viewer.join(10)
    print(f"view of actor-1 under proctor up: {view}")
    assert up.returncode == 0, out[-4000:]
    assert watch.returncode == 0, watch.stdout + watch.stderr
    metrics = json.loads(watch.stdout.strip().splitlines()[-1])
    assert set(SCHEMAS["metrics"]) <= set(metrics)
    assert metrics["task"] == "active_track" and metrics["episodes"] == 5

    codes = json.loads((run_dir / "exit_codes.json").read_text())
    assert codes["learner"] == 0 and codes["actor-0"] == 0 and codes["actor-1"] == 0 and codes["station"] == 0
    rows = [json.loads(line) for line in (run_dir / "evaluator" / "metrics.jsonl").read_text().splitlines()]
    assert rows and rows[-1]["env_steps"] >= 800
    assert (run_dir / "evaluator" / "learning_curve.png").exists()
    assert (run_dir / "learner" / "learner.pt").exists()
    assert (run_dir / "supervisor" / "interventions.jsonl").exists()
    for name in ("router", "learner", "actor-0", "actor-1", "supervisor", "evaluator", "station"):
        assert (run_dir / "logs" / f"{name}.log").exists(), name
    learner_log = (run_dir / "logs" / "learner.log").read_text()
    stats = json.loads(learner_log.split("[learner] stats ", 1)[1].splitlines()[0])
    assert stats["gaps"] == 0 and stats["rejected"] == 0
    # delivery is at least once: a batch is resent when its ack is late (a loaded machine), and the
    # learner drops the copy; so every duplicate it counted is a batch an actor says it resent
    resent = sum(resent_batches(run_dir, name) for name in ("actor-0", "actor-1"))
    assert stats["duplicates"] <= resent, (stats["duplicates"], resent)
    assert stats["human"] > 0  # the oracle and the scripted station intervened, and it was learned from
    station_log = (run_dir / "logs" / "station.log").read_text()
    assert "granted actor-0" in station_log
    # a station's view of actor-1 got camera frames, and actor-1 was paced at 0.05 s while watched
    # (its agent steps are also held back by the learner's flow control here: the 20 Hz itself is
    # measured in tests/services/actor/test_actor_zenoh.py)
    assert view["frames"] >= 3 and view["image_shape"] == (128, 128, 3), view
    assert view["watched_states"] > 0 and view["step_period"] == 0.05, view


def resent_batches(run_dir: Path, name: str) -> int:
    """Batches an actor resent, over every process of it (each prints `[actor] done {...}` as it ends)."""
    log = (run_dir / "logs" / f"{name}.log").read_text()
    summaries = [json.loads(part.splitlines()[0]) for part in log.split("[actor] done ")[1:]]
    assert summaries, f"{name} printed no summary as it ended"
    return sum(s["stats"].get("resent_batches", 0) for s in summaries)  # a Counter: absent when none was resent


def look_at_actor(endpoint: str, password_file: Path, actor: str, timeout: float = 60.0) -> dict:
    """Log in as the station user, watch `actor` and subscribe to its camera, as `proctor attach
    --view` does; returns what was seen once three frames and a state saying it is watched came."""
    k, frames, states = Keys(), [], []
    tc = TransportConfig(router=endpoint, user="station", password=password_file.read_text().strip())
    with open_session(tc) as session:
        session.declare_subscriber(k.frame(actor), lambda s: frames.append(decode("frame", s.payload.to_bytes())))
        session.declare_subscriber(k.state(actor), lambda s: states.append(decode("state", s.payload.to_bytes())))
        token = session.liveliness().declare_token(k.watch(actor, "test-viewer"))  # (dropped = undeclared)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            watched = [m for m in list(states) if m["info"].get("watchers")]
            if len(frames) >= 3 and watched:
                break
            time.sleep(0.1)
        token.undeclare()
    return {"frames": len(frames), "image_shape": tuple(frames[-1]["image"].shape) if frames else None,
            "watched_states": len(watched), "step_period": watched[-1]["info"]["step_period"] if watched else None}
