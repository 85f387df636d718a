"""Issue 14: `anchorbot up` on one machine is closed by default. Its bus is a Zenoh Unix socket in
this user's 0700 runtime directory (tools/ops/local_bus.py), no process of the run listens on TCP, and
`anchorbot follow` finds the bus without flags. Before, every service listened on 127.0.0.1 TCP
and any local process could put cmd/velocity, anchor/interest and op/**."""
from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

from anchorbot.tools.ops import local_bus
from tests.synthetic_scans import write_scan_folder

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]
ROOT = Path(__file__).resolve().parents[1]


def _tree(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    kids = [int(p) for p in out]
    return [pid] + [q for k in kids for q in _tree(k)]


def _tcp_listeners(pids: list[int]) -> list[str]:
    """TCP sockets in LISTEN state held by the processes (from /proc: no tools needed)."""
    inodes = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if f[3] == "0A":
                inodes[f[9]] = f[1]
    held = []
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:[") and target[8:-1] in inodes:
                    held.append(f"pid {pid} listens on {inodes[target[8:-1]]}")
        except OSError:
            continue
    return held


def test_up_is_closed_by_default_and_follow_finds_it(tmp_path):
    runtime = tmp_path / "rt"
    runtime.mkdir(mode=0o700)
    robot = "lb" + uuid.uuid4().hex[:6]
    env = dict(os.environ, XDG_RUNTIME_DIR=str(runtime), ANCHORBOT_ROBOT__NAME=robot, PYTHONPATH=str(ROOT))
    scans = write_scan_folder(tmp_path / "walk", n_scans=200)
    up = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(scans), "--headless",
                           "--log-dir", str(tmp_path / "logs")], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        for line in up.stdout:
            lines.append(line)
            if "anchoring:up" in line and "base:up" in line and "percept/legs=" in line:
                ready.set()
    threading.Thread(target=read, daemon=True).start()
    try:
        assert ready.wait(60), "".join(lines[-5:])
        folder = local_bus.bus_dir(robot, runtime / "anchorbot", create=False)
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
        assert local_bus.find(robot, runtime / "anchorbot") is not None
        assert _tcp_listeners(_tree(up.pid)) == []
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.operator", "follow", "nearest", "--timeout", "10"],
                             cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "anchoring accepted" in out.stderr, out.stderr
        # another user's process cannot even reach the socket: its directory is 0700 (checked above);
        # without this user's runtime dir the CLI finds no robot
        other = dict(env, XDG_RUNTIME_DIR=str(tmp_path / "elsewhere"))
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.operator", "follow", "nearest", "--timeout", "1"],
                             cwd=ROOT, env=other, capture_output=True, text=True, timeout=60)
        assert out.returncode == 1, out.stderr
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            up.kill()


def test_a_planted_bus_directory_is_refused(tmp_path):
    base = tmp_path / "anchorbot"
    (base / "bus-x").mkdir(parents=True)
    os.chmod(base / "bus-x", 0o777)
    assert local_bus.find("x", base) is None  # open to others: not trusted
    local_bus.bus_dir("x", base)  # ours: tightened
    assert stat.S_IMODE((base / "bus-x").stat().st_mode) == 0o700
