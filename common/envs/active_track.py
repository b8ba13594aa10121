"""`proctor/ActiveTrack-v0`: the ECM keeps a moving red cube centred in its camera image.

Faithful to SurRoL's ActiveTrack (med-air/SurRoL a903fa6: `surrol/tasks/ecm_active_track.py`, `ecm_env.py`,
`surrol/robots/ecm.py`), with these choices:

- The camera model is SurRoL's (eye at the ECM end frame, looking along its z axis, image up = its
  x axis, 60° vertical field of view, square image). The cube's image position is the area centroid
  of its silhouette, computed by projecting the eight corners of the 8 cm cube and clipping the convex
  hull to the image — what SurRoL gets from the segmentation mask of a 256×256 render, without
  rendering. When no part of the cube is in the image, the projected centre is used, as in SurRoL.
- The ECM follows each joint command to 97 % within the step (SurRoL's measured position control);
  commands that would leave the joint limits are rejected, as SurRoL's `_check_joint_limits` does.
- The cube follows a closed periodic cubic spline through three random waypoints per quadrant of the
  workspace, 2000 points, 10 points per env step (200 steps per loop). Resets are reproducible from
  the seed (SurRoL's are not). The loop starts at its first waypoint, in the far half of the view.
- pybullet holds the scene (ECM body, target cube, 18 distractor cubes, floor) for rendering only:
  nothing in the task needs contact dynamics, so the simulation is kinematic and `step` never calls
  `stepSimulation`. The distractors are static (SurRoL's can be pushed) and the observation ignores
  occlusion by them.

Action: 3-D camera velocity in the camera frame, in [-1, 1]; a = -v / 0.01 m/s where v is the velocity
of the camera's look-at point in image axes (x right, y down, z along the optical axis), SurRoL's cVc
sign; mapped to joints through the Jacobian pseudo-inverse with SurRoL's null-space roll term.

Observation (10,): tip pose in the RCM frame (x, y, z, roll, pitch, yaw), in-view flag, cube image
position (c_x, c_y) in [-1, 1] when in view, θ* (SurRoL's w_z).
Reward: 1 − (‖c‖/2 + 0.1·|θ*|). Terminates (no penalty) when c leaves −1.2 < c_x < 1.1, −1.1 < c_y < 1.1.
"""
from __future__ import annotations

import math
import zlib

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy import interpolate

from common.envs.kinematics import ECM_LOOK_AHEAD, ecm_arm, euler_xyz, pose, rot_y, rot_z

#: ECM base pose in the world (SurRoL POSE_ECM) and the RCM frame relative to the base.
ECM_BASE_POSITION = (-0.05, 0.0, 1.0024)
ECM_BASE_PITCH = math.radians(30.0)
RCM_IN_BASE = (0.6126, 0.0, 0.1016)
#: Initial joints (yaw, pitch, insertion in m, roll): SurRoL QPOS_ECM.
Q_INIT = (0.0, 0.0, 0.02, 0.0)
#: Trajectory region (x, y) and the cube plane height (m).
WORKSPACE = ((-0.3, 0.6), (-0.4, 0.4))
CUBE_Z = 0.05
CUBE_SIZE = 0.08
TRAJECTORY_POINTS = 2000
POINTS_PER_STEP = 10
FOV_DEG = 60.0
#: Camera velocity scale (m/s per unit action), joint step scale, roll gains (SurRoL ecm.py).
CVC_SCALE = 0.01
DQ_SCALE = 0.05
WZ_K1 = 25.0
#: Fraction of a joint command the ECM reaches within one step (measured on SurRoL).
TRACKING = 0.97
#: Joint-limit check tolerance: round-off of the least-squares solve must not reject a command.
LIMIT_TOLERANCE = 1e-9
#: Termination bounds on the image position (SurRoL, asymmetric in x).
VIEW_BOUNDS_X = (-1.2, 1.1)
VIEW_BOUNDS_Y = (-1.1, 1.1)
EPISODE_STEPS = 500
EVAL_EPISODE_STEPS = 200
N_DISTRACTORS = 18
DISTRACTOR_COLOURS = (
    (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212),
)
TARGET_COLOUR = (230, 25, 75)


def world_T_rcm() -> np.ndarray:
    """Pose of the ECM's RCM frame in the world."""
    R_base = rot_y(ECM_BASE_PITCH)
    position = np.asarray(ECM_BASE_POSITION) + R_base @ np.asarray(RCM_IN_BASE)
    return pose(position, R_base @ rot_z(-math.pi / 2))


