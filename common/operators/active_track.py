"""Scripted ActiveTrack operator: SurRoL's image-based visual servoing oracle."""
from __future__ import annotations

import math

import numpy as np

from common.operators.base import Operator, OperatorQuality

#: Focal length in pixels of SurRoL's 256-pixel, 60° camera, and the servo gain.
FOCAL_PX = 128.0 / math.tan(math.radians(30.0))
GAIN = 0.5
DEADBAND_PX = 8.0
DEADBAND_WZ = 0.1
#: Insertion of the camera for a unit zoom action per step (m), and the camera's offset beyond q3.
INSERTION_PER_UNIT = 0.0005
TIP_OFFSET = 0.0007


class ActiveTrackOperator(Operator):
    """Keeps the cube centred from the observation's image position (obs[7:9]) and θ* (obs[9]).

    e = (c_x, c_y)·256 px; L = [[-f, 0, u], [0, -f, v]] (depth 1); a = 0.5·L⁺e / 0.01, scaled down to
    max-abs 1; zero inside a deadband (‖e‖ < 8 px and |θ*| < 0.1). With the cube out of view the
    projected centre in the observation still tells which way to look.

    Unlike SurRoL's oracle it respects the insertion limit: the camera's distance from the RCM
    (‖obs[0:3]‖ = q3 + 0.0007) says how far it may still zoom out, and the zoom component is capped
    so the command never leaves the joint limits (the ECM rejects such commands whole, which would
    freeze the camera while the cube drifts away).
    """

    def __init__(self, quality: OperatorQuality | None = None, seed: int | None = None):
        super().__init__(quality, seed)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        u, v = float(obs[7]) * 256.0, float(obs[8]) * 256.0
        if math.hypot(u, v) < DEADBAND_PX and abs(float(obs[9])) < DEADBAND_WZ:
            return np.zeros(3)
        L = np.array([[-FOCAL_PX, 0.0, u], [0.0, -FOCAL_PX, v]])
        a = GAIN * (np.linalg.pinv(L) @ np.array([u, v])) / 0.01
        peak = np.max(np.abs(a))
        if peak > 1.0:
            a = a / peak
        insertion = math.sqrt(float(obs[0]) ** 2 + float(obs[1]) ** 2 + float(obs[2]) ** 2) - TIP_OFFSET
        a[2] = min(a[2], max(0.0, 0.9 * (insertion - 1e-5) / INSERTION_PER_UNIT))  # a_z > 0 retracts
        return a
