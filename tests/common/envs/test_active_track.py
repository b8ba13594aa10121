"""proctor/ActiveTrack-v0: geometry, action mapping, reward, termination, seeding, rendering."""
import math

import gymnasium as gym
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env

import common.envs  # noqa: F401  (registers the tasks)
from common.envs.active_track import ActiveTrackEnv, silhouette_centroid


@pytest.fixture
def env():
    e = ActiveTrackEnv()
    yield e
    e.close()


def test_check_env_passes():
    e = gym.make("proctor/ActiveTrack-v0")
    check_env(e.unwrapped, skip_render_check=True)
    e.close()


def test_initial_observation_matches_surrol(env):
    obs, info = env.reset(seed=0)
    assert obs.shape == (10,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:3], [0, 0, -0.0207], atol=1e-6)
    np.testing.assert_allclose(np.abs(obs[3:6]), [math.pi, 0, 0], atol=1e-5)
    assert obs[6] == 1.0 and info["in_view"]
    assert obs[9] == 0.0


def test_camera_geometry_matches_surrol_measurements(env):
    env.reset(seed=0)
    np.testing.assert_allclose(env.world_T_rcm[:3, 3], [0.5313, 0, 0.7841], atol=1e-4)
    np.testing.assert_allclose(env._eye_w, [0.521, 0, 0.766], atol=1e-3)
    forward = env._cam_R_w[:, 2]
    np.testing.assert_allclose(forward, [-0.5, 0, -0.866], atol=1e-3)
    pts, _ = env.project(np.array([[0.6, 0, 0.05], [-0.3, 0.4, 0.05], [-0.3, -0.4, 0.05]]))
    np.testing.assert_allclose(pts, [[0, 1.27], [0.67, -0.59], [-0.67, -0.59]], atol=0.01)


@pytest.mark.parametrize(
    "action, joint, per_step",
    [((1, 0, 0), 0, 0.0243), ((-1, 0, 0), 0, -0.0243), ((0, 1, 0), 1, 0.0243), ((0, 0, 1), 2, -0.00049)],
)
def test_unit_actions_move_joints_like_surrol(env, action, joint, per_step):
    env.reset(seed=0)
    q0 = env.q.copy()
    for _ in range(10):
        env.step(np.array(action, dtype=np.float32))
    assert (env.q[joint] - q0[joint]) / 10 == pytest.approx(per_step, rel=0.05)


def test_null_space_roll_keeps_image_level(env):
    """Yawing tilts the image; the null-space term rolls the camera back (SurRoL: +0.0069 rad/step)."""
    env.reset(seed=0)
    for _ in range(10):
        obs, *_ = env.step(np.array([1, 0, 0], dtype=np.float32))
    roll_per_step = env.q[3] / 10
    assert 0.004 < roll_per_step < 0.009
    assert abs(env._roll_error()) < 0.02


def test_reward_formula(env):
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        obs, reward, *_ = env.step(env.action_space.sample())
        expected = 1 - (np.hypot(obs[7], obs[8]) / 2 + 0.1 * abs(obs[9]))
        assert reward == pytest.approx(expected, abs=1e-5)


def test_joint_limit_commands_are_rejected(env):
    env.reset(seed=0)
    env.q = np.array([0, 1.13, 0.02, 0])  # pitch just below its upper limit 1.1344
    env._update_camera()
    env.step(np.array([0, 1, 0], dtype=np.float32))
    assert env.q[1] == pytest.approx(1.13)


def test_termination_when_cube_leaves_view_without_penalty(env):
    env.reset(seed=0)
    for t in range(500):
        obs, reward, terminated, truncated, info = env.step(np.array([0, 1, 0], dtype=np.float32))
        if terminated:
            break
    assert terminated and info["camera_lost"] and not truncated
    c_x, c_y = obs[7], obs[8]
    assert not (-1.2 < c_x < 1.1 and -1.1 < c_y < 1.1)
    assert reward == pytest.approx(1 - (np.hypot(c_x, c_y) / 2 + 0.1 * abs(obs[9])), abs=1e-5)


