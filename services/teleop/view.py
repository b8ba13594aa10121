"""Station view: what the operator sees of the actor they drive (its camera and its state).

    proctor attach --actor a1 --device keyboard --view terminal
    proctor attach --actor a1 --device joystick --view png --view-png station.png

The camera image comes from the actor's `frame` stream (`P/actor/{id}/frame`, HxWx3 uint8; the
actor renders it only while someone subscribes, at most `--frame-rate` a second, unless started
with `proctor actor --frames off`), the state line
from its `state` messages plus the device's status (engaged, fault, ...):

- `TerminalView`: the image drawn with ANSI 24-bit colour half blocks (one character cell = two
  pixels: U+2580 "upper half block" with foreground = upper pixel, background = lower pixel),
  downsampled (nearest pixel) to fit, and a state line. On a TTY it takes the top of the alternate
  screen and confines the station's log lines to a scroll region below it; `close()` restores the
  terminal.
- `PngView`: the latest frame with the state as caption (matplotlib Agg), written atomically
  (temporary file + rename) to a PNG, at most `max_rate` times per second.
- `StationView`: a thread that polls the latest frame and state and redraws at most `max_rate`
  times per second when something changed, so drawing never delays the control loop.
"""
from __future__ import annotations

import logging
import os
import shutil
import sys
import threading
import time

import numpy as np

log = logging.getLogger("proctor.teleop.view")

UPPER_HALF = "\u2580"
RESET = "\x1b[0m"
VIEWS = ("none", "terminal", "png")
#: terminal lines of the state caption under the image
CAPTION_ROWS = 2


# --------------------------------------------------------------------------- pure functions


def fit(height: int, width: int, cols: int, rows: int) -> tuple[int, int]:
    """Pixel size (h, w) of an image drawn in at most `cols` x `rows` cells (2 pixels per cell
    vertically), keeping its aspect ratio; h is even."""
    if height < 1 or width < 1:
        raise ValueError(f"empty image {height}x{width}")
    scale = min(cols / width, 2 * rows / height)
    w = max(1, min(cols, int(round(width * scale))))
    h = max(2, min(2 * rows, int(round(height * scale))))
    return h - (h % 2), w


