"""Keyboard station device: drive an actor from the terminal `proctor attach` runs in.

    proctor attach --actor a1 --device keyboard [--view terminal]

Keys (lower case = half speed 0.5, Shift / upper case = full speed 1.0):

| key | ActiveTrack (camera velocity) | GauzeRetrieve (dx, dz, jaw) |
|---|---|---|
| **space** | engage / disengage (toggle) | same |
| x, Esc | disengage | same |
| Left / a, Right / d | look left (a_x +) / right (a_x -) | tool left (dx -) / right (dx +) |
| Up / w, Down / s | look up (a_y +) / down (a_y -) | tool up (dz +) / down (dz -) |
| e / q | zoom in (a_z -) / zoom out (a_z +) | close jaw / open jaw (latched: stays so) |

Terminals deliver key presses, not key releases: a key counts as held for `hold` (0.15 s) after
each of its repeats, and for `first_hold` (0.5 s) after a first press, which covers the usual
autorepeat delay (0.25-0.6 s) so that holding a key moves steadily. A terminal repeats only the
last key pressed, so two keys cannot be held together (no diagonals by holding two keys).

Safety: nothing moves until space engages. For the station the operator is engaged (asking to
drive: `KeyboardDevice.engaged`) while engaged with space *and* holding a key; that is when it asks
for a lease, and the engagement carries over into that lease. Any other lease (e.g. taken again
after the actor held although a key was held) starts disengaged: space again.
While engaged, each step with no key held sends one stop command (motion 0, the jaw as it was),
then nothing (None) until a key is held again: the actor holds, the station hands it back to the
agent after its grace period, and the next held key takes a fresh lease. Disengaging (space, x,
Esc), or an error reading the terminal, sends the same single stop command, then None.

`KeyboardMapper` is the transport- and terminal-free logic (`on_key(key, now)`, `action(now)`);
`KeyDecoder` turns terminal bytes into key names; `KeyboardDevice` reads stdin in cbreak mode
(termios: no line buffering, no echo; Ctrl-C still interrupts) in its own thread and restores the
terminal on `close()`. It needs stdin to be a TTY.
"""
from __future__ import annotations

import atexit
import logging
import os
import select
import sys
import threading
import time

import numpy as np

from services.teleop.human import ACTIVE_TRACK, GAUZE_RETRIEVE, JAW, JAW_CLOSE, JAW_OPEN, HumanDevice, task_key

log = logging.getLogger("proctor.teleop.keyboard")

#: key -> (component, direction) of the motion keys
MOTION_KEYS = {
    ACTIVE_TRACK: {"left": (0, +1), "a": (0, +1), "right": (0, -1), "d": (0, -1),
                   "up": (1, +1), "w": (1, +1), "down": (1, -1), "s": (1, -1),
                   "e": (2, -1), "q": (2, +1)},
    GAUZE_RETRIEVE: {"left": (0, -1), "a": (0, -1), "right": (0, +1), "d": (0, +1),
                     "up": (1, +1), "w": (1, +1), "down": (1, -1), "s": (1, -1)},
}
#: GauzeRetrieve: jaw keys -> latched jaw value
JAW_KEYS = {"e": JAW_CLOSE, "q": JAW_OPEN}
ENGAGE, DISENGAGE = ("space",), ("x", "esc")
HELP = {
    ACTIVE_TRACK: "space engage/disengage, arrows/WASD look, e/q zoom in/out, Shift fast, x stop",
    GAUZE_RETRIEVE: "space engage/disengage, arrows/WASD move (x, z), e close jaw, q open jaw, Shift fast, x stop",
}


