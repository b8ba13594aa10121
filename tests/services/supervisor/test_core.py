"""The supervisor's lease table, driven with explicit times (no transport)."""
import json

import numpy as np
import pytest

from common.protocol import decode, encode
from services.supervisor.core import NO_STATION, ORACLE, Supervisor, SupervisorConfig

pytestmark = pytest.mark.timeout(60)


def req(actor="a0", station="st1", kind="human"):
    return {"actor": actor, "station": station, "kind": kind, "sent": 0.0}


def hb(actor, station, epoch):
    return {"actor": actor, "station": station, "epoch": epoch, "sent": 0.0}


def state(actor="a0", seq=0, env_steps=0, mode="agent", epoch=0, station=NO_STATION):
    return {"actor": actor, "seq": seq, "sent": 0.0, "task": "active_track", "obs": np.zeros(10, np.float32),
            "mode": mode, "epoch": epoch, "station": station, "episode": 0, "step": seq, "env_steps": env_steps,
            "policy_version": 0, "info": {}}


def roundtrip(kind, msg):
    """Everything the core emits must be a valid wire message."""
    return decode(kind, encode(kind, msg))


def test_exclusive_lease_second_station_refused_holder_renews():
    sup = Supervisor(SupervisorConfig(ttl=1.0))
    reply, controls = sup.takeover(req(station="st1"), now=0.0)
    assert reply["granted"] and reply["epoch"] == 1 and reply["ttl"] == 1.0
    assert [(c["mode"], c["station"], c["epoch"]) for c in controls] == [("human", "st1", 1)]
    roundtrip("lease_reply", reply)
    roundtrip("control", controls[0])

    reply2, controls2 = sup.takeover(req(station="st2"), now=0.1)
    assert not reply2["granted"] and reply2["reason"] == "held by st1" and controls2 == []
    assert sup.rejects.snapshot()["held"] == 1

    reply3, controls3 = sup.takeover(req(station="st1"), now=0.9)
    assert reply3["granted"] and reply3["epoch"] == 1 and reply3["reason"] == "renewed" and controls3 == []
    assert sup.expire(1.5) == []  # renewed at 0.9: expires at 1.9
    assert sup.lease("a0").station == "st1"


def test_human_preempts_oracle_with_higher_epoch():
    sup = Supervisor(SupervisorConfig(budget=100, total_steps=100, window=1.0))
    sup.on_state(state(env_steps=50), now=0.0)  # allowance(50) = 75 > 0
    r, _ = sup.takeover(req(station=ORACLE, kind="oracle"), now=0.0)
    assert r["granted"] and sup.lease("a0").kind == "oracle"
    r2, controls = sup.takeover(req(station="surgeon"), now=0.1)
    assert r2["granted"] and r2["epoch"] > r["epoch"]
    assert [(c["mode"], c["station"]) for c in controls][-1] == ("human", "surgeon")
    assert controls[-1]["epoch"] == r2["epoch"]
    events = [(e["station"], e["event"]) for e in sup.pop_events()]
    assert events == [(ORACLE, "start"), (ORACLE, "preempted"), ("surgeon", "start")]
    # the oracle cannot take it back from a human
    r3, _ = sup.takeover(req(station=ORACLE, kind="oracle"), now=0.2)
    assert not r3["granted"] and r3["reason"] == "held by surgeon"


def test_reserved_station_and_kind():
    sup = Supervisor()
    assert not sup.takeover(req(station=ORACLE, kind="human"), 0.0)[0]["granted"]
    assert not sup.takeover(req(station="st1", kind="oracle"), 0.0)[0]["granted"]
    assert not sup.takeover(req(station=NO_STATION), 0.0)[0]["granted"]
    assert sup.rejects.snapshot()["reserved_station"] == 3
    with pytest.raises(ValueError):
        SupervisorConfig(stations=("st1", ORACLE))


