"""ActorCore with explicit times: control acceptance, command rejections, hold, flags, batching, weights,
pacing while a person is involved, frames only for an audience."""
import numpy as np
import pytest

from common.protocol import decode, encode
from services.actor.core import NO_STATION, ActorConfig, ActorCore
from services.supervisor.core import ORACLE

pytestmark = pytest.mark.timeout(60)

ACTOR = "a1"


def make_core(**kw) -> ActorCore:
    """A core; without pacing unless `control_period` is given (the control tests tick at will)."""
    kw = {"actor_id": ACTOR, "task": "active_track", "seed": 3, "deadline": 0.1, "control_period": 0.0, **kw}
    return ActorCore(ActorConfig(**kw), wall_clock=lambda: 1000.0)


def control(mode="human", epoch=1, station="s1", actor=ACTOR):
    return {"actor": actor, "mode": mode, "station": station, "epoch": epoch, "sent": 0.0}


def cmd(seq, epoch=1, station="s1", action=(0.1, -0.2, 0.3), actor=ACTOR):
    return {"actor": actor, "station": station, "epoch": epoch, "seq": seq, "sent": 0.0,
            "action": np.asarray(action, dtype=np.float32)}


def transitions(core, now=100.0):
    """All transitions so far as one dict of concatenated arrays."""
    msgs = core.drain(now, force=True)
    return {k: np.concatenate([m[k] for m in msgs]) for k in ("human", "policy_version", "action", "reward")}


def test_starts_in_agent_mode_and_steps():
    core = make_core()
    assert (core.mode, core.epoch, core.station) == ("agent", 0, NO_STATION)
    assert all(core.tick(0.001 * i) for i in range(10))
    assert core.env_steps == 10
    t = transitions(core)
    assert not t["human"].any() and (t["policy_version"] == -1).all()
    assert np.all(np.abs(t["action"]) <= 1.0)