def make_trajectory(rng: np.random.Generator, workspace=WORKSPACE, n_points=TRAJECTORY_POINTS):
    """A closed periodic cubic spline through 3 random waypoints in each quadrant (SurRoL's scheme).

    The workspace is split at a random point within ±10 % of its centre; waypoints are visited
    far-left, near-left, near-right, far-right quadrant by quadrant, and the loop closes.
    Returns (n_points, 3) positions on the cube plane.
    """
    (x0, x1), (y0, y1) = workspace
    bx = (x0 + x1) / 2 + rng.uniform(-0.1, 0.1) * (x1 - x0)
    by = (y0 + y1) / 2 + rng.uniform(-0.1, 0.1) * (y1 - y0)
    quadrants = (((x0, bx), (y0, by)), ((bx, x1), (y0, by)), ((bx, x1), (by, y1)), ((x0, bx), (by, y1)))
    points = np.vstack([rng.uniform((qx0, qy0), (qx1, qy1), size=(3, 2)) for (qx0, qx1), (qy0, qy1) in quadrants])
    # visit the points in angular order around the split point, so the loop never crosses itself,
    # starting with the far-left quadrant (the first three points)
    angles = np.arctan2(points[:, 1] - by, points[:, 0] - bx)
    order = np.argsort(angles)
    start = int(np.flatnonzero(order < 3)[0])
    points = points[np.roll(order, -start)]
    closed = np.vstack([points, points[:1]])
    tck, _ = interpolate.splprep([closed[:, 0], closed[:, 1]], s=0, per=True)
    u = np.linspace(0.0, 1.0, n_points, endpoint=False)
    x, y = interpolate.splev(u, tck)
    return np.column_stack([x, y, np.full(n_points, CUBE_Z)])


def silhouette_centroid(points: np.ndarray) -> tuple[float, float, float]:
    """Area centroid and area of the convex hull of 2-D points clipped to the square [-1, 1]².

    Returns (cx, cy, area); area 0 means nothing of the shape is inside the square.
    """
    hull = _convex_hull([(float(x), float(y)) for x, y in points])
    if min(min(p) for p in hull) < -1.0 or max(max(p) for p in hull) > 1.0:
        hull = _clip_to_square(hull)
    return _polygon_centroid(hull)


def _convex_hull(pts):
    pts = sorted(set(pts))
    if len(pts) <= 2:
        return pts

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return lower[:-1] + upper[:-1]


def _clip_to_square(poly):
    """Sutherland–Hodgman clipping of a convex polygon to [-1, 1]²."""
    for axis, sign in ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        if not poly:
            break
        out = []
        for i, cur in enumerate(poly):
            prev = poly[i - 1]
            cur_in, prev_in = sign * cur[axis] <= 1.0, sign * prev[axis] <= 1.0
            if cur_in != prev_in:
                t = (sign - prev[axis]) / (cur[axis] - prev[axis])
                out.append((prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])))
            if cur_in:
                out.append(cur)
        poly = out
    return poly


def _polygon_centroid(poly):
    if len(poly) < 3:
        return 0.0, 0.0, 0.0
    a = cx = cy = 0.0
    for i, (x1, y1) in enumerate(poly):
        x0, y0 = poly[i - 1]
        cross = x0 * y1 - x1 * y0
        a += cross
        cx += (x0 + x1) * cross
        cy += (y0 + y1) * cross
    if abs(a) < 1e-12:
        return 0.0, 0.0, 0.0
    return cx / (3.0 * a), cy / (3.0 * a), abs(a) / 2.0