class KeyboardMapper:
    """Key presses in, actions out (module docstring); `now` in seconds, no clock of its own."""

    def __init__(self, task: str, speed: float = 0.5, fast: float = 1.0, hold: float = 0.15,
                 first_hold: float = 0.5):
        self.task = task_key(task)
        self.motion = MOTION_KEYS[self.task]
        self.jaw_keys = JAW_KEYS if self.task == GAUZE_RETRIEVE else {}
        self.speed, self.fast, self.hold_time, self.first_hold = speed, fast, hold, first_hold
        self.act_dim = 3
        self.engaged = False
        self.held: dict[str, tuple[float, bool]] = {}  # key -> (held until, fast)
        self.jaw: float | None = None  # latched jaw value (GauzeRetrieve)
        self._stop_pending = False
        self._idle_sent = False
        self.last_fault = ""
        self.keys = 0

    def on_key(self, key: str, now: float) -> None:
        """A key press or autorepeat: a name from `KeyDecoder` ("up", "space", "w", "W", ...)."""
        self.keys += 1
        base, fast = key.lower(), key != key.lower()
        if base in ENGAGE:
            self._disengage() if self.engaged else self._engage()
            return
        if base in DISENGAGE:
            self._disengage()
            return
        if not self.engaged or (base not in self.motion and base not in self.jaw_keys):
            return  # keys do nothing while disengaged (no surprise on engaging)
        until, _ = self.held.get(base, (-1.0, False))
        self.held[base] = (now + (self.hold_time if until >= now else self.first_hold), fast)
        if base in self.jaw_keys:
            self.jaw = self.jaw_keys[base]

    def _engage(self) -> None:
        self.engaged, self._stop_pending, self._idle_sent = True, False, False
        self.held.clear()

    def _disengage(self) -> None:
        if self.engaged:
            self.engaged, self._stop_pending = False, True
        self.held.clear()

    def fault(self, reason: str) -> None:
        """Reading the keyboard failed: stop once, disengage (space needed again)."""
        self.last_fault = reason
        self._disengage()

    def set_hold(self, values: dict[int, float]) -> None:
        if JAW in values and self.task == GAUZE_RETRIEVE:
            self.jaw = values[JAW]

    def stop_command(self) -> np.ndarray:
        a = np.zeros(self.act_dim)
        if self.task == GAUZE_RETRIEVE and self.jaw is not None:
            a[JAW] = self.jaw
        return a

    def action(self, now: float) -> np.ndarray | None:
        if not self.engaged:
            if self._stop_pending:
                self._stop_pending = False
                return self.stop_command()
            return None
        for key in [k for k, (until, _) in self.held.items() if until < now]:
            del self.held[key]
        if not self.held:
            if self._idle_sent:
                return None
            self._idle_sent = True
            return self.stop_command()
        self._idle_sent = False
        a = self.stop_command()
        for key, (_, fast) in self.held.items():
            if key in self.motion:
                component, direction = self.motion[key]
                a[component] += direction * (self.fast if fast else self.speed)
        return np.clip(a, -1.0, 1.0)

    def driving(self, now: float) -> bool:
        """Engaged and a key held now: the operator is asking to drive."""
        return self.engaged and any(until >= now for until, _ in self.held.values())

    def reset(self, keep_engaged: bool = False) -> None:
        """A new lease: nothing pending. `keep_engaged` (the engagement asked for this lease): an
        engaged mapper stays engaged with its held keys; otherwise disengaged, keys forgotten."""
        self._stop_pending, self._idle_sent = False, False
        if not (keep_engaged and self.engaged):
            self.engaged = False
            self.held.clear()

    def status(self) -> str:
        if self.engaged:
            keys = ",".join(sorted(self.held)) or "no key"
            return f"keyboard ENGAGED ({keys}); space to disengage"
        fault = f" [{self.last_fault}]" if self.last_fault else ""
        return f"keyboard idle{fault}: space to engage"