def test_heartbeat_renews_only_holder_and_epoch_stale_counted():
    sup = Supervisor(SupervisorConfig(ttl=1.0))
    epoch = sup.takeover(req(station="st1"), now=0.0)[0]["epoch"]
    for t in (0.25, 0.5, 0.75, 1.0, 1.25, 1.5):
        assert sup.heartbeat(hb("a0", "st1", epoch), now=t)
    assert sup.expire(2.0) == [] and sup.lease("a0") is not None  # last renewal 1.5 -> 2.5
    assert not sup.heartbeat(hb("a0", "st1", epoch - 1), now=2.1)  # old epoch
    assert not sup.heartbeat(hb("a0", "st2", epoch), now=2.1)  # not the holder
    assert not sup.heartbeat(hb("a9", "st1", epoch), now=2.1)  # no such lease
    assert sup.stale_heartbeats == 3 and sup.rejects.snapshot()["stale_heartbeat"] == 3
    assert sup.lease("a0").expires == pytest.approx(2.5)  # stale heartbeats renew nothing
    assert not sup.heartbeat(hb("a0", "st1", epoch), now=2.6)  # too late: expired (not yet swept)


def test_expiry_returns_to_agent_with_new_epoch():
    sup = Supervisor(SupervisorConfig(ttl=1.0))
    epoch = sup.takeover(req(station="st1"), now=0.0)[0]["epoch"]
    assert sup.expire(0.99) == []
    controls = sup.expire(1.01)
    assert [(c["mode"], c["station"], c["epoch"]) for c in controls] == [("agent", NO_STATION, epoch + 1)]
    assert sup.lease("a0") is None
    assert [e["event"] for e in sup.pop_events()] == ["start", "expired"]
    # free again: another station gets it, with a still higher epoch
    r = sup.takeover(req(station="st2"), now=1.1)[0]
    assert r["granted"] and r["epoch"] == epoch + 2


def test_release_only_by_holder_with_current_epoch():
    sup = Supervisor()
    epoch = sup.takeover(req(station="st1"), now=0.0)[0]["epoch"]
    r, c = sup.release({"actor": "a0", "station": "st2", "epoch": epoch, "sent": 0.0}, now=0.1)
    assert not r["granted"] and r["reason"] == "held by st1" and c == []
    r, c = sup.release({"actor": "a0", "station": "st1", "epoch": epoch - 1, "sent": 0.0}, now=0.1)
    assert not r["granted"] and "stale epoch" in r["reason"] and c == []
    r, c = sup.release({"actor": "a0", "station": "st1", "epoch": epoch, "sent": 0.0}, now=0.2)
    assert r["granted"] and r["epoch"] == epoch  # the released lease's epoch
    assert [(x["mode"], x["epoch"]) for x in c] == [("agent", epoch + 1)]
    assert [e["event"] for e in sup.pop_events()] == ["start", "released"]
    r, _ = sup.release({"actor": "a0", "station": "st1", "epoch": epoch + 1, "sent": 0.0}, now=0.3)
    assert not r["granted"] and r["reason"] == "not held"
    assert sup.rejects.snapshot() == {"release_not_holder": 2, "release_stale_epoch": 1}


def test_allow_list_and_expected_actors():
    sup = Supervisor(SupervisorConfig(stations=("st1",), actors=("a0", "a1")))
    assert sup.takeover(req(station="st1"), 0.0)[0]["granted"]
    r = sup.takeover(req(actor="a1", station="intruder"), 0.0)[0]
    assert not r["granted"] and r["reason"] == "unknown station intruder"
    r = sup.takeover(req(actor="a7", station="st1"), 0.0)[0]
    assert not r["granted"] and "unknown actor" in r["reason"]
    # expected actors are known (and republished) from the start
    assert {c["actor"]: c["mode"] for c in sup.control_messages(0.0)} == {"a0": "human", "a1": "agent"}


