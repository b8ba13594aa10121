"""proctor/GauzeRetrieve-v0 against SurRoL's GauzeRetrieve: the workspace, the
remote centre, the gauze randomisation, the start region and the 4.5 cm lift that decides success.

SurRoL's numbers are written out here from med-air/SurRoL a903fa6 (psm_env.py, gauze_retrieve.py),
not read from the env, so a changed constant fails a test.
"""
import numpy as np
import pytest

from common.envs import gauze_retrieve as gr
from common.envs.gauze_retrieve import GauzeRetrieveEnv

S = 5.0  # SurRoL's SCALING
#: SurRoL: WORKSPACE_LIMITS1 (real m), commanded clip margins (scaled units), measured gauze rest z
#: (scaled) and PSM1 RCM (measured, scaled), gauze half height (real m).
WS = ((0.50, 0.60), (-0.05, 0.05), (0.675, 0.745))
CLIP_MARGIN_LOW, CLIP_MARGIN_HIGH = (0.02, 0.02, 0.0), (0.02, 0.02, 0.08)
GAUZE_REST_Z = 3.3998 / S
RCM = (2.5353 / S, 0.3682 / S, 4.262 / S)
GAUZE_HALF_HEIGHT = 0.0015
TRAY_Z = GAUZE_REST_Z - GAUZE_HALF_HEIGHT
CENTRE_X = sum(WS[0]) / 2
TIP_EEF = 0.0102
#: SurRoL's goal height: (ws z max + tip-eef offset) x S - 0.03 x S, scaled -> real
GOAL_Z = ((WS[2][1] + TIP_EEF) * S - 0.03 * S) / S

TIP, JAW, GAUZE, REL = slice(0, 3), 6, slice(7, 10), slice(13, 16)


@pytest.fixture
def env():
    e = GauzeRetrieveEnv()
    yield e
    e.close()


def act(dx=0.0, dz=0.0, jaw=1.0):
    return np.array([dx, dz, jaw], dtype=np.float32)


# --- constants against SurRoL's numbers -------------------------------------------------------------

def test_workspace_is_surrols_commanded_clip_in_the_tool_plane():
    assert gr.WORKSPACE_X == pytest.approx((WS[0][0] - CLIP_MARGIN_LOW[0] / S - CENTRE_X,
                                            WS[0][1] + CLIP_MARGIN_HIGH[0] / S - CENTRE_X), abs=1e-9)
    assert gr.WORKSPACE_X == pytest.approx((-0.054, 0.054), abs=1e-9)
    # tip z top: SurRoL clips the eef at ws z max + tip-eef + 0.08 scaled, i.e. the tip at ws z max + 1.6 cm
    assert gr.WORKSPACE_Z[1] == pytest.approx(WS[2][1] + CLIP_MARGIN_HIGH[2] / S - TRAY_Z, abs=1e-9)
    assert gr.WORKSPACE_Z[1] == pytest.approx(0.0825, abs=1e-4)
    assert 0.0 < gr.WORKSPACE_Z[0] <= 0.001  # the tray is the floor (SurRoL's z min is below it)


def test_remote_centre_is_surrols_psm1(env):
    assert gr.RCM_POSITION == pytest.approx((RCM[0] - CENTRE_X, RCM[1], RCM[2] - TRAY_Z), abs=1e-4)
    base, _ = env.bullet_client.getBasePositionAndOrientation(env._psm)
    np.testing.assert_allclose(np.array(base) / gr.SCALING, gr.RCM_POSITION, atol=1e-9)


def test_lift_height_is_surrols_goal_height():
    assert GOAL_Z - GAUZE_REST_Z == pytest.approx(0.0452, abs=1e-4)
    assert gr.LIFT_HEIGHT == pytest.approx(GOAL_Z - GAUZE_REST_Z, abs=5e-4)
    # the lift fits under the top of the workspace: tip then about 1 mm below the gauze centre
    assert gr.WORKSPACE_Z[1] > GAUZE_HALF_HEIGHT + gr.LIFT_HEIGHT + 0.01


# --- behaviour in the physics -----------------------------------------------------------------------

