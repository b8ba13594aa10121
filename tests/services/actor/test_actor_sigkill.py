"""An actor killed with SIGKILL and restarted on its run dir continues its sequence and loses nothing
(real `python -m services.run` processes on a real router)."""
import json
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from common.protocol import Keys, decode
from services.actor.outbox import read_counters
from tests.services.processes import spawn, wait_for as wait

ROOT = Path(__file__).resolve().parents[3]
K = Keys()
pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]  # slow: process kills


def test_actor_sigkilled_and_restarted_continues_its_sequence_and_loses_nothing(router, session, tmp_path):
    flows, batches = [], []
    session.declare_subscriber(K.flow, lambda s: flows.append(decode("flow", s.payload)))
    session.declare_subscriber(K.transitions("a0"), lambda s: batches.append(
        {k: v for k, v in decode("transitions", s.payload).items() if k in ("seq", "incarnation")}))
    learner_dir, actor_dir = tmp_path / "learner", tmp_path / "actor"
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("learner", "actor1", "actor2")}
    learner = spawn("learner", "--router", router, "--steps", "1000000", "--method", "sac", "--learning-starts", "200",
                    "--hidden", "32,32", "--batch-size", "32", "--weights-every", "50", "--run-dir", str(learner_dir),
                    log=logs["learner"])
    actor_argv = ("actor", "--router", router, "--actor-id", "a0", "--flow-control", "--step-rate", "300",
                  "--frames", "off", "--batch-size", "16", "--run-dir", str(actor_dir))
    actor = spawn(*actor_argv, log=logs["actor1"])
    try:
        wait(lambda: flows and flows[-1]["ingested_env_steps"] > 400, "the learner to ingest 400 steps")
        actor.send_signal(signal.SIGKILL)
        assert actor.wait(30) == -signal.SIGKILL
        at_kill = read_counters(actor_dir)  # what the killed actor had made durable
        first_life = len(batches)
        actor = spawn(*actor_argv, log=logs["actor2"])
        wait(lambda: flows[-1]["ingested_env_steps"] > at_kill["transitions_produced"] + 300,
             "the learner to ingest 300 steps of the restarted actor", 120)
        actor.send_signal(signal.SIGTERM)  # a clean stop waits for the acks of what it holds
        assert actor.wait(60) == 0
        learner.send_signal(signal.SIGTERM)
        assert learner.wait(60) == 0
    finally:
        for p in (learner, actor):
            if p.poll() is None:
                p.kill()
                p.wait(30)
        for f in logs.values():
            f.close()
    final = read_counters(actor_dir)
    # the restarted actor is the same stream: same incarnation, its seqs go on from the killed one's
    assert final["incarnation"] == at_kill["incarnation"] and final["unacked"] == 0
    second_life = [b for b in batches[first_life:]]
    assert {b["incarnation"] for b in batches} == {at_kill["incarnation"]}
    new_seqs = sorted({b["seq"] for b in second_life} - {b["seq"] for b in batches[:first_life]})
    assert new_seqs[0] == at_kill["next_seq"] and final["next_seq"] > at_kill["next_seq"]
    # the learner has every produced transition exactly once
    state = torch.load(learner_dir / "learner.pt", map_location="cpu", weights_only=True)
    replay = state["learner"]["replay"]
    seqs = np.concatenate([np.asarray(replay[b]["data"]["seq"]) for b in ("agent", "human")])
    assert len(seqs) == final["transitions_produced"] == state["learner"]["counters"]["ingested"]
    values, counts = np.unique(seqs, return_counts=True)
    assert values.tolist() == list(range(final["next_seq"])) and counts.max() <= 16
    stream = state["actors"]["a0"]
    assert (stream["restarts"], stream["gaps"], stream["last_seq"]) == (0, 0, final["next_seq"] - 1)
    summary = json.loads((learner_dir / "summary.json").read_text())
    assert summary["env_steps"] == final["transitions_produced"]