class KeyDecoder:
    """Terminal bytes -> key names: printable characters as typed ("w", "W", "1"), "space",
    "enter", "esc", "backspace", "tab", arrows "up"/"down"/"left"/"right" (with Shift: "UP", ...).
    A lone ESC is reported once `esc_timeout` passes without the rest of a sequence."""

    ARROWS = {"A": "up", "B": "down", "C": "right", "D": "left"}

    def __init__(self, esc_timeout: float = 0.05):
        self.buf = bytearray()
        self.esc_timeout = esc_timeout
        self._esc_at: float | None = None

    def feed(self, data: bytes, now: float) -> list[str]:
        self.buf += data
        keys = []
        while self.buf:
            b = self.buf[0]
            if b == 0x1B:
                n, key = self._escape()
                if n == 0:  # incomplete: wait for more (or the timeout)
                    if self._esc_at is None:
                        self._esc_at = now
                    if now - self._esc_at < self.esc_timeout:
                        break
                    n, key = 1, "esc"  # a lone ESC (or a sequence that never completed)
                self._esc_at = None
                del self.buf[:n]
                if key:
                    keys.append(key)
                continue
            del self.buf[0]
            if b == 0x20:
                keys.append("space")
            elif b in (0x0D, 0x0A):
                keys.append("enter")
            elif b in (0x7F, 0x08):
                keys.append("backspace")
            elif b == 0x09:
                keys.append("tab")
            elif 0x21 <= b < 0x7F:
                keys.append(chr(b))
            # other control bytes and non-ASCII are ignored
        return keys

    def flush(self, now: float) -> list[str]:
        """Keys that complete by timing out (a lone ESC)."""
        return self.feed(b"", now)

    def _escape(self) -> tuple[int, str | None]:
        """(bytes used, key) of the escape sequence at the buffer's start; (0, None) = incomplete."""
        buf = self.buf
        if len(buf) < 2:
            return 0, None
        intro = chr(buf[1])
        if intro == "O":  # SS3: application-mode arrows
            if len(buf) < 3:
                return 0, None
            return 3, self.ARROWS.get(chr(buf[2]))
        if intro != "[":
            return 1, "esc"  # ESC then an ordinary key: both count
        for i in range(2, len(buf)):
            c = buf[i]
            if 0x40 <= c <= 0x7E:  # final byte of a CSI sequence
                params, final = buf[2:i].decode(errors="replace"), chr(c)
                key = self.ARROWS.get(final)
                if key and ";" in params and params.rsplit(";", 1)[1] in ("2", "4", "6", "8"):
                    key = key.upper()  # a Shift modifier
                return i + 1, key
            if not 0x20 <= c <= 0x3F:
                return i, None  # malformed: drop it
        return 0, None


class KeyboardDevice(HumanDevice):
    """The keyboard of the terminal on `stream` (stdin) as a station `Device` (module docstring)."""

    name = "keyboard"

    def __init__(self, task: str, stream=None, *, clock=time.monotonic, poll: float = 0.02,
                 quiet: bool = False, **mapper_options):
        super().__init__(task, KeyboardMapper(task, **mapper_options), clock)
        stream = sys.stdin if stream is None else stream
        try:
            self.fd = stream if isinstance(stream, int) else stream.fileno()
        except (AttributeError, ValueError, OSError) as exc:
            raise RuntimeError(f"keyboard device: stdin has no file descriptor ({exc})") from None
        if not os.isatty(self.fd):
            raise RuntimeError("keyboard device needs a terminal: stdin is not a TTY "
                               "(run `proctor attach --device keyboard` in an interactive terminal, not in a pipe)")
        import termios

        self._termios = termios
        self._saved = termios.tcgetattr(self.fd)
        mode = termios.tcgetattr(self.fd)
        mode[3] &= ~(termios.ICANON | termios.ECHO)  # lflags: no line buffering, no echo; ISIG stays (Ctrl-C)
        mode[6][termios.VMIN], mode[6][termios.VTIME] = 1, 0
        termios.tcsetattr(self.fd, termios.TCSANOW, mode)
        atexit.register(self._restore)
        self.poll = poll
        self.decoder = KeyDecoder()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="keyboard-reader", daemon=True)
        self._thread.start()
        if not quiet:
            print(f"[keyboard] {HELP[self.task]}", file=sys.stderr, flush=True)

    @property
    def engaged(self) -> bool:
        """Engaged with space and holding a key: the operator asks to drive (module docstring)."""
        with self.lock:
            return self.mapper.driving(self.clock())

    def _restore(self) -> None:
        if self._saved is not None:
            try:
                self._termios.tcsetattr(self.fd, self._termios.TCSADRAIN, self._saved)
            except Exception:  # the terminal may be gone
                pass
            self._saved = None

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._restore()

    def _keys(self, keys: list[str], now: float) -> None:
        if keys:
            with self.lock:
                for key in keys:
                    self.mapper.on_key(key, now)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([self.fd], [], [], self.poll)
                now = self.clock()
                if not readable:
                    self._keys(self.decoder.flush(now), now)
                    continue
                data = os.read(self.fd, 256)
                if not data:
                    raise EOFError("end of input (terminal closed)")
                self._keys(self.decoder.feed(data, now), now)
        except Exception as exc:
            if not self._stop.is_set():
                log.warning("keyboard reader failed: %r", exc)
                with self.lock:
                    self.mapper.fault(f"keyboard error: {exc!r}")


def make_keyboard(task: str, **_) -> KeyboardDevice:
    """`DEVICES["keyboard"]`: the terminal's keyboard on stdin."""
    return KeyboardDevice(task)