def test_budget_counts_human_steps_from_states_and_stops_the_oracle_not_a_human(tmp_path):
    sup = Supervisor(SupervisorConfig(budget=10, total_steps=440, window=0.5, run_dir=str(tmp_path)))
    sup.on_state(state("a0", 0, env_steps=100), 0.0)
    sup.on_state(state("a1", 0, env_steps=100), 0.0)
    assert sup.total_env_steps == 200 and sup.allowance() == pytest.approx(10 * (1 - (20 / 220) ** 2))
    r, _ = sup.takeover(req("a0", ORACLE, "oracle"), now=0.0)
    assert r["granted"]
    e = r["epoch"]
    # 6 human-mode steps under the oracle's epoch count; agent-mode and other-epoch states do not
    for i in range(1, 7):
        sup.on_state(state("a0", i, env_steps=100 + i, mode="human", epoch=e, station=ORACLE), 0.01 * i)
    sup.on_state(state("a0", 7, env_steps=108, mode="human", epoch=e - 1, station="x"), 0.07)
    sup.on_state(state("a1", 1, env_steps=101), 0.07)
    assert sup.lease("a0").steps == 6 and sup.used == 6 and sup.total_env_steps == 209
    # a human on a1 spends 5 more: the budget (10) is exceeded, the oracle's lease ends at the next sweep
    rh, _ = sup.takeover(req("a1", "surgeon"), now=0.1)
    for i in range(2, 7):
        sup.on_state(state("a1", i, env_steps=100 + i, mode="human", epoch=rh["epoch"], station="surgeon"), 0.1)
    assert sup.used == 11 and sup.used_by_kind == {"human": 5, "oracle": 6, "demo": 0}
    assert not sup.oracle_allowed()
    controls = sup.expire(0.2)
    assert [(c["actor"], c["mode"]) for c in controls] == [("a0", "agent")]
    assert sup.lease("a1").station == "surgeon"  # the human keeps it
    r, _ = sup.takeover(req("a0", ORACLE, "oracle"), now=0.3)
    assert not r["granted"] and r["reason"] == "intervention budget spent"
    # humans are never refused for budget
    r, _ = sup.takeover(req("a0", "surgeon2"), now=0.3)
    assert r["granted"]
    budget = roundtrip("leases", sup.leases_message(0.3))["budget"]
    assert budget["used"] == 11 and budget["budget"] == 10 and budget["total_env_steps"] == 214
    # events on disk, valid intervention messages
    sup.close()
    lines = [json.loads(x) for x in (tmp_path / "interventions.jsonl").read_text().splitlines()]
    for m in lines:
        roundtrip("intervention", m)
    assert [(m["actor"], m["station"], m["event"], m["steps"]) for m in lines] == [
        ("a0", ORACLE, "start", 0), ("a1", "surgeon", "start", 0), ("a0", ORACLE, "end", 6),
        ("a0", "surgeon2", "start", 0)]


def test_env_steps_survive_actor_restart_and_unknown_epoch_is_superseded():
    sup = Supervisor()
    sup.on_state(state(env_steps=40), 0.0)
    sup.on_state(state(seq=1, env_steps=50), 0.1)
    sup.on_state(state(seq=0, env_steps=3), 0.2)  # restarted actor counts from 0
    assert sup.total_env_steps == 53
    # an actor reporting an epoch the supervisor never issued (supervisor restart) is put back to agent
    controls = sup.on_state(state(seq=1, env_steps=4, epoch=7, mode="human", station="st9"), 0.3)
    assert [(c["mode"], c["epoch"]) for c in controls] == [("agent", 8)]
    r = sup.takeover(req(station="st1"), 0.4)[0]
    assert r["epoch"] == 9


def test_leases_message_and_control_messages_are_valid():
    sup = Supervisor(SupervisorConfig(actors=("a0", "a1")))
    sup.takeover(req("a1", "st1"), 0.0)
    m = roundtrip("leases", sup.leases_message(0.25))
    rows = {r["actor"]: r for r in m["leases"]}
    assert rows["a1"]["station"] == "st1" and rows["a1"]["expires_in"] == pytest.approx(0.75)
    assert rows["a0"]["mode"] == "agent"
    for c in sup.control_messages(0.3):
        roundtrip("control", c)


