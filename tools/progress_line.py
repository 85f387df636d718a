"""A progress line on stderr that suits where stderr goes: on a terminal one line redrawn in place
(carriage return, at most every tty_period_s); elsewhere (a log file, a pipe) plain lines, at most
one every plain_period_s, so a long run leaves a readable log instead of thousands of '\\r' updates.

No library in requirements.lock does this (tqdm is not locked); this is the small own one."""
from __future__ import annotations

import sys
import threading
import time
from typing import Callable, TextIO


class ProgressLine:
    """update(text) shows progress; message(text) prints a line of its own; close() ends the bar."""

    def __init__(self, stream: TextIO | None = None, enabled: bool = True, tty_period_s: float = 0.25,
                 plain_period_s: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = _isatty(self.stream) if tty is None else tty
        self.period_s = tty_period_s if self.tty else plain_period_s
        self.clock = clock
        self._last: float | None = None
        self._width = 0  # of the line drawn in place (a shorter one is padded over it)
        self._open = False  # a line is drawn in place and not yet ended
        self._lock = threading.Lock()

    def update(self, text: str, force: bool = False) -> None:
        """Show `text` as the current progress (skipped if the last one is younger than the period)."""
        if not self.enabled:
            return
        with self._lock:
            now = self.clock()
            if not force and self._last is not None and now - self._last < self.period_s:
                return
            self._last = now
            if self.tty:
                pad = " " * max(self._width - len(text), 0)
                self._write("\r" + text + pad)
                self._width, self._open = len(text), True
            else:
                self._write(text + "\n")

    def message(self, text: str) -> None:
        """A line that stays (a finished run, a warning), below or instead of the progress line."""
        if not self.enabled:
            return
        with self._lock:
            if self._open:
                self._write("\r" + " " * self._width + "\r")
                self._open, self._width = False, 0
            self._write(text + "\n")

    def close(self, text: str | None = None) -> None:
        """End the progress line (with a last text, shown whatever the period)."""
        if text is not None:
            self.update(text, force=True)
        if not self.enabled:
            return
        with self._lock:
            if self._open:
                self._write("\n")
                self._open, self._width = False, 0

    def _write(self, s: str) -> None:
        try:
            self.stream.write(s)
            self.stream.flush()
        except (OSError, ValueError):  # a closed terminal or pipe must not stop the work
            self.enabled = False


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False
