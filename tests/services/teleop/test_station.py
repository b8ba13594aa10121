"""Teleop station: StationCore and devices as units, then `proctor attach` logic over real Zenoh
against an actor thread and a fake supervisor (tests/services/teleop/conftest.py)."""
import argparse
import math
import threading
import time

import numpy as np
import pytest

from common.operators import OperatorQuality
from common.protocol import Keys, decode, encode
from common.transport import TransportConfig
from services.teleop import main as teleop_main
from services.teleop.devices import Device, ScriptedDevice
from services.teleop.registry import make_device
from services.teleop.main import EXIT_LOST, EXIT_OK, EXIT_REFUSED, Station
from services.teleop.station import StationCore

pytestmark = pytest.mark.timeout(60)
K = Keys()


# --------------------------------------------------------------------------- units


def grant(core, epoch=4, ttl=1.0, now=0.0, granted=True, reason="granted"):
    return core.on_lease_reply({"granted": granted, "actor": core.actor_id, "station": core.station_id,
                                "epoch": epoch, "ttl": ttl, "reason": reason}, now)


def state(epoch=4, mode="human", station="s1", env_steps=10, episode=0, actor="a1"):
    return {"actor": actor, "seq": 0, "sent": 0.0, "task": "active_track", "obs": np.zeros(10, np.float32),
            "mode": mode, "epoch": epoch, "station": station, "episode": episode, "step": env_steps,
            "env_steps": env_steps, "policy_version": -1, "info": {}}


def test_station_messages_are_valid_on_the_wire():
    core = StationCore("s1", "a1")
    decode("takeover", encode("takeover", core.takeover_message()))
    assert grant(core)
    decode("heartbeat", encode("heartbeat", core.heartbeat_message(0.0)))
    decode("release", encode("release", core.release_message()))
    m = decode("cmd", encode("cmd", core.cmd_message([0.1, 0.2, 0.3], state())))
    assert (m["station"], m["epoch"], m["seq"]) == ("s1", 4, 0)


def test_refused_and_foreign_replies():
    core = StationCore("s1", "a1")
    assert not grant(core, granted=False, reason="held by station-x")
    assert core.reason == "held by station-x" and not core.granted
    assert not core.on_lease_reply({"granted": True, "actor": "a1", "station": "s2", "epoch": 1, "ttl": 1.0,
                                    "reason": "granted"}, 0.0)
    assert not core.granted and core.rejects.snapshot() == {"foreign_reply": 1}


def test_commands_only_for_our_epoch_once_per_step():
    core = StationCore("s1", "a1")
    assert not core.ready(state())  # no lease yet
    grant(core, epoch=4)
    assert not core.ready(state(epoch=3, mode="agent", station="none"))  # actor has not seen the grant
    s = state(env_steps=10)
    assert core.ready(s)
    assert [core.cmd_message([0, 0, 0], s)["seq"] for _ in range(1)] == [0]
    assert not core.ready(s)  # the same step again (a republished state): no second command
    assert not core.ready(state(env_steps=10))
    s2 = state(env_steps=11)
    assert core.ready(s2) and core.cmd_message([0, 0, 0], s2)["seq"] == 1
    assert core.ready(state(env_steps=11, episode=1))  # an episode reset is a new step
    assert not core.ready(state(actor="a2"))
    with pytest.raises(ValueError):
        core.cmd_message([np.nan, 0, 0], state(env_steps=12))
    assert core.cmds_sent == 2
    assert not core.acknowledged(state(env_steps=11))  # the actor has not executed the last command
    assert core.acknowledged(state(env_steps=12)) and core.acknowledged(state(env_steps=11, mode="hold"))