def test_allowance_paces_oracle_starts_but_only_the_whole_budget_ends_a_segment():
    sup = Supervisor(SupervisorConfig(budget=100, total_steps=1000, window=1.0))
    sup.on_state(state(env_steps=10), 0.0)  # allowance(10) ~ 2
    e = sup.takeover(req(station=ORACLE, kind="oracle"), 0.0)[0]["epoch"]
    for i in range(1, 6):  # 5 steps: past the allowance (~3), the segment goes on
        sup.on_state(state(seq=i, env_steps=10 + i, mode="human", epoch=e, station=ORACLE), 0.01 * i)
    assert sup.used == 5 and sup.allowance() < 5
    assert sup.expire(0.1) == [] and sup.lease("a0").kind == "oracle"
    sup.release({"actor": "a0", "station": ORACLE, "epoch": e, "sent": 0.0}, 0.1)
    r = sup.takeover(req(station=ORACLE, kind="oracle"), 0.2)[0]  # the next waits for the curve
    assert not r["granted"] and r["reason"] == "intervention budget spent"


def test_human_steps_counter_of_the_actor_is_preferred_over_env_steps():
    sup = Supervisor()
    e = sup.takeover(req(station="st1"), 0.0)[0]["epoch"]
    s0 = state(env_steps=100)
    s0["info"] = {"human_steps": 7}
    sup.on_state(s0, 0.0)
    # two env steps since the last state, one of them the agent's before the grant: counts 1
    s1 = state(seq=1, env_steps=102, mode="human", epoch=e, station="st1")
    s1["info"] = {"human_steps": 8}
    sup.on_state(s1, 0.1)
    assert sup.lease("a0").steps == 1 and sup.used == 1 and sup.total_env_steps == 102


# ---------------------------------------------------------------------- durable state

def human_state(actor, seq, env_steps, human_steps, epoch, station, mode="human"):
    s = state(actor, seq, env_steps=env_steps, mode=mode, epoch=epoch, station=station)
    s["info"] = {"human_steps": human_steps}
    return s


def snapshots(run_dir):
    return [json.loads(x) for x in (run_dir / "supervisor-state.jsonl").read_text().splitlines()]


def log_lines(run_dir):
    return [json.loads(x) for x in (run_dir / "interventions.jsonl").read_text().splitlines()]


def spend(sup, actor, station, epoch, start_env, start_human, n, t0=0.0):
    """`n` human steps of `actor` under (station, epoch), one state each, 0.01 s apart."""
    for i in range(1, n + 1):
        sup.on_state(human_state(actor, i, start_env + i, start_human + i, epoch, station), t0 + 0.01 * i)


def cfg(tmp_path, **kw):
    return SupervisorConfig(**{"budget": 100, "total_steps": 10_000, "window": 0.5, "ttl": 5.0,
                               "run_dir": str(tmp_path), **kw})


def test_epoch_is_on_disk_before_the_grant_returns(tmp_path):
    sup = Supervisor(cfg(tmp_path))
    sup.on_state(human_state("a0", 0, 2_500, 0, 0, NO_STATION, "agent"), 0.0)
    reply, controls = sup.takeover(req("a0", ORACLE, "oracle"), now=0.0)
    last = snapshots(tmp_path)[-1]  # read before anything is published
    assert last["actors"]["a0"]["epoch"] == reply["epoch"] == controls[-1]["epoch"]
    assert last["actors"]["a0"]["lease"] == {"station": ORACLE, "kind": "oracle", "epoch": reply["epoch"], "steps": 0}
    assert [e["event"] for e in log_lines(tmp_path)] == ["start"]
    assert [e["event"] for e in sup.pop_events()] == ["start"]  # published only once durable


