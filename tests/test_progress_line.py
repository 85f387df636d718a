"""tools/progress_line.py: redrawn in place on a terminal, plain lines at most every period in a log
(the experiment wrote thousands of carriage-return updates into log files, issue 13)."""
from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

from anchorbot.tools.progress_line import ProgressLine

ROOT = Path(__file__).resolve().parents[1]


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_a_log_gets_plain_lines_at_most_one_per_period():
    out, clock = io.StringIO(), Clock()
    line = ProgressLine(out, plain_period_s=10.0, clock=clock, tty=False)
    for i in range(1000):  # 100 s of updates at 10 Hz
        clock.t = i * 0.1
        line.update(f"step {i}")
    line.message("run 1: ok")
    line.close("done")
    text = out.getvalue()
    assert "\r" not in text
    assert text.splitlines() == [f"step {i}" for i in range(0, 1000, 100)] + ["run 1: ok", "done"]


def test_a_terminal_gets_one_line_redrawn_and_messages_on_lines_of_their_own():
    out, clock = io.StringIO(), Clock()
    line = ProgressLine(out, tty_period_s=0.25, clock=clock, tty=True)
    line.update("a long progress text")
    clock.t = 0.1
    line.update("skipped")  # younger than the period
    clock.t = 0.5
    line.update("short")
    line.message("run 1: ok")
    line.close()
    text = out.getvalue()
    assert text.startswith("\ra long progress text\rshort" + " " * 15), "redrawn in place, padded over"
    assert "skipped" not in text
    assert "\rrun 1: ok\n" in text, "the message on a line of its own"
    assert text.endswith("short\n"), "the bar drawn again below the message and kept at the end"
    assert text.count("\n") == 2


def test_a_log_file_gets_a_bounded_number_of_plain_lines(tmp_path):
    clock = Clock()
    path = tmp_path / "err.log"
    with open(path, "w") as f:  # a real file: no terminal, detected as such
        line = ProgressLine(f, clock=clock)  # the default 10 s period
        for i in range(36_000):  # an hour of updates at 10 Hz
            clock.t = i * 0.1
            line.update(f"scan {i}")
        line.close("all scans")
    text = path.read_text()
    lines = text.splitlines()
    assert "\r" not in text
    assert 300 <= len(lines) <= 362, len(lines)  # about one line per 10 s, and the last one
    assert lines[0] == "scan 0" and lines[-1] == "all scans"


def test_disabled_writes_nothing():
    out = io.StringIO()
    line = ProgressLine(out, enabled=False, tty=True)
    line.update("x")
    line.message("y")
    line.close("z")
    assert out.getvalue() == ""


def test_the_experiments_progress_is_plain_when_stderr_is_a_file(tmp_path):
    code = ("import sys, time\n"
            "from anchorbot.tools.eval.experiment import Progress, RunConfig\n"
            "p = Progress(2, 10.0, True)\n"
            "for i in range(50):\n"
            "    p.tick(RunConfig(setup=1, seed=0), 1_000_000_000_000_000_000 + i * 10**8)\n"
            "p.finish({'setup': 1, 'seed': 0, 'ok': True, 'sim_s': 5, 'wall_s': 1})\n"
            "p.line.close()\n")
    err = tmp_path / "err.log"
    with open(err, "w") as f:
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, stderr=f, check=True, timeout=60)
    lines = err.read_text().splitlines()
    assert "\r" not in err.read_text()
    assert lines[0].startswith("experiment [") and "run setup 1 seed 0: ok (5 sim s in 1 s)" in lines
    assert len(lines) <= 3, lines


def test_a_last_text_of_several_lines_is_drawn_once_on_a_terminal():
    out = io.StringIO()
    line = ProgressLine(out, tty_period_s=0.0, clock=Clock(), tty=True)
    line.update("export [....] 0 s")
    line.close("export [####] 60 s\n  (277 scans, P1 guide)")
    text = out.getvalue()
    assert text.count("(277 scans, P1 guide)") == 1, repr(text)
    assert text.endswith("export [####] 60 s\n  (277 scans, P1 guide)\n"), repr(text)