def test_hold_and_loss_detection():
    core = StationCore("s1", "a1")
    grant(core, epoch=4)
    assert not core.ready(state(mode="hold"))
    assert core.held and not core.lost and not core.active
    grant(core, epoch=6)  # a fresh lease clears it, seq restarts
    assert core.active and core.seq == 0
    core.on_control({"actor": "a1", "mode": "human", "station": "s1", "epoch": 5, "sent": 0.0}, 0.0)
    assert core.active  # an old republish
    core.on_control({"actor": "a1", "mode": "human", "station": "s2", "epoch": 7, "sent": 0.0,
                     "reason": "granted to s2"}, 0.0)
    assert core.lost and "granted to s2" in core.lost_reason
    assert not core.ready(state(epoch=7, station="s2"))

    other = StationCore("s1", "a1")
    grant(other, epoch=2)
    assert not other.ready(state(epoch=3, mode="agent", station="none"))  # the actor moved on
    assert other.lost
    third = StationCore("s1", "a1")
    grant(third, epoch=2)
    third.on_control({"actor": "a1", "mode": "human", "station": "oracle", "epoch": 2, "sent": 0.0}, 0.0)
    assert third.lost


def test_heartbeat_schedule_and_renewal():
    core = StationCore("s1", "a1")
    assert not core.heartbeat_due(100.0)
    grant(core, ttl=1.0, now=10.0)
    assert not core.heartbeat_due(10.2) and core.heartbeat_due(10.25)
    core.heartbeat_message(10.25)
    assert not core.heartbeat_due(10.4)
    assert grant(core, epoch=4, now=10.4, reason="renewed")  # the holder asked again: same lease
    assert core.leases == 1 and not core.heartbeat_due(10.6)


def test_devices():
    obs = np.zeros(10, np.float32)
    obs[6], obs[7], obs[8] = 1.0, 0.5, -0.2  # cube in view, right of and above the centre
    dev = make_device("scripted", "active_track", seed=0)
    a = dev.read({"obs": obs, "episode": 0})
    assert isinstance(dev, ScriptedDevice) and a.shape == (3,) and np.all(np.abs(a) <= 1)
    assert make_device("absent", "active_track").read({"obs": obs}) is None
    with pytest.raises(ValueError):
        make_device("no-such-device", "active_track")
    delayed = ScriptedDevice("active_track", OperatorQuality(delay_steps=1), seed=0)
    first = delayed.read({"obs": obs, "episode": 0})
    moved = obs.copy()
    moved[7] = -0.5
    # a delayed operator acts on the previous observation ... until a new episode resets its memory
    np.testing.assert_array_equal(delayed.read({"obs": moved, "episode": 0}), first)
    assert not np.array_equal(delayed.read({"obs": moved, "episode": 1}), first)


# --------------------------------------------------------------------------- over zenoh


