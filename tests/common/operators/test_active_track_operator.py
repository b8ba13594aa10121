"""The scripted ActiveTrack operator: SurRoL's visual-servoing oracle, adjustable quality."""
import numpy as np

from common.envs.active_track import ActiveTrackEnv
from common.operators import OperatorQuality, make_operator


def run_episode(env, op, seed, steps=500):
    obs, _ = env.reset(seed=seed, options={"episode_steps": steps})
    op.reset()
    total, n = 0.0, 0
    while True:
        obs, r, terminated, truncated, _ = env.step(op.act(obs))
        total, n = total + r, n + 1
        if terminated or truncated:
            return total, n, terminated


def test_perfect_operator_never_loses_the_cube():
    env, op = ActiveTrackEnv(), make_operator("active_track", seed=0)
    for seed in range(5):
        total, n, lost = run_episode(env, op, seed)
        assert not lost and n == 500
        assert total / n > 0.95


def test_noisy_delayed_operator_is_worse():
    env = ActiveTrackEnv()
    good, bad = make_operator("active_track"), make_operator("active_track", OperatorQuality(0.3, 3), seed=1)
    good_r = np.mean([run_episode(env, good, s, 200)[0] for s in range(3)])
    bad_r = np.mean([run_episode(env, bad, s, 200)[0] for s in range(3)])
    assert bad_r < good_r


def test_operator_output_is_in_action_space():
    env, op = ActiveTrackEnv(), make_operator("proctor/ActiveTrack-v0", OperatorQuality(noise_std=2.0), seed=3)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        a = op.act(obs)
        assert a.shape == (3,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        obs, *_ = env.step(a)


def test_operator_never_commands_past_the_insertion_limit():
    """At the insertion limit a zoom-out would be rejected whole and freeze the camera."""
    env, op = ActiveTrackEnv(), make_operator("active_track")
    obs, _ = env.reset(seed=0)
    env.q = np.array([0.25, 0.2, 0.0, 0.0])  # insertion at its lower limit, cube off-centre
    env._update_camera()
    env._observe()
    obs = env._obs()
    q_before = env.q.copy()
    a = op.act(obs)
    assert np.abs(a[:2]).max() > 0.5 and a[2] <= 0.0
    env.step(a)
    assert not np.allclose(env.q, q_before)  # the command was accepted
