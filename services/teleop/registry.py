"""The station's device registry: device name -> factory, and `make_device`.

`proctor attach --device NAME` (services/teleop/main.py) builds its device with
`make_device(NAME, task, **options)`. Add a device by writing it as a `Device` subclass
(services/teleop/devices.py has the contract) and registering a factory in `DEVICES` here.

This module sits above the device modules: it imports them, none of them imports it (the device
base classes live in services/teleop/devices.py, which imports no device module). The person's
devices are imported when first built, so that `--device scripted` does not load the joystick,
keyboard and MTM modules (the MTM module reads the task environments' constants at import).
"""
from __future__ import annotations

from common.operators import OperatorQuality
from services.teleop.devices import AbsentDevice, Device, ScriptedDevice


def _scripted(task: str, noise: float = 0.0, delay: int = 0, seed: int | None = None, **_) -> Device:
    return ScriptedDevice(task, OperatorQuality(noise, delay), seed)


def _joystick(task: str, **options) -> Device:
    from services.teleop.joystick import make_joystick  # imported on first use (module docstring)

    return make_joystick(task, **options)


def _keyboard(task: str, **options) -> Device:
    from services.teleop.keyboard import make_keyboard  # imported on first use

    return make_keyboard(task, **options)


def _mtm(task: str, **options) -> Device:
    from services.teleop.mtm import make_mtm_device  # imported on first use; options mtm_*

    return make_mtm_device(task, **options)


#: name -> factory(task, **options); options: noise, delay, seed, js_path, js_config, mtm_* (devices
#: ignore what they do not use)
DEVICES = {"scripted": _scripted, "absent": AbsentDevice, "joystick": _joystick, "keyboard": _keyboard,
           "mtm": _mtm}


def make_device(name: str, task: str, **options) -> Device:
    """Build the device registered as `name` for `task`; ValueError naming the choices if unknown."""
    try:
        factory = DEVICES[name]
    except KeyError:
        raise ValueError(f"unknown device {name!r}; choose from {sorted(DEVICES)}") from None
    return factory(task, **options)