def test_restart_restores_budget_epochs_and_log_and_ends_the_leases_held(tmp_path):
    sup = Supervisor(cfg(tmp_path, actors=("a0", "a1")))
    sup.on_state(human_state("a0", 0, 2_000, 0, 0, NO_STATION, "agent"), 0.0)
    sup.on_state(human_state("a1", 0, 2_000, 0, 0, NO_STATION, "agent"), 0.0)
    r0 = sup.takeover(req("a0", ORACLE, "oracle"), 0.0)[0]
    assert r0["granted"]
    e0 = r0["epoch"]
    e1 = sup.takeover(req("a1", "surgeon"), 0.0)[0]["epoch"]
    spend(sup, "a0", ORACLE, e0, 2_000, 0, 30)
    spend(sup, "a1", "surgeon", e1, 2_000, 0, 4)
    sup.checkpoint(10.0)  # a counting checkpoint (more than 0.5 s after the last save)
    granted = {"a0": sup.epoch("a0"), "a1": sup.epoch("a1")}
    # no close(): the process dies here (the files are all that is left)
    again = Supervisor(cfg(tmp_path, actors=("a0", "a1")))
    assert again.used == 34 and again.used_by_kind == {"oracle": 30, "human": 4, "demo": 0}
    assert again.total_env_steps == 2 * 2_000 + 34
    assert all(again.epoch(a) > granted[a] for a in granted)  # above anything granted before
    assert again.lease("a0") is None and again.lease("a1") is None
    assert {c["actor"]: (c["mode"], c["epoch"]) for c in again.control_messages(0.0)} == {
        a: ("agent", again.epoch(a)) for a in granted}
    restart_events = again.pop_events()  # the shell publishes them
    assert sorted((e["actor"], e["event"], e["steps"]) for e in restart_events) == [
        ("a0", "expired", 30), ("a1", "expired", 4)]
    lines = log_lines(tmp_path)
    assert [(e["actor"], e["event"], e["epoch"]) for e in lines] == [
        ("a0", "start", e0), ("a1", "start", e1), ("a0", "expired", e0), ("a1", "expired", e1)]
    for m in lines:
        roundtrip("intervention", m)
    assert again.restored["ended_leases"] and again.restored["from_snapshot"]
    # the log goes on after the restart; epochs keep rising
    e2 = again.takeover(req("a0", ORACLE, "oracle"), 1.0)[0]["epoch"]
    assert e2 > granted["a0"]
    assert [e["event"] for e in log_lines(tmp_path)][-1] == "start" and len(log_lines(tmp_path)) == 5
    # a third start on the same directory: still no event duplicated or lost
    third = Supervisor(cfg(tmp_path, actors=("a0", "a1")))
    assert [e["event"] for e in log_lines(tmp_path)] == ["start", "start", "expired", "expired", "start", "expired"]
    assert third.epoch("a0") > e2 and third.used == 34


def test_steps_taken_after_the_last_checkpoint_are_counted_from_the_actor_after_restart(tmp_path):
    sup = Supervisor(cfg(tmp_path))
    sup.on_state(human_state("a0", 0, 2_500, 0, 0, NO_STATION, "agent"), 0.0)
    e = sup.takeover(req("a0", ORACLE, "oracle"), 0.0)[0]["epoch"]
    spend(sup, "a0", ORACLE, e, 2_500, 0, 10)  # 0.01 .. 0.10 s: under 0.5 s, no counting checkpoint
    assert sup.used == 10 and snapshots(tmp_path)[-1]["used"] == 0
    again = Supervisor(cfg(tmp_path))  # killed: the 10 steps were not on disk
    assert again.used == 0
    # the actor heard of the restart (agent, new epoch) after 12 human steps in all: all 12 count
    new_epoch = again.epoch("a0")
    again.on_state(human_state("a0", 11, 2_512, 12, new_epoch, NO_STATION, "agent"), 1.0)
    assert again.used == 12 and again.used_by_kind["oracle"] == 12
    assert again.total_env_steps == 2_512  # not counted twice


def test_counting_checkpoints_at_most_every_half_second(tmp_path):
    sup = Supervisor(cfg(tmp_path, budget=10_000))
    sup.on_state(human_state("a0", 0, 2_500, 0, 0, NO_STATION, "agent"), 0.0)
    e = sup.takeover(req("a0", "surgeon"), 0.0)[0]["epoch"]
    before = sup.saves
    spend(sup, "a0", "surgeon", e, 2_500, 0, 300)  # 3 s of states, 100 a second
    assert 5 <= sup.saves - before <= 7
    used = [s["used"] for s in snapshots(tmp_path)]
    assert used == sorted(used) and used[-1] >= 250


