"""Joystick bridge: Linux `js_event` records (/dev/input/jsN, a FIFO, any byte stream) to actions.

    proctor attach --actor a1 --device joystick [--js-path /dev/input/js0] [--js-config map.json]

Input (the Linux joystick API, `Documentation/input/joydev/joystick-api.rst`): 8-byte little-endian
records `<IhBB` = (time ms, value, type, number); `type` is JS_EVENT_BUTTON 0x01 or JS_EVENT_AXIS 0x02, ORed with JS_EVENT_INIT 0x80 for the
synthetic events giving the current state on open (and again after a queue overflow). Axis values
are -32767..32767 (right/down positive), buttons 1 = pressed.

Mapping (`JoystickConfig`, a dataclass or JSON): each `AxisMap` adds `sign * scale * axis` to one
action component, the axis normalised with a deadzone `dz` (default 0.05) as ROS joy and
joy_linux do: `n = sign(v) * max(0, |v| - dz*32767) / ((1 - dz) * 32767)`, so it leaves zero
smoothly and still reaches +-1. A `ButtonMap` adds `value` while its button is held; `base` is
added first; the sum is clipped to [-1, 1].

Safety:
- **deadman**: nothing moves unless the enable button (default RB) is held; a press counts only as
  a real event, never from JS_EVENT_INIT (a button held when the device opens is not operator input);
- **a new lease**: the press that made the station ask for it carries over (the pad drives from the
  grant on); any other lease (e.g. taken again after the actor held while the button stayed down)
  needs a fresh press, the button released first (`reset`, services/teleop/devices.py);
- **release** -> exactly one stop command (motion components 0; latched components, the jaw, keep
  their last value: a zero jaw would open it), then None: the station sends nothing, the actor holds;
- **faults** -> the same one stop command, then None until the fault is over *and* the operator
  presses the enable button afresh (a button still held through the fault must be released first):
  device errors (read error, unplugged, end of stream), JS_EVENT_INIT while engaged (the kernel
  queue overflowed: events were lost), and **stale input**: the reader has not confirmed the device
  for `stale_after` (0.5 s). joydev sends events only on change, so a stick held still is silent;
  what must stay fresh is the reader's poll (every `poll`, default 10 ms, it reports "device fine,
  nothing new"), which stops when the device or the reader thread hangs.

Default mappings, for an Xbox-style pad on Linux's xpad driver as joydev numbers it (check yours
with `jstest /dev/input/js0`; other pads: a JSON config):

| axis | control | rest | | button | control |
|---|---|---|---|---|---|
| 0 | left stick x (right +) | 0 | | 0 / 1 / 2 / 3 | A / B / X / Y |
| 1 | left stick y (down +) | 0 | | 4 / 5 | LB / **RB = enable (deadman)** |
| 2 | LT (pressed +) | -32767 | | 6 / 7 / 8 | Back / Start / Guide |
| 3 / 4 | right stick x / y | 0 | | 9 / 10 | left / right stick click |
| 5 | RT (pressed +) | -32767 | | | |
| 6 / 7 | D-pad x / y | 0 | | | |

- ActiveTrack (camera velocity, a = -v / 0.01 m/s, image axes): left stick moves the view (stick
  right -> a_x = -1 looks right; stick up -> a_y = +1 looks up), right stick vertical zooms (up ->
  a_z = -1 inserts, zooms in; down retracts).
- GauzeRetrieve (dx, dz, jaw): left stick x -> dx (right +), right stick y -> dz (up +), RT -> jaw
  (`jaw = -RT`: pulled past half closes, released opens).

A JSON config overrides the task's defaults key by key, e.g. `{"enable_button": 4, "axes": [{"axis":
0, "component": 0, "sign": -1.0, "scale": 0.5}]}` (lists are replaced whole).
"""
from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import logging
import os
import select
import stat
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.teleop.human import ACT_DIM, ACTIVE_TRACK, GAUZE_RETRIEVE, HumanDevice, latched_components, task_key

log = logging.getLogger("proctor.teleop.joystick")

JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT = 0x01, 0x02, 0x80
EVENT = struct.Struct("<IhBB")
EVENT_SIZE = EVENT.size  # 8
AXIS_MAX = 32767
#: ioctls (include/uapi/linux/joystick.h): JSIOCGAXES _IOR('j', 0x11, __u8), JSIOCGBUTTONS _IOR('j', 0x12, __u8),
#: JSIOCGNAME(len) _IOC(_IOC_READ, 'j', 0x13, len)
JSIOCGAXES, JSIOCGBUTTONS = 0x80016A11, 0x80016A12


def JSIOCGNAME(length: int) -> int:
    return 0x80006A13 | (length << 16)


class Xbox:
    """joydev numbers of an Xbox-style pad on the xpad driver (module docstring)."""

    LEFT_X, LEFT_Y, LT, RIGHT_X, RIGHT_Y, RT, DPAD_X, DPAD_Y = range(8)
    A, B, X, Y, LB, RB, BACK, START, GUIDE, LEFT_STICK, RIGHT_STICK = range(11)


def normalise(value: int, deadzone: float) -> float:
    """A raw axis value in [-1, 1] with the smooth deadzone of the module docstring."""
    v = max(-AXIS_MAX, min(AXIS_MAX, int(value)))
    threshold = deadzone * AXIS_MAX
    magnitude = abs(v) - threshold
    if magnitude <= 0.0:
        return 0.0
    return min(1.0, magnitude / (AXIS_MAX - threshold)) * (1.0 if v > 0 else -1.0)


def pack_event(value: int, type_: int, number: int, time_ms: int = 0) -> bytes:
    """One js_event record (for tests and replays)."""
    return EVENT.pack(time_ms & 0xFFFFFFFF, value, type_, number)


@dataclass
class AxisMap:
    axis: int
    """joydev axis number"""
    component: int
    """action component it drives"""
    sign: float = 1.0
    """+1 or -1: raw direction (right/down positive) to action direction"""
    scale: float = 1.0
    """action units at full deflection"""
    deadzone: float | None = None
    """this axis's deadzone (fraction of full scale); None = the config's"""


@dataclass
class ButtonMap:
    button: int
    component: int
    value: float
    """added to the component while the button is held"""


@dataclass
class JoystickConfig:
    """Axis/button mapping and safety parameters of one joystick (module docstring)."""

    act_dim: int = 3
    enable_button: int = Xbox.RB
    """the deadman: held = motion allowed"""
    axes: list[AxisMap] = field(default_factory=list)
    buttons: list[ButtonMap] = field(default_factory=list)
    base: list[float] | None = None
    """per-component value before axes and buttons are added (None = zeros)"""
    latched: list[int] = field(default_factory=list)
    """components a stop command keeps at their last value (the jaw) instead of zeroing"""
    deadzone: float = 0.05
    stale_after: float = 0.5
    """seconds without the reader confirming the device before it counts as a fault"""

    def __post_init__(self):
        self.axes = [a if isinstance(a, AxisMap) else AxisMap(**a) for a in self.axes]
        self.buttons = [b if isinstance(b, ButtonMap) else ButtonMap(**b) for b in self.buttons]
        self.latched = [int(c) for c in self.latched]
        if self.act_dim < 1:
            raise ValueError("act_dim must be >= 1")
        if self.base is not None and len(self.base) != self.act_dim:
            raise ValueError(f"base has {len(self.base)} values, act_dim is {self.act_dim}")
        for c in [m.component for m in (*self.axes, *self.buttons)] + self.latched:
            if not 0 <= c < self.act_dim:
                raise ValueError(f"component {c} out of range for act_dim {self.act_dim}")
        for a in self.axes:
            dz = self.deadzone if a.deadzone is None else a.deadzone
            if not 0.0 <= dz < 1.0:
                raise ValueError(f"deadzone must be in [0, 1), got {dz} for axis {a.axis}")
        if not 0.0 <= self.deadzone < 1.0:
            raise ValueError(f"deadzone must be in [0, 1), got {self.deadzone}")
        if self.stale_after <= 0:
            raise ValueError("stale_after must be > 0")

    @classmethod
    def for_task(cls, task: str, overrides: dict | None = None) -> "JoystickConfig":
        """The default mapping of a task (module docstring), with `overrides` (JSON keys) applied."""
        key = task_key(task)
        if key == ACTIVE_TRACK:
            fields = {"axes": [AxisMap(Xbox.LEFT_X, 0, sign=-1.0), AxisMap(Xbox.LEFT_Y, 1, sign=-1.0),
                               AxisMap(Xbox.RIGHT_Y, 2, sign=1.0)]}
        elif key == GAUZE_RETRIEVE:
            fields = {"axes": [AxisMap(Xbox.LEFT_X, 0, sign=1.0), AxisMap(Xbox.RIGHT_Y, 1, sign=-1.0),
                               AxisMap(Xbox.RT, 2, sign=-1.0, deadzone=0.0)]}
        else:  # pragma: no cover - task_key raises first
            raise ValueError(task)
        fields.update(act_dim=ACT_DIM[key], latched=list(latched_components(key)))
        unknown = set(overrides or {}) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown joystick config keys {sorted(unknown)}")
        fields.update(overrides or {})
        return cls(**fields)

    @classmethod
    def load(cls, task: str, spec=None) -> "JoystickConfig":
        """`spec`: None (defaults), a JoystickConfig, a dict of overrides, or a JSON file path."""
        if spec is None or isinstance(spec, dict):
            return cls.for_task(task, spec)
        if isinstance(spec, cls):
            return spec
        return cls.for_task(task, json.loads(Path(spec).read_text()))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


