"""The browser teleop station's device: key and gamepad state sent by the page, as a station `Device`.

The page sends, over its WebSocket, what the operator holds *now* (`input` messages, 20 per second
while a drive target is chosen, and at every change): the keys held (browser `KeyboardEvent.key`
names, lower-cased: "arrowup", "w", " " ...; "shift" for fast) and the first gamepad of the
browser's Gamepad API (standard mapping: `axes`, `buttons` pressed values). The server runs a
`services.teleop.main.Station` (the same code as `proctor attach`) with a `BrowserDevice`, so the
takeover goes through the supervisor like every station's.

**Deadman (hold to move).** The operator is engaged only while holding the deadman: **space** on the
keyboard, **RB or LB** (buttons 5 / 4) on a gamepad, and only while the page's input is fresh (the
last `input` at most `stale_s`, 0.3 s, old). Letting go, closing the page (`disconnect`) or a
stalled connection (no input for `stale_s`) ends engagement: the device gives one stop command
(motion 0, GauzeRetrieve's jaw as it was), then nothing, so the actor holds within its deadline.
A lease the operator did not ask for by engaging needs a fresh press of the deadman
(`reset(keep_engaged=False)`), as on the joystick.

Keys (the terminal keyboard station's, services/teleop/keyboard.py: `MOTION_KEYS`, `JAW_KEYS`):
arrows / WASD move (ActiveTrack: look; GauzeRetrieve: tool x, z), e / q zoom in / out (GauzeRetrieve:
close / open the jaw, latched), Shift = full speed (1.0, else 0.5). Gamepad: left stick = the arrow
keys' axes (ActiveTrack: look, GauzeRetrieve: x, z), right stick vertical = zoom (ActiveTrack),
A / B = close / open the jaw (GauzeRetrieve), deadzone 0.1.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from services.teleop.human import ACTIVE_TRACK, GAUZE_RETRIEVE, JAW, HumanDevice, task_key
from services.teleop.keyboard import JAW_KEYS, MOTION_KEYS

#: browser key names (KeyboardEvent.key, lower case) -> the keyboard station's key names
BROWSER_KEYS = {"arrowup": "up", "arrowdown": "down", "arrowleft": "left", "arrowright": "right", " ": "space",
                "spacebar": "space", "space": "space", "escape": "esc"}
DEADMAN_KEYS = ("space",)
#: Gamepad API standard mapping: deadman buttons (RB, LB), jaw buttons (A close, B open)
DEADMAN_BUTTONS, JAW_BUTTONS = (5, 4), {0: -1.0, 1: +1.0}
GAMEPAD_DEADZONE = 0.1
#: input older than this (s) counts as no input: the connection stalled or the page is gone (the page
#: sends 20 per second; a loaded machine delays some by a few hundred ms)
STALE_S = 0.5
MAX_KEYS, MAX_AXES, MAX_BUTTONS = 32, 16, 32


def key_name(browser_key: str) -> str:
    """A browser KeyboardEvent.key as the keyboard station names it ("ArrowUp" -> "up", "W" -> "w")."""
    k = str(browser_key).lower()
    return BROWSER_KEYS.get(k, k)


def _deadzone(value: float, dz: float = GAMEPAD_DEADZONE) -> float:
    """Smooth deadzone: 0 inside, rescaled to reach +-1 outside."""
    if abs(value) <= dz:
        return 0.0
    return math.copysign((abs(value) - dz) / (1.0 - dz), value)


class BrowserInput:
    """What the page says the operator holds now; thread-safe (the web loop writes, the station reads)."""

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self._lock = threading.Lock()
        self.keys: frozenset = frozenset()
        self.axes: tuple = ()
        self.buttons: tuple = ()
        self.updated_at = -math.inf
        self.connected = True
        self.deadman_presses = 0
        """how many times the deadman went from released to held"""
        self.messages = 0

    def update(self, keys, gamepad=None, now: float | None = None) -> None:
        """One `input` message; ValueError (nothing changes) if it is malformed."""
        keys, axes, buttons = self.parse(keys, gamepad)
        now = self.clock() if now is None else now
        with self._lock:
            was = self._deadman_locked()
            self.keys, self.axes, self.buttons = keys, axes, buttons
            self.updated_at, self.connected = now, True
            self.messages += 1
            if self._deadman_locked() and not was:
                self.deadman_presses += 1

    @staticmethod
    def parse(keys, gamepad) -> tuple[frozenset, tuple, tuple]:
        if not isinstance(keys, (list, tuple)) or len(keys) > MAX_KEYS or not all(isinstance(k, str) for k in keys):
            raise ValueError(f"keys must be a list of at most {MAX_KEYS} strings")
        axes, buttons = (), ()
        if gamepad is not None:
            if not isinstance(gamepad, dict):
                raise ValueError("gamepad must be an object {axes, buttons} or null")
            axes, buttons = gamepad.get("axes", []), gamepad.get("buttons", [])
            if not isinstance(axes, list) or len(axes) > MAX_AXES or not isinstance(buttons, list) \
                    or len(buttons) > MAX_BUTTONS:
                raise ValueError(f"gamepad axes / buttons must be lists (at most {MAX_AXES} / {MAX_BUTTONS})")
            for v in (*axes, *buttons):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"gamepad values must be finite numbers, got {v!r:.40}")
            axes = tuple(max(-1.0, min(1.0, float(a))) for a in axes)
            buttons = tuple(float(b) for b in buttons)
        return frozenset(key_name(k) for k in keys), axes, buttons

    def disconnect(self) -> None:
        """The page closed: nothing is held any more."""
        with self._lock:
            self.keys, self.axes, self.buttons, self.connected = frozenset(), (), (), False

    def _deadman_locked(self) -> bool:
        return any(k in self.keys for k in DEADMAN_KEYS) or any(
            i < len(self.buttons) and self.buttons[i] >= 0.5 for i in DEADMAN_BUTTONS)

    def read(self, now: float, stale_s: float = STALE_S) -> dict:
        """{deadman, fresh, keys, axes, buttons, presses} as of `now`."""
        with self._lock:
            fresh = self.connected and now - self.updated_at <= stale_s
            return {"deadman": fresh and self._deadman_locked(), "fresh": fresh, "keys": self.keys,
                    "axes": self.axes, "buttons": self.buttons, "presses": self.deadman_presses,
                    "age": now - self.updated_at}


class BrowserMapper:
    """`BrowserInput` -> actions with the deadman semantics of the module docstring (the mapper
    interface of services/teleop/human.py: `action(now)`, `set_hold`, `reset`, `status`)."""

    def __init__(self, task: str, source: BrowserInput, speed: float = 0.5, fast: float = 1.0,
                 stale_s: float = STALE_S):
        self.task = task_key(task)
        self.source, self.speed, self.fast, self.stale_s = source, speed, fast, stale_s
        self.motion = MOTION_KEYS[self.task]
        self.jaw_keys = JAW_KEYS if self.task == GAUZE_RETRIEVE else {}
        self.jaw: float | None = None
        self._fresh_press_after: int | None = None  # presses count a fresh press must exceed
        self._was_driving = False

    @property
    def engaged(self) -> bool:
        return self.driving(self.source.clock())

    def driving(self, now: float) -> bool:
        """The deadman is held, the input fresh and (after a lease not asked for) pressed anew."""
        inp = self.source.read(now, self.stale_s)
        if not inp["deadman"]:
            return False
        return self._fresh_press_after is None or inp["presses"] > self._fresh_press_after

    def set_hold(self, values: dict[int, float]) -> None:
        if JAW in values and self.task == GAUZE_RETRIEVE:
            self.jaw = values[JAW]

    def stop_command(self) -> np.ndarray:
        a = np.zeros(3)
        if self.task == GAUZE_RETRIEVE and self.jaw is not None:
            a[JAW] = self.jaw
        return a

    def action(self, now: float) -> np.ndarray | None:
        if not self.driving(now):
            if self._was_driving:
                self._was_driving = False
                return self.stop_command()
            return None
        self._was_driving = True
        inp = self.source.read(now, self.stale_s)
        pad = self._gamepad(inp["axes"], inp["buttons"])  # first: its jaw buttons latch the jaw
        a = self.stop_command() + pad
        speed = self.fast if "shift" in inp["keys"] else self.speed
        for key in inp["keys"]:
            if key in self.motion:
                component, direction = self.motion[key]
                a[component] += direction * speed
            if key in self.jaw_keys:
                self.jaw = a[JAW] = self.jaw_keys[key]
        return np.clip(a, -1.0, 1.0)

    def _gamepad(self, axes: tuple, buttons: tuple) -> np.ndarray:
        """The gamepad's contribution (module docstring); GauzeRetrieve's jaw buttons latch the jaw."""
        ax = [_deadzone(axes[i]) if i < len(axes) else 0.0 for i in range(4)]
        g = np.zeros(3)
        if self.task == ACTIVE_TRACK:
            g[0], g[1], g[2] = -ax[0], -ax[1], ax[3]
        else:
            g[0], g[1] = ax[0], -ax[1]
            for button, jaw in JAW_BUTTONS.items():
                if button < len(buttons) and buttons[button] >= 0.5:
                    self.jaw = jaw
        return g

    def reset(self, keep_engaged: bool = False) -> None:
        """A new lease; unless the engagement asked for it, the deadman must be pressed anew."""
        now = self.source.clock()
        self._was_driving = False
        if keep_engaged and self.driving(now):
            return
        self._fresh_press_after = self.source.read(now, self.stale_s)["presses"]

    def status(self) -> str:
        inp = self.source.read(self.source.clock(), self.stale_s)
        if not inp["fresh"]:
            return "browser: no input (page closed or connection stalled)"
        if self.driving(self.source.clock()):
            return "browser ENGAGED (deadman held)"
        if inp["deadman"]:
            return "browser: release and press the deadman again"
        return "browser idle: hold space (or RB) to drive"


class BrowserDevice(HumanDevice):
    """The page's keyboard and gamepad as a station `Device` (module docstring)."""

    name = "browser"

    def __init__(self, task: str, source: BrowserInput, **mapper_options):
        super().__init__(task, BrowserMapper(task, source, **mapper_options), source.clock)

    @property
    def engaged(self) -> bool:
        """The deadman is held on a live page (module docstring)."""
        with self.lock:
            return self.mapper.driving(self.clock())
