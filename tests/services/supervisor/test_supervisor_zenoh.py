"""The supervisor shell over real Zenoh on loopback: an embedded router, the service in a thread,
clients playing stations and an actor. Timing bounds are generous (loaded 2-core machines)."""
import queue
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.operators import make_operator
from common.protocol import Keys, decode, encode
from common.transport import TransportConfig, free_tcp_endpoint, open_session, router_config
from services.supervisor.core import NO_STATION, ORACLE, SupervisorConfig
from services.supervisor.main import SupervisorService, add_arguments, config_from_args

pytestmark = pytest.mark.timeout(60)
K = Keys("proctor")
REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def router():
    ep = free_tcp_endpoint()
    with zenoh.open(router_config(ep)) as r:
        yield ep, r


@pytest.fixture
def client(router):
    ep, _ = router
    with open_session(TransportConfig(router=ep)) as s:
        yield s


def start(ep, cfg, **kw):
    svc = SupervisorService(cfg, TransportConfig(router=ep), **kw)
    stop = threading.Event()
    result = {}
    t = threading.Thread(target=lambda: result.update(svc.run(stop)), daemon=True)
    t.start()
    assert svc.ready.wait(60), "supervisor did not come up"
    time.sleep(0.3)  # let the router propagate its declarations

    def shutdown():
        stop.set()
        t.join(20)
        assert not t.is_alive(), "supervisor did not stop"
        return result

    return svc, shutdown


def collect(session, key, kind):
    """A subscriber decoding `kind` messages into a queue."""
    q = queue.Queue()
    sub = session.declare_subscriber(key, lambda s: q.put(decode(kind, s.payload)))
    return q, sub