def downsample(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-pixel resample (the pixel at each output cell's centre)."""
    H, W = image.shape[:2]
    ys = np.minimum(((np.arange(height) + 0.5) * H / height).astype(int), H - 1)
    xs = np.minimum(((np.arange(width) + 0.5) * W / width).astype(int), W - 1)
    return image[ys][:, xs]


def halfblock_lines(image: np.ndarray, cols: int, rows: int) -> list[str]:
    """The image as lines of ANSI 24-bit half blocks, fitting `cols` x `rows` cells.

    Each cell is U+2580 with foreground = the upper pixel and background = the lower pixel; a
    colour is only re-sent when it changes along the line; every line ends with a reset."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"expected an HxWx3 image, got shape {img.shape}")
    img = img[:, :, :3].astype(np.uint8)
    h, w = fit(img.shape[0], img.shape[1], cols, rows)
    small = downsample(img, h, w)
    lines = []
    for r in range(0, h, 2):
        upper, lower = small[r], small[r + 1]
        parts, fg, bg = [], None, None
        for x in range(w):
            u, lo = tuple(int(v) for v in upper[x]), tuple(int(v) for v in lower[x])
            if u != fg:
                parts.append("\x1b[38;2;%d;%d;%dm" % u)
                fg = u
            if lo != bg:
                parts.append("\x1b[48;2;%d;%d;%dm" % lo)
                bg = lo
            parts.append(UPPER_HALF)
        parts.append(RESET)
        lines.append("".join(parts))
    return lines


def _num(v, fmt="{:.2f}"):
    try:
        return fmt.format(float(v))
    except (TypeError, ValueError):
        return "?"


def state_line(state: dict | None, status: str = "") -> str:
    """One line about the actor: id, task, mode/holder/epoch, episode/step, task details, device."""
    if state is None:
        return "waiting for the actor's state" + (f" | {status}" if status else "")
    info = state.get("info") or {}
    parts = [f"{state.get('actor', '?')} {state.get('task', '?')}",
             f"{state.get('mode', '?')} by {state.get('station', '-')} epoch {state.get('epoch', '?')}",
             f"ep {state.get('episode', '?')} step {state.get('step', '?')}"]
    if "image_position" in info:
        x, y = (list(info["image_position"]) + [None, None])[:2]
        if info.get("camera_lost"):
            parts.append("cube LOST")
        else:
            where = "in view" if info.get("in_view", True) else "OUT of view"
            parts.append(f"cube ({_num(x)}, {_num(y)}) {where}")
    if "tool_position" in info:
        p = list(info["tool_position"]) + [None] * 3
        parts.append(f"tool x {_num(p[0], '{:.1f}')} z {_num(p[2], '{:.1f}')} cm")
        parts.append("GRASPED" if info.get("grasped") else "not grasped")
        if info.get("is_success"):
            parts.append("SUCCESS")
    if "human_steps" in info:
        parts.append(f"human steps {info['human_steps']}")
    if status:
        parts.append(status)
    return " | ".join(parts)


# --------------------------------------------------------------------------- renderers


class TerminalView:
    """Draws frames and the state line on a terminal (module docstring).

    `stream`: where to write (stdout); `cols` / `rows`: the image area in cells (default: from the
    terminal size, leaving `log_rows` lines below for the station's output). `manage_screen`
    (default: whether the stream is a TTY) enters the alternate screen and sets the scroll region;
    with it off each draw simply writes the lines (tests, logs)."""

    def __init__(self, stream=None, cols: int | None = None, rows: int | None = None, *,
                 manage_screen: bool | None = None, log_rows: int = 6):
        self.stream = sys.stdout if stream is None else stream
        try:
            self._fd = self.stream.fileno()
            tty = os.isatty(self._fd)
        except (AttributeError, ValueError, OSError):
            self._fd, tty = None, False
        self.manage_screen = tty if manage_screen is None else manage_screen
        if self.manage_screen and not tty:
            raise RuntimeError("--view terminal needs stdout to be a terminal (use --view png otherwise)")
        size = shutil.get_terminal_size((80, 24))
        self.cols = cols or size.columns
        self.rows = rows or max(4, size.lines - CAPTION_ROWS - log_rows)
        self.width, self.total_rows = size.columns, size.lines
        self._tty = tty
        self._started = False
        self.draws = 0

    def _write(self, text: str) -> None:
        if self._tty and self._fd is not None:
            data = text.encode("utf-8")
            while data:  # one write call per draw keeps other output from cutting into it
                n = os.write(self._fd, data)
                data = data[n:]
        else:
            self.stream.write(text)
            self.stream.flush()

    def _start(self) -> None:
        self._started = True
        if self.manage_screen:
            top = self.rows + CAPTION_ROWS + 1  # image rows, the state lines, then the log region
            self._write(f"\x1b[?1049h\x1b[2J\x1b[{top};{max(top, self.total_rows)}r\x1b[{top};1H")

    def render(self, image: np.ndarray | None, caption: str) -> str:
        """The text of one draw (without screen management)."""
        lines = [] if image is None else halfblock_lines(image, self.cols, self.rows)
        if image is None:
            lines = ["(no camera frame yet: the actor sends frames to a view unless run with `--frames off`)"]
        if self.manage_screen:  # at most CAPTION_ROWS lines: longer ones would wrap into the log region
            caption = "\n".join(ln[: self.width] for ln in _wrap(caption, self.width).split("\n")[:CAPTION_ROWS])
        return "\n".join(lines + [caption])

    def show(self, image: np.ndarray | None, caption: str) -> None:
        if not self._started:
            self._start()
        body = self.render(image, caption)
        if self.manage_screen:
            out = ["\x1b7"]  # save the cursor (it sits in the log region)
            body_lines = body.split("\n")
            body_lines += [""] * (self.rows + CAPTION_ROWS - len(body_lines))  # clear what a longer draw left
            for i, line in enumerate(body_lines):
                out.append(f"\x1b[{i + 1};1H{line}\x1b[0m\x1b[K")
            out.append("\x1b8")
            self._write("".join(out))
        else:
            self._write(body + "\n")
        self.draws += 1

    def close(self) -> None:
        if self._started and self.manage_screen:
            self._write("\x1b[r\x1b[?1049l")
        self._started = False


class PngView:
    """Writes the latest frame with a state caption to `path` (module docstring)."""

    def __init__(self, path: str | os.PathLike, *, width_px: int = 480):
        self.path = os.fspath(path)
        self.width_px = width_px
        self.draws = 0
        directory = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(directory, exist_ok=True)

    def show(self, image: np.ndarray | None, caption: str) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        w_in = self.width_px / dpi
        fig = Figure(figsize=(w_in, w_in * 1.18), dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.15, 1.0, 0.85))
        ax.set_axis_off()
        if image is None:
            ax.imshow(np.full((8, 8, 3), 64, np.uint8))
            ax.text(4, 4, "no camera frame yet\n(unless the actor runs with --frames off)", color="white",
                    ha="center", va="center")
        else:
            ax.imshow(np.asarray(image)[:, :, :3].astype(np.uint8), interpolation="nearest")
        fig.text(0.02, 0.13, _wrap(caption, 70), fontsize=7, va="top", family="monospace")
        tmp = f"{self.path}.tmp-{os.getpid()}.png"
        fig.savefig(tmp, format="png")
        os.replace(tmp, self.path)  # a reader never sees a half-written file
        self.draws += 1

    def close(self) -> None:
        pass


def _wrap(text: str, width: int) -> str:
    out, line = [], ""
    for part in text.split(" | "):
        if line and len(line) + 3 + len(part) > width:
            out.append(line)
            line = part
        else:
            line = f"{line} | {part}" if line else part
    out.append(line)
    return "\n".join(out)


def make_renderer(kind: str, png_path: str | None = None, stream=None):
    """A renderer for `--view` (None for "none")."""
    if kind == "none":
        return None
    if kind == "terminal":
        return TerminalView(stream)
    if kind == "png":
        return PngView(png_path or "station_view.png")
    raise ValueError(f"unknown view {kind!r}; choose from {VIEWS}")


DEFAULT_RATE = {"terminal": 10.0, "png": 3.0}


class StationView:
    """The view thread: polls `poll_frame() -> frame message | None` (the latest, already decoded)
    and `get_state() -> state | None`, `get_status() -> str`, and redraws `renderer` at most
    `max_rate` times per second when the frame, the state or the status changed. Errors of the
    renderer are logged once and the view stops drawing; the station goes on."""

    def __init__(self, renderer, poll_frame, get_state, get_status=None, max_rate: float = 5.0):
        self.renderer, self.poll_frame, self.get_state = renderer, poll_frame, get_state
        self.get_status = get_status or (lambda: "")
        self.period = 1.0 / max_rate
        self.frame = None
        self.frames = 0
        self.draws = 0
        self.caption = ""
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="station-view", daemon=True)

    def start(self) -> "StationView":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        try:
            self.renderer.close()
        except Exception:  # pragma: no cover - best effort
            pass

    def draw_once(self) -> bool:
        """Poll and redraw if something changed; True if drawn."""
        msg = self.poll_frame()
        if msg is not None:
            self.frame, self.frames = msg, self.frames + 1
        state = self.get_state()
        try:
            status = self.get_status()
        except Exception as exc:
            status = f"status error {exc!r}"
        key = (id(self.frame), None if state is None else (state.get("seq"), state.get("actor")), status)
        if key == getattr(self, "_last_key", None):
            return False
        self._last_key = key
        image = None if self.frame is None else self.frame["image"]
        self.caption = state_line(state, status)
        self.renderer.show(image, self.caption)
        self.draws += 1
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                self.draw_once()
            except Exception as exc:
                self.error = repr(exc)
                log.warning("station view stopped: %r", exc)
                return
            self._stop.wait(max(0.0, self.period - (time.monotonic() - t0)))
