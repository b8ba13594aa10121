"""Progress of long jobs (`proctor train`, `proctor experiment`): a tqdm bar on a terminal, plain
lines when the output is not one (a log file, a pipe, CI).

`Progress(total, unit, label)` counts work done (env steps); `update_to(done)` moves it, `note(text)`
prints a line above the bar (or a plain line), `set_status(text)` sets the text after the counts
(e.g. "cells 3/12"). Off a terminal a plain line `[label] done/total unit (pct%), rate unit/s, ETA
h:mm:ss` is printed each time another `plain_every` of the total is done, and once at the end.
"""
from __future__ import annotations

import sys
import time

#: the fraction of the total between two plain progress lines
PLAIN_EVERY = 0.1


def is_terminal(stream) -> bool:
    """Whether `stream` is a terminal (bars), not a file or pipe (plain lines)."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # closed
        return False


def format_eta(seconds: float | None) -> str:
    """h:mm:ss, or "?" when unknown."""
    if seconds is None or seconds != seconds or seconds < 0 or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """A progress bar on a terminal, plain lines elsewhere (see the module docstring)."""

    def __init__(self, total: int, unit: str, label: str, stream=None, terminal: bool | None = None,
                 plain_every: float = PLAIN_EVERY, initial: int = 0):
        self.total, self.unit, self.label = max(int(total), 0), unit, label
        self.stream = stream if stream is not None else sys.stdout
        self.terminal = is_terminal(self.stream) if terminal is None else terminal
        self.plain_every = plain_every
        self.done = self.start = int(initial)
        self.status = ""
        self.t0 = time.monotonic()
        self._next_plain = self._plain_mark_after(self.done)
        self._bar = None
        self._closed = False
        if self.terminal:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, initial=self.done, unit=f" {unit}", desc=label, file=self.stream,
                             dynamic_ncols=True, unit_scale=True, mininterval=0.5, leave=True)

    def _plain_mark_after(self, done: int) -> int:
        step = max(1, int(self.total * self.plain_every))
        return (done // step + 1) * step

    def rate(self) -> float:
        """Units per second since this Progress started (0 before any)."""
        elapsed = time.monotonic() - self.t0
        return (self.done - self.start) / elapsed if elapsed > 0 else 0.0

    def eta(self) -> float | None:
        """Seconds left at the current rate (None before any progress)."""
        rate = self.rate()
        return (self.total - self.done) / rate if rate > 0 else None

    def plain_line(self) -> str:
        pct = 100.0 * self.done / self.total if self.total else 100.0
        status = f" {self.status}" if self.status else ""
        return (f"[{self.label}] {self.done}/{self.total} {self.unit} ({pct:.0f}%){status}, "
                f"{self.rate():.1f} {self.unit}/s, ETA {format_eta(self.eta())}")

    def update_to(self, done: int) -> None:
        """The work done so far (never goes back)."""
        done = min(int(done), self.total) if self.total else int(done)
        if done <= self.done:
            return
        if self._bar is not None:
            self._bar.update(done - self.done)
        self.done = done
        if self._bar is None and self.done >= self._next_plain and self.done < self.total:
            self._print(self.plain_line())
            self._next_plain = self._plain_mark_after(self.done)

    def set_status(self, text: str) -> None:
        """Text shown after the counts (the bar's postfix, or in the plain lines)."""
        self.status = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)

    def note(self, text: str) -> None:
        """A line of its own, above the bar on a terminal."""
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            self._print(text)

    def close(self) -> None:
        """The end: the bar stays on screen, or a last plain line."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        else:
            self._print(self.plain_line())

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
