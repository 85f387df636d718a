"""A real service process: SIGTERM and SIGINT stop it within 1 s; systemd notify over a fake NOTIFY_SOCKET."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.zenoh
ROOT = Path(__file__).resolve().parents[1]

# A service with a Zenoh session, a callback subscriber and a timer: the case that hangs at exit
# when a session is left open.
CHILD = textwrap.dedent("""
    import logging, sys
    from anchorbot.common import keys
    from anchorbot.common.runtime import Service, ServiceSpec, configure_logging
    from anchorbot.common.transport import ZenohTransport
    configure_logging("INFO")
    spec = ServiceSpec("demo", inputs={keys.LASER_SCAN: lambda s, m: None}, outputs=[keys.LEG_PERCEPTS])
    with ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], multicast_scouting=False) as t:
        service = Service(spec, t, "proc")
        service.every(0.05, lambda s: None)
        rc = service.run()
    print(f"exited stopped_in_s={service.stopped_in_s:.4f}", flush=True)
    sys.exit(rc)
""")


def start_child(env_extra: dict[str, str] | None = None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env_extra or {}))
    return subprocess.Popen([sys.executable, "-c", CHILD], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_running(child: subprocess.Popen, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = child.stderr.readline()
        if "service demo running" in line:
            return
        if not line and child.poll() is not None:
            break
    child.kill()
    pytest.fail(f"child never reported running: {child.stderr.read()}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_service_within_one_second(sig):
    child = start_child()
    try:
        wait_running(child)
        time.sleep(0.2)
        t0 = time.monotonic()
        child.send_signal(sig)
        rc = child.wait(5)
        elapsed = time.monotonic() - t0
    finally:
        if child.poll() is None:
            child.kill()
    out = child.stdout.read()
    assert rc == 0, child.stderr.read()
    assert "exited stopped_in_s=" in out
    assert elapsed < 1.0, f"process took {elapsed:.3f} s to exit after {sig.name}"


def _recv_until(sock: socket.socket, wanted: str, timeout: float, log: list[str]) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sock.settimeout(max(end - time.monotonic(), 0.01))
        try:
            data = sock.recv(4096).decode()
        except socket.timeout:
            break
        log.extend(data.split("\n"))
        if wanted in data.split("\n"):
            return True
    return False


@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_notify_socket_gets_ready_watchdog_and_stopping(tmp_path, abstract):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"anchorbot-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        notify = "@" + name
    else:
        path = Path("/tmp") / f"ab-notify-{uuid.uuid4().hex[:12]}.sock"
        sock.bind(str(path))
        notify = str(path)
    child = start_child({"NOTIFY_SOCKET": notify, "WATCHDOG_USEC": "100000"})
    lines: list[str] = []
    try:
        assert _recv_until(sock, "READY=1", 10, lines), lines
        assert _recv_until(sock, "WATCHDOG=1", 2, lines), lines
        n0 = lines.count("WATCHDOG=1")
        time.sleep(0.3)  # interval 50 ms (half of WATCHDOG_USEC)
        assert _recv_until(sock, "WATCHDOG=1", 1, lines)
        child.send_signal(signal.SIGTERM)
        assert _recv_until(sock, "STOPPING=1", 2, lines), lines
        assert child.wait(5) == 0
    finally:
        if child.poll() is None:
            child.kill()
        sock.close()
        if not abstract:
            path.unlink(missing_ok=True)
    assert lines.count("WATCHDOG=1") >= n0 + 3
    assert lines.index("READY=1") < lines.index("STOPPING=1")
