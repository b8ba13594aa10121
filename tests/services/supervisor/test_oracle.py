"""The safety oracle on real `common.envs` tasks, wired in-process to the supervisor core and to a
minimal actor that follows the actor's side of the control contract (epochs, station, seq, hold)."""
import numpy as np
import pytest

from common.envs.active_track import ActiveTrackEnv
from common.protocol import decode, encode
from services.supervisor.core import NO_STATION, ORACLE, Supervisor, SupervisorConfig
from services.supervisor.oracle import SafetyOracle

pytestmark = pytest.mark.timeout(60)


class LoopbackActor:
    """Steps an env with random agent actions unless a station holds it (docs/architecture.md)."""

    def __init__(self, env, actor="a0", task="active_track", seed=0):
        self.env, self.actor, self.task = env, actor, task
        self.rng = np.random.default_rng(seed)
        self.mode, self.station, self.epoch = "agent", NO_STATION, 0
        self.cmd, self.last_cmd_seq = None, 0
        self.seq = self.episode = self.step_in_episode = self.env_steps = 0
        self.human_steps = self.lost = self.successes = self.rejected = 0
        self.obs, _ = env.reset(seed=seed)

    def on_control(self, c):
        c = decode("control", encode("control", c))
        if c["actor"] != self.actor or c["epoch"] < self.epoch:
            return
        self.mode, self.station, self.epoch = c["mode"], c["station"], c["epoch"]
        self.cmd, self.last_cmd_seq = None, 0

    def on_cmd(self, m):
        m = decode("cmd", encode("cmd", m))
        if (self.mode != "human" or m["station"] != self.station or m["epoch"] != self.epoch
                or m["seq"] <= self.last_cmd_seq):
            self.rejected += 1
            return
        self.cmd, self.last_cmd_seq = m["action"], m["seq"]

    def state(self):
        return {"actor": self.actor, "seq": self.seq, "sent": 0.0, "task": self.task, "obs": self.obs,
                "mode": self.mode, "epoch": self.epoch, "station": self.station, "episode": self.episode,
                "step": self.step_in_episode, "env_steps": self.env_steps, "policy_version": 0, "info": {}}

    def step(self):
        if self.mode == "human":
            if self.cmd is None:  # no command this step: hold (the robot does not move)
                self.mode = "hold"
                self.seq += 1
                return
            action, self.cmd = self.cmd, None
            self.human_steps += 1
        elif self.mode == "agent":
            action = self.rng.uniform(-1, 1, 3).astype(np.float32)
        else:
            return
        self.obs, _, terminated, truncated, info = self.env.step(action)
        self.env_steps += 1
        self.step_in_episode += 1
        self.seq += 1
        if terminated or truncated:
            self.lost += bool(info.get("camera_lost", False))
            self.successes += bool(info.get("is_success", False))
            self.obs, _ = self.env.reset(seed=int(self.rng.integers(1 << 30)))
            self.episode += 1
            self.step_in_episode = 0


def exchange(actor, sup, oracle, now):
    """One round of actor state -> supervisor and oracle -> controls and commands -> actor."""
    st = actor.state()
    for c in sup.on_state(st, now) + sup.expire(now):
        actor.on_control(c)
    out = oracle.poll({actor.actor: st}, sup, now)
    for c in out.controls:
        actor.on_control(c)
    for m in out.cmds:
        actor.on_cmd(m)


def run(actor, steps, sup=None, oracle=None, dt=0.01):
    now = 0.0
    for _ in range(steps):
        if sup is not None:
            exchange(actor, sup, oracle, now)
        actor.step()
        now += dt
    return actor


def test_active_track_oracle_keeps_the_cube_in_view():
    steps = 3000
    alone = run(LoopbackActor(ActiveTrackEnv(), seed=1), steps)
    sup = Supervisor(SupervisorConfig(budget=steps, total_steps=steps, window=1.0))
    oracle = SafetyOracle("active_track", sup.schedule, seed=0)
    helped = run(LoopbackActor(ActiveTrackEnv(), seed=1), steps, sup, oracle)
    assert alone.lost >= 15, alone.lost  # random actions lose the cube every couple of hundred steps
    # The scripted operator caps its zoom-out at the insertion limit (q3 = 0, where random actions
    # leave the ECM), so its commands are never rejected whole and the camera always follows.
    assert helped.lost <= 1, (helped.lost, alone.lost)
    assert oracle.takeovers >= 5 and oracle.releases >= 3
    assert sup.used_by_kind["oracle"] > 0 and abs(helped.human_steps - sup.used) <= 1  # last step unseen
    assert sup.used < steps / 2  # it hands back once resolved
    assert helped.rejected == 0  # in-process: the control always arrives before the command
    events = [e["event"] for e in sup.pop_events()]
    assert events.count("start") == oracle.takeovers