IDLE, ENGAGED, STOPPING = "idle", "engaged", "stopping"


class JoystickMapper:
    """js_event bytes in, actions out; no threads, no clock of its own (pass `now`, seconds).

    - `feed(data, now)`: any number of bytes (partial records are buffered until complete); also
      marks the device as alive. `feed(b"", now)` = polled, nothing new.
    - `fault(reason, now)`: the device failed (see the module docstring).
    - `action(now)`: the action while engaged; the one stop command after a release or fault; else None.
    - `reset(keep_engaged=False)`: a new lease: not engaged, a fresh press needed (a held button must
      be released first); with `keep_engaged` (the press asked for the lease) an engagement carries over.
    """

    def __init__(self, config: JoystickConfig | None = None):
        self.cfg = config or JoystickConfig()
        self.axes: dict[int, int] = {}
        self.buttons: dict[int, int] = {}
        self._buf = bytearray()
        self.state = IDLE
        self.need_release = False
        """a press does not engage until the enable button has been seen released"""
        self.fault_reason: str | None = None
        """the active fault (cleared by the next `feed`)"""
        self.last_fault = ""
        self.last_alive: float | None = None
        self.hold = np.zeros(self.cfg.act_dim)
        """values of the latched components in a stop command"""
        self.counts: Counter = Counter()
        self._base = np.zeros(self.cfg.act_dim) if self.cfg.base is None else np.asarray(self.cfg.base, float)
        self._dz = [self.cfg.deadzone if a.deadzone is None else a.deadzone for a in self.cfg.axes]

    # ------------------------------------------------------------------ input

    def feed(self, data: bytes = b"", now: float | None = None) -> int:
        """Take raw bytes; returns the number of whole events processed."""
        now = time.monotonic() if now is None else now
        if self.last_alive is not None and now - self.last_alive > self.cfg.stale_after:
            self.fault(f"stale input ({now - self.last_alive:.2f} s without the device)", now)
        self.last_alive = now
        self.fault_reason = None
        if data:
            self._buf += data
        n = len(self._buf) // EVENT_SIZE
        for i in range(n):
            self._event(*EVENT.unpack_from(self._buf, i * EVENT_SIZE))
        if n:
            del self._buf[: n * EVENT_SIZE]
        return n

    def _event(self, time_ms: int, value: int, type_: int, number: int) -> None:
        init = bool(type_ & JS_EVENT_INIT)
        kind = type_ & ~JS_EVENT_INIT
        self.counts["init" if init else "events"] += 1
        if init and self.state == ENGAGED:
            self.fault("JS_EVENT_INIT while engaged (kernel queue overflow: events were lost)")
        if kind == JS_EVENT_AXIS:
            self.axes[number] = value
        elif kind == JS_EVENT_BUTTON:
            self.buttons[number] = 1 if value else 0
            if number == self.cfg.enable_button:
                self._enable(bool(value), init)
        else:
            self.counts["unknown_type"] += 1

    def _enable(self, pressed: bool, init: bool) -> None:
        if not pressed:
            self.need_release = False
            if self.state == ENGAGED:
                self.state = STOPPING
            return
        if init:
            self.need_release = True  # held when the device (re)opened: not a press
        elif self.need_release or self.fault_reason is not None:
            self.counts["press_ignored"] += 1
        elif self.state != ENGAGED:
            self.state = ENGAGED
            self.counts["engaged"] += 1

    def fault(self, reason: str, now: float | None = None, *, device_lost: bool = False) -> None:
        """The device failed: one stop command if engaged, then None until a fresh press."""
        if self.fault_reason is None:
            self.counts["faults"] += 1
            log.warning("joystick fault: %s", reason)
        self.fault_reason = self.last_fault = reason
        if self.buttons.get(self.cfg.enable_button):
            self.need_release = True
        if device_lost:  # its state is unknown now; a reopen sends INIT events again
            self.axes.clear()
            self.buttons.clear()
            self.need_release = True
            self._buf.clear()
        if self.state == ENGAGED:
            self.state = STOPPING

    # ------------------------------------------------------------------ output

    def set_hold(self, values: dict[int, float]) -> None:
        """Latched values for a stop command that comes before any engaged action."""
        for c, v in values.items():
            self.hold[c] = v

    def raw_action(self) -> np.ndarray:
        a = self._base.copy()
        for m, dz in zip(self.cfg.axes, self._dz):
            v = self.axes.get(m.axis)
            if v is not None:
                a[m.component] += m.sign * m.scale * normalise(v, dz)
        for b in self.cfg.buttons:
            if self.buttons.get(b.button):
                a[b.component] += b.value
        return np.clip(a, -1.0, 1.0)

    def stop_command(self) -> np.ndarray:
        a = np.zeros(self.cfg.act_dim)
        for c in self.cfg.latched:
            a[c] = self.hold[c]
        return a

    def action(self, now: float) -> np.ndarray | None:
        if (self.fault_reason is None and self.last_alive is not None
                and now - self.last_alive > self.cfg.stale_after):
            self.fault(f"stale input ({now - self.last_alive:.2f} s without the device)", now)
        if self.state == ENGAGED:
            a = self.raw_action()
            for c in self.cfg.latched:
                self.hold[c] = a[c]
            return a
        if self.state == STOPPING:
            self.state = IDLE
            self.counts["stops"] += 1
            return self.stop_command()
        return None

    def reset(self, keep_engaged: bool = False) -> None:
        """A new lease. `keep_engaged` (the press that asked for it): an engaged mapper stays engaged.
        Otherwise not engaged, and a fresh press is needed (a held button must be released first)."""
        if keep_engaged and self.state == ENGAGED:
            return
        self.state = IDLE
        self.need_release = bool(self.buttons.get(self.cfg.enable_button)) or self.need_release

    @property
    def engaged(self) -> bool:
        return self.state == ENGAGED

    def status(self) -> str:
        names = {Xbox.RB: "RB", Xbox.LB: "LB", Xbox.A: "A"}
        enable = f"{names[self.cfg.enable_button]} (button {self.cfg.enable_button})" \
            if self.cfg.enable_button in names else f"button {self.cfg.enable_button}"
        if self.fault_reason is not None:
            return f"joystick FAULT: {self.fault_reason}"
        if self.state == ENGAGED:
            return "joystick engaged"
        if self.need_release:
            return f"joystick idle: release {enable}, then press it to drive"
        return f"joystick idle: hold {enable} to drive"


