"""The simulated human's intervention schedule: budget, window, decreasing frequency, triggers."""
import numpy as np
import pytest

from common.envs.active_track import ActiveTrackEnv
from common.interventions import ActiveTrackTrigger, GauzeRetrieveTrigger, InterventionSchedule, SimulatedHuman
from common.tasks import task_spec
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


class AlwaysNeedsHelp:
    """A trigger that asks for help on every step and never calls the situation resolved."""

    def needs_help(self, obs, episode_step):
        return True

    def resolved(self, obs, segment_steps):
        return False


def test_no_intervention_after_the_window_and_a_running_segment_stops_at_its_end():
    # a budget far larger than the window: the human would go on forever if the window did not stop it
    schedule = InterventionSchedule(budget=100_000, total_steps=4_000)
    human = SimulatedHuman(make_operator("active_track"), schedule, AlwaysNeedsHelp())
    flags = run_with_human(ActiveTrackEnv(), human, 4_000, lambda: np.zeros(3, np.float32))
    assert not flags[0]  # allowance(0) = 0: nothing may start before the first step
    assert flags[1:2_000].all()  # a segment under way (one per episode) when the window closes ...
    assert not flags[2_000:].any()  # ... ends at step 2,000, and none starts after
    assert human.used == 1_999
    assert not schedule.may_start(2_000, 0) and not schedule.may_continue(2_000, 0)
    assert schedule.may_continue(1_999, 0)


def test_unspent_budget_does_not_intervene_after_the_first_half_on_active_track():
    # the bug of results/active-track/full: a budget not used up kept intervening after the first half
    schedule = InterventionSchedule(budget=3_000, total_steps=4_000)
    human = SimulatedHuman(make_operator("active_track"), schedule, ActiveTrackTrigger())
    rng = np.random.default_rng(1)
    flags = run_with_human(ActiveTrackEnv(), human, 4_000, lambda: rng.uniform(-1, 1, 3).astype(np.float32))
    assert 0 < human.used < 3_000  # budget left over at the window's end
    assert np.flatnonzero(flags).max() < 2_000


def test_allowance_rate_falls_linearly_to_zero_at_the_window_end():
    s = InterventionSchedule(budget=500, total_steps=10_000)
    t = np.arange(0, 5_001, 500)
    rate = np.diff([s.allowance(x) for x in t])  # allowance gained per 500 steps
    assert np.all(np.diff(rate) < 0)
    assert np.allclose(np.diff(rate), np.diff(rate)[0])  # linear: constant decrease
    assert rate[0] == pytest.approx(2 * 500 * 500 / 5_000 - 500 * (500 / 5_000) ** 2)
    assert s.allowance(5_000) - s.allowance(4_999) < 1e-3  # rate ~0 at the end


def test_starts_follow_the_curve_and_get_rarer_across_the_window():
    # a segment of one step at a time: every start is paced by the allowance curve
    schedule = InterventionSchedule(budget=400, total_steps=8_000)

    class OneStep(AlwaysNeedsHelp):
        def resolved(self, obs, segment_steps):
            return segment_steps >= 1

    human = SimulatedHuman(make_operator("active_track"), schedule, OneStep())
    flags = run_with_human(ActiveTrackEnv(), human, 8_000, lambda: np.zeros(3, np.float32))
    steps = np.flatnonzero(flags)
    assert human.used == flags.sum()
    assert 395 <= human.used <= 400  # spent nearly all, never more
    assert steps.max() < 4_000
    per_quarter = np.histogram(steps, bins=[0, 1_000, 2_000, 3_000, 4_000])[0]
    assert np.all(np.diff(per_quarter) < 0), per_quarter  # 175, 125, 75, 25 by the curve
    for k, t in enumerate(steps):  # when the k-th human step started, k steps had been spent < allowance
        assert k < schedule.allowance(t)


@pytest.mark.parametrize("budget", [0, 1, 7, 50, 333])
def test_never_over_budget_even_with_long_segments(budget):
    schedule = InterventionSchedule(budget=budget, total_steps=3_000)
    human = SimulatedHuman(make_operator("active_track"), schedule, AlwaysNeedsHelp())
    flags = run_with_human(ActiveTrackEnv(), human, 3_000, lambda: np.zeros(3, np.float32))
    assert flags.sum() == human.used == budget  # an endless segment stops exactly at the budget


def test_plain_sac_gets_no_interventions_and_no_demonstration():
    from common.train import Run, TrainConfig

    for task in ("active_track", "gauze_retrieve"):
        assert task_spec(task).budget_for("sac", 500) == 0 and task_spec(task).demo_steps_for("sac", 200) == 0
        assert all(task_spec(task).budget_for(m, 700) == 700 for m in ("hi_sac", "ia_sac", "gail_sac"))
        cfg = TrainConfig(task=task, method="sac", budget=500, demo_steps=200, run_dir="unused").resolved()
        assert (cfg.budget, cfg.demo_steps) == (0, 0)
    assert TrainConfig(task="gauze_retrieve", method="gail_sac", budget=1_500).resolved().budget == 1_500
    run = Run(TrainConfig(method="sac", budget=500, steps=50, run_dir="unused"))
    assert run.human is None
    for _ in range(50):
        if run.obs is None or run.env_step():
            run.begin_episode()
    assert run.learner.metrics()["replay/human"] == 0
