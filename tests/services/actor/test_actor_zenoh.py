"""The actor shell over real Zenoh (embedded router on loopback): streaming, weights, control, bad input.

The actor runs in a thread of the test process (its own client session), the test plays learner,
supervisor and station with another session. Timing bounds are generous: the host is small and busy.
"""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common.protocol import Keys, decode, encode

pytestmark = pytest.mark.timeout(60)
K = Keys()
REPO = Path(__file__).resolve().parents[3]


class Collector:
    """Decodes every sample on a key into a list (callback only appends: no zenoh calls)."""

    def __init__(self, session, key, kind):
        self.kind, self.items, self.cond = kind, [], threading.Condition()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        msg = decode(self.kind, sample.payload.to_bytes())
        with self.cond:
            self.items.append(msg)
            self.cond.notify_all()

    @property
    def last(self):
        with self.cond:
            return self.items[-1] if self.items else None

    def wait_for(self, pred, timeout=10.0, what="condition"):
        """Wait until pred(latest item) holds; return that item."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                if self.items and pred(self.items[-1]):
                    return self.items[-1]
                left = deadline - time.monotonic()
                if left <= 0:
                    last = self.items[-1] if self.items else None
                    raise AssertionError(f"timed out waiting for {what}; last {self.kind}: {_brief(last)}")
                self.cond.wait(left)


def _brief(msg):
    if not msg:
        return msg
    return {k: v for k, v in msg.items() if k not in ("obs", "tensors")}



def weights_msg(version, obs_dim=10, act_dim=3, hidden=(8, 8)):
    from common.learner import Policy

    p = Policy(obs_dim, act_dim, hidden, seed=version)
    return {"version": version, "learner_steps": version, "env_steps": 0, "sent": time.time(), "method": "sac",
            "obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(hidden),
            "tensors": {k: v.numpy().copy() for k, v in p.actor.state_dict().items()}}


def test_streams_numbered_batches_and_exits_after_max_env_steps(router, session, actor_factory):
    batches = Collector(session, K.transitions("a1"), "transitions")
    states = Collector(session, K.state("a1"), "state")
    with actor_factory(max_env_steps=400, batch_size=64) as service:
        pass_deadline = time.monotonic() + 30
        while service.core is None or not service.core.finished:
            assert time.monotonic() < pass_deadline
            time.sleep(0.05)
    final = states.wait_for(lambda s: s["env_steps"] == 400, what="final state")
    assert final["mode"] == "agent" and final["info"]["rejects"] == {}
    time.sleep(0.3)  # the last batch was flushed before the final state; let it land
    items = list(batches.items)
    assert [m["seq"] for m in items] == list(range(len(items)))
    assert sum(len(m["reward"]) for m in items) == 400
    assert all(len(m["reward"]) <= 64 for m in items)
    assert not any(m["human"].any() for m in items)
    assert all((m["policy_version"] == -1).all() for m in items)


def test_liveliness_and_weights_from_late_learner(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    batches = Collector(session, K.transitions("a1"), "transitions")
    with actor_factory(step_rate_hz=200):
        # the token is declared before `ready`; its way through the router to our session takes a moment
        alive, deadline = [], time.monotonic() + 15
        while not alive and time.monotonic() < deadline:
            replies = session.liveliness().get(K.alive("actor", "a1"), timeout=2.0)
            alive = [str(r.ok.key_expr) for r in replies if r.ok]
            if not alive:
                time.sleep(0.1)
        assert alive == [K.alive("actor", "a1")]
        # no learner yet: the actor acts anyway
        states.wait_for(lambda s: s["env_steps"] > 20 and s["policy_version"] == -1, what="random acting")
        # a learner appears: its queryable answers the actor's retried start-up query
        payload = encode("weights", weights_msg(3))
        queryable = session.declare_queryable(K.weights)
        stop = threading.Event()

        def serve():  # a channel queryable, served from a plain thread (no zenoh calls in callbacks)
            while not stop.is_set():
                q = queryable.try_recv()
                if q is None:
                    time.sleep(0.01)
                    continue
                with q:
                    q.reply(K.weights, payload)

        server = threading.Thread(target=serve, daemon=True)
        server.start()
        try:
            states.wait_for(lambda s: s["policy_version"] == 3, timeout=15, what="weights v3 via query")
            # live updates on the ring channel: newer loads, older or equal is ignored
            session.put(K.weights, encode("weights", weights_msg(5)))
            states.wait_for(lambda s: s["policy_version"] == 5, what="weights v5")
            session.put(K.weights, encode("weights", weights_msg(4)))
            session.put(K.weights, encode("weights", weights_msg(9, obs_dim=16)))  # another task's network
            s = states.wait_for(lambda s: s["info"]["rejects"].get("weights_dims") == 1, what="weights_dims")
            assert s["policy_version"] == 5
            # the learner goes away: the actor keeps stepping with what it has
            stop.set()
            server.join()
            queryable.undeclare()
            n = s["env_steps"]
            states.wait_for(lambda s: s["env_steps"] > n + 20, what="acting after the learner left")
        finally:
            stop.set()
    versions = set(np.concatenate([m["policy_version"] for m in batches.items]).tolist())
    assert {3, 5} <= versions and 4 not in versions and 9 not in versions


def test_malformed_payloads_are_counted_not_fatal(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    with actor_factory(step_rate_hz=200):
        states.wait_for(lambda s: s["env_steps"] > 0, what="first steps")
        for key in (K.cmd("a1"), K.control("a1"), K.weights):
            session.put(key, b"\x00 not msgpack")
        nan = np.full(3, np.nan, np.float32)
        raw_cmd = {"v": 1, "t": "cmd", "actor": "a1", "station": "s1", "epoch": 0, "seq": 0, "sent": 0.0,
                   "action": {"dtype": "float32", "shape": [3], "data": nan.tobytes()}}
        session.put(K.cmd("a1"), msgpack.packb(raw_cmd, use_bin_type=True))
        session.put(K.control("a1"), msgpack.packb({"v": 1, "t": "control", "mode": "human"}))
        expected = {"malformed_cmd": 1, "malformed_control": 2, "malformed_weights": 1, "bad_action": 1}
        s = states.wait_for(lambda s: s["info"]["rejects"] == expected, what=f"rejects {expected}")
        n = s["env_steps"]
        s = states.wait_for(lambda s: s["env_steps"] > n + 10, what="still stepping")
        assert s["mode"] == "agent"


def test_human_control_commands_hold_and_fresh_grant(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    batches = Collector(session, K.transitions("a1"), "transitions")
    control_pub = session.declare_publisher(K.control("a1"))
    cmd_pub = session.declare_publisher(K.cmd("a1"))

    def control(mode, epoch, station):
        control_pub.put(encode("control", {"actor": "a1", "mode": mode, "station": station, "epoch": epoch,
                                           "sent": time.time()}))

    def cmd(seq, epoch=1, station="s1"):
        cmd_pub.put(encode("cmd", {"actor": "a1", "station": station, "epoch": epoch, "seq": seq,
                                   "sent": time.time(), "action": np.array([0.2, -0.1, 0.0], np.float32)}))

    with actor_factory(deadline=0.5, step_rate_hz=500):
        states.wait_for(lambda s: s["env_steps"] > 0, what="first steps")
        control("human", 1, "s1")
        s = states.wait_for(lambda s: s["mode"] == "human" and s["epoch"] == 1, what="human mode")
        cmd(0, station="s2")  # not the station of the grant
        cmd(0, epoch=0)  # an old epoch
        # one command per state update, as a station does
        seq, last = 0, s["env_steps"]
        while seq < 20:
            cmd(seq)
            seq += 1
            s = states.wait_for(lambda s: s["env_steps"] > last or s["mode"] != "human", what=f"step of cmd {seq}")
            assert s["mode"] == "human", _brief(s)
            last = s["env_steps"]
        # the station goes quiet: hold after the deadline, the robot stops
        s = states.wait_for(lambda s: s["mode"] == "hold", timeout=5, what="hold")
        held_at = s["env_steps"]
        assert s["epoch"] == 1
        control("human", 1, "s1")  # the supervisor's republish is not a fresh grant
        cmd(seq)  # nor does a late command of the old epoch resume it
        time.sleep(0.5)
        s = states.last
        assert s["mode"] == "hold" and s["env_steps"] == held_at
        rejects = s["info"]["rejects"]
        assert rejects == {"wrong_station": 1, "stale_epoch": 1, "not_human_mode": 1}, rejects
        control("agent", 2, "none")  # the release: a fresh grant to the agent
        states.wait_for(lambda s: s["mode"] == "agent" and s["env_steps"] > held_at + 10, what="agent again")
    human = np.concatenate([m["human"] for m in batches.items])
    assert human.sum() == 20


def test_frames(router, session, actor_factory):
    frames = Collector(session, K.frame("a1"), "frame")
    with actor_factory(publish_frames=True, frame_every=5, step_rate_hz=100):
        f = frames.wait_for(lambda f: f["seq"] >= 1, timeout=20, what="two frames")
    assert f["image"].shape == (128, 128, 3) and f["image"].dtype == np.uint8 and f["image"].any()


def test_cli_process_exits_cleanly_on_sigterm(router, session):
    states = Collector(session, K.state("p1"), "state")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.run", "actor", "--actor-id", "p1", "--router", router, "--step-rate", "100"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        states.wait_for(lambda s: s["env_steps"] > 5, timeout=30, what="the process's first steps")
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert "[actor] config" in out and "[actor] done" in out


# --------------------------------------------------------------------------- real time, frames


def step_rate(states, counter, n):
    """Steps/s over at least the last `n` steps of `counter` in the state messages (the actor's clock)."""
    items = list(states.items)
    last = items[-1]
    first = [s for s in items if counter(s) <= counter(last) - n][-1]
    return (counter(last) - counter(first)) / (last["sent"] - first["sent"])


def human_steps(s):
    return s["info"]["human_steps"]


def env_steps(s):
    return s["env_steps"]


@pytest.fixture
def supervisor(supervisor_factory):
    """The real supervisor service (no oracle) in a thread."""
    with supervisor_factory(oracle=False) as svc:
        yield svc


def test_a_person_at_a_scripted_station_drives_at_20_hz(router, session, supervisor, actor_factory):
    from common.transport import TransportConfig
    from services.teleop.main import EXIT_OK, Station

    states = Collector(session, K.state("a1"), "state")
    with actor_factory():  # control_period 0.05 s, deadline 0.1 s: the defaults
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        station = Station("person-1", "a1", "scripted", TransportConfig(router=router), steps=60, reengage=0)
        assert station.run() == EXIT_OK
        s = states.wait_for(lambda s: s["mode"] == "agent" and s["epoch"] == 2, what="agent after release")
        assert human_steps(s) == 60 and s["info"]["rejects"] == {} and "holds" not in s["info"]["stats"]
    human = [m for m in states.items if m["mode"] == "human" and m["station"] == "person-1"]
    assert max(m["info"]["step_period"] for m in human) == 0.05
    rate = step_rate(type("S", (), {"items": human})(), human_steps, 50)
    print(f"human steps/s under a scripted station: {rate:.2f}")
    assert 19.0 <= rate <= 21.0, rate


def test_agent_mode_is_fast_unwatched_and_real_time_while_a_station_watches(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    with actor_factory():
        states.wait_for(lambda s: s["env_steps"] > 300, timeout=20, what="300 agent steps")
        fast = step_rate(states, env_steps, 200)
        token = session.liveliness().declare_token(K.watch("a1", "viewer-1"))
        s = states.wait_for(lambda s: s["info"]["watchers"] == 1, what="the actor sees the watcher")
        n = s["env_steps"]
        states.wait_for(lambda s: s["env_steps"] >= n + 45, timeout=10, what="45 watched steps")
        watched = step_rate(states, env_steps, 40)
        token.undeclare()
        s = states.wait_for(lambda s: s["info"]["watchers"] == 0, what="the watcher gone")
        n = s["env_steps"]
        states.wait_for(lambda s: s["env_steps"] > n + 300, timeout=20, what="fast again")
        fast_again = step_rate(states, env_steps, 200)
    print(f"agent steps/s: unwatched {fast:.0f}, watched {watched:.2f}, unwatched again {fast_again:.0f}")
    assert fast > 100 and fast_again > 100
    assert 19.0 <= watched <= 21.0, watched


def test_paced_human_holds_within_the_deadline_after_the_last_command(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    control_pub, cmd_pub = session.declare_publisher(K.control("a1")), session.declare_publisher(K.cmd("a1"))
    # 0.2 s rather than the default 0.1 s: this test is the station, and on a loaded machine (make
    # test's two workers on two cores) its answer to a state can take longer than 0.1 s
    deadline = 0.2
    with actor_factory(deadline=deadline):
        states.wait_for(lambda s: s["env_steps"] > 0, what="first steps")
        control_pub.put(encode("control", {"actor": "a1", "mode": "human", "station": "s1", "epoch": 1,
                                           "sent": time.time()}))
        s = states.wait_for(lambda s: s["mode"] == "human", what="human mode")
        for seq in range(45):  # a station: one command per state, sent at once
            last_sent = time.time()
            cmd_pub.put(encode("cmd", {"actor": "a1", "station": "s1", "epoch": 1, "seq": seq, "sent": last_sent,
                                       "action": np.array([0.1, 0.0, 0.0], np.float32)}))
            s = states.wait_for(lambda s: human_steps(s) > seq or s["mode"] != "human", what=f"step {seq}")
            assert s["mode"] == "human", _brief(s)
        hold = states.wait_for(lambda s: s["mode"] == "hold", timeout=5, what="hold")
    latency = hold["sent"] - last_sent
    print(f"paced: hold {1e3 * latency:.1f} ms after the last command (deadline {1e3 * deadline:.0f} ms)")
    assert human_steps(hold) == 45 and hold["info"]["stats"]["holds"] == 1
    assert deadline <= latency <= deadline + 0.04, latency


def frames_count(s):
    return s["info"]["stats"].get("frames", 0)


def test_frames_only_while_someone_subscribes(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    with actor_factory(frame_rate_hz=10.0):
        s = states.wait_for(lambda s: s["env_steps"] > 300, timeout=20, what="steps without a viewer")
        assert frames_count(s) == 0  # nobody looked: nothing rendered
        frames = Collector(session, K.frame("a1"), "frame")
        # twelve received (frames are latest-value data: a loaded host may drop one, so count by seq)
        f = frames.wait_for(lambda f: len(frames.items) >= 12, timeout=20, what="twelve frames")
        assert f["image"].shape == (128, 128, 3) and f["image"].any()
        # (the first render builds the scene: slow) stamped after rendering, so they jitter a little
        a, b = frames.items[2], frames.items[11]
        rate = (b["seq"] - a["seq"]) / (b["sent"] - a["sent"])
        assert rate <= 11.0, rate  # bounded at 10/s although the actor steps at hundreds per second
        frames.sub.undeclare()
        # frames stop: the count stays put for a second of stepping
        seen = {}

        def stopped(s):
            first = seen.setdefault(frames_count(s), s)
            return s["sent"] - first["sent"] >= 1.0 and s["env_steps"] > first["env_steps"] + 100

        s = states.wait_for(stopped, timeout=10, what="frames to stop")
    assert frames_count(s) >= 12
    print(f"frames: {rate:.1f}/s to a viewer, {frames_count(s)} rendered in all")


def test_frames_forced_off_never_render(router, session, actor_factory):
    states = Collector(session, K.state("a1"), "state")
    frames = Collector(session, K.frame("a1"), "frame")
    with actor_factory(publish_frames=False):
        s = states.wait_for(lambda s: s["env_steps"] > 300, timeout=20, what="steps with a viewer")
    assert frames_count(s) == 0 and frames.items == []


def test_cli_flags_and_environment_for_pacing_and_frames(monkeypatch):
    import argparse

    from services.actor.main import add_arguments, config_from_args

    def cfg(argv):
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        return config_from_args(parser.parse_args(argv))[0]

    c = cfg([])
    assert (c.control_period, c.publish_frames, c.frame_rate_hz) == (0.05, True, 10.0)
    c = cfg(["--control-period", "0", "--frames", "off", "--frame-rate", "4"])
    assert (c.control_period, c.publish_frames, c.frame_rate_hz) == (0.0, False, 4.0)
    assert cfg(["--frames"]).publish_frames
    monkeypatch.setenv("PROCTOR_CONTROL_PERIOD", "0.04")
    monkeypatch.setenv("PROCTOR_FRAMES", "off")
    c = cfg([])
    assert (c.control_period, c.publish_frames) == (0.04, False)