class States:
    """Latest actor states seen by the test (callback only stores)."""

    def __init__(self, session, actor="a1"):
        self.items, self.cond = [], threading.Condition()
        self.sub = session.declare_subscriber(K.state(actor), self._on)

    def _on(self, sample):
        with self.cond:
            self.items.append(decode("state", sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait_for(self, pred, timeout=10.0, what="condition"):
        end = time.monotonic() + timeout
        with self.cond:
            while not (self.items and pred(self.items[-1])):
                left = end - time.monotonic()
                if left <= 0:
                    last = {k: v for k, v in (self.items[-1] if self.items else {}).items() if k != "obs"}
                    raise AssertionError(f"timed out waiting for {what}; last state {last}")
                self.cond.wait(left)
            return self.items[-1]


class Transitions:
    def __init__(self, session, actor="a1"):
        self.items = []
        self.sub = session.declare_subscriber(K.transitions(actor),
                                              lambda s: self.items.append(decode("transitions", s.payload.to_bytes())))

    @property
    def human(self) -> int:
        return int(sum(m["human"].sum() for m in list(self.items)))


def station(router, **kw):
    kw = {"device": "scripted", "reengage": 0, "wait": 10.0, **kw}
    return Station(kw.pop("station_id", "s1"), kw.pop("actor", "a1"), kw.pop("device"),
                   TransportConfig(router=router), **kw)


def in_thread(fn):
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("rc", fn()), daemon=True)
    t.start()
    return t, result


def test_attach_drives_the_actor_then_releases(router, session, supervisor, actor_factory):
    states, batches = States(session), Transitions(session)
    with actor_factory(deadline=1.0, step_rate_hz=300):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        st = station(router, steps=40)
        assert st.run() == EXIT_OK
        assert st.core.cmds_sent == 40
        # released: the supervisor put the actor back to the agent with a new epoch
        s = states.wait_for(lambda s: s["mode"] == "agent" and s["epoch"] == 2, what="agent after release")
        n = s["env_steps"]
        states.wait_for(lambda s: s["env_steps"] > n + 10, what="agent stepping")
        assert s["info"]["rejects"] == {}, s["info"]["rejects"]
        assert s["info"]["human_steps"] == 40
        time.sleep(0.3)
    assert [e[0] for e in supervisor.events] == ["grant", "released"]
    assert batches.human == 40


def test_refused_exits_2(router, make_supervisor, actor_factory, capsys):
    make_supervisor(refuse="held by station-x")
    with actor_factory():
        parser = argparse.ArgumentParser()
        teleop_main.add_arguments(parser)
        args = parser.parse_args(["--actor", "a1", "--router", router, "--steps", "5", "--station-id", "s1"])
        assert teleop_main.run(args) == EXIT_REFUSED
    assert "refused: held by station-x" in capsys.readouterr().out


def test_no_supervisor_is_a_refusal(router, actor_factory):
    with actor_factory():
        st = station(router, steps=5, reply_timeout=1.0, wait=1.0)
        t0 = time.monotonic()
        assert st.run() == EXIT_REFUSED
        assert st.core.reason == "no supervisor answered" and time.monotonic() - t0 >= 1.0  # retried


def test_preempted_station_stops_and_exits_3(router, session, supervisor, actor_factory):
    states = States(session)
    with actor_factory(deadline=1.0, step_rate_hz=100):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        st = station(router, duration=30.0)
        thread, result = in_thread(st.run)
        states.wait_for(lambda s: s["mode"] == "human" and s["station"] == "s1" and s["info"]["human_steps"] > 20,
                        what="s1 driving")
        time.sleep(0.6)  # long enough for heartbeats to keep the 1 s lease
        supervisor.grant("a1", "s2")  # preemption
        thread.join(15)
        assert not thread.is_alive() and result["rc"] == EXIT_LOST
        assert "s2" in st.core.lost_reason
        assert supervisor.heartbeats >= 1
        assert "expired" not in [e[0] for e in supervisor.events]
        s = states.wait_for(lambda s: s["station"] == "s2", what="s2's epoch at the actor")
        sent = st.core.cmds_sent
        time.sleep(0.3)
        assert st.core.cmds_sent == sent  # nothing after the loss


def test_absent_operator_actor_holds_until_fresh_grant(router, session, supervisor, actor_factory):
    states = States(session)
    with actor_factory(deadline=0.3, step_rate_hz=200):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        st = station(router, device="absent", duration=30.0, reengage=0)
        thread, result = in_thread(st.run)
        s = states.wait_for(lambda s: s["mode"] == "hold", what="hold")
        assert s["epoch"] == 1 and s["station"] == "s1"
        held_at = s["env_steps"]
        thread.join(15)
        assert result["rc"] == EXIT_LOST and st.core.cmds_sent == 0  # gave up, released
        s = states.wait_for(lambda s: s["mode"] == "agent" and s["env_steps"] > held_at, what="agent after release")
        assert s["epoch"] == 2


class LateDevice(Device):
    """No operator during the first lease (the actor holds), the scripted operator afterwards."""

    def __init__(self, task):
        self.inner, self.resets = ScriptedDevice(task, seed=0), 0

    def reset(self, keep_engaged=False):
        self.resets += 1
        self.inner.reset()

    def read(self, state):
        return None if self.resets < 2 else self.inner.read(state)


def test_reengage_after_hold(router, session, supervisor, actor_factory):
    states = States(session)
    with actor_factory(deadline=0.3, step_rate_hz=200):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        devices = []
        st = station(router, steps=20, reengage=2,
                     device_factory=lambda task: devices.append(LateDevice(task)) or devices[-1])
        assert st.run() == EXIT_OK
        assert st.core.leases == 2 and devices[0].resets == 2 and st.core.cmds_sent == 20
        assert [e[0] for e in supervisor.events] == ["grant", "released", "grant", "released"]
        s = states.wait_for(lambda s: s["mode"] == "agent" and s["epoch"] == 4, what="agent at epoch 4")
        assert s["info"]["human_steps"] == 20



def test_takeover_retried_until_a_supervisor_answers(router, session, make_supervisor, actor_factory):
    with actor_factory(deadline=1.0):
        st = station(router, steps=5, wait=15.0, reply_timeout=1.0)
        thread, result = in_thread(st.run)
        time.sleep(1.0)  # the station asks, nobody answers yet
        make_supervisor()
        thread.join(20)
        assert result["rc"] == EXIT_OK and st.core.cmds_sent == 5


class PersonDevice(Device):
    """A person's device (it has `engaged`): the test engages and lets go like an operator would."""

    def __init__(self, task):
        self.inner, self.engaged = ScriptedDevice(task, seed=0), False

    def reset(self, keep_engaged=False):
        """The contract (services/teleop/devices.py): only the engagement that asked carries over."""
        self.inner.reset()
        self.engaged = self.engaged and keep_engaged

    def read(self, state):
        return self.inner.read(state) if self.engaged else None


def test_a_person_s_station_waits_for_the_operator_and_hands_back_after_letting_go(
        router, session, supervisor, actor_factory):
    states = States(session)
    with actor_factory(deadline=0.2, step_rate_hz=200):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        devices = []
        st = station(router, duration=30.0, reengage=0,
                     device_factory=lambda task: devices.append(PersonDevice(task)) or devices[-1])
        thread, result = in_thread(st.run)
        time.sleep(1.0)
        assert supervisor.events == []  # not engaged: no takeover, the agent keeps going
        devices[0].engaged = True
        states.wait_for(lambda s: s["mode"] == "human" and s["info"]["human_steps"] > 10, what="person driving")
        devices[0].engaged = False  # lets go: the actor holds, then is handed back to the agent
        states.wait_for(lambda s: s["mode"] == "hold", what="hold after letting go")
        s = states.wait_for(lambda s: s["mode"] == "agent" and s["epoch"] == 2, timeout=10, what="handed back")
        devices[0].engaged = True  # engages again: a fresh lease
        states.wait_for(lambda s: s["mode"] == "human" and s["epoch"] == 3, what="second lease")
        st.stop()
        thread.join(10)
        assert result["rc"] == EXIT_OK
        assert [e[0] for e in supervisor.events][:3] == ["grant", "released", "grant"]


# --------------------------------------------------------------------------- clear words


@pytest.fixture
def acl_router(tmp_path):
    """A router with usrpwd users (station, actor, supervisor) whose access list denies user 'actor'
    queries on the takeover key (everything else allowed): a station logged in as 'actor' is denied."""
    import zenoh

    from common.transport import free_tcp_endpoint, router_config

    creds = tmp_path / "credentials.txt"
    users = {"station": "pw-station", "actor": "pw-actor", "supervisor": "pw-supervisor"}
    creds.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    endpoint = free_tcp_endpoint()
    extra = {
        "transport/auth/usrpwd": {"user": "router", "password": "pw-router", "dictionary_file": str(creds)},
        "access_control": {
            "enabled": True, "default_permission": "allow",
            "rules": [{"id": "no_takeover", "permission": "deny", "flows": ["egress", "ingress"],
                       "messages": ["query"], "key_exprs": [K.takeover]}],
            "subjects": [{"id": "actors", "usernames": ["actor"]}],
            "policies": [{"rules": ["no_takeover"], "subjects": ["actors"]}]},
    }
    with zenoh.open(router_config(endpoint, extra)):
        yield endpoint, users


def _as(endpoint, users, user):
    return TransportConfig(router=endpoint, user=user, password=users[user])


def _supervisor_thread(tc):
    from services.supervisor.core import SupervisorConfig
    from services.supervisor.main import SupervisorService

    svc = SupervisorService(SupervisorConfig(), tc, oracle=False)
    stop = threading.Event()
    t = threading.Thread(target=lambda: svc.run(stop), daemon=True)
    t.start()
    assert svc.ready.wait(60), "supervisor did not come up"
    return stop, t


def _actor_thread(tc):
    from services.actor.core import ActorConfig
    from services.actor.main import ActorService

    svc = ActorService(ActorConfig(actor_id="a1", task="active_track", seed=1), tc)
    t = threading.Thread(target=svc.run, daemon=True)
    t.start()
    assert svc.ready.wait(60), "actor did not come up"
    return svc, t


def test_no_reply_with_a_live_supervisor_names_the_likely_access_list_denial(acl_router, capsys):
    endpoint, users = acl_router
    actor, actor_thread = _actor_thread(_as(endpoint, users, "station"))
    stop, sup_thread = _supervisor_thread(_as(endpoint, users, "supervisor"))
    try:
        allowed = Station("s-ok", "a1", "scripted", _as(endpoint, users, "station"), steps=3, reengage=0, wait=10.0)
        assert allowed.run() == EXIT_OK  # the same setup works for an allowed user
        denied = Station("s-denied", "a1", "scripted", _as(endpoint, users, "actor"), steps=3, reengage=0,
                         wait=1.0, reply_timeout=1.0)
        assert denied.run() == EXIT_REFUSED
        reason = denied.core.reason
        assert reason.startswith(f"no reply on {K.takeover} although the supervisor is alive"), reason
        assert "access list" in reason and "user 'actor'" in reason, reason
        assert f"refused: {reason}" in capsys.readouterr().out
    finally:
        stop.set()
        sup_thread.join(20)
    # the supervisor gone: no reply is no longer read as a denial
    denied = Station("s-denied", "a1", "scripted", _as(endpoint, users, "actor"), steps=3, reengage=0,
                     wait=1.0, reply_timeout=1.0)
    assert denied.run() == EXIT_REFUSED and denied.core.reason == "no supervisor answered"
    actor.stop()
    actor_thread.join(20)


class StuckDevice(PersonDevice):
    """A person's device that stays engaged and gives actions, but only every few states: the
    actor holds although the operator never let go."""

    def __init__(self, task):
        super().__init__(task)
        self.reads = 0

    def read(self, state):
        self.reads += 1
        if self.engaged and self.reads > 20:
            time.sleep(0.5)  # the station stalls: our command comes after the deadline
        return super().read(state)


def test_hold_while_engaged_says_commands_came_late_and_needs_a_fresh_engagement(
        router, session, supervisor, actor_factory, capsys):
    states = States(session)
    with actor_factory(deadline=0.2, step_rate_hz=200):
        states.wait_for(lambda s: s["env_steps"] > 0, what="actor running")
        devices = []
        st = station(router, duration=30.0, reengage=0,
                     device_factory=lambda task: devices.append(StuckDevice(task)) or devices[-1])
        thread, result = in_thread(st.run)
        states.wait_for(lambda s: s["env_steps"] > 0 and devices, what="device built")
        devices[0].engaged = True
        states.wait_for(lambda s: s["mode"] == "hold", timeout=20, what="hold while engaged")
        states.wait_for(lambda s: s["mode"] == "agent" and s["epoch"] == 2, timeout=20, what="handed back")
        assert not devices[0].engaged  # the late lease's engagement did not carry over
        st.stop()
        thread.join(10)
    out = capsys.readouterr().out
    assert "our commands came late" in out and "operator let go" not in out, out
    assert [e for _, e in st.events if e.startswith("hold")] == ["hold_late"]
    assert result["rc"] == EXIT_OK
