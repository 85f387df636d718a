"""tools/ops/launcher.py's spawn, reap and service_argv: the one way up, experiment and the test
harnesses start and stop processes (issue 13)."""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from anchorbot.common.system_graph import SystemGraphError
from anchorbot.tools.ops import launcher

ROOT = Path(__file__).resolve().parents[1]


def test_service_argv_names_only_services_of_the_graph():
    assert launcher.service_argv("sim", "--setup", "1") == [sys.executable, "-m", "anchorbot.services.sim", "--setup", "1"]
    for name in ("operator", "router-pc1", "nobody"):
        with pytest.raises(SystemGraphError):
            launcher.service_argv(name)


def test_spawn_runs_argv_itself_and_reap_stops_it():
    code = ("import os, signal, sys, time\n"
            "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
            "print('pid', os.getpid(), flush=True)\n"
            "time.sleep(60)\n")
    proc = launcher.spawn([sys.executable, "-c", code], subprocess.PIPE, {}, ROOT)
    # the wrapper has exec'd argv in the same process: the pid up and the tests see is the service's
    assert proc.stdout.readline().split() == [b"pid", str(proc.pid).encode()]
    assert launcher.reap(proc, 10.0) == 0


def test_reap_kills_what_ignores_sigterm():
    code = "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('ready', flush=True)\ntime.sleep(60)\n"
    proc = launcher.spawn([sys.executable, "-c", code], subprocess.PIPE, {}, ROOT)
    assert proc.stdout.readline().strip() == b"ready"
    assert launcher.reap(proc, 0.2) == -signal.SIGKILL
