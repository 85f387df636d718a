"""A progress line on stderr that suits where stderr goes, drawn by tqdm: on a terminal one line
redrawn in place (at most every tty_period_s, cut to the terminal's width, messages printed above
it); elsewhere (a log file, a pipe) plain lines, at most one every plain_period_s, so a long run
leaves a readable log instead of thousands of '\\r' updates (tqdm itself would write '\\r' redraws
into a file, or nothing with disable=None)."""
from __future__ import annotations

import os
import sys
import threading
from typing import Callable, TextIO

from tqdm import tqdm


class _PlainLines:
    """The file tqdm draws on when stderr is no terminal: each redraw ('\\r' + status + padding)
    becomes a line of its own; tqdm's clearing writes (only '\\r' and spaces) are dropped."""

    def __init__(self, stream: TextIO):
        self.stream = stream

    def write(self, s: str) -> None:
        text = s.replace("\r", "").rstrip()
        if text:
            self.stream.write(text + "\n")

    def flush(self) -> None:
        self.stream.flush()


class ProgressLine:
    """update(text) shows progress; message(text) prints a line of its own; close() ends the bar.

    `clock` (seconds, for tests) replaces tqdm's timer; `tty` overrides the terminal detection."""

    def __init__(self, stream: TextIO | None = None, enabled: bool = True, tty_period_s: float = 0.25,
                 plain_period_s: float = 10.0, clock: Callable[[], float] | None = None,
                 tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = _isatty(self.stream) if tty is None else tty
        self.period_s = tty_period_s if self.tty else plain_period_s
        self.clock = clock
        self._bar: tqdm | None = None  # made on the first update: tqdm draws its first line at once
        self._lock = threading.Lock()

    def _open(self, text: str) -> tqdm:
        # cut to the terminal's width as it changes; a terminal that reports no width (a pty without a
        # size, as `script` makes) gets the whole line (tqdm would cut it, or draw nothing at -1 rows)
        sized = self.tty and _columns(self.stream) > 0
        bar = tqdm(desc=text, total=None, bar_format="{desc}", file=self.stream if self.tty else _PlainLines(self.stream),
                   mininterval=self.period_s, miniters=1, dynamic_ncols=sized, ncols=None if sized else 0,
                   nrows=None if sized else 0,
                   leave=self.tty, delay=0)
        if self.clock is not None:
            bar._time = self.clock  # tqdm's own hook for its timer (its tests use it the same way)
            bar.start_t = bar.last_print_t = self.clock()
        return bar

    def update(self, text: str, force: bool = False) -> None:
        """Show `text` as the current progress (skipped if the last one is younger than the period)."""
        if not self.enabled:
            return
        with self._lock:
            if self._bar is None:
                self._bar = self._open(text)
            elif force:
                self._bar.set_description_str(text, refresh=True)
            else:
                self._bar.set_description_str(text, refresh=False)
                self._bar.update(1)  # tqdm redraws when mininterval has passed since its last drawing

    def message(self, text: str) -> None:
        """A line that stays (a finished run, a warning), below or instead of the progress line."""
        if not self.enabled:
            return
        with self._lock:
            try:
                if self.tty and self._bar is not None:
                    tqdm.write(text, file=self.stream)  # clears the bar, writes, draws the bar again
                else:
                    self.stream.write(text + "\n")
                    self.stream.flush()
            except (OSError, ValueError):  # a closed terminal or pipe must not stop the work
                self.enabled = False

    def close(self, text: str | None = None) -> None:
        """End the progress line (with a last text, shown whatever the period; its lines after the
        first are printed below the bar, which is redrawn over its own line only)."""
        rest = None
        if text is not None:
            text, _, rest = text.partition("\n")
            self.update(text, force=True)
        with self._lock:
            if self._bar is not None:
                self._bar.close()  # a terminal keeps the last line; a log has it already
                self._bar = None
        if rest:
            self.message(rest)


def _columns(stream: TextIO) -> int:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, ValueError, OSError):
        return 0


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False