class ActiveTrackEnv(gym.Env):
    """SurRoL's ActiveTrack: keep the moving red cube centred in the ECM camera image.

    Constructor options: `episode_steps` (500; `reset(options={"episode_steps": 200})` gives the
    evaluation length for one episode), `render_mode` ("rgb_array" returns the ECM camera image),
    `render_size` (pixels, 256 like SurRoL).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 7}

    def __init__(self, render_mode: str | None = None, episode_steps: int = EPISODE_STEPS, render_size: int = 256):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if episode_steps <= 0:
            raise ValueError(f"episode_steps must be positive, got {episode_steps}")
        self.render_mode = render_mode
        self.default_episode_steps = int(episode_steps)
        self.render_size = int(render_size)
        self.arm = ecm_arm()
        self.world_T_rcm = world_T_rcm()
        self._R_wr = self.world_T_rcm[:3, :3].copy()
        self._p_wr = self.world_T_rcm[:3, 3].copy()
        self._tan_half_fov = math.tan(math.radians(FOV_DEG) / 2)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        high = np.array([1.0, 1.0, 1.0, math.pi, math.pi, math.pi, 1.0, 10.0, 10.0, 100.0], dtype=np.float32)
        low = -high
        low[6] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._scene = None
        self._R0 = None
        self.q = np.array(Q_INIT, dtype=np.float64)
        self.trajectory = None
        self.t_index = 0
        self.steps = 0
        self.episode_steps = self.default_episode_steps

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        self.episode_steps = int(options.get("episode_steps", self.default_episode_steps))
        if self.episode_steps <= 0:
            raise ValueError(f"episode_steps must be positive, got {self.episode_steps}")
        self.q = np.array(Q_INIT, dtype=np.float64)
        self._update_camera()
        self._R0 = self._tip_R_w.copy()
        self.wz = 0.0
        self.steps = 0
        for _ in range(100):
            self.trajectory = make_trajectory(self.np_random)
            self.t_index = 0
            self.cube_yaw = float(self.np_random.uniform(-math.pi / 2, math.pi / 2))
            self._corner_offsets = _cube_corners(self.cube_yaw)
            self._observe()
            if self.in_view:
                break
        self._distractors = None
        return self._obs(), self._info()

    def step(self, action):
        action = self._validate_action(action)
        self.wz = WZ_K1 * self._roll_error()
        cvc = np.clip(CVC_SCALE * action, -CVC_SCALE, CVC_SCALE)
        dq = DQ_SCALE * self.cvc_to_dq(cvc, self.wz)
        target = self.q + dq
        if self.arm.within_limits(target, tol=LIMIT_TOLERANCE):
            self.q = self.arm.clip(self.q + TRACKING * dq)
            self._update_camera()
        self.t_index = (self.t_index + POINTS_PER_STEP) % len(self.trajectory)
        self.steps += 1
        self._observe()
        c_x, c_y = self.image_position
        reward = 1.0 - (math.hypot(c_x, c_y) / 2.0 + 0.1 * abs(self.wz))
        terminated = not (VIEW_BOUNDS_X[0] < c_x < VIEW_BOUNDS_X[1] and VIEW_BOUNDS_Y[0] < c_y < VIEW_BOUNDS_Y[1])
        truncated = (not terminated) and self.steps >= self.episode_steps
        info = self._info()
        info["camera_lost"] = terminated
        return self._obs(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.camera_image(self.render_size)

    def close(self):
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    # ------------------------------------------------------------------ kinematics

    def cvc_to_dq(self, cvc: np.ndarray, wz: float) -> np.ndarray:
        """Joint velocities for a camera velocity command (SurRoL's cVc mode, Jacobian pseudo-inverse).

        The look-at point, ECM_LOOK_AHEAD in front of the camera, moves with -cvc (image axes);
        the remaining freedom (roll about the optical axis) is set to undo the image rotation wz.
        """
        vx, vy, vz = -float(cvc[0]), -float(cvc[1]), -float(cvc[2])
        # image axes -> end frame: right = +y_e, down = -x_e, forward = +z_e
        u_x, u_y, u_z = -vy, vx, vz
        d = ECM_LOOK_AHEAD
        # end-frame twist (v_z; w_x, w_y, w_z) with v_lookat = v_z z + w × (d z)
        w_x, w_y = -u_y / d, u_x / d
        R = self._end_R
        twist = np.empty(6)
        twist[:3] = R[:, 2] * u_z
        twist[3:] = R @ np.array([w_x, w_y, -wz])
        J = self.arm.jacobian(self.q, self._frames)
        JtJ = J.T @ J
        try:
            return np.linalg.solve(JtJ, J.T @ twist)
        except np.linalg.LinAlgError:
            return np.linalg.pinv(J) @ twist

    def _update_camera(self):
        self._frames = self.arm.frames(self.q)
        T = self._frames[-1]
        self._end_R = T[:3, :3]
        self._end_p = T[:3, 3]
        self._tip_R = self._end_R @ self.arm.tool_T_tip[:3, :3]
        self._eye_w = self._p_wr + self._R_wr @ self._end_p
        self._cam_R_w = self._R_wr @ self._end_R  # columns: up (x), right (y), forward (z)
        self._tip_R_w = self._R_wr @ self._tip_R

    def _roll_error(self) -> float:
        """Δθ: the camera's image rotation since reset, from world-frame tip orientations (SurRoL's ecm.wz)."""
        R0, R = self._R0, self._tip_R_w
        x = R0[0, 0] * R[1, 0] - R0[1, 0] * R[0, 0] + R0[0, 1] * R[1, 1] - R0[1, 1] * R[0, 1]
        y = R0[0, 0] * R[1, 1] - R0[1, 0] * R[0, 1] - R0[0, 1] * R[1, 0] + R0[1, 1] * R[0, 0]
        if y == 0.0:
            return math.copysign(math.pi / 2, x)
        return math.atan(x / y)

    # ------------------------------------------------------------------ perception

    @property
    def cube_position(self) -> np.ndarray:
        return self.trajectory[self.t_index]

    def project(self, points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image coordinates (c_x right, c_y down; ±1 at the image edges) and depths of world points."""
        rel = (points_w - self._eye_w) @ self._cam_R_w  # (up, right, forward)
        depth = rel[:, 2]
        safe = np.where(depth > 1e-6, depth, 1e-6)
        k = 1.0 / self._tan_half_fov
        return np.column_stack([k * rel[:, 1] / safe, -k * rel[:, 0] / safe]), depth

    def _observe(self):
        centre = self.cube_position
        pts, depth = self.project(np.vstack([centre + self._corner_offsets, centre[None]]))
        if depth[-1] <= 0.01:  # behind the camera: out of view by definition
            self.in_view, self.image_position = False, (10.0, 10.0)
            return
        cx, cy, area = silhouette_centroid(pts[:8]) if np.all(depth[:8] > 0.01) else (0.0, 0.0, 0.0)
        self.in_view = area > 0.0
        if self.in_view:
            self.image_position = (cx, cy)
        else:
            self.image_position = (float(np.clip(pts[8, 0], -10, 10)), float(np.clip(pts[8, 1], -10, 10)))

    def _obs(self) -> np.ndarray:
        obs = np.empty(10, dtype=np.float32)
        obs[:3] = self._end_p
        obs[3:6] = euler_xyz(self._tip_R)
        obs[6] = 1.0 if self.in_view else 0.0
        obs[7:9] = self.image_position
        obs[9] = self.wz
        return obs

    def _info(self) -> dict:
        return {
            "in_view": bool(self.in_view),
            "image_position": tuple(self.image_position),
            "camera_lost": False,
            "cube_position": self.cube_position.copy(),
            "q": self.q.copy(),
            "steps": self.steps,
        }

    def _validate_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"ActiveTrack action must have shape (3,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"ActiveTrack action must be finite, got {a.tolist()}")
        return np.clip(a, -1.0, 1.0)

    # ------------------------------------------------------------------ rendering

    def camera_image(self, size: int = 256) -> np.ndarray:
        """The ECM camera image (size × size RGB uint8), rendered by pybullet's software renderer."""
        scene = self._ensure_scene()
        scene.sync(self)
        return scene.camera_image(self._eye_w, self._cam_R_w, size, FOV_DEG)

    def _ensure_scene(self):
        if self._scene is None:
            from common.envs.scene import ActiveTrackScene

            self._scene = ActiveTrackScene(self.arm, self.world_T_rcm, cube_size=CUBE_SIZE, cube_z=CUBE_Z,
                                           target_colour=TARGET_COLOUR, distractor_colours=DISTRACTOR_COLOURS,
                                           n_distractors=N_DISTRACTORS)
        if self._distractors is None:
            self._distractors = self._scene.place_distractors(self.np_random_for_scene(), self.trajectory)
        return self._scene

    def np_random_for_scene(self) -> np.random.Generator:
        # distractor layout derived from the trajectory, so rendering never perturbs the task's RNG
        seed = zlib.crc32(self.trajectory[:4].tobytes())
        return np.random.default_rng(seed)


def _cube_corners(yaw: float) -> np.ndarray:
    h = CUBE_SIZE / 2
    corners = np.array([[sx, sy, sz] for sx in (-h, h) for sy in (-h, h) for sz in (-h, h)])
    return corners @ rot_z(yaw).T
