"""dVRK ECM/PSM kinematics against SurRoL's reference poses and the dVRK analytic IK."""
import math

import numpy as np
import pytest

from common.envs.kinematics import ecm_arm, ecm_spherical_ik, euler_xyz, psm_arm, rot_x, rot_y, rot_z


def test_ecm_reference_pose():
    T = ecm_arm().fk([0.0884, -0.6098, 0.1961, -0.0118])
    np.testing.assert_allclose(T[:3, 3], [0.0142, 0.1127, -0.1607], atol=1e-4)


def test_psm_reference_pose():
    T = psm_arm().fk([-math.pi / 6, 0, 0.12, 0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [-0.05675, 0, -0.09829], atol=1e-5)


def test_ecm_initial_tip_pose_matches_surrol_observation():
    T = ecm_arm().tip_pose([0, 0, 0.02, 0])
    np.testing.assert_allclose(T[:3, 3], [0, 0, -0.0207], atol=1e-9)
    np.testing.assert_allclose(np.abs(euler_xyz(T[:3, :3])), [math.pi, 0, 0], atol=1e-9)


def test_remote_centre_of_motion_is_fixed():
    """The shaft always passes through the RCM: the tip lies at distance q3 + 0.0007 along -z of the tip."""
    arm, rng = ecm_arm(), np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(arm.lower, arm.upper)
        T = arm.fk(q)
        np.testing.assert_allclose(np.linalg.norm(T[:3, 3]), q[2] + 0.0007, atol=1e-9)
        # the origin (RCM) is on the shaft line: p - (p·z) z = 0
        p, z = T[:3, 3], T[:3, 2]
        np.testing.assert_allclose(p - (p @ z) * z, 0, atol=1e-9)


def test_ecm_analytic_ik_inverts_fk():
    arm, rng = ecm_arm(), np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(arm.lower, arm.upper)
        q[2] = max(q[2], 0.01)
        np.testing.assert_allclose(ecm_spherical_ik(arm.fk(q)[:3, 3]), q[:3], atol=1e-9)
    with pytest.raises(ValueError):
        ecm_spherical_ik([0, 0, 0.1])


@pytest.mark.parametrize("make_arm", [ecm_arm, psm_arm])
def test_jacobian_matches_finite_differences(make_arm):
    arm, rng = make_arm(), np.random.default_rng(2)
    q = rng.uniform(arm.lower / 2, arm.upper / 2)
    q[2] = 0.1
    J = arm.jacobian(q)
    T0, eps = arm.fk(q), 1e-7
    for i in range(arm.dof):
        dq = np.zeros(arm.dof)
        dq[i] = eps
        T1 = arm.fk(q + dq)
        np.testing.assert_allclose((T1[:3, 3] - T0[:3, 3]) / eps, J[:3, i], atol=1e-5)
        dR = T1[:3, :3] @ T0[:3, :3].T
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * eps)
        np.testing.assert_allclose(w, J[3:, i], atol=1e-5)


def test_joint_limits_from_dvrk_tables():
    ecm, psm = ecm_arm(), psm_arm()
    assert ecm.within_limits([0, 0, 0.02, 0])
    assert not ecm.within_limits([0, 1.2, 0.02, 0])  # pitch above 1.1344
    assert not ecm.within_limits([0, 0, -0.001, 0])  # insertion below 0
    np.testing.assert_allclose(psm.upper[:3], [1.588, 0.925025, 0.24])
    assert psm.clip([3, 0, 0.5, 0, 0, 0])[0] == pytest.approx(1.588)


def test_euler_xyz_roundtrip():
    rng = np.random.default_rng(3)
    for _ in range(20):
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        R = rot_z(y) @ rot_y(p) @ rot_x(r)
        np.testing.assert_allclose(euler_xyz(R), [r, p, y], atol=1e-9)
