"""What the human input devices (joystick, keyboard) share: task names, the latched jaw, action guards.

Both devices are built the same way: a transport-free *mapper* turns raw input (js_event bytes, key
presses) into actions with deadman semantics (motion only while the operator is engaged, one
no-motion command on release as ros2/teleop_twist_joy sends, a fresh engagement after any loss), and a
`HumanDevice` wraps it as a station `Device` (services/teleop/devices.py), adding what needs the
actor's state:

- **the jaw is latched** (GauzeRetrieve component 2): a stop command zeroes the motion components
  but keeps the jaw where it was, because a zero jaw *opens* it (`jaw >= 0` opens) and would drop a
  grasped gauze. At the start of a lease and of every episode the latched value comes from the
  observed jaw angle (obs[6]) so that engaging does not change the grasp;
- **guards**: actions are clipped to [-1, 1]; ActiveTrack's zoom-out is capped at the insertion
  limit as the scripted operator does (the ECM rejects a command leaving the joint limits *whole*,
  which would freeze the camera).
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from services.teleop.devices import Device

ACTIVE_TRACK, GAUZE_RETRIEVE = "active_track", "gauze_retrieve"
#: action dimension per task (both are 3-D)
ACT_DIM = {ACTIVE_TRACK: 3, GAUZE_RETRIEVE: 3}
#: GauzeRetrieve: the jaw component, and the observed jaw angle (rad, obs[6]) above which it counts as open
JAW, JAW_OBS, JAW_OPEN_ANGLE = 2, 6, 0.35
JAW_CLOSE, JAW_OPEN = -1.0, 1.0


def task_key(task: str) -> str:
    """`active_track` / `gauze_retrieve` from a task name or gymnasium id (as `make_operator`)."""
    key = task.lower().replace("proctor/", "").replace("-v0", "").replace("-", "_")
    key = {"activetrack": ACTIVE_TRACK, "gauzeretrieve": GAUZE_RETRIEVE}.get(key, key)
    if key not in ACT_DIM:
        raise ValueError(f"no human device mapping for task {task!r}; known: {sorted(ACT_DIM)}")
    return key


def latched_components(task: str) -> tuple[int, ...]:
    """Components a stop command keeps at their last value instead of zero (the jaw)."""
    return (JAW,) if task_key(task) == GAUZE_RETRIEVE else ()


def observed_hold(task: str, state: dict) -> dict[int, float]:
    """Values of the latched components that keep the robot as observed (GauzeRetrieve: the jaw)."""
    if task_key(task) != GAUZE_RETRIEVE:
        return {}
    obs = np.asarray(state.get("obs", ()), dtype=np.float64)
    grasped = bool((state.get("info") or {}).get("grasped", False))
    if obs.size <= JAW_OBS and not grasped:
        return {}
    closed = grasped or float(obs[JAW_OBS]) < JAW_OPEN_ANGLE
    return {JAW: JAW_CLOSE if closed else JAW_OPEN}


def guard(task: str, action: np.ndarray, state: dict) -> np.ndarray:
    """Clip to [-1, 1]; ActiveTrack: cap the zoom-out (a_z > 0 retracts) at the insertion limit."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    if task_key(task) == ACTIVE_TRACK and a[2] > 0.0:
        from common.operators.active_track import INSERTION_PER_UNIT, TIP_OFFSET

        obs = np.asarray(state.get("obs", ()), dtype=np.float64)
        if obs.size >= 3:
            insertion = math.sqrt(float(obs[0]) ** 2 + float(obs[1]) ** 2 + float(obs[2]) ** 2) - TIP_OFFSET
            a[2] = min(a[2], max(0.0, 0.9 * (insertion - 1e-5) / INSERTION_PER_UNIT))
    return a


class HumanDevice(Device):
    """A `Device` around a mapper with `action(now)`, `set_hold(values)`, `reset(keep_engaged)`, `engaged`,
    `status()`.

    Subclasses feed the mapper from their own reader thread under `self.lock`. `read(state)` (the
    station's call) takes the mapper's action for now and applies `guard`; the latched values are
    re-initialised from the state at the first read of a lease and at every new episode.
    """

    name = "human"

    def __init__(self, task: str, mapper, clock=time.monotonic):
        self.task = task_key(task)
        self.mapper = mapper
        self.clock = clock
        self.lock = threading.Lock()
        self._episode = None
        self._fresh = True  # no state read yet in this lease

    def read(self, state: dict) -> np.ndarray | None:
        now = self.clock()
        with self.lock:
            episode = state.get("episode")
            if self._fresh or episode != self._episode:
                self.mapper.set_hold(observed_hold(self.task, state))
                self._episode, self._fresh = episode, False
            action = self.mapper.action(now)
        if action is None:
            return None
        return guard(self.task, action, state)

    def reset(self, keep_engaged: bool = False) -> None:
        """A new lease: the engagement carries over only if it asked for the lease (devices.py)."""
        with self.lock:
            self.mapper.reset(keep_engaged)
            self._fresh = True

    @property
    def engaged(self) -> bool:
        """Whether the operator is engaged (deadman held / keyboard engaged and not faulted)."""
        with self.lock:
            return self.mapper.engaged

    def status(self) -> str:
        """One line for the station view."""
        with self.lock:
            return self.mapper.status()