def test_human_command_drives_exactly_one_step():
    core = make_core()
    assert core.on_control(control(), now=0.0)
    assert core.mode == "human"
    assert not core.tick(0.01)  # no command yet: wait (no step, not yet hold)
    assert core.on_cmd(cmd(0), now=0.02)
    assert core.tick(0.03) and core.env_steps == 1
    assert not core.tick(0.04)  # the command is consumed once, never repeated
    assert core.env_steps == 1 and core.mode == "human"
    assert core.on_cmd(cmd(1, action=(5.0, -5.0, 0.0)), now=0.05)
    assert core.tick(0.06)
    t = transitions(core)
    assert t["human"].tolist() == [True, True]
    np.testing.assert_allclose(t["action"][0], [0.1, -0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(t["action"][1], [1.0, -1.0, 0.0])  # clipped to the action space
    assert core.human_steps == 2


def test_latest_command_wins_between_ticks():
    core = make_core()
    core.on_control(control(), 0.0)
    assert core.on_cmd(cmd(0, action=(0.1, 0.1, 0.1)), 0.01)
    assert core.on_cmd(cmd(1, action=(0.5, 0.5, 0.5)), 0.02)
    assert core.tick(0.03) and not core.tick(0.04)
    np.testing.assert_allclose(transitions(core)["action"][0], [0.5, 0.5, 0.5])
    assert core.stats["cmds_superseded"] == 1


@pytest.mark.parametrize("bad, reason", [
    (dict(epoch=0), "stale_epoch"),
    (dict(epoch=2), "future_epoch"),
    (dict(station="s2"), "wrong_station"),
    (dict(action=(np.nan, 0.0, 0.0)), "bad_action"),
    (dict(action=(0.0, np.inf, 0.0)), "bad_action"),
    (dict(action=(0.0, 0.0)), "bad_action"),
    (dict(action=((0.0, 0.0, 0.0),)), "bad_action"),
    (dict(actor="other"), "wrong_actor"),
])
def test_bad_commands_are_rejected_and_counted(bad, reason):
    core = make_core()
    core.on_control(control(epoch=1), 0.0)
    assert not core.on_cmd(cmd(0, **bad), 0.01)
    assert core.rejects.snapshot() == {reason: 1}
    assert not core.tick(0.02) and core.env_steps == 0  # nothing was executed
    assert core.on_cmd(cmd(0), 0.03)  # a good one still goes through
    assert core.tick(0.04)


def test_old_seq_rejected():
    core = make_core()
    core.on_control(control(), 0.0)
    assert core.on_cmd(cmd(5), 0.01) and core.tick(0.01)
    assert not core.on_cmd(cmd(5), 0.02)
    assert not core.on_cmd(cmd(4), 0.03)
    assert core.rejects.snapshot() == {"old_seq": 2}
    assert core.on_cmd(cmd(6), 0.04)


def test_commands_rejected_outside_human_mode():
    core = make_core()
    assert not core.on_cmd(cmd(0, epoch=0), 0.0)
    assert core.rejects.snapshot() == {"not_human_mode": 1}
    assert core.on_control(control(mode="hold", epoch=1), 0.1)
    assert not core.on_cmd(cmd(0, epoch=1), 0.2)
    assert not core.tick(0.3)
    assert core.rejects.snapshot() == {"not_human_mode": 2}


def test_stale_control_rejected_and_republish_is_harmless():
    core = make_core()
    assert core.on_control(control(epoch=3), 0.0)
    assert not core.on_control(control(mode="agent", epoch=2, station=NO_STATION), 0.01)
    assert core.rejects.snapshot() == {"stale_control": 1}
    assert core.on_control(control(epoch=3), 0.02)  # republish: accepted, no change
    assert not core.on_control(control(epoch=3, station="s9"), 0.03)
    assert core.rejects.snapshot() == {"stale_control": 1, "conflicting_control": 1}
    assert (core.mode, core.station, core.epoch) == ("human", "s1", 3)
    assert not core.on_control(control(actor="other", epoch=9), 0.04)


def test_hold_within_deadline_after_grant():
    core = make_core(deadline=0.1)
    core.on_control(control(), 10.0)
    assert not core.tick(10.09) and core.mode == "human"
    assert not core.tick(10.11) and core.mode == "hold"
    assert core.state_message(10.12)["mode"] == "hold"
    assert core.env_steps == 0 and core.stats["holds"] == 1


def test_hold_after_last_command_and_stale_pending_command_dropped():
    core = make_core(deadline=0.1)
    core.on_control(control(), 0.0)
    core.on_cmd(cmd(0), 0.05)
    assert core.tick(0.06)
    core.on_cmd(cmd(1), 0.10)
    # the pending command is older than the deadline when the actor gets to it: not executed
    assert not core.tick(0.25)
    assert core.mode == "hold" and core.env_steps == 1


def test_watchdog_fires_in_state_message_without_ticks():
    core = make_core(deadline=0.1)
    core.on_control(control(), 0.0)
    assert core.state_message(0.05)["mode"] == "human"
    assert core.state_message(0.2)["mode"] == "hold"


def test_no_resume_from_hold_without_fresh_grant():
    core = make_core(deadline=0.1)
    core.on_control(control(epoch=1), 0.0)
    assert not core.tick(0.2) and core.mode == "hold"
    # late commands of the same epoch are refused, even with a new seq
    assert not core.on_cmd(cmd(0), 0.21)
    assert core.rejects.snapshot() == {"not_human_mode": 1}
    # the supervisor's periodic republish of the same grant does not release the hold
    assert core.on_control(control(epoch=1), 0.5)
    assert not core.tick(0.51) and core.mode == "hold"
    # a fresh grant (higher epoch) does; it starts without a command
    assert core.on_control(control(epoch=2), 0.6)
    assert core.mode == "human" and core.pending_action is None
    assert not core.tick(0.61)
    assert core.on_cmd(cmd(0, epoch=2), 0.62) and core.tick(0.63)
    # back to the agent on release (a fresh grant of mode agent)
    assert core.on_control(control(mode="agent", epoch=3, station=NO_STATION), 0.7)
    assert core.tick(0.71) and core.tick(0.72)
    assert transitions(core)["human"].tolist() == [True, False, False]


def test_new_epoch_drops_pending_command_of_the_old_one():
    core = make_core()
    core.on_control(control(epoch=1), 0.0)
    core.on_cmd(cmd(0), 0.01)
    core.on_control(control(epoch=2, station="s2"), 0.02)
    assert not core.tick(0.03) and core.env_steps == 0
    assert not core.on_cmd(cmd(1, epoch=1), 0.04)  # the old station's command is stale now
    assert core.rejects.snapshot() == {"stale_epoch": 1}
    assert core.on_cmd(cmd(0, epoch=2, station="s2"), 0.05)  # seq restarts per epoch


def test_supervisor_hold_at_same_epoch_is_accepted():
    core = make_core()
    core.on_control(control(epoch=1), 0.0)
    assert core.on_control(control(mode="hold", epoch=1), 0.01)
    assert core.mode == "hold" and not core.on_cmd(cmd(0), 0.02)


def test_human_flags_mixed_with_agent_steps():
    core = make_core(deadline=1.0)
    core.tick(0.0)
    core.on_control(control(epoch=1), 0.1)
    for k in range(3):
        core.on_cmd(cmd(k), 0.2 + k * 0.01)
        core.tick(0.2 + k * 0.01)
    core.on_control(control(mode="agent", epoch=2, station=NO_STATION), 0.5)
    core.tick(0.6)
    assert transitions(core)["human"].tolist() == [False, True, True, True, False]


def test_batches_numbered_from_zero_full_and_by_latency():
    core = make_core(batch_size=4, max_batch_latency=0.05)
    for i in range(10):
        core.tick(0.001 * i)
    msgs = core.drain(0.01)
    assert [m["seq"] for m in msgs] == [0, 1] and [len(m["reward"]) for m in msgs] == [4, 4]
    assert core.drain(0.02) == []  # 2 waiting, not old enough
    late = core.drain(0.0081 + 0.05)
    assert [m["seq"] for m in late] == [2] and len(late[0]["reward"]) == 2
    core.tick(0.1)
    forced = core.drain(0.1, force=True)
    assert [m["seq"] for m in forced] == [3]
    for m in msgs + late + forced:
        d = decode("transitions", encode("transitions", m))  # valid on the wire
        assert d["obs"].shape == (len(d["reward"]), core.obs_dim)


def test_transition_rows_are_consistent_across_episode_reset():
    core = make_core(episode_steps=5, batch_size=100)
    for i in range(12):
        core.tick(0.001 * i)
    (m,) = core.drain(1.0, force=True)
    assert m["truncated"].tolist() == [False] * 4 + [True] + [False] * 4 + [True] + [False] * 2
    # within an episode next_obs of a step is the obs of the next; across a reset it is not
    np.testing.assert_array_equal(m["next_obs"][0], m["obs"][1])
    assert not np.array_equal(m["next_obs"][4], m["obs"][5])
    assert core.episode == 2 and core.step == 2


def test_max_env_steps():
    core = make_core(max_env_steps=3)
    assert [core.tick(i) for i in range(5)] == [True, True, True, False, False]
    assert core.finished


def _weights_msg(core, version, hidden=(8, 8), obs_dim=None, act_dim=None, tensors=None):
    from common.learner import Policy

    p = Policy(core.obs_dim, core.act_dim, hidden, seed=version)
    tensors = tensors or {k: v.numpy().copy() for k, v in p.actor.state_dict().items()}
    return {"version": version, "learner_steps": 10 * version, "env_steps": 0, "sent": 0.0, "method": "sac",
            "obs_dim": obs_dim or core.obs_dim, "act_dim": act_dim or core.act_dim, "hidden": list(hidden),
            "tensors": tensors}


def test_weights_versions():
    core = make_core()
    core.tick(0.0)
    assert core.on_weights(_weights_msg(core, 3))
    assert core.policy_version == 3
    core.tick(0.01)
    assert not core.on_weights(_weights_msg(core, 3))  # same version: ignored
    assert not core.on_weights(_weights_msg(core, 2))  # older: ignored
    assert core.stats["weights_ignored"] == 2 and core.policy_version == 3
    assert core.on_weights(_weights_msg(core, 5, hidden=(16,)))  # new architecture is fine
    core.tick(0.02)
    assert transitions(core)["policy_version"].tolist() == [-1, 3, 5]
    assert core.rejects.total == 0


def test_weights_of_a_fresh_learner_are_loaded_despite_lower_versions():
    """A learner started afresh (no checkpoint) numbers its weights from 1 again: a new `run`."""
    core = make_core()
    assert core.on_weights({**_weights_msg(core, 500), "run": "first"})
    assert not core.on_weights({**_weights_msg(core, 400), "run": "first"})  # same learner, older: ignored
    assert core.on_weights({**_weights_msg(core, 3), "run": "second"})  # a fresh learner: loaded
    assert core.policy_version == 3 and core.stats["learner_runs"] == 1
    assert not core.on_weights({**_weights_msg(core, 2), "run": "second"})


def test_weights_with_wrong_dims_or_tensors_rejected():
    core = make_core()
    assert not core.on_weights(_weights_msg(core, 1, obs_dim=core.obs_dim + 1))
    assert not core.on_weights(_weights_msg(core, 2, act_dim=1))
    good = _weights_msg(core, 3)
    name = sorted(good["tensors"])[0]
    bad_shape = dict(good["tensors"], **{name: np.zeros((3, 3), np.float32)})
    assert not core.on_weights(_weights_msg(core, 3, tensors=bad_shape))
    missing = {k: v for k, v in good["tensors"].items() if k != name}
    assert not core.on_weights(_weights_msg(core, 4, tensors=missing))
    assert core.rejects.snapshot() == {"weights_dims": 2, "bad_weights": 2}
    assert core.policy_version == -1 and core.policy is None
    assert core.tick(0.0)  # still acting (random)


def test_policy_from_start_when_not_random():
    core = make_core(random_until_weights=False)
    assert core.policy is not None and core.tick(0.0)


def test_state_message_fields_are_valid_on_the_wire():
    core = make_core()
    core.on_cmd(cmd(0, epoch=0), 0.0)  # one rejection to report
    core.tick(0.0)
    s = decode("state", encode("state", core.state_message(0.0)))
    assert s["task"] == "active_track" and s["mode"] == "agent" and s["station"] == NO_STATION
    assert s["env_steps"] == 1 and s["step"] == 1 and s["episode"] == 0 and s["policy_version"] == -1
    assert set(s["info"]) >= {"image_position", "in_view", "camera_lost", "rejects"}
    assert s["info"]["rejects"] == {"not_human_mode": 1}
    np.testing.assert_array_equal(s["obs"], core.obs)


def test_gauze_state_info_and_frames():
    core = make_core(task="gauze_retrieve", publish_frames=True, frame_every=2, frame_rate_hz=1000)
    assert not core.frame_due(0.0)  # nobody looks
    core.set_frame_audience(True)
    assert core.frame_due(0.0)
    f = decode("frame", encode("frame", core.frame_message(0.0)))
    assert f["image"].shape == (128, 128, 3) and f["image"].dtype == np.uint8
    core.tick(0.0)
    assert not core.frame_due(0.005)
    core.tick(0.01)
    assert core.frame_due(0.01)
    info = decode("state", encode("state", core.state_message(0.0)))["info"]
    assert set(info) >= {"tool_position", "grasped", "is_success"} and len(info["tool_position"]) == 3
    core.close()


def test_agent_republish_with_any_station_label():
    core = make_core()
    # the supervisor's agent-mode control at epoch 0 may name "none" rather than "-"
    assert core.on_control(control(mode="agent", epoch=0, station="none"), 0.0)
    assert core.rejects.total == 0 and core.mode == "agent" and core.tick(0.01)


def test_replicas_with_one_seed_differ_but_are_reproducible():
    def first_obs(actor_id):
        c = ActorCore(ActorConfig(actor_id=actor_id, seed=7))
        return c.obs.copy(), c.rng.uniform()

    a, b, a2 = first_obs("actor-0"), first_obs("actor-1"), first_obs("actor-0")
    assert not np.array_equal(a[0], b[0]) and a[1] != b[1]
    np.testing.assert_array_equal(a[0], a2[0])
    assert a[1] == a2[1]


# --------------------------------------------------------------------------- pacing


def drive(core, t0, n, lead=0.005, station="s1", timeout=5.0):
    """A station answering each step `lead` s later with a command; the clock runs in 1 ms ticks.
    Returns the step times."""
    times, seq, t, cmd_at = [], 0, t0, t0
    while len(times) < n and t < t0 + timeout:
        if cmd_at is not None and t >= cmd_at:
            core.on_cmd(cmd(seq, station=station), t)
            seq, cmd_at = seq + 1, None
        if core.tick(t):
            times.append(t)
            cmd_at = round(t + lead, 6)
        t = round(t + 0.001, 6)
    return times


def test_a_person_driving_is_paced_at_the_control_period():
    core = make_core(control_period=0.05)
    assert not core.paced and core.step_period == 0.0
    core.on_control(control(station="s1"), 0.0)
    assert core.paced and core.step_period == 0.05
    times = drive(core, 0.0, 20)
    assert len(times) == 20 and core.mode == "human"
    np.testing.assert_allclose(np.diff(times), 0.05, atol=0.0011)
    assert core.stats["holds"] == 0


def test_the_oracle_is_not_paced_unless_a_station_watches():
    core = make_core(control_period=0.05)
    core.on_control(control(station=ORACLE), 0.0)
    assert not core.paced
    times = drive(core, 0.0, 20, station=ORACLE)
    assert len(times) == 20 and times[-1] < 0.2  # a step as soon as each command arrives (5 ms)
    core.on_watch("s9", True)
    assert core.paced
    core.on_watch(ORACLE, True)  # the oracle watching is no person
    core.on_watch("s9", False)
    assert not core.paced and core.watchers == set()


def test_agent_mode_is_paced_while_watched_only():
    core = make_core(control_period=0.05)
    assert all(core.tick(0.001 * i) for i in range(10))  # unwatched: as fast as asked
    core.on_watch("s1", True)
    steps = [t for t in (0.01 + 0.001 * i for i in range(200)) if core.tick(round(t, 6))]
    assert len(steps) == 4 and steps[0] == 0.01  # 0.01 .. 0.21: at 0.05 s from the first
    np.testing.assert_allclose(np.diff(steps), 0.05, atol=0.0011)
    assert decode("state", encode("state", core.state_message(0.3)))["info"]["step_period"] == 0.05
    core.on_watch("s1", False)
    t = steps[-1] + 0.05
    assert core.tick(t) and core.tick(t + 0.001) and core.tick(t + 0.002)


def test_zero_control_period_turns_pacing_off():
    core = make_core(control_period=0.0)
    core.on_watch("s1", True)
    core.on_control(control(station="s1"), 0.0)
    assert not core.paced and len(drive(core, 0.0, 20)) == 20


def test_an_early_command_waits_for_its_slot_and_is_not_late():
    core = make_core(control_period=0.05, deadline=0.06)
    core.on_control(control(), 0.0)
    core.on_cmd(cmd(0), 0.001)
    assert core.tick(0.001)  # next slot 0.051
    core.on_cmd(cmd(1), 0.002)
    assert not core.tick(0.03)  # early: it waits for its slot
    assert core.step_wait(0.03) == pytest.approx(0.021)
    assert core.tick(0.0511) and core.env_steps == 2  # 49 ms after it came: executed, not late
    core.on_cmd(cmd(2), 0.0515)
    # a pending command counts from its slot (0.101), not from its arrival
    assert core.watchdog_remaining(0.1) == pytest.approx(0.061)
    assert core.mode == "human" and core.tick(0.1011) and core.env_steps == 3 and core.stats["holds"] == 0


def test_paced_hold_within_deadline_after_the_last_command():
    core = make_core(control_period=0.05, deadline=0.1)
    core.on_control(control(), 0.0)
    times = drive(core, 0.0, 10)
    last_cmd = times[-1] + 0.005  # the operator's last command, then nothing
    assert core.on_cmd(cmd(10), last_cmd)
    assert not core.tick(last_cmd + 0.044)
    assert core.tick(last_cmd + 0.0451) and core.env_steps == 11  # executed in its slot
    assert core.watchdog_remaining(last_cmd + 0.05) == pytest.approx(0.05)
    assert core.state_message(last_cmd + 0.099)["mode"] == "human"
    assert core.state_message(last_cmd + 0.101)["mode"] == "hold"


def test_deadline_must_exceed_the_step_period():
    with pytest.raises(ValueError, match="deadline"):
        ActorConfig(deadline=0.05, control_period=0.05)
    with pytest.raises(ValueError, match="deadline"):
        ActorConfig(deadline=0.1, control_period=0.0, step_rate_hz=5)
    with pytest.raises(ValueError, match="control_period"):
        ActorConfig(control_period=-1.0)
    ActorConfig(deadline=0.05, control_period=0.0)


# --------------------------------------------------------------------------- frames


def test_frames_only_for_an_audience_at_a_bounded_rate():
    core = make_core(frame_rate_hz=10.0)
    rendered = []
    for i in range(300):  # 3 s of agent steps every 10 ms; a viewer during [1 s, 2 s)
        t = round(0.01 * i, 6)
        core.set_frame_audience(1.0 <= t < 2.0)
        core.tick(t)
        if core.frame_due(t):
            rendered.append(t)
            core.frame_message(t)
    assert core.stats["frames"] == len(rendered) and 9 <= len(rendered) <= 10
    assert rendered[0] == 1.0 and rendered[-1] < 2.0  # none before the viewer came or after it left
    assert np.diff(rendered).min() >= 0.1 - 1e-9  # at most 10 Hz, although the actor steps at 100 Hz


def test_frames_forced_off_never_render():
    core = make_core(publish_frames=False)
    core.set_frame_audience(True)
    core.tick(0.0)
    assert not core.frame_due(1.0) and core.frame_wait(1.0) is None
    assert core.frame_message(1.0) is None and core.stats["frames"] == 0


def test_a_new_viewer_gets_the_current_image_while_the_actor_does_not_step():
    core = make_core(frame_every=1)
    core.on_control(control(mode="hold", epoch=1), 0.0)
    core.set_frame_audience(True)
    assert core.frame_due(0.0)
    core.frame_message(0.0)
    assert not core.frame_due(5.0)  # nothing moved: no new frame
    core.set_frame_audience(False)
    core.set_frame_audience(True)
    assert core.frame_due(5.0)


def test_state_dict_restores_the_next_episode_exactly():
    """A core restored from `state_dict()` at an episode start steps the same transitions as the original."""
    original = make_core(episode_steps=20)
    for i in range(20):  # one whole episode: the next tick starts episode 2
        assert original.tick(0.001 * i)
    original.drain(1.0, force=True)
    assert original.step == 0
    state = original.state_dict()
    restored = make_core(episode_steps=20)
    restored.load_state_dict(state)
    for core in (original, restored):
        for i in range(25):
            assert core.tick(2.0 + 0.001 * i)
    a, b = transitions(original), transitions(restored)
    assert original.env_steps == restored.env_steps == 45
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_state_dict_refuses_waiting_transitions():
    core = make_core()
    core.tick(0.0)
    with pytest.raises(RuntimeError, match="drained"):
        core.state_dict()
