"""The learner shell over real Zenoh sessions (embedded router on loopback, no mocks).

Actors are played by client sessions publishing `transitions` batches the way the actor service
does (reliable, BLOCK); the learner runs `services.learner.main.run` in a thread with a stop event.
"""
import argparse
import threading
import time

import pytest
import torch
import zenoh

from common.protocol import Keys, decode, encode
from learner_test_helpers import make_batch
from services.learner import main as learner_main

pytestmark = pytest.mark.timeout(90)
K = Keys("proctor")


def learner_args(router, run_dir, *extra):
    parser = argparse.ArgumentParser()
    learner_main.add_arguments(parser)
    return parser.parse_args(["--router", router, "--prefix", "proctor", "--run-dir", str(run_dir), "--task",
                              "active_track", "--method", "hi_sac", "--batch-size", "32", "--hidden", "32,32",
                              "--stats-every", "0.2", "--linger", "0.3", *extra])


class LearnerThread:
    def __init__(self, args):
        self.stop = threading.Event()
        self.code = None
        self.thread = threading.Thread(target=self._run, args=(args,), daemon=True)
        self.thread.start()

    def _run(self, args):
        self.code = learner_main.run(args, stop=self.stop)

    def join(self, timeout):
        self.thread.join(timeout)
        return self.code

    def close(self):
        self.stop.set()
        self.thread.join(30)


def wait_alive(session, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(K.alive("learner", "*"), timeout=1.0)):
            return
        time.sleep(0.1)
    raise AssertionError("learner never became alive")


def wait_for(predicate, timeout=30.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def actor_publisher(session, actor):
    return session.declare_publisher(K.transitions(actor), congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def test_several_actors_feed_one_learner_nothing_lost_or_duplicated(client, tmp_path):
    actors, batches, n = 3, 25, 8
    total = actors * batches * n
    watcher = client()
    versions, stats = [], []
    watcher.declare_subscriber(K.weights, lambda s: versions.append(decode("weights", s.payload)["version"]))
    watcher.declare_subscriber(K.learner_stats, lambda s: stats.append(decode("learner_stats", s.payload)["stats"]))
    learner = LearnerThread(learner_args(client.router, tmp_path / "run", "--steps", str(total),
                                         "--learning-starts", "100", "--weights-every", "20"))
    try:
        wait_alive(watcher)
        sessions = [client() for _ in range(actors)]
        pubs = [actor_publisher(s, f"actor-{i}") for i, s in enumerate(sessions)]

        def feed(i):
            for seq in range(batches):
                pubs[i].put(encode("transitions", make_batch(f"actor-{i}", seq, n=n)))

        feeders = [threading.Thread(target=feed, args=(i,)) for i in range(actors)]
        for f in feeders:
            f.start()
        for f in feeders:
            f.join(30)
        assert learner.join(60) == 0, "learner did not finish with exit code 0"
    finally:
        learner.close()
    state = torch.load(tmp_path / "run" / "learner.pt", weights_only=True)
    for i in range(actors):
        a = state["actors"][f"actor-{i}"]
        assert (a["batches"], a["transitions"], a["gaps"], a["duplicates"], a["last_seq"]) == (batches, batches * n, 0, 0, batches - 1)
    assert state["learner"]["counters"]["ingested"] == total
    # UTD 1 from learning_starts on: total - 100 + 1 updates, weights every 20 plus the first and the final
    assert state["learner"]["counters"]["updates"] == total - 100 + 1
    wait_for(lambda: versions and versions[-1] == total - 100 + 1, 10, "the final weights")
    assert versions == sorted(versions) and len(versions) >= (total - 100) // 20
    assert versions[0] <= 16  # the broadcast when training starts (after at most one update chunk)
    assert stats and stats[-1]["env_steps"] == total and stats[-1]["rejected"] == 0


def test_late_joiner_gets_current_weights_and_bad_payloads_are_counted(client, tmp_path):
    actor = client()
    stats = []
    actor.declare_subscriber(K.learner_stats, lambda s: stats.append(decode("learner_stats", s.payload)["stats"]))
    learner = LearnerThread(learner_args(client.router, tmp_path / "run", "--steps", "100000",
                                         "--learning-starts", "40", "--weights-every", "10"))
    try:
        wait_alive(actor)
        # before training starts nobody has weights: the queryable gives no reply
        assert [r for r in actor.get(K.weights, timeout=2.0) if r.ok is not None] == []
        pub = actor_publisher(actor, "a")
        for seq in range(6):
            pub.put(encode("transitions", make_batch("a", seq, n=10)))
        # malformed input: not msgpack, wrong schema, a spoofed actor id, a semantically bad batch
        raw = actor.declare_publisher(K.transitions("a"), congestion_control=zenoh.CongestionControl.BLOCK)
        raw.put(b"\x00not msgpack")
        raw.put(encode("weights", {"version": 1, "learner_steps": 1, "env_steps": 1, "sent": 0.0, "method": "sac",
                                   "obs_dim": 1, "act_dim": 1, "hidden": [1], "tensors": {"w": make_batch("a", 0)["obs"]}}))
        actor_publisher(actor, "b").put(encode("transitions", make_batch("a", 6)))
        bad = make_batch("a", 7, n=10)
        bad["action"][0] = 3.0
        pub.put(encode("transitions", bad))
        pub.put(encode("transitions", make_batch("a", 8, n=10)))
        st = wait_for(lambda: stats and stats[-1]["rejected"] >= 4 and stats[-1]["env_steps"] >= 70 and stats[-1],
                      30, "the rejections in the stats")
        assert st["rejects"] == {"protocol": 2, "actor_mismatch": 1, "invalid_batch": 1}
        assert st["env_steps"] == 70 and st["actors"]["a"]["gaps"] == 1  # seq 6 was dropped as spoofed
        wait_for(lambda: stats[-1]["learner_steps"] >= 31, 30, "the owed updates")

        late = client()
        replies = [r for r in late.get(K.weights, timeout=5.0) if r.ok is not None]
        assert len(replies) == 1
        w = decode("weights", replies[0].ok.payload)
        assert w["version"] == 30 and w["env_steps"] >= 60 and w["method"] == "hi_sac"  # 31 updates: last at 30
    finally:
        learner.close()
    assert learner.code == 0


def test_restarted_learner_resumes_and_serves_its_weights(client, tmp_path):
    actor = client()
    run_dir = tmp_path / "run"
    first = LearnerThread(learner_args(client.router, run_dir, "--steps", "60", "--learning-starts", "30"))
    try:
        wait_alive(actor)
        pub = actor_publisher(actor, "a")
        for seq in range(6):
            pub.put(encode("transitions", make_batch("a", seq, n=10)))
        assert first.join(60) == 0
    finally:
        first.close()
    # a longer run in the same directory continues from the checkpoint
    second = LearnerThread(learner_args(client.router, run_dir, "--steps", "100", "--learning-starts", "30"))
    try:
        wait_alive(actor)
        replies = wait_for(lambda: [r for r in actor.get(K.weights, timeout=2.0) if r.ok is not None], 20,
                           "the resumed weights")
        assert decode("weights", replies[0].ok.payload)["version"] == 31
        for seq in range(4):
            pub.put(encode("transitions", make_batch("a", 6 + seq, n=10)))
        assert second.join(60) == 0
    finally:
        second.close()
    state = torch.load(run_dir / "learner.pt", weights_only=True)
    assert state["learner"]["counters"]["updates"] == 71 and state["actors"]["a"]["gaps"] == 0
