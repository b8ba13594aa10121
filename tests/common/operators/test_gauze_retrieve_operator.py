"""The scripted GauzeRetrieve operator: approach-grasp-lift from the observation alone."""
import numpy as np
import pytest

from common.envs.gauze_retrieve import SUCCESS_REWARD, GauzeRetrieveEnv
from common.operators import OperatorQuality, make_operator
from common.operators.gauze_retrieve import GauzeRetrieveOperator


def success_rate(quality, episodes, seed0=2000, op_seed=0):
    env = GauzeRetrieveEnv()
    op = GauzeRetrieveOperator(quality, seed=op_seed)
    successes, lengths = 0, []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed0 + ep)
        op.reset()
        for t in range(env.episode_steps):
            a = op.act(obs)
            assert a.shape == (3,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
            obs, r, term, trunc, info = env.step(a)
            if term or trunc:
                break
        if term:
            assert r == SUCCESS_REWARD and info["is_success"]
            successes += 1
            lengths.append(t + 1)
        else:
            assert trunc
    env.close()
    return successes / episodes, lengths


def test_noiseless_operator_succeeds_within_the_episode():
    rate, lengths = success_rate(None, 50)
    assert rate >= 0.95, rate
    assert max(lengths) <= 30  # leaves room in the 50-step episode


def test_noisy_operator_is_still_decent():
    rate, _ = success_rate(OperatorQuality(noise_std=0.1), 40)
    assert rate >= 0.8, rate


def test_delayed_operator_still_succeeds_mostly():
    rate, _ = success_rate(OperatorQuality(delay_steps=1), 20)
    assert rate >= 0.7, rate


def test_make_operator_and_reset():
    op = make_operator("proctor/GauzeRetrieve-v0", OperatorQuality(noise_std=0.05), seed=1)
    assert isinstance(op, GauzeRetrieveOperator) and op.quality.noise_std == 0.05
    assert isinstance(make_operator("gauze_retrieve"), GauzeRetrieveOperator)
    env = GauzeRetrieveEnv()
    obs, _ = env.reset(seed=0)
    first = op.act(obs)
    for _ in range(20):
        obs, *_ = env.step(op.act(obs))
        if op.phase != "approach":
            break
    assert op.phase != "approach"
    op.reset(seed=1)
    assert op.phase == "approach"
    env.reset(seed=0)
    np.testing.assert_array_equal(op.act(env.reset(seed=0)[0]), first)  # same seed, same actions
    env.close()


def test_operator_phases_follow_the_task():
    env = GauzeRetrieveEnv()
    op = GauzeRetrieveOperator()
    obs, _ = env.reset(seed=11)
    op.reset()
    phases = []
    for _ in range(50):
        obs, r, term, trunc, info = env.step(op.act(obs))
        phases.append(op.phase)
        if term or trunc:
            break
    env.close()
    assert term
    order = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p]
    assert order == ["approach", "descend", "close", "lift"]


@pytest.mark.parametrize("jaw", [0.0, 0.7])
def test_policy_is_open_far_from_the_gauze(jaw):
    op = GauzeRetrieveOperator()
    obs = np.zeros(16, dtype=np.float32)
    obs[0:3] = (-4.0, 0.0, 4.0)
    obs[6] = jaw
    obs[7:10] = (0.5, 0.0, 0.15)
    obs[13:16] = obs[7:10] - obs[0:3]
    a = op.policy(obs)
    assert a[2] > 0 and a[0] == 1.0 and a[1] < 0  # open, move toward the hover point


def far_high_starts(n, limit=300):
    """Seeds whose start is far from the gauze (> 4.5 cm along x) and high (> 5.5 cm, SurRoL's upper z)."""
    env = GauzeRetrieveEnv()
    seeds = []
    for s in range(limit):
        obs, _ = env.reset(seed=s)
        if abs(obs[13]) > 4.5 and obs[2] > 5.5:
            seeds.append(s)
        if len(seeds) == n:
            break
    env.close()
    assert len(seeds) == n, seeds
    return seeds


def test_operator_lifts_to_the_4_5_cm_goal_from_the_far_high_starts():
    from common.envs.gauze_retrieve import LIFT_HEIGHT

    env = GauzeRetrieveEnv()
    op = GauzeRetrieveOperator()
    for seed in far_high_starts(5):
        obs, _ = env.reset(seed=seed)
        op.reset()
        for t in range(env.episode_steps):
            obs, r, term, trunc, info = env.step(op.act(obs))
            if term or trunc:
                break
        assert term and info["is_success"] and info["gauze_height"] >= LIFT_HEIGHT, seed
        assert t + 1 <= 30, (seed, t + 1)
    env.close()


def test_operator_still_succeeds_when_the_task_trigger_hands_over():
    """The task's one trigger asks for help after `patience` agent steps; the operator then has the
    rest of the episode, from wherever the agent left the tool (here: random actions)."""
    from common.tasks import task_spec

    trigger = task_spec("gauze_retrieve").make_trigger()
    env = GauzeRetrieveEnv()
    op = GauzeRetrieveOperator()
    rng = np.random.default_rng(0)
    successes = 0
    for seed in far_high_starts(10):
        obs, _ = env.reset(seed=seed)
        op.reset()
        t = 0
        while not trigger.needs_help(obs, t):
            obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            t += 1
            assert not (term or trunc)
        for _ in range(env.episode_steps - t):
            obs, r, term, trunc, info = env.step(op.act(obs))
            if term or trunc:
                break
        successes += bool(term and info["is_success"])
    env.close()
    assert successes >= 9, successes
