"""The evaluator: its core on a Policy (same metrics as proctor train), and weights in -> metrics out over Zenoh."""
import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from common.envs import make
from common.evaluation import EVAL_SEED_BASE, eval_seeds, evaluate_policy
from common.learner import Learner, LearnerConfig
from common.protocol import Keys, decode, encode
from services.evaluator import main as evaluator_main
from services.evaluator.core import EvaluatorConfig, EvaluatorCore

pytestmark = pytest.mark.timeout(90)
ROOT = Path(__file__).resolve().parents[3]
K = Keys("proctor")
OBS_DIM, ACT_DIM = 10, 3


def learner(seed=0):
    return Learner(OBS_DIM, ACT_DIM, LearnerConfig(method="hi_sac", hidden=(32, 32), batch_size=32, seed=seed))


def weights(lrn, version, env_steps, **kw):
    fields = {"version": version, "learner_steps": version, "env_steps": env_steps, "sent": time.time(),
              "method": "hi_sac", "obs_dim": OBS_DIM, "act_dim": ACT_DIM, "hidden": [32, 32], "tensors": lrn.weights()}
    fields.update(kw)
    return fields


def decoded(fields):
    return decode("weights", encode("weights", fields))


def core(tmp_path, **kw):
    base = dict(task="active_track", episodes=2, episode_steps=30, every_env_steps=0, run_dir=str(tmp_path / "eval"))
    base.update(kw)
    return EvaluatorCore(EvaluatorConfig(**base))


def test_config_defaults_follow_proctor_train():
    cfg = EvaluatorConfig(task="active_track").resolved()
    assert (cfg.episodes, cfg.episode_steps) == (5, 200) and cfg.seeds == eval_seeds(5) == [EVAL_SEED_BASE + i for i in range(5)]
    assert EvaluatorConfig(task="gauze_retrieve").resolved().episode_steps == 0  # the task's own length
    with pytest.raises(ValueError):
        EvaluatorConfig(episodes=0).resolved()


def test_core_evaluates_the_policy_like_train_and_writes_the_run_directory(tmp_path):
    lrn = learner()
    c = core(tmp_path)
    assert c.evaluate_latest(0.0) is None  # nothing to evaluate yet
    assert c.on_weights(decoded(weights(lrn, 5, 500)))
    c.on_leases({"sent": 0.0, "leases": [], "budget": {"used": 7, "budget": 500}})
    row = c.evaluate_latest(1.0)
    expected = evaluate_policy(make("active_track").unwrapped, lambda o: lrn.act(o, deterministic=True),
                               eval_seeds(2), 30)
    assert {k: row[k] for k in expected} == pytest.approx(expected)
    assert (row["policy_version"], row["env_steps"], row["learner_steps"], row["interventions"]) == (5, 500, 5, 7)
    msg = decode("metrics", encode("metrics", c.metrics_message(row)))
    assert msg["task"] == "active_track" and msg["episodes"] == 2
    assert c.evaluate_latest(2.0) is None  # same version: nothing new

    lrn2 = learner(seed=1)
    assert not c.on_weights(decoded(weights(lrn2, 5, 600)))  # not newer than the evaluated one
    assert c.on_weights(decoded(weights(lrn2, 8, 800)))
    assert c.on_weights(decoded(weights(lrn2, 9, 900)))  # replaces 8 before it was evaluated
    assert not c.on_weights(decoded(weights(lrn2, 7, 700)))
    row2 = c.evaluate_latest(3.0)
    assert row2["policy_version"] == 9 and c.skipped == 1 and c.ignored == 2

    lines = [json.loads(x) for x in (tmp_path / "eval" / "metrics.jsonl").read_text().splitlines()]
    assert [r["policy_version"] for r in lines] == [5, 9]
    png = tmp_path / "eval" / "learning_curve.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # restarted in the same directory it keeps its rows and does not re-evaluate what it has
    again = core(tmp_path, until_env_steps=900)
    assert len(again.rows) == 2 and again.reached()
    assert not again.on_weights(decoded(weights(lrn2, 9, 900)))


