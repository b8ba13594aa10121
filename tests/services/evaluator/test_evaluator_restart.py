"""The evaluator restarted after kill -9 (a real process over a real router) goes on from the last version
it evaluated, and writes no metrics row twice; a torn last line of metrics.jsonl is cut, not kept."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from common.learner import Learner, LearnerConfig
from common.protocol import Keys, decode, encode
from services.evaluator.core import EvaluatorConfig, EvaluatorCore, cut_torn_tail

ROOT = Path(__file__).resolve().parents[3]
K = Keys("proctor")


def weights(version: int, env_steps: int, seed: int = 0) -> bytes:
    lrn = Learner(10, 3, LearnerConfig(method="hi_sac", hidden=(32, 32), batch_size=32, seed=seed))
    return encode("weights", {"version": version, "learner_steps": version, "env_steps": env_steps,
                              "sent": time.time(), "method": "hi_sac", "obs_dim": 10, "act_dim": 3, "hidden": [32, 32],
                              "tensors": lrn.weights()})


def start_evaluator(router: str, run_dir: Path, log) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.run", "evaluator", "--router", router, "--run-dir",
                             str(run_dir), "--episodes", "1", "--episode-steps", "20", "--every-env-steps", "0",
                             "--query-timeout", "2"],
                            cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=log, stderr=subprocess.STDOUT)


def wait_for(predicate, what: str, timeout: float = 60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def rows_of(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_cut_torn_tail_keeps_complete_lines_only(tmp_path):
    path = tmp_path / "m.jsonl"
    path.write_text('{"a": 1}\n\n{"a": 2}\n{"a": 3, "b"')
    assert cut_torn_tail(path) == len('{"a": 3, "b"')
    assert path.read_text() == '{"a": 1}\n\n{"a": 2}\n'
    assert cut_torn_tail(path) == 0 and cut_torn_tail(tmp_path / "absent.jsonl") == 0
    path.write_text('{"a": 1}\n{"a": 2}')  # complete JSON but no newline: the write was cut before it
    assert cut_torn_tail(path) == len('{"a": 2}') and path.read_text() == '{"a": 1}\n'


def test_core_never_writes_a_second_row_for_a_version_or_env_steps(tmp_path):
    cfg = EvaluatorConfig(task="active_track", episodes=1, episode_steps=10, every_env_steps=0, plot=False,
                          run_dir=str(tmp_path))
    core = EvaluatorCore(cfg)
    core.on_weights(decode("weights", weights(4, 400)))
    assert core.evaluate_latest(0.0)["policy_version"] == 4
    with (tmp_path / "metrics.jsonl").open("a") as f:
        f.write('{"policy_version": 5, "env_st')  # killed mid-write
    again = EvaluatorCore(cfg)
    assert again.torn_bytes > 0 and again.evaluated_version == 4
    assert not again.on_weights(decode("weights", weights(4, 400)))  # the last one evaluated
    again.on_weights(decode("weights", weights(6, 400, seed=1)))  # newer version, env steps already evaluated
    assert again.evaluate_latest(1.0) is None
    again.on_weights(decode("weights", weights(7, 700, seed=2)))
    assert again.evaluate_latest(2.0)["policy_version"] == 7
    assert [(r["policy_version"], r["env_steps"]) for r in rows_of(tmp_path / "metrics.jsonl")] == [(4, 400), (7, 700)]


@pytest.mark.slow  # a process kill and restart
@pytest.mark.timeout(240)
def test_evaluator_killed_with_sigkill_resumes_after_its_last_version(client, tmp_path):
    s = client()
    current = {"payload": weights(3, 100)}
    s.declare_queryable(K.weights, lambda q: q.reply(K.weights, current["payload"]))  # the learner's latest
    pub = s.declare_publisher(K.weights, congestion_control=zenoh.CongestionControl.BLOCK)
    metrics = []
    s.declare_subscriber(K.metrics, lambda sample: metrics.append(decode("metrics", sample.payload)))
    run_dir, logs = tmp_path / "eval", [(tmp_path / f"evaluator{i}.log").open("w") for i in (1, 2)]
    path = run_dir / "metrics.jsonl"
    proc = start_evaluator(client.router, run_dir, logs[0])
    try:
        wait_for(lambda: any(m["policy_version"] == 3 for m in metrics), "v3 evaluated (from the queryable)", 120)
        current["payload"] = weights(5, 200, seed=1)
        pub.put(current["payload"])
        wait_for(lambda: any(m["policy_version"] == 5 for m in metrics), "v5 evaluated", 60)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
        with path.open("a") as f:  # as if it had been killed in the middle of its next row
            f.write('{"policy_version": 6, "env_steps": 2')
        t_restart = time.monotonic()
        proc = start_evaluator(client.router, run_dir, logs[1])
        # it asks the queryable (still v5) at start: already evaluated, so nothing new until v7
        wait_for(lambda: "resumed from" in (tmp_path / "evaluator2.log").read_text(), "the restart's resume line", 120)
        current["payload"] = weights(7, 300, seed=2)
        wait_for(lambda: _published_until(pub, current["payload"], metrics, 7), "v7 evaluated after the restart", 120)
        print(f"evaluator restart -> v7 evaluated in {time.monotonic() - t_restart:.1f} s")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        for f in logs:
            f.close()
    log2 = (tmp_path / "evaluator2.log").read_text()
    assert "resumed from" in log2 and "2 rows, last version v5" in log2 and "cut a torn last line" in log2
    rows = rows_of(path)
    assert [(r["policy_version"], r["env_steps"]) for r in rows] == [(3, 100), (5, 200), (7, 300)]
    assert [m["policy_version"] for m in metrics] == [3, 5, 7]  # v5 not evaluated again after the restart


def _published_until(pub, payload: bytes, metrics: list, version: int) -> bool:
    """Put `payload` (again: a restarted subscriber may not be declared yet) until its metrics came."""
    if any(m["policy_version"] == version for m in metrics):
        return True
    pub.put(payload)
    time.sleep(0.5)
    return any(m["policy_version"] == version for m in metrics)
