"""Teleoperation input devices: what a station reads once per actor state update.

The interface (`Device`) is deliberately small so that the scripted operator, a dVRK MTM bridge, a
joystick or a keyboard plug in the same way:

- `read(state) -> np.ndarray | None` is called by the station once per new actor `state` (a decoded
  `state` message: `obs`, `task`, `episode`, `step`, `mode`, `info`, ...) while the station holds
  the lease. It returns one action in the task's action space ([-1, 1]^act_dim, float) or **None
  when there is no operator input or presence** (deadman/clutch released, operator absent, device
  error, stale device data): the station then sends nothing and the actor holds after its deadline.
  It must not block for long: it runs in the station's control loop, whose latency counts against
  the actor's deadline (default 0.1 s). Devices with their own input stream (MTM topics at 100 Hz,
  /dev/input/js0 events) should read it in their own thread and have `read` return the latest
  mapped value, or None if that value is older than their own staleness bound.
- `reset(keep_engaged=False)` is called when the station gets a (new) lease: forget internal state
  (delays, grasp phases, clutch offsets, motion references). What happens to the operator's
  engagement depends on why the lease was asked for:
  - `keep_engaged=True`: the station asked for this lease *because* the operator engaged (a person's
    station asks only then, see below). That engagement carries over into the lease: if the
    operator is still engaged, the device stays engaged and drives from the first state. Without
    this the grant would cancel the very press that asked for it, and the actor would hold at once.
  - `keep_engaged=False`: a lease the operator did not ask for by engaging (a scripted station's
    lease, a lease taken again after the actor held although the operator stayed engaged, any
    re-grant after a preemption or loss). A person's device must require a *fresh* engagement:
    the deadman pressed anew (a button held through the grant must be released first), space
    again, the presence pedal released and pressed (as an IEC 60204-1 three-position enabling device:
    going from position 3 back to 2 must not re-enable).
- `engaged` (a property, person's devices only: keyboard, joystick, MTM): whether the operator is
  engaged and asking to drive *now*: joystick deadman held, MTM presence, keyboard engaged with
  space and a motion key held. A station with such a device asks for a lease only while it is
  True (and passes `keep_engaged=True` on that grant); when the operator lets go (`engaged` turns
  False, `read` gives one stop command then None) the actor holds after its deadline, and the
  station hands the actor back to the agent after its hold grace unless the operator engages again,
  which takes a fresh lease. Devices without `engaged` (scripted, absent) count as always engaged.
- `close()` releases hardware (default: nothing).

Add a device by subclassing `Device` and registering a factory in `DEVICES`
(services/teleop/registry.py); `proctor attach --device NAME` builds it with
`make_device(NAME, task, **options)` from that module. This module imports no device module, so the
device modules (joystick, keyboard, mtm, human) can import `Device` from it without a cycle.
"""
from __future__ import annotations

import numpy as np

from common.operators import OperatorQuality, make_operator


class Device:
    """An operator input device; see the module docstring for the contract."""

    name = "device"

    def read(self, state: dict) -> np.ndarray | None:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self, keep_engaged: bool = False) -> None:
        """A new lease begins; `keep_engaged`: the operator's engagement asked for it (module docstring)."""

    def close(self) -> None:
        """Release the hardware."""


class ScriptedDevice(Device):
    """The task's scripted operator (`common.operators`) as a device: always present.

    It acts from the observation in the state, like a person watching the actor, with the
    imperfections of `quality` (noise, reaction delay); its per-episode state is reset whenever the
    state shows a new episode.
    """

    name = "scripted"

    def __init__(self, task: str, quality: OperatorQuality | None = None, seed: int | None = None):
        self.task = task
        self.operator = make_operator(task, quality, seed)
        self._episode = None

    def read(self, state: dict) -> np.ndarray | None:
        episode = state.get("episode")
        if episode != self._episode:
            self.operator.reset()
            self._episode = episode
        return self.operator.act(np.asarray(state["obs"], dtype=np.float64))

    def reset(self, keep_engaged: bool = False) -> None:
        self.operator.reset()
        self._episode = None


class AbsentDevice(Device):
    """No operator at the console: never any input (the actor holds). For tests and dry runs."""

    name = "absent"

    def __init__(self, task: str | None = None, **_):
        self.task = task

    def read(self, state: dict) -> None:
        return None
