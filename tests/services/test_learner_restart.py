"""Actors outlive a learner restart: it resumes from its checkpoint and they carry on (real processes)."""
import signal
import time
from pathlib import Path

import pytest

from common.protocol import Keys, decode
from tests.services.processes import spawn

ROOT = Path(__file__).resolve().parents[2]
K = Keys()


@pytest.mark.slow  # a learner process stopped and restarted (~35 s)
@pytest.mark.timeout(240)
def test_actor_survives_a_learner_restart_and_the_learner_resumes(router, session, tmp_path):
    flows, weights = [], []
    session.declare_subscriber(K.flow, lambda s: flows.append(decode("flow", s.payload)))
    session.declare_subscriber(K.weights, lambda s: weights.append(decode("weights", s.payload)["version"]))
    learner_argv = ("learner", "--router", router, "--steps", "100000", "--learning-starts", "200", "--hidden", "32,32",
                    "--batch-size", "32", "--weights-every", "20", "--run-dir", str(tmp_path / "learner"))
    logs = [(tmp_path / f"{n}.log").open("w") for n in ("learner1", "actor", "learner2")]
    learner = spawn(*learner_argv, log=logs[0])
    actor = spawn("actor", "--router", router, "--actor-id", "a0", "--flow-control", "--step-rate", "300", log=logs[1])
    try:
        def wait(pred, what, timeout=90):
            t_end = time.time() + timeout
            while time.time() < t_end:
                if pred():
                    return
                time.sleep(0.05)
            raise AssertionError(f"timed out waiting for {what}; last flow {flows[-1:]}")

        wait(lambda: flows and flows[-1]["trained_env_steps"] > 500 and weights, "training to start")
        learner.send_signal(signal.SIGTERM)
        assert learner.wait(60) == 0  # clean stop: checkpoint written
        checkpointed = flows[-1]["ingested_env_steps"]
        version_before = max(weights)
        n_flows = len(flows)
        time.sleep(3.0)  # no learner: the actor stops taking agent steps but stays up
        assert actor.poll() is None
        learner = spawn(*learner_argv, log=logs[2])
        wait(lambda: len(flows) > n_flows and flows[-1]["ingested_env_steps"] > checkpointed + 300,
             "the resumed learner to ingest more")
        assert flows[n_flows]["ingested_env_steps"] >= checkpointed - 64  # resumed, not restarted from 0
        wait(lambda: max(weights) > version_before, "newer weights")
        assert actor.poll() is None
    finally:
        for p in (learner, actor):
            if p.poll() is None:
                p.terminate()
                p.wait(30)
        for f in logs:
            f.close()
    log2 = (tmp_path / "learner2.log").read_text()
    assert "resumed from" in log2
