"""The simulated human's intervention schedule: budget, window, decreasing frequency, triggers."""
import numpy as np
import pytest

from common.envs.active_track import ActiveTrackEnv
from common.interventions import ActiveTrackTrigger, GauzeRetrieveTrigger, InterventionSchedule, SimulatedHuman
from common.operators import make_operator


def test_allowance_spends_budget_in_first_half_with_decreasing_rate():
    s = InterventionSchedule(budget=500, total_steps=10_000)
    assert s.allowance(0) == 0
    assert s.allowance(5_000) == pytest.approx(500)
    assert s.allowance(9_000) == pytest.approx(500)
    per_quarter = np.diff([s.allowance(t) for t in (0, 1250, 2500, 3750, 5000)])
    assert np.all(np.diff(per_quarter) < 0)  # each quarter of the window gets less than the last
    with pytest.raises(ValueError):
        InterventionSchedule(budget=-1, total_steps=10)


def run_with_human(env, human, steps, agent_action):
    obs, _ = env.reset(seed=0)
    human.begin_episode()
    flags = []
    for t in range(steps):
        a = human.action(t, obs)
        flags.append(a is not None)
        obs, _, terminated, truncated, _ = env.step(a if a is not None else agent_action())
        if terminated or truncated:
            obs, _ = env.reset(seed=t)
            human.begin_episode()
    return np.array(flags)


def test_active_track_human_respects_budget_and_window_and_helps():
    env = ActiveTrackEnv()
    schedule = InterventionSchedule(budget=300, total_steps=4_000)
    human = SimulatedHuman(make_operator("active_track"), schedule, ActiveTrackTrigger())
    rng = np.random.default_rng(0)
    flags = run_with_human(env, human, 4_000, lambda: rng.uniform(-1, 1, 3).astype(np.float32))
    assert flags.sum() == human.used <= 300
    assert human.used >= 250  # random actions need plenty of help
    assert not flags[2_000:].any()  # nothing in the second half
    assert flags[:1000].sum() > flags[1000:2000].sum()  # decreasing frequency
    assert human.segments > 5


def test_trigger_fires_near_image_edge_and_resolves_at_centre():
    trig = ActiveTrackTrigger(edge=0.65, recentred=0.15)
    obs = np.zeros(10, np.float32)
    obs[6] = 1
    obs[7:9] = (0.7, 0.0)
    assert trig.needs_help(obs, 0)
    obs[7:9] = (0.1, 0.05)
    assert not trig.needs_help(obs, 0) and trig.resolved(obs, 3)
    obs[6] = 0  # out of view
    assert trig.needs_help(obs, 0)


def test_demonstration_episodes_come_first_and_are_not_budgeted():
    env = ActiveTrackEnv(episode_steps=100)
    schedule = InterventionSchedule(budget=0, total_steps=1_000, demo_steps=150)
    human = SimulatedHuman(make_operator("active_track"), schedule, GauzeRetrieveTrigger())
    flags = run_with_human(env, human, 400, lambda: np.zeros(3, np.float32))
    assert human.demo_used == 200  # whole episodes: two of 100 steps cover the 150 asked for
    assert flags[:200].all() and not flags[200:].any() and human.used == 0


def test_state_dict_roundtrip():
    schedule = InterventionSchedule(budget=10, total_steps=100)
    h = SimulatedHuman(make_operator("active_track"), schedule, ActiveTrackTrigger())
    h.used, h.demo_used, h.segments = 7, 3, 2
    g = SimulatedHuman(make_operator("active_track"), schedule, ActiveTrackTrigger())
    g.load_state_dict(h.state_dict())
    assert (g.used, g.demo_used, g.segments) == (7, 3, 2)
