"""tools/progress_line.py: redrawn in place on a terminal, plain lines at most every period in a log
(the experiment wrote thousands of carriage-return updates into log files, issue 13)."""
from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

from tools.progress_line import ProgressLine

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
    assert out.getvalue() == ("\ra long progress text" + "\rshort" + " " * 15 + "\r" + " " * 5 + "\r"
                              + "run 1: ok\n")


def test_disabled_writes_nothing():
    out = io.StringIO()
    line = ProgressLine(out, enabled=False, tty=True)
    line.update("x")
    line.message("y")
    line.close("z")
    assert out.getvalue() == ""


def test_the_experiments_progress_is_plain_when_stderr_is_a_file(tmp_path):
    code = ("import sys, time\n"
            "from tools.experiment import Progress, RunConfig\n"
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