def test_active_track_oracle_stops_at_budget_and_yields_to_a_human():
    steps = 1500
    sup = Supervisor(SupervisorConfig(budget=60, total_steps=steps, window=0.5))
    oracle = SafetyOracle("active_track", sup.schedule, seed=0)
    actor = run(LoopbackActor(ActiveTrackEnv(), seed=2), steps, sup, oracle)
    assert 0 < sup.used_by_kind["oracle"] <= 61  # at most the step in flight when it ran out
    assert actor.human_steps == sup.used
    # a human preempts the oracle in the middle of a segment
    sup2 = Supervisor(SupervisorConfig(budget=1000, total_steps=1000, window=1.0))
    oracle2 = SafetyOracle("active_track", sup2.schedule, seed=0)
    a = LoopbackActor(ActiveTrackEnv(), seed=3)
    now = 0.0
    for _ in range(2000):
        st = a.state()
        for c in sup2.on_state(st, now) + sup2.expire(now):
            a.on_control(c)
        out = oracle2.poll({"a0": st}, sup2, now)
        for c in out.controls:
            a.on_control(c)
        for m in out.cmds:
            a.on_cmd(m)
        if oracle2.tracks["a0"].active and oracle2.tracks["a0"].acked:
            break
        a.step()
        now += 0.01
    assert sup2.lease("a0").station == ORACLE
    reply, controls = sup2.takeover({"actor": "a0", "station": "surgeon", "kind": "human", "sent": 0.0}, now)
    assert reply["granted"]
    for c in controls:
        a.on_control(c)
    a.step()  # no surgeon command yet: the actor holds
    out = oracle2.poll({"a0": a.state()}, sup2, now + 0.01)
    assert out.cmds == [] and not oracle2.tracks["a0"].active and a.mode == "hold"


def test_oracle_resends_until_the_actor_acknowledges_then_releases_on_stall():
    sup = Supervisor(SupervisorConfig(budget=100, total_steps=100, window=1.0, ttl=1.0))
    oracle = SafetyOracle("active_track", sup.schedule, kick=0.02, stall=0.5)
    obs = np.zeros(10, np.float32)
    obs[6], obs[7] = 1.0, 0.9  # near the right edge
    st = {"actor": "a0", "seq": 5, "sent": 0.0, "task": "active_track", "obs": obs, "mode": "agent", "epoch": 0,
          "station": NO_STATION, "episode": 0, "step": 5, "env_steps": 50, "policy_version": 0, "info": {}}
    sup.on_state(st, 0.0)
    out = oracle.poll({"a0": st}, sup, 0.0)
    assert [c["mode"] for c in out.controls] == ["human"] and len(out.cmds) == 1
    first = out.cmds[0]
    assert first["station"] == ORACLE and first["epoch"] == out.controls[0]["epoch"] and first["seq"] == 1
    assert oracle.poll({"a0": st}, sup, 0.01).cmds == []  # same state, too soon to resend
    again = oracle.poll({"a0": st}, sup, 0.03).cmds
    assert len(again) == 1 and again[0]["seq"] == 2 and np.array_equal(again[0]["action"], first["action"])
    # heartbeats keep the lease while waiting; a silent actor makes it release after `stall`
    oracle.poll({"a0": st}, sup, 0.3)  # a heartbeat is due (ttl / 4)
    assert sup.lease("a0").expires == pytest.approx(1.3)
    out = oracle.poll({"a0": st}, sup, 0.6)
    assert [c["mode"] for c in out.controls] == ["agent"] and sup.lease("a0") is None
    # an actor that keeps stepping in agent mode but never takes the oracle's commands: released
    later = dict(st, seq=6, env_steps=51)
    sup.on_state(later, 2.0)
    out = oracle.poll({"a0": later}, sup, 2.0)
    assert [c["mode"] for c in out.controls] == ["human"]
    for i in range(1, 12):
        out = oracle.poll({"a0": dict(later, seq=6 + i, env_steps=51 + i)}, sup, 2.0 + 0.1 * i)
    assert sup.lease("a0") is None and oracle.releases == 2


