"""pybullet scenes built from primitives in code: dVRK arm bodies from the DH tables, and the
ActiveTrack scene used to render the ECM camera image."""
from __future__ import annotations

import contextlib
import math
import os
import sys

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from common.envs.kinematics import PRISMATIC, SerialArm

ARM_GREY = (0.55, 0.57, 0.6, 1.0)


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level writes to stdout (pybullet prints "argv[0]=" on connect, which would
    corrupt JSON printed by `proctor bench … --json`)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def new_client() -> bullet_client.BulletClient:
    """A private pybullet physics server (DIRECT, no GUI), so many envs can share a process."""
    with quiet_stdout():
        client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    client.setGravity(0, 0, -9.81)
    return client


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """pybullet quaternion (x, y, z, w) of a rotation matrix."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return (x, y, z, w)


def arm_multibody(client, arm: SerialArm, world_T_rcm: np.ndarray, radius: float = 0.006) -> int:
    """A pybullet multibody of an RCM arm, one link per DH joint, from primitives.

    The base sits at the RCM frame; each link frame is its DH joint frame (joint axis z), so
    pybullet's joint positions equal the DH joint values. Links are visual cylinders along the
    shaft; the body has no collision shapes (it is positioned kinematically).
    """
    positions, orientations, axes, types, visuals = [], [], [], [], []
    for joint in arm.joints:
        ca, sa = math.cos(joint.alpha), math.sin(joint.alpha)
        Rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
        if joint.kind == PRISMATIC:
            offset_rot, along = 0.0, joint.offset
            types.append(pybullet.JOINT_PRISMATIC)
        else:
            offset_rot, along = joint.offset, joint.d
            types.append(pybullet.JOINT_REVOLUTE)
        co, so = math.cos(offset_rot), math.sin(offset_rot)
        R = Rx @ np.array([[co, -so, 0], [so, co, 0], [0, 0, 1]])
        positions.append((Rx @ np.array([joint.a, 0.0, 0.0]) + R @ np.array([0.0, 0.0, along])).tolist())
        orientations.append(quat_from_matrix(R))
        axes.append((0, 0, 1))
        length = max(abs(along), 0.02)
        visuals.append(
            client.createVisualShape(
                pybullet.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=ARM_GREY,
                visualFramePosition=(0, 0, -math.copysign(length / 2, along) if along else 0),
            )
        )
    n = len(arm.joints)
    return client.createMultiBody(
        baseMass=0,
        baseVisualShapeIndex=client.createVisualShape(pybullet.GEOM_SPHERE, radius=radius * 1.5, rgbaColor=ARM_GREY),
        basePosition=world_T_rcm[:3, 3].tolist(),
        baseOrientation=quat_from_matrix(world_T_rcm[:3, :3]),
        linkMasses=[0.0] * n,
        linkCollisionShapeIndices=[-1] * n,
        linkVisualShapeIndices=visuals,
        linkPositions=positions,
        linkOrientations=orientations,
        linkInertialFramePositions=[(0, 0, 0)] * n,
        linkInertialFrameOrientations=[(0, 0, 0, 1)] * n,
        linkParentIndices=list(range(n)),
        linkJointTypes=types,
        linkJointAxis=axes,
    )


def box(client, half_extents, rgba, position=(0, 0, 0), mass=0.0, collide=True, orientation=(0, 0, 0, 1)) -> int:
    """A box body (static unless mass > 0)."""
    visual = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
    collision = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_extents) if collide else -1
    return client.createMultiBody(mass, collision, visual, position, orientation)


def camera_image(client, eye, R_cam, size: int, fov_deg: float, far: float = 10.0) -> np.ndarray:
    """RGB image (size, size, 3) uint8 of a camera at `eye` whose columns of R_cam are (up, right, forward)."""
    eye = np.asarray(eye, dtype=float)
    view = client.computeViewMatrix(eye.tolist(), (eye + 0.02 * R_cam[:, 2]).tolist(), R_cam[:, 0].tolist())
    proj = client.computeProjectionMatrixFOV(fov_deg, 1.0, 0.01, far)
    _, _, rgba, _, _ = client.getCameraImage(
        size, size, view, proj, renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3].copy()


class ActiveTrackScene:
    """The ActiveTrack scene in pybullet: floor, ECM, red target cube and distractor cubes.

    Only used to render images; the task's state lives in the env and is synced in `sync`.
    """

    def __init__(self, arm: SerialArm, world_T_rcm: np.ndarray, *, cube_size: float, cube_z: float,
                 target_colour, distractor_colours, n_distractors: int):
        """Colours are RGB 0-255; `distractor_colours[i // 2]` colours distractor i (two of each)."""
        self.cube_z = cube_z
        self.client = new_client()
        c = self.client
        box(c, (1.5, 1.5, 0.005), (0.82, 0.8, 0.75, 1), position=(0.15, 0, CUBE_FLOOR_Z))
        self.ecm = arm_multibody(c, arm, world_T_rcm, radius=0.0085)
        h = cube_size / 2
        self.target = box(c, (h, h, h), tuple(v / 255 for v in target_colour) + (1,), collide=False)
        self.distractors = [
            box(c, (h, h, h), tuple(v / 255 for v in distractor_colours[i // 2]) + (1,), collide=False)
            for i in range(n_distractors)
        ]

    def place_distractors(self, rng: np.random.Generator, trajectory: np.ndarray) -> list:
        """Scatter the distractors in SurRoL's region, at least 0.12 m from each other and the path."""
        placed = []
        for body in self.distractors:
            for _ in range(200):
                xy = rng.uniform((-0.5, -0.4), (0.6, 0.4))
                far_from_cubes = all(np.hypot(*(xy - p)) >= 0.12 for p in placed)
                far_from_path = np.min(np.hypot(*(trajectory[:, :2] - xy).T)) >= 0.08
                if far_from_cubes and far_from_path:
                    break
            placed.append(xy)
            yaw = rng.uniform(-math.pi, math.pi)
            self.client.resetBasePositionAndOrientation(
                body, (float(xy[0]), float(xy[1]), self.cube_z), pybullet.getQuaternionFromEuler((0, 0, yaw))
            )
        return placed

    def sync(self, env) -> None:
        for i, qi in enumerate(env.q):
            self.client.resetJointState(self.ecm, i, float(qi))
        self.client.resetBasePositionAndOrientation(
            self.target, env.cube_position.tolist(), pybullet.getQuaternionFromEuler((0, 0, env.cube_yaw))
        )

    def camera_image(self, eye, R_cam, size: int, fov_deg: float) -> np.ndarray:
        return camera_image(self.client, eye, R_cam, size, fov_deg)

    def close(self) -> None:
        self.client.disconnect()


CUBE_FLOOR_Z = 0.005
