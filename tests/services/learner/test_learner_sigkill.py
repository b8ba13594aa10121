"""A learner killed with SIGKILL mid-stream and restarted on its run dir loses nothing (real processes).

The learner and the actor are real `python -m services.run` processes on a real router; the test's
session plays the station (controls and commands, as in tests/services/actor/test_actor_zenoh.py)
so that human transitions are among what must survive. Human steps are taken just before the kill
and while no learner runs (human steps are never held back), so some batches are unacknowledged,
or sent to nobody, when the learner dies; the restarted learner must end up with every transition
the actor counts as produced (its durable counters), each exactly once.
"""
import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from common.protocol import Keys, decode, encode
from services.actor.outbox import read_counters
from tests.services.processes import spawn, wait_for as wait

ROOT = Path(__file__).resolve().parents[3]
K = Keys()
pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]  # slow: process kills


def replay_rows(checkpoint: Path) -> dict:
    """seq, actor_id and human of every transition in a learner checkpoint's replay (both buffers)."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    rows = {"seq": [], "actor_id": [], "human": []}
    for buf in (state["learner"]["replay"]["agent"], state["learner"]["replay"]["human"]):
        for k in rows:
            rows[k].append(np.asarray(buf["data"][k]))
    return {k: np.concatenate(v) for k, v in rows.items()}, state


def drive_human_steps(session, states, n, epoch, station="s1", actor="a0"):
    """Take `n` human steps: a grant, one command per new state, then the agent again (epoch + 1)."""
    control = session.declare_publisher(K.control(actor))
    cmd = session.declare_publisher(K.cmd(actor))
    control.put(encode("control", {"actor": actor, "mode": "human", "station": station, "epoch": epoch,
                                   "sent": time.time()}))
    wait(lambda: states and states[-1]["mode"] == "human" and states[-1]["epoch"] == epoch, "human mode", 30)
    for seq in range(n):
        last = states[-1]["env_steps"]
        cmd.put(encode("cmd", {"actor": actor, "station": station, "epoch": epoch, "seq": seq, "sent": time.time(),
                               "action": np.array([0.1, -0.1, 0.0], np.float32)}))
        wait(lambda: states[-1]["env_steps"] > last, f"human step {seq}", 30)
    control.put(encode("control", {"actor": actor, "mode": "agent", "station": "-", "epoch": epoch + 1,
                                   "sent": time.time()}))
    wait(lambda: states[-1]["mode"] == "agent" and states[-1]["epoch"] == epoch + 1, "agent mode again", 30)
    control.undeclare()
    cmd.undeclare()


def test_learner_sigkilled_mid_stream_and_restarted_loses_nothing(router, session, tmp_path):
    flows, states = [], []
    session.declare_subscriber(K.flow, lambda s: flows.append(decode("flow", s.payload)))
    session.declare_subscriber(K.state("a0"), lambda s: states.append(decode("state", s.payload)))
    learner_dir, actor_dir = tmp_path / "learner", tmp_path / "actor"
    learner_argv = ("learner", "--router", router, "--steps", "1000000", "--method", "hi_sac", "--learning-starts",
                    "200", "--hidden", "32,32", "--batch-size", "32", "--weights-every", "50",
                    "--checkpoint-every", "1.5", "--run-dir", str(learner_dir))
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("learner1", "actor", "learner2")}
    learner = spawn(*learner_argv, log=logs["learner1"])
    actor = spawn("actor", "--router", router, "--actor-id", "a0", "--flow-control", "--step-rate", "200",
                  "--frames", "off", "--deadline", "0.5", "--batch-size", "32", "--run-dir", str(actor_dir),
                  log=logs["actor"])
    try:
        wait(lambda: flows and flows[-1]["ingested_env_steps"] > 400, "the learner to ingest 400 steps")
        drive_human_steps(session, states, 12, epoch=1)
        learner.send_signal(signal.SIGKILL)  # right after the human steps: some not yet acknowledged
        assert learner.wait(30) == -signal.SIGKILL
        killed_at = flows[-1]["ingested_env_steps"]
        drive_human_steps(session, states, 12, epoch=3)  # no learner: these go to nobody
        n_flows = len(flows)
        learner = spawn(*learner_argv, log=logs["learner2"])
        wait(lambda: len(flows) > n_flows and flows[-1]["ingested_env_steps"] > killed_at + 300,
             "the restarted learner to ingest 300 more steps", 120)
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
    produced = read_counters(actor_dir)
    assert produced["unacked"] == 0
    rows, state = replay_rows(learner_dir / "learner.pt")
    summary = json.loads((learner_dir / "summary.json").read_text())
    assert summary["env_steps"] == len(rows["seq"]) == produced["transitions_produced"]
    assert summary["human_transitions"] == int(rows["human"].sum()) == produced["human_produced"] == 24
    # every batch exactly once: seqs 0..next_seq-1, each batch's rows together, none twice
    seqs, counts = np.unique(rows["seq"], return_counts=True)
    assert seqs.tolist() == list(range(produced["next_seq"]))
    assert counts.max() <= 32
    stream = state["actors"]["a0"]
    assert (stream["restarts"], stream["gaps"], stream["last_seq"]) == (0, 0, produced["next_seq"] - 1)
    log2 = (tmp_path / "learner2.log").read_text()
    assert "resumed from" in log2 and "journal" in log2
    actor_done = json.loads((tmp_path / "actor.log").read_text().split("[actor] done ", 1)[1].splitlines()[0])
    assert actor_done["stats"]["resent_batches"] > 0  # the batches sent while no learner ran went again
