"""A harness that plays systemd's side of the notify protocol for a real service process.

The test binds a unix datagram socket, starts `python -m anchorbot.services.anchoring` (and the base service,
and the machine's router `python -m anchorbot.tools.ops.router`) with NOTIFY_SOCKET pointing at it and WATCHDOG_USEC set, as systemd would for the units in deploy/,
and checks READY=1, WATCHDOG=1 at half the watchdog period, and STOPPING=1 plus exit code 0 on
SIGTERM. systemd itself never runs.
"""
from __future__ import annotations

import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from anchorbot.tools.ops import launcher
from tests.net_support import free_port
from tests.synthetic_scans import write_scan_folder

pytestmark = pytest.mark.zenoh
ROOT = Path(__file__).resolve().parents[1]
WATCHDOG_USEC = 400_000  # -> a ping every 0.2 s


class NotifySocket:
    """systemd's end: collects (monotonic time, line) for every datagram."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.lines: list[tuple[float, str]] = []

    def pump(self, until, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            now = time.monotonic()
            self.lines += [(now, line) for line in data.decode().splitlines()]
            if until(self):
                return True
        return until(self)

    def times(self, line: str) -> list[float]:
        return [t for t, l in self.lines if l == line]

    def close(self) -> None:
        self.sock.close()


def start(argv: list[str], notify: Path, extra: dict[str, str]) -> subprocess.Popen:
    port = free_port()
    base = {k: v for k, v in os.environ.items() if k != "WATCHDOG_PID"}
    env = dict(base, PYTHONPATH=str(ROOT), NOTIFY_SOCKET=str(notify), WATCHDOG_USEC=str(WATCHDOG_USEC),
               ANCHORBOT_CONFIG=str(ROOT / "config" / "sim.toml"), ANCHORBOT_ROBOT__NAME=f"notify{os.getpid()}",
               ANCHORBOT_ZENOH__LISTEN=f'["tcp/127.0.0.1:{port}"]',
               ANCHORBOT_ZENOH__CONNECT=f'["tcp/127.0.0.1:{port}"]', **extra)
    return launcher.spawn([sys.executable, "-m", *argv], subprocess.PIPE, env, ROOT, new_session=False, stdin=None,
                          stderr=subprocess.PIPE, text=True)


@pytest.fixture()
def scans(tmp_path) -> Path:
    return write_scan_folder(tmp_path / "scans", n_scans=20)


@pytest.mark.parametrize("service", ["anchoring", "base", "router"])
def test_ready_watchdog_and_clean_stop(tmp_path, scans, service):
    notify = NotifySocket(tmp_path / "notify.sock")
    argv = {"anchoring": ["anchorbot.services.anchoring"], "base": ["anchorbot.services.base", "--scans", str(scans), "--loop"],
            "router": ["anchorbot.tools.ops.router", "--config", str(ROOT / "config" / "zenoh-router-pc1.json5"),
                       "--listen", f"tcp/127.0.0.1:{free_port()}"]}[service]
    child = start(argv, notify.path, {})
    try:
        assert notify.pump(lambda n: n.times("READY=1"), 30.0), f"no READY=1: {child.stderr.read() if child.poll() is not None else ''}"
        ready = notify.times("READY=1")[0]
        assert notify.pump(lambda n: len([t for t in n.times("WATCHDOG=1") if t > ready]) >= 6, 10.0)
        pings = [t for t in notify.times("WATCHDOG=1") if t >= ready - 0.05]
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        expected = WATCHDOG_USEC / 2 / 1e6
        assert expected * 0.5 <= statistics.median(gaps) <= expected * 1.5, gaps
        assert max(gaps) < WATCHDOG_USEC / 1e6, "a ping came later than the watchdog period"
        child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=10) == 0, child.stderr.read()
        assert notify.pump(lambda n: n.times("STOPPING=1"), 2.0)
        assert notify.times("STOPPING=1")[0] > ready
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        notify.close()


def test_no_watchdog_pings_for_another_pid(tmp_path):
    """WATCHDOG_PID names the process systemd watches; a child with another pid must not ping."""
    notify = NotifySocket(tmp_path / "notify.sock")
    child = start(["anchorbot.services.anchoring"], notify.path, {"WATCHDOG_PID": "1"})
    try:
        assert notify.pump(lambda n: n.times("READY=1"), 30.0)
        notify.pump(lambda n: False, 0.8)
        assert notify.times("WATCHDOG=1") == []
        child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=10) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        notify.close()


def test_the_router_logs_links_and_tokens_up_and_down(tmp_path):
    """A client connecting and leaving shows in the router's log (journal) as link and token lines."""
    zenoh = pytest.importorskip("zenoh")
    import json
    port = free_port()
    notify = NotifySocket(tmp_path / "notify.sock")
    child = start(["anchorbot.tools.ops.router", "--config", str(ROOT / "config" / "zenoh-router-pc1.json5"),
                   "--listen", f"tcp/127.0.0.1:{port}"], notify.path, {})
    try:
        assert notify.pump(lambda n: n.times("READY=1"), 30.0)
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        s = zenoh.open(c)
        token = s.liveliness().declare_token("anchorbot/notify/health/alive/probe")
        time.sleep(0.3)
        token.undeclare()
        s.close()
        time.sleep(0.3)
        child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=10) == 0
        log = child.stderr.read()
        for line in ("link up: ", "link down: ", "transport up: ", "transport down: ",
                     "liveliness up: anchorbot/notify/health/alive/probe",
                     "liveliness down: anchorbot/notify/health/alive/probe", "stopped"):
            assert line in log, f"{line!r} not in the router's log:\n{log}"
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        notify.close()