def test_events_lost_between_snapshot_and_log_are_recovered_once(tmp_path):
    sup = Supervisor(cfg(tmp_path))
    sup.on_state(human_state("a0", 0, 2_500, 0, 0, NO_STATION, "agent"), 0.0)
    e = sup.takeover(req("a0", "st1"), 0.0)[0]["epoch"]
    sup.release({"actor": "a0", "station": "st1", "epoch": e, "sent": 0.0}, 0.1)
    log_path = tmp_path / "interventions.jsonl"
    log_path.write_text(log_path.read_text().splitlines(keepends=True)[0])  # killed before `released` reached the log
    again = Supervisor(cfg(tmp_path))
    assert [(x["event"], x["epoch"]) for x in log_lines(tmp_path)] == [("start", e), ("released", e)]
    assert again.restored["recovered_events"] == 1 and again.lease("a0") is None
    assert again.epoch("a0") > e + 1


def test_torn_last_lines_are_cut_and_the_previous_snapshot_restored(tmp_path):
    sup = Supervisor(cfg(tmp_path))
    sup.on_state(human_state("a0", 0, 2_500, 0, 0, NO_STATION, "agent"), 0.0)
    e = sup.takeover(req("a0", "st1"), 0.0)[0]["epoch"]
    with open(tmp_path / "supervisor-state.jsonl", "a") as f:
        f.write('{"format": 1, "used": 99')  # a write cut short by the kill
    with open(tmp_path / "interventions.jsonl", "a") as f:
        f.write('{"actor": "a0", "ev')
    again = Supervisor(cfg(tmp_path))
    assert again.restored["torn_bytes"] > 0 and again.used == 0
    assert [x["event"] for x in log_lines(tmp_path)] == ["start", "expired"]
    assert again.epoch("a0") > e


def test_a_log_without_snapshots_still_restores_used_steps_and_epochs(tmp_path):
    # a run directory of a supervisor from before the snapshots: only interventions.jsonl
    events = [
        {"actor": "a0", "station": ORACLE, "kind": "oracle", "event": "start", "epoch": 3, "sent": 0.0, "steps": 0},
        {"actor": "a0", "station": ORACLE, "kind": "oracle", "event": "released", "epoch": 3, "sent": 0.0, "steps": 40},
        {"actor": "a1", "station": "st", "kind": "human", "event": "start", "epoch": 7, "sent": 0.0, "steps": 0},
    ]
    (tmp_path / "interventions.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    sup = Supervisor(cfg(tmp_path))
    assert sup.used == 40 and sup.used_by_kind["oracle"] == 40
    assert sup.epoch("a0") > 4 and sup.epoch("a1") > 7 and sup.lease("a1") is None
    assert [e["event"] for e in log_lines(tmp_path)] == ["start", "released", "start", "expired"]


def test_no_oracle_start_after_the_window_and_a_running_oracle_lease_ends_at_its_close():
    sup = Supervisor(SupervisorConfig(budget=1_000, total_steps=1_000, window=0.5))
    sup.on_state(state(env_steps=400), 0.0)
    e = sup.takeover(req(station=ORACLE, kind="oracle"), 0.0)[0]["epoch"]
    for i in range(1, 100):
        sup.on_state(state(seq=i, env_steps=400 + i, mode="human", epoch=e, station=ORACLE), 0.001 * i)
    assert sup.expire(0.2) == [] and sup.lease("a0") is not None  # step 499: still inside
    sup.on_state(state(seq=100, env_steps=500, mode="human", epoch=e, station=ORACLE), 0.2)
    controls = sup.expire(0.2)
    assert [(c["mode"], c["epoch"]) for c in controls] == [("agent", e + 1)]
    assert [ev["event"] for ev in sup.pop_events()] == ["start", "end"]
    r = sup.takeover(req(station=ORACLE, kind="oracle"), 0.3)[0]
    assert not r["granted"] and r["reason"] == "intervention window closed"
    assert sup.used == 100 < 1_000


def test_state_file_is_compacted_to_its_last_snapshot_and_still_restores(tmp_path):
    from services.supervisor.core import Journal

    j = Journal(str(tmp_path), compact_after=3)
    for used in range(1, 8):
        j.write({"format": 1, "used": used, "events": 0, "actors": {}}, [])
    rows = snapshots(tmp_path)
    assert len(rows) <= 3 and rows[-1]["used"] == 7
    j.close()
    assert Journal(str(tmp_path)).snapshot["used"] == 7