def test_core_rejects_weights_of_another_task_and_respects_min_interval(tmp_path):
    c = core(tmp_path, min_interval=10.0)
    other = Learner(16, 3, LearnerConfig(method="hi_sac", hidden=(32, 32), batch_size=32))
    assert not c.on_weights(decoded(weights(other, 1, 10, obs_dim=16)))
    assert c.rejects.snapshot() == {"wrong_dims": 1}
    lrn = learner()
    c.on_weights(decoded(weights(lrn, 1, 10)))
    assert c.evaluate_latest(100.0) is not None
    c.on_weights(decoded(weights(lrn, 2, 20)))
    assert c.evaluate_latest(105.0) is None and c.ready  # too soon: kept for later
    assert c.evaluate_latest(110.0)["policy_version"] == 2
    # an abort before the first episode leaves the version pending
    c.on_weights(decoded(weights(lrn, 3, 30)))
    assert c.evaluate_latest(200.0, abort=lambda: True) is None and c.pending["version"] == 3


def test_core_evaluates_at_the_task_marks_by_default(tmp_path):
    c = EvaluatorCore(EvaluatorConfig(task="active_track", episodes=1, episode_steps=10, run_dir=str(tmp_path / "e")))
    assert c.config.every_env_steps == 100  # the paper's schedule for ActiveTrack
    lrn = learner()
    evaluated = []
    for version, env_steps in ((1, 40), (2, 99), (3, 100), (4, 150), (5, 230), (6, 260), (7, 300)):
        c.on_weights(decoded(weights(lrn, version, env_steps)))
        row = c.evaluate_latest(float(version))
        if row is not None:
            evaluated.append(row["env_steps"])
    assert evaluated == [100, 230, 300]  # the first version at or past each mark


def evaluator_args(router, run_dir, *extra):
    parser = argparse.ArgumentParser()
    evaluator_main.add_arguments(parser)
    return parser.parse_args(["--router", router, "--prefix", "proctor", "--run-dir", str(run_dir),
                              "--episodes", "2", "--episode-steps", "20", "--exit-grace", "0.2", *extra])


def wait_alive(session, role, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(K.alive(role, "*"), timeout=1.0)):
            return
        time.sleep(0.1)
    raise AssertionError(f"{role} never became alive")


def test_weights_in_metrics_out_over_zenoh(client, tmp_path):
    lrn = learner()
    s = client()
    first = encode("weights", weights(lrn, 3, 100))

    def serve(query):  # plays the learner's queryable: the evaluator asks it at start
        with query:
            query.reply(K.weights, first)

    s.declare_queryable(K.weights, serve)
    got = []
    s.declare_subscriber(K.metrics, lambda sample: got.append(decode("metrics", sample.payload)))
    pub = s.declare_publisher(K.weights, congestion_control=zenoh.CongestionControl.BLOCK)
    leases = s.declare_publisher(K.leases)
    code = []
    stop = threading.Event()
    t = threading.Thread(target=lambda: code.append(
        evaluator_main.run(evaluator_args(client.router, tmp_path / "eval", "--until-env-steps", "300"), stop=stop)),
        daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 40
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        assert got and got[0]["policy_version"] == 3 and got[0]["interventions"] == 0
        leases.put(encode("leases", {"sent": time.time(), "leases": [], "budget": {"used": 11, "budget": 500}}))
        pub.put(b"garbage")  # counted, not fatal
        time.sleep(0.5)
        token = s.liveliness().declare_token(K.alive("learner", "0"))  # a learner still finishing up
        pub.put(encode("weights", weights(learner(seed=2), 9, 300)))
        deadline = time.monotonic() + 40
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        assert t.is_alive(), "the evaluator waits for the learner to leave before exiting"
        token.undeclare()
        t.join(40)
        assert code == [0], "the evaluator should exit 0 after evaluating env_steps >= 300"
    finally:
        stop.set()
        t.join(10)
    deadline = time.monotonic() + 5
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [m["policy_version"] for m in got] == [3, 9]
    assert got[1]["env_steps"] == 300 and got[1]["interventions"] == 11 and got[1]["episodes"] == 2
    rows = [json.loads(x) for x in (tmp_path / "eval" / "metrics.jsonl").read_text().splitlines()]
    assert [r["policy_version"] for r in rows] == [3, 9]
    assert (tmp_path / "eval" / "learning_curve.png").exists()


def test_evaluator_process_exits_0_on_sigterm(client, tmp_path):
    watcher = client()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "services.evaluator.main", "--router", client.router,
                             "--run-dir", str(tmp_path / "eval"), "--episodes", "1", "--query-timeout", "0.5"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_alive(watcher, "evaluator", timeout=60)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "[evaluator] stats" in out