def test_episode_length_500_and_200_option():
    from common.operators import make_operator

    env, op = ActiveTrackEnv(), make_operator("active_track")
    for options, steps in ((None, 500), ({"episode_steps": 200}, 200)):
        obs, _ = env.reset(seed=1, options=options)
        for n in range(1, 1000):
            obs, _, terminated, truncated, _ = env.step(op.act(obs))
            if terminated or truncated:
                break
        assert truncated and not terminated and n == steps
    assert ActiveTrackEnv(episode_steps=200).default_episode_steps == 200


def test_cube_loops_every_200_steps(env):
    env.reset(seed=2)
    start = env.cube_position.copy()
    for _ in range(200):
        env.t_index = (env.t_index + 10) % 2000
    np.testing.assert_allclose(env.cube_position, start)
    steps = np.linalg.norm(np.diff(env.trajectory[::10, :2], axis=0), axis=1)
    assert 0.005 < steps.mean() < 0.03  # SurRoL: 1.6 cm per env step on average


def test_seeded_resets_are_reproducible():
    a, b = ActiveTrackEnv(), ActiveTrackEnv()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(50, 3)).astype(np.float32)
    for seed in (0, 7):
        oa, _ = a.reset(seed=seed)
        ob, _ = b.reset(seed=seed)
        np.testing.assert_array_equal(oa, ob)
        for act in actions:
            ra, rb = a.step(act), b.step(act)
            np.testing.assert_array_equal(ra[0], rb[0])
            assert ra[1:4] == rb[1:4]
    a.reset(seed=1)
    b.reset(seed=2)
    assert not np.allclose(a.trajectory, b.trajectory)


def test_random_actions_lose_the_cube_early():
    env = ActiveTrackEnv()
    rng = np.random.default_rng(0)
    lost, lengths = 0, []
    for ep in range(20):
        env.reset(seed=100 + ep)
        for t in range(500):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            if terminated or truncated:
                break
        lost += terminated
        lengths.append(t + 1)
    assert lost >= 14  # most episodes
    assert np.median(lengths) < 300  # well before step 500


@pytest.mark.parametrize("bad", [np.zeros(2), np.zeros((3, 1)), np.array([0.0, np.nan, 0.0]), np.array([np.inf, 0, 0])])
def test_bad_actions_raise_clear_errors(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="ActiveTrack action"):
        env.step(bad)


def test_silhouette_centroid_clips_to_image():
    square = np.array([[0.5, -0.5], [1.5, -0.5], [1.5, 0.5], [0.5, 0.5]])
    cx, cy, area = silhouette_centroid(square)
    assert (cx, cy, area) == pytest.approx((0.75, 0.0, 0.5))
    assert silhouette_centroid(square + 2)[2] == 0.0


def test_render_is_the_ecm_camera_and_agrees_with_projection():
    """The analytic image position matches the centroid of pybullet's segmentation mask."""
    env = ActiveTrackEnv(render_mode="rgb_array")
    obs, _ = env.reset(seed=3)
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8 and img.std() > 5
    errors = []
    for t in range(40):
        obs, *_ = env.step(np.zeros(3, dtype=np.float32))
        if t % 8:
            continue
        scene = env._ensure_scene()
        scene.sync(env)
        R, eye = env._cam_R_w, env._eye_w
        c = scene.client
        view = c.computeViewMatrix(eye.tolist(), (eye + 0.02 * R[:, 2]).tolist(), R[:, 0].tolist())
        proj = c.computeProjectionMatrixFOV(60, 1, 0.01, 10)
        seg = np.asarray(c.getCameraImage(256, 256, view, proj, renderer=pybullet.ER_TINY_RENDERER)[4]).reshape(256, 256)
        ys, xs = np.nonzero(seg == scene.target)
        if len(xs) > 50:
            errors.append([(xs.mean() + 0.5 - 128) / 128 - obs[7], (ys.mean() + 0.5 - 128) / 128 - obs[8]])
    env.close()
    assert len(errors) >= 3
    assert np.mean(np.abs(errors)) < 0.015  # about 2 pixels of a 256-pixel image