class JoystickDevice(HumanDevice):
    """A joystick as a station `Device`: a reader thread feeds a `JoystickMapper`.

    `source`: a path (opened `O_RDONLY | O_NONBLOCK`, reopened `reopen_delay` after an error or end
    of stream: a replugged pad or a new FIFO writer; a regular file, a recording, is read once), an
    open file descriptor or object with `fileno()` (not reopened), or a callable
    `() -> bytes | None` polled every `poll` seconds (None or b"" = nothing now; raising
    OSError/EOFError = device error).
    """

    name = "joystick"

    def __init__(self, task: str, source="/dev/input/js0", config=None, *, poll: float = 0.01,
                 reopen_delay: float = 0.5, clock=time.monotonic, start: bool = True):
        super().__init__(task, JoystickMapper(JoystickConfig.load(task, config)), clock)
        self.source, self.poll, self.reopen_delay = source, poll, reopen_delay
        self.device_name = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="joystick-reader", daemon=True)
        if start:
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    # ------------------------------------------------------------------ reader thread

    def _feed(self, data: bytes) -> None:
        now = self.clock()
        with self.lock:
            self.mapper.feed(data, now)

    def _fault(self, reason: str, device_lost: bool = True) -> None:
        now = self.clock()
        with self.lock:
            self.mapper.fault(reason, now, device_lost=device_lost)

    def _run(self) -> None:
        try:
            if callable(self.source):
                self._run_callable(self.source)
            elif isinstance(self.source, (str, os.PathLike)):
                self._run_path(os.fspath(self.source))
            else:
                fd = self.source if isinstance(self.source, int) else self.source.fileno()
                os.set_blocking(fd, False)
                self._run_fd(fd)
        except Exception as exc:  # the reader must never die silently: that is a fault
            self._fault(f"reader crashed: {exc!r}")
            log.exception("joystick reader crashed")

    def _run_callable(self, reader) -> None:
        while not self._stop.is_set():
            try:
                data = reader()
            except (OSError, EOFError) as exc:
                self._fault(f"device error: {exc!r}")
                self._stop.wait(self.reopen_delay)
                continue
            self._feed(data or b"")
            self._stop.wait(self.poll)

    def _run_path(self, path: str) -> None:
        reported = None
        while not self._stop.is_set():
            try:
                fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
            except OSError as exc:
                if reported != exc.errno:
                    log.warning("cannot open joystick %s: %s (retrying)", path, exc)
                    reported = exc.errno
                self._fault(f"cannot open {path}: {exc.strerror}")
                self._stop.wait(self.reopen_delay)
                continue
            reported = None
            try:
                regular = self._describe(fd, path)
                self._run_fd(fd)
            finally:
                os.close(fd)
            if regular:
                return  # a recorded file ends for good: replaying it again would re-engage
            self._stop.wait(self.reopen_delay)

    def _describe(self, fd: int, path: str) -> bool:
        """Name the device (joystick ioctls on a character device); True for a regular file."""
        mode = os.fstat(fd).st_mode
        if not stat.S_ISCHR(mode):
            self.device_name = path
            return stat.S_ISREG(mode)
        try:
            name = fcntl.ioctl(fd, JSIOCGNAME(128), bytes(128)).split(b"\0", 1)[0].decode(errors="replace")
            axes = fcntl.ioctl(fd, JSIOCGAXES, b"\0")[0]
            buttons = fcntl.ioctl(fd, JSIOCGBUTTONS, b"\0")[0]
            self.device_name = f"{name} ({axes} axes, {buttons} buttons)"
        except OSError:
            self.device_name = path
        log.info("joystick %s: %s", path, self.device_name)
        return False

    def _run_fd(self, fd: int) -> None:
        """Read until stopped, an error or end of stream (then a fault, and return)."""
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select([fd], [], [], self.poll)
            except (OSError, ValueError) as exc:
                self._fault(f"device error: {exc!r}")
                return
            if not readable:
                self._feed(b"")  # nothing new, the device is fine
                continue
            chunks = []
            while True:
                try:
                    data = os.read(fd, 64 * EVENT_SIZE)
                except BlockingIOError:
                    break
                except OSError as exc:
                    if chunks:
                        self._feed(b"".join(chunks))
                    self._fault(f"device error: {exc.strerror or exc!r}"
                                + (" (unplugged?)" if exc.errno == errno.ENODEV else ""))
                    return
                if not data:
                    if chunks:
                        self._feed(b"".join(chunks))
                    self._fault("end of stream")
                    return
                chunks.append(data)
            self._feed(b"".join(chunks))


def make_joystick(task: str, js_path: str | None = None, js_config=None, **_) -> JoystickDevice:
    """`DEVICES["joystick"]`: options `js_path` (default /dev/input/js0), `js_config` (JSON path)."""
    return JoystickDevice(task, js_path or "/dev/input/js0", js_config)