def test_the_oracle_uses_the_task_specs_one_trigger():
    from common.interventions import ActiveTrackTrigger, GauzeRetrieveTrigger

    assert isinstance(SafetyOracle("active_track").trigger, ActiveTrackTrigger)
    assert isinstance(SafetyOracle("proctor/GauzeRetrieve-v0").trigger, GauzeRetrieveTrigger)


def run_actors(actors, sup, oracle, rounds, dt=0.01):
    """Rounds of: every actor's state -> supervisor and oracle (one poll over all) -> every actor steps.
    Returns the global env-step index of every human step."""
    by_id = {a.actor: a for a in actors}
    human_at = []
    for k in range(rounds):
        now = k * dt
        states = {a.actor: a.state() for a in actors}
        controls = []
        for st in states.values():
            controls += sup.on_state(st, now)
        controls += sup.expire(now)
        out = oracle.poll(states, sup, now)
        for c in controls + out.controls:
            by_id[c["actor"]].on_control(c)
        for m in out.cmds:
            by_id[m["actor"]].on_cmd(m)
        for a in actors:
            before = a.human_steps
            total = sum(x.env_steps for x in actors)
            a.step()
            if a.human_steps > before:
                human_at.append(total)
    return human_at


def test_oracle_never_overruns_the_budget_with_two_actors_under_its_leases():
    sup = Supervisor(SupervisorConfig(budget=25, total_steps=100_000, window=1.0, ttl=10.0))
    oracle = SafetyOracle("active_track", stall=10.0, ack_timeout=10.0)
    actors = [LoopbackActor(ActiveTrackEnv(), f"a{i}", seed=i) for i in range(2)]
    for a in actors:
        a.env_steps = 40_000  # far along the curve: the allowance is nearly the whole budget
    human_at = run_actors(actors, sup, oracle, 2_000)
    assert sum(a.human_steps for a in actors) == len(human_at) == sup.used_by_kind["oracle"]
    assert 20 <= sup.used <= 25  # spent (nearly) all, never more
    assert oracle.takeovers >= 2


class NeverResolved:
    """Needs help on every state and is never resolved: the oracle holds the actor until stopped."""

    def needs_help(self, obs, episode_step):
        return True

    def resolved(self, obs, segment_steps):
        return False


def test_oracle_lease_running_when_the_window_closes_ends_and_none_starts_after():
    total = 1_200  # window end: 600 env steps
    sup = Supervisor(SupervisorConfig(budget=5_000, total_steps=total, window=0.5, ttl=10.0))
    oracle = SafetyOracle("active_track", trigger=NeverResolved(), stall=10.0, ack_timeout=10.0)
    actor = LoopbackActor(ActiveTrackEnv(), seed=3)
    human_at = run_actors([actor], sup, oracle, 1_200)
    assert max(human_at) == total // 2 - 1  # human up to the window's last step, none after
    assert len(human_at) > 400 and sup.used == len(human_at) < 5_000  # only the window stopped it
    events = sup.pop_events()
    assert events[-1]["event"] == "end" and events[-1]["epoch"] == events[-2]["epoch"]  # the running lease
    assert events[-2]["event"] == "start"
    assert actor.mode == "agent" and actor.epoch > events[-1]["epoch"]
    assert not sup.oracle_allowed() and sup.oracle_stop_reason().startswith("intervention window closed")
    assert sup.lease("a0") is None


def test_oracle_state_dict_restores_tracks_and_the_operators_random_stream():
    """An oracle restored from `state_dict()` mid-run has the same tracks, counters and operator random streams."""
    sup = Supervisor(SupervisorConfig(budget=400, total_steps=800, window=1.0))
    oracle = SafetyOracle("active_track", sup.schedule, seed=0)
    actor = run(LoopbackActor(ActiveTrackEnv(), seed=1), 300, sup, oracle)
    assert oracle.takeovers >= 1
    restored = SafetyOracle("active_track", sup.schedule, seed=99)  # another seed: the state must win
    restored.load_state_dict(oracle.state_dict())
    assert restored.stats() == oracle.stats()
    st = actor.state()
    for tr_a, tr_b in zip(oracle.tracks.values(), restored.tracks.values()):
        assert tr_a.operator.rng.random() == tr_b.operator.rng.random()
    assert set(restored.tracks) == set(oracle.tracks) == {st["actor"]}