def test_the_tool_reaches_every_workspace_corner_and_stops_there(env):
    env.reset(seed=2)
    p = env.bullet_client
    for dx, dz in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        for _ in range(15):  # 1 cm a step: 15 steps cross the 10.8 x 8.2 cm workspace
            obs, *_ = env.step(act(dx, dz))
        x = gr.WORKSPACE_X[1] if dx > 0 else gr.WORKSPACE_X[0]
        z = gr.WORKSPACE_Z[1] if dz > 0 else gr.WORKSPACE_Z[0]
        np.testing.assert_allclose(obs[TIP], [100 * x, 0.0, 100 * z], atol=1e-4)
        # the simulated wrist is where the kinematics put it (the IK did not reject the corner)
        state = p.getLinkState(env._psm, 5, computeForwardKinematics=True)
        wrist = np.array(state[4]) / gr.SCALING
        np.testing.assert_allclose(wrist[[0, 2]], [x, z + gr.PSM_YAW_TO_TIP], atol=1e-6)


def test_gauze_randomisation_is_surrols_along_x(env):
    g = np.array([env.reset(seed=s)[0][GAUZE] for s in range(100)])
    assert np.all(np.abs(g[:, 0]) <= 1.0 + 1e-3)  # U(-1, 1) cm (SurRoL's (rand - 0.5) * 0.1 scaled)
    assert g[:, 0].min() < -0.8 and g[:, 0].max() > 0.8  # the whole range is used
    assert abs(g[:, 0].mean()) < 0.25
    assert np.all(np.abs(g[:, 1]) <= 0.05 + 1e-3)  # across the tool plane only a 0.5 mm jitter
    np.testing.assert_allclose(g[:, 2], 100 * GAUZE_HALF_HEIGHT, atol=0.01)  # lying on the tray


def test_start_is_random_over_surrols_x_range_and_upper_z_half(env):
    t = np.array([env.reset(seed=s)[0][TIP] for s in range(100)])
    assert np.all(np.abs(t[:, 0]) <= 5.0 + 1e-4) and t[:, 0].min() < -4.0 and t[:, 0].max() > 4.0
    z_mid, z_max = 100 * (sum(WS[2]) / 2 - TRAY_Z), 100 * (WS[2][1] - TRAY_Z)
    assert z_mid == pytest.approx(3.15, abs=0.01) and z_max == pytest.approx(6.65, abs=0.01)
    assert np.all((t[:, 2] >= z_mid - 1e-3) & (t[:, 2] <= z_max + 1e-3))
    assert t[:, 2].min() < z_mid + 0.5 and t[:, 2].max() > z_max - 0.5


def grasp(env, seed):
    """Open, align over the gauze, descend to the floor, close until the jaw settles; the obs."""
    obs, _ = env.reset(seed=seed)
    for _ in range(20):
        ex = float(obs[REL][0])
        target_z = 0.9 if abs(ex) > 0.05 else 0.0
        obs, r, term, *_ = env.step(act(np.clip(ex, -1, 1), np.clip(target_z - obs[2], -1, 1), 1.0))
        assert r == 0.0 and not term
        if abs(ex) < 0.05 and obs[2] <= 100 * gr.WORKSPACE_Z[0] + 1e-4 and obs[JAW] > 0.6:
            break
    for _ in range(4):
        obs, r, term, _, info = env.step(act(jaw=-1.0))
    assert env._activated, "both jaws should touch the gauze"
    return obs


@pytest.mark.parametrize("seed", [5, 11])
def test_success_only_at_the_4_5_cm_lift(env, seed):
    grasp(env, seed)
    heights, rewards = [], []
    for _ in range(10):
        obs, r, term, trunc, info = env.step(act(0.0, 0.6, -1.0))  # 6 mm a step
        heights.append(info["gauze_height"])
        rewards.append(r)
        assert info["grasped"]
        if term:
            break
    assert term and not trunc and info["is_success"] and rewards[-1] == gr.SUCCESS_REWARD
    assert heights[-1] >= gr.LIFT_HEIGHT > heights[-2]  # the first step at or above 4.5 cm
    assert all(r == 0.0 for r in rewards[:-1])
    assert any(0.025 <= h < gr.LIFT_HEIGHT for h in heights[:-1])  # the old 2.5 cm lift is not enough


def test_holding_the_gauze_below_the_lift_height_is_no_success(env):
    grasp(env, 5)
    for _ in range(3):
        env.step(act(0.0, 1.0, -1.0))
    for _ in range(10):  # hold it about 3 cm up
        obs, r, term, trunc, info = env.step(act(0.0, 0.0, -1.0))
        assert info["grasped"] and 0.02 < info["gauze_height"] < gr.LIFT_HEIGHT
        assert r == 0.0 and not term
