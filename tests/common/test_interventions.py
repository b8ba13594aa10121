"""The intervention schedule (budget, window, decreasing frequency) and the task triggers.

How the supervisor's oracle spends it in a run is tested on the serial topology in
tests/proctor/test_protocol.py."""
import numpy as np
import pytest

from common.interventions import ActiveTrackTrigger, InterventionSchedule


def test_allowance_spends_budget_in_first_half_with_decreasing_rate():
    s = InterventionSchedule(budget=500, total_steps=10_000)
    assert s.allowance(0) == 0
    assert s.allowance(5_000) == pytest.approx(500)
    assert s.allowance(9_000) == pytest.approx(500)
    per_quarter = np.diff([s.allowance(t) for t in (0, 1250, 2500, 3750, 5000)])
    assert np.all(np.diff(per_quarter) < 0)  # each quarter of the window gets less than the last
    with pytest.raises(ValueError):
        InterventionSchedule(budget=-1, total_steps=10)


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


def test_allowance_rate_falls_linearly_to_zero_at_the_window_end():
    s = InterventionSchedule(budget=500, total_steps=10_000)
    t = np.arange(0, 5_001, 500)
    rate = np.diff([s.allowance(x) for x in t])  # allowance gained per 500 steps
    assert np.all(np.diff(rate) < 0)
    assert np.allclose(np.diff(rate), np.diff(rate)[0])  # linear: constant decrease
    assert rate[0] == pytest.approx(2 * 500 * 500 / 5_000 - 500 * (500 / 5_000) ** 2)
    assert s.allowance(5_000) - s.allowance(4_999) < 1e-3  # rate ~0 at the end



def test_window_bounds_starts_and_continuations():
    schedule = InterventionSchedule(budget=100_000, total_steps=4_000)
    assert not schedule.may_start(0, 0)  # allowance(0) = 0: nothing before the first step
    assert schedule.may_start(1, 0) and schedule.may_continue(1_999, 0)
    assert not schedule.may_start(2_000, 0) and not schedule.may_continue(2_000, 0)
    small = InterventionSchedule(budget=5, total_steps=4_000)
    assert small.may_continue(100, 4) and not small.may_continue(100, 5)  # never over budget