def wait_for(q, pred, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            m = q.get(timeout=max(0.01, end - time.monotonic()))
        except queue.Empty:
            break
        if pred(m):
            return m
    raise AssertionError("no matching message within %.1f s" % timeout)


def query(session, key, payload):
    replies = list(session.get(key, payload=payload, timeout=10.0))
    assert len(replies) == 1, replies
    return replies[0]


def takeover(session, station, actor="a0", kind="human"):
    r = query(session, K.takeover, encode("takeover", {"actor": actor, "station": station, "kind": kind,
                                                       "sent": time.time()}))
    assert r.ok is not None, r.err.payload.to_bytes()
    return decode("lease_reply", r.ok.payload)


def heartbeat(session, station, epoch, actor="a0"):
    session.put(K.heartbeat, encode("heartbeat", {"actor": actor, "station": station, "epoch": epoch,
                                                  "sent": time.time()}))


def test_leases_over_zenoh_grant_refuse_heartbeat_expire_and_bad_payloads(router, client):
    ep, _ = router
    controls, csub = collect(client, K.control("a0"), "control")
    leases, lsub = collect(client, K.leases, "leases")
    events, esub = collect(client, K.interventions, "intervention")
    svc, shutdown = start(ep, SupervisorConfig(ttl=1.0, actors=("a0",)), oracle=False)
    try:
        # the liveliness token and the periodic republish of a known actor's control
        names, deadline = [], time.monotonic() + 15  # the token may take a moment through the router
        while not names and time.monotonic() < deadline:
            names = [str(r.ok.key_expr) for r in client.liveliness().get(K.alive("supervisor", "*"), timeout=2.0)
                     if r.ok]
            if not names:
                time.sleep(0.1)
        assert names == [K.alive("supervisor", "main")]
        first = wait_for(controls, lambda c: True)
        assert (first["mode"], first["station"], first["epoch"]) == ("agent", NO_STATION, 0)

        r1 = takeover(client, "st1")
        assert r1["granted"] and r1["epoch"] == 1 and r1["ttl"] == 1.0
        c = wait_for(controls, lambda c: c["epoch"] == 1)
        assert (c["mode"], c["station"]) == ("human", "st1")
        r2 = takeover(client, "st2")
        assert not r2["granted"] and r2["reason"] == "held by st1"
        ev = wait_for(events, lambda e: True)
        assert (ev["station"], ev["event"], ev["epoch"]) == ("st1", "start", 1)

        # heartbeats every ttl/4 keep the lease for well over a ttl
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            heartbeat(client, "st1", 1)
            time.sleep(0.25)
        assert takeover(client, "st2")["reason"] == "held by st1"
        m = wait_for(leases, lambda m: m["leases"][0]["station"] == "st1")
        assert m["leases"][0]["epoch"] == 1 and m["budget"]["budget"] == 500
        heartbeat(client, "st1", 0)  # stale epoch: counted, renews nothing

        # silence: the lease expires, the actor is told agent mode with a new epoch
        t_stop = time.monotonic()
        c = wait_for(controls, lambda c: c["epoch"] == 2, timeout=10.0)
        waited = time.monotonic() - t_stop
        assert c["mode"] == "agent" and c["station"] == NO_STATION
        assert 0.5 < waited < 5.0, waited
        assert wait_for(events, lambda e: e["event"] == "expired")["epoch"] == 1

        # release by a non-holder refused, by the holder accepted
        r3 = takeover(client, "st2")
        assert r3["granted"] and r3["epoch"] == 3
        bad = query(client, K.release, encode("release", {"actor": "a0", "station": "st1", "epoch": 3, "sent": 0.0}))
        assert not decode("lease_reply", bad.ok.payload)["granted"]
        ok = query(client, K.release, encode("release", {"actor": "a0", "station": "st2", "epoch": 3, "sent": 0.0}))
        assert decode("lease_reply", ok.ok.payload)["granted"]
        assert wait_for(controls, lambda c: c["epoch"] == 4)["mode"] == "agent"

        # malformed payloads: error replies, counted, the service keeps going
        for key, payload in ((K.takeover, b"not msgpack"), (K.takeover, None),
                             (K.release, encode("heartbeat", {"actor": "a0", "station": "x", "epoch": 0, "sent": 0.0}))):
            r = query(client, key, payload)
            assert r.ok is None and r.err is not None
        client.put(K.heartbeat, b"\x00\x01")
        client.put(K.state("a0"), b"junk")
        # a network request may not pretend to be the oracle
        assert takeover(client, ORACLE, kind="oracle")["reason"] == "station id 'oracle' is reserved"
        assert takeover(client, "st1")["granted"]  # still serving
        time.sleep(0.3)
        counts = svc.rejects.snapshot()
        assert counts["bad_takeover"] == 2 and counts["bad_release"] == 1
        assert counts["bad_heartbeat"] == 1 and counts["bad_state"] == 1 and counts["reserved_station"] == 1
        assert counts["stale_heartbeat"] >= 1 and counts["held"] >= 2
    finally:
        stats = shutdown()
        for s in (csub, lsub, esub):
            s.undeclare()
    assert stats["published"]["control"] >= 5 and "internal_error" not in stats["rejects"]


def test_oracle_over_zenoh_takes_over_commands_and_releases(router, client):
    ep, _ = router
    cfg = SupervisorConfig(ttl=1.0, budget=1000, total_steps=1000, window=1.0)
    controls, csub = collect(client, K.control("a0"), "control")
    cmds, msub = collect(client, K.cmd("a0"), "cmd")
    svc, shutdown = start(ep, cfg, task="active_track", oracle=True)
    state_pub = client.declare_publisher(K.state("a0"))
    try:
        seq = [0]

        def publish(obs, mode="agent", epoch=0, station=NO_STATION, env_steps=500):
            seq[0] += 1
            state_pub.put(encode("state", {
                "actor": "a0", "seq": seq[0], "sent": time.time(), "task": "active_track", "obs": obs,
                "mode": mode, "epoch": epoch, "station": station, "episode": 0, "step": seq[0],
                "env_steps": env_steps + seq[0], "policy_version": 0, "info": {}}))

        edge = np.zeros(10, np.float32)
        edge[6], edge[7] = 1.0, 0.85  # in view, near the right edge
        publish(edge)
        c = wait_for(controls, lambda c: c["mode"] == "human", timeout=10.0)
        assert c["station"] == ORACLE and c["epoch"] >= 1
        m = wait_for(cmds, lambda m: m["epoch"] == c["epoch"])
        expected = make_operator("active_track").act(edge)  # the scripted operator's action
        assert m["station"] == ORACLE and np.allclose(m["action"], expected)
        # the actor acknowledges; one command per new state
        for _ in range(5):
            publish(edge, "human", c["epoch"], ORACLE)
            wait_for(cmds, lambda m: m["epoch"] == c["epoch"])
            time.sleep(0.05)
        # re-centred: the oracle hands back, agent mode with a higher epoch
        centre = edge.copy()
        centre[7] = 0.05
        publish(centre, "human", c["epoch"], ORACLE)
        back = wait_for(controls, lambda x: x["epoch"] > c["epoch"], timeout=10.0)
        assert back["mode"] == "agent"
        time.sleep(0.2)
        assert svc.sup.used_by_kind["oracle"] >= 5
    finally:
        state_pub.undeclare()
        stats = shutdown()
        csub.undeclare()
        msub.undeclare()
    assert stats["oracle"]["takeovers"] >= 1 and stats["oracle"]["releases"] >= 1


def test_cli_flags_resolve_into_config():
    import argparse

    args = add_arguments(argparse.ArgumentParser()).parse_args(
        ["--router", "tcp/127.0.0.1:1", "--ttl", "0.5", "--task", "gauze_retrieve", "--no-oracle",
         "--stations", "mtm1, joy2", "--run-dir", "/tmp/x", "--prefix", "p2"])
    cfg, tc = config_from_args(args)
    assert (cfg.ttl, cfg.budget, cfg.total_steps, cfg.stations) == (0.5, 1000, 40_000, ("mtm1", "joy2"))
    assert tc.router == "tcp/127.0.0.1:1" and tc.prefix == "p2" and args.oracle is False


def test_process_exits_cleanly_on_sigterm(router, client, tmp_path):
    import json
    import signal
    import subprocess
    import sys

    ep, _ = router
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.supervisor.main", "--router", ep, "--no-oracle", "--id", "sigterm",
         "--run-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end:
            if list(client.liveliness().get(K.alive("supervisor", "sigterm"), timeout=1.0)):
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        else:
            raise AssertionError("the supervisor process never declared its liveliness token")
        assert takeover(client, "st1")["granted"]
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    assert lines[0]["role"] == "supervisor" and lines[0]["ttl"] == 1.0
    assert "exit" in lines[-1]
    assert json.loads((tmp_path / "config.json").read_text())["id"] == "sigterm"
    assert "start" in (tmp_path / "interventions.jsonl").read_text()


def test_cli_method_sac_gets_no_budget():
    import argparse

    parse = add_arguments(argparse.ArgumentParser()).parse_args
    assert config_from_args(parse(["--method", "sac", "--budget", "500"]))[0].budget == 0
    assert config_from_args(parse(["--method", "sac", "--task", "gauze_retrieve"]))[0].budget == 0
    assert config_from_args(parse(["--method", "hi_sac", "--budget", "700"]))[0].budget == 700
    assert config_from_args(parse([]))[0].budget == 500  # gail_sac, the task's default


class ScriptedActor:
    """The actor's side of the contract, by hand: follows controls, takes one step per fresh command,
    reports cumulative env and human steps."""

    def __init__(self, session, env_steps):
        self.pub = session.declare_publisher(K.state("a0"))
        self.seq, self.env_steps, self.human_steps = 0, env_steps, 0
        self.mode, self.station, self.epoch, self.last_cmd = "agent", NO_STATION, 0, 0

    def follow(self, control):
        self.mode, self.station, self.epoch, self.last_cmd = control["mode"], control["station"], control["epoch"], 0

    def publish(self, obs):
        self.seq += 1
        self.pub.put(encode("state", {
            "actor": "a0", "seq": self.seq, "sent": time.time(), "task": "active_track", "obs": obs,
            "mode": self.mode, "epoch": self.epoch, "station": self.station, "episode": 0, "step": self.seq,
            "env_steps": self.env_steps, "policy_version": 0, "info": {"human_steps": self.human_steps}}))

    def take_commands(self, cmds, n, obs):
        """Step on `n` fresh commands of the current epoch, publishing a state after each."""
        for _ in range(n):
            m = wait_for(cmds, lambda m: m["epoch"] == self.epoch and m["seq"] > self.last_cmd)
            self.last_cmd = m["seq"]
            self.env_steps += 1
            self.human_steps += 1
            self.publish(obs)


def spawn_supervisor(ep, run_dir, client):
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "services.supervisor.main", "--router", ep, "--id", "durable", "--actors", "a0",
         "--budget", "100", "--total-steps", "10000", "--ttl", "5", "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        if list(client.liveliness().get(K.alive("supervisor", "durable"), timeout=1.0)):
            return proc
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("the supervisor process never declared its liveliness token")


@pytest.mark.timeout(180)
def test_supervisor_killed_with_sigkill_restarts_from_its_run_dir(router, client, tmp_path):
    import json
    import signal

    ep, _ = router
    controls, csub = collect(client, K.control("a0"), "control")
    cmds, msub = collect(client, K.cmd("a0"), "cmd")
    events, esub = collect(client, K.interventions, "intervention")
    leases, lsub = collect(client, K.leases, "leases")
    edge, centre = np.zeros(10, np.float32), np.zeros(10, np.float32)
    edge[6], edge[7], centre[6] = 1.0, 0.85, 1.0  # near the image edge: the oracle takes over
    actor = ScriptedActor(client, env_steps=2_000)  # allowance(2,000) = 64 of 100
    procs = [spawn_supervisor(ep, tmp_path, client)]
    try:
        actor.publish(edge)
        first = wait_for(controls, lambda c: c["mode"] == "human" and c["station"] == ORACLE, timeout=20)
        actor.follow(first)
        actor.take_commands(cmds, 15, edge)  # 15 oracle steps under the first lease
        procs[0].send_signal(signal.SIGKILL)  # mid-lease, no chance to save anything more
        procs[0].wait(20)

        procs.append(spawn_supervisor(ep, tmp_path, client))
        back = wait_for(controls, lambda c: c["epoch"] > first["epoch"], timeout=20)
        assert back["mode"] == "agent" and back["station"] == NO_STATION  # the old lease is over
        actor.follow(back)
        actor.publish(centre)  # the actor reports its counters to the new supervisor
        m = wait_for(leases, lambda m: m["budget"]["used"] == 15, timeout=20)
        assert m["budget"]["oracle_steps"] == 15 and m["leases"][0]["epoch"] == back["epoch"]

        actor.publish(edge)  # help again: a new lease, above every epoch granted before
        second = wait_for(controls, lambda c: c["mode"] == "human" and c["epoch"] > back["epoch"], timeout=20)
        actor.follow(second)
        actor.take_commands(cmds, 5, edge)
        wait_for(leases, lambda m: m["budget"]["used"] == 20, timeout=20)
        procs[1].send_signal(signal.SIGTERM)
        out, err = procs[1].communicate(timeout=30)
        assert procs[1].returncode == 0, err
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
        for s in (csub, msub, esub, lsub):
            s.undeclare()
        actor.pub.undeclare()
    exit_stats = [json.loads(x) for x in out.splitlines() if x.startswith("{")][-1]["exit"]
    assert exit_stats["budget"]["used"] == 20 and exit_stats["restored"]["ended_leases"][0]["epoch"] == first["epoch"]
    # the intervention log went on across the kill: nothing lost, nothing twice
    logged = [(e["event"], e["epoch"]) for e in
              (json.loads(x) for x in (tmp_path / "interventions.jsonl").read_text().splitlines())]
    assert logged == [("start", first["epoch"]), ("expired", first["epoch"]), ("start", second["epoch"])]
    published = []
    while not events.empty():
        e = events.get()
        published.append((e["event"], e["epoch"]))
    assert published == logged
    state = [json.loads(x) for x in (tmp_path / "supervisor-state.jsonl").read_text().splitlines()][-1]
    assert state["used"] == 20 and state["actors"]["a0"]["lease"]["epoch"] == second["epoch"]
