"""The paper's intervention protocol (Section V.C) on the one path, the serial topology: the
supervisor's oracle plays the simulated human. No new intervention after the window (the first half),
interventions rarer across it, never more than the budget, none for plain SAC, and GauzeRetrieve's
initial demonstration first."""
import numpy as np
import pytest

from proctor.serial import SerialConfig, SerialRun


def serial(tmp_path, task="active_track", method="gail_sac", steps=4_000, budget=300, demo_steps=0, seed=0,
           learning_starts=None):
    return SerialRun(SerialConfig(
        task=task, method=method, steps=steps, seed=seed, budget=budget, demo_steps=demo_steps,
        eval_every=steps, eval_episodes=1, eval_episode_steps=None, utd=1.0,
        learning_starts=learning_starts or steps + 1,  # no training: the agent acts at random
        weights_every=1, operator_noise=0.0, operator_delay=0, run_dir=str(tmp_path / "run"),
        learner={"batch_size": 16, "hidden": (16, 16)}))


def human_flags(run, steps):
    flags = []
    for _ in range(steps):
        run.env_step()
        flags.append(run.actor.last_human)
    run.finish()
    return np.array(flags)


class AlwaysNeedsHelp:
    """A trigger that asks for help on every step and never calls the situation resolved."""

    def needs_help(self, obs, episode_step):
        return True

    def resolved(self, obs, segment_steps):
        return False


class OneStep(AlwaysNeedsHelp):
    def resolved(self, obs, segment_steps):
        return segment_steps >= 1


def test_active_track_oracle_respects_budget_and_window_and_helps(tmp_path):
    run = serial(tmp_path, budget=300)
    flags = human_flags(run, 4_000)
    assert flags.sum() == run.supervisor.used <= 300
    assert run.supervisor.used >= 250  # random actions need plenty of help
    assert not flags[2_000:].any()  # nothing in the second half
    assert flags[:1000].sum() > flags[1000:2000].sum()  # decreasing frequency
    assert run.oracle.takeovers > 5


def test_no_intervention_after_the_window_and_a_running_segment_stops_at_its_end(tmp_path):
    run = serial(tmp_path, budget=100_000)
    run.oracle.trigger = AlwaysNeedsHelp()  # would go on forever if the window did not stop it
    flags = human_flags(run, 4_000)
    assert not flags[2_000:].any()  # the segment under way when the window closes ends there
    assert flags[2:2_000].mean() > 0.95
    assert run.summary_fields()["last_human_env_step"] <= 2_000


def test_unspent_budget_does_not_intervene_after_the_first_half(tmp_path):
    # the bug of results/active-track/before-one-loop: a budget not used up kept intervening after the first half
    run = serial(tmp_path, budget=3_000, seed=1)
    flags = human_flags(run, 4_000)
    assert 0 < run.supervisor.used < 3_000  # budget left over at the window's end
    assert np.flatnonzero(flags).max() < 2_000


@pytest.mark.slow  # 8,000 env steps (~70 s); the allowance curve itself: tests/common/test_interventions.py
def test_starts_follow_the_curve_and_get_rarer_across_the_window(tmp_path):
    run = serial(tmp_path, steps=8_000, budget=400)
    run.oracle.trigger = OneStep()  # one step per segment: every start is paced by the allowance curve
    flags = human_flags(run, 8_000)
    steps = np.flatnonzero(flags)
    assert run.supervisor.used == flags.sum()
    assert 380 <= flags.sum() <= 400  # spent nearly all, never more
    assert steps.max() < 4_000
    per_quarter = np.histogram(steps, bins=[0, 1_000, 2_000, 3_000, 4_000])[0]
    assert np.all(np.diff(per_quarter) < 0), per_quarter


@pytest.mark.parametrize("budget", [1, 7, 50])
def test_never_over_budget_even_with_long_segments(tmp_path, budget):
    run = serial(tmp_path, steps=400, budget=budget)
    run.oracle.trigger = AlwaysNeedsHelp()
    flags = human_flags(run, 400)
    assert flags.sum() == run.supervisor.used == budget  # an endless segment stops exactly at the budget


def test_plain_sac_gets_no_interventions_and_no_demonstration(tmp_path):
    from proctor.train import TrainConfig

    cfg = TrainConfig(task="gauze_retrieve", method="sac", budget=500, demo_steps=200, run_dir="unused").resolved()
    assert (cfg.budget, cfg.demo_steps) == (0, 0)
    run = serial(tmp_path, task="gauze_retrieve", method="sac", steps=300, budget=0, demo_steps=0)
    assert run.oracle is None
    assert not human_flags(run, 300).any()
    assert run.learner.learner.metrics()["replay/human"] == 0


def test_gauze_retrieve_demonstration_comes_first_in_whole_episodes_and_is_not_budgeted(tmp_path):
    run = serial(tmp_path, task="gauze_retrieve", steps=1_000, budget=0, demo_steps=150)
    flags = human_flags(run, 1_000)
    demo = run.supervisor.demo_used
    assert demo >= 150 and run.supervisor.used == 0  # budget 0: the demonstration alone
    assert flags[:demo].all() and not flags[demo:].any()  # first, contiguous, whole episodes
    events = [e for e in run.events if e["event"] == "start"]
    assert events and all(e["kind"] == "demo" for e in events)
