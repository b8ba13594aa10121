"""`proctor up`: the whole system as local processes over a real embedded Zenoh router."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.protocol import SCHEMAS
from common.transport import free_tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(420)
def test_up_with_two_actors_yields_metrics_and_a_run_directory(tmp_path):
    endpoint = free_tcp_endpoint()
    run_dir = tmp_path / "run"
    up = subprocess.Popen(
        [sys.executable, "-m", "common.cli", "up", "--actors", "2", "--steps", "800", "--router", endpoint,
         "--run-dir", str(run_dir), "--compose", str(ROOT / "compose.yaml")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    password = run_dir / "secrets" / "watcher.password"  # up makes fresh credentials for every run
    for _ in range(100):
        if password.exists():
            break
        time.sleep(0.1)
    time.sleep(1.0)
    env = {**os.environ, "PROCTOR_ZENOH_USER": "watcher", "PROCTOR_ZENOH_PASSWORD_FILE": str(password)}
    watch = subprocess.run(
        [sys.executable, "-m", "common.cli", "watch", "--once", "--json", "--router", endpoint, "--timeout", "240"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    out, _ = up.communicate(timeout=400)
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
    assert stats["gaps"] == 0 and stats["duplicates"] == 0 and stats["rejected"] == 0
    assert stats["human"] > 0  # the oracle and the scripted station intervened, and it was learned from
    station_log = (run_dir / "logs" / "station.log").read_text()
    assert "granted actor-0" in station_log
