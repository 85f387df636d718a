"""`anchorbot up` supervises its services (issue 15): a killed service is restarted with back-off
while the rest keeps working, children die with `up` (SIGHUP, SIGKILL), a second `up` of the same
robot refuses to start, and a child's settings error is printed as its paragraph (exit 2, no restart).

Real subprocesses over a real Zenoh session. Every wait is on an event (a line of `up`'s output, a
process exit via pidfd) with a bound; a unique robot name per test finds the children in /proc.
"""
from __future__ import annotations

import os
import queue
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from tests.net_support import free_port, free_udp_port
from tests.synthetic_scans import write_scan_folder

ROOT = Path(__file__).resolve().parents[1]
MARK = "ANCHORBOT_ROBOT__NAME"


class Up:
    """One `anchorbot up` child: its stdout and stderr lines, read by threads, waited on by pattern."""

    def __init__(self, args: list[str], env: dict[str, str]):
        self.proc = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.cli", "up", *args], cwd=ROOT, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        for stream, tag in ((self.proc.stdout, "out"), (self.proc.stderr, "err")):
            threading.Thread(target=self._read, args=(stream, tag), daemon=True).start()

    def _read(self, stream, tag: str) -> None:
        for line in stream:
            self.lines.put(f"{tag}: {line.rstrip()}")
        self.lines.put(f"{tag}: <eof>")

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match:
        """The first new line matching pattern; fails with everything seen if `up` ends or time runs out."""
        deadline = time.monotonic() + timeout_s
        eofs = 0
        while True:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                pytest.fail(f"no line matching {pattern!r} in {timeout_s} s:\n" + "\n".join(self.seen[-40:]))
            self.seen.append(line)
            found = re.search(pattern, line)
            if found:
                return found
            if line.endswith("<eof>"):
                eofs += 1
                if eofs == 2:
                    pytest.fail(f"anchorbot up ended (rc {self.proc.wait()}) before {pattern!r}:\n"
                                + "\n".join(self.seen[-40:]))

    def finish(self, timeout_s: float = 20.0) -> int:
        try:
            return self.proc.wait(timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


def robot_env(tmp_path: Path, **extra: str) -> tuple[str, dict[str, str]]:
    """A unique robot name (finds the children in /proc) and a private runtime dir for the lock."""
    robot = "t" + uuid.uuid4().hex[:10]
    runtime = tmp_path / "run"
    runtime.mkdir(exist_ok=True)
    return robot, dict(os.environ, **{MARK: robot, "XDG_RUNTIME_DIR": str(runtime)}, **extra)


def children_of(robot: str, exclude: set[int]) -> dict[int, str]:
    """pid -> command line of every process started with this robot name in its environment."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) in exclude:
            continue
        try:
            environ = (entry / "environ").read_bytes().split(b"\0")
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"{MARK}={robot}".encode() in environ and "anchorbot.services." in cmdline:
            found[int(entry.name)] = cmdline
    return found


def wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    """Wait (pidfd: an event, not a poll) until every pid has exited; return those still running."""
    fds = {}
    for pid in pids:
        try:
            fds[pid] = os.pidfd_open(pid)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + timeout_s
    try:
        while fds and time.monotonic() < deadline:
            ready, _, _ = select.select(list(fds.values()), [], [], max(deadline - time.monotonic(), 0.0))
            for pid in [p for p, fd in fds.items() if fd in ready]:
                os.close(fds.pop(pid))
        return [pid for pid in fds if Path(f"/proc/{pid}").exists()
                and "Z" not in Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][:1]]
    finally:
        for fd in fds.values():
            os.close(fd)


def scans_up(tmp_path: Path, env: dict[str, str], port: int, *more: str) -> Up:
    scans = tmp_path / "walk"
    if not scans.exists():
        write_scan_folder(scans, n_scans=40)
    return Up(["--scans", str(scans), "--headless", "--period", "0.3", "--port", str(port),
               "--log-dir", str(tmp_path / f"logs-{uuid.uuid4().hex[:6]}"), *more], env)


ALL_TOKENS = r"^out: .*services  anchoring:up base:up \|"


def test_restart_policy_backs_off_and_forgives_a_stable_minute():
    from anchorbot.tools.ops.launcher import RestartPolicy, exit_reason
    p = RestartPolicy()
    assert [p.delay_s(n) for n in range(1, 9)] == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0]
    assert p.failures_after(3, ran_s=59.0) == 4
    assert p.failures_after(3, ran_s=61.0) == 1
    assert exit_reason(-signal.SIGKILL) == "killed by SIGKILL" and exit_reason(1) == "exit 1"


def test_the_supervisor_restarts_with_back_off_and_gives_up_on_a_configuration_error(tmp_path):
    """The launcher on its own, with the clock passed in: real processes, waited on by proc.wait."""
    from anchorbot.tools.ops.launcher import Child, Supervisor

    crash = Child("crash", [sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"], tmp_path / "crash.log")
    config = Child("config", [sys.executable, "-c", "import sys; print('x: Invalid setting a.b'); sys.exit(2)"],
                   tmp_path / "config.log")
    sup = Supervisor([crash, config], dict(os.environ), ROOT)
    assert [e.kind for e in sup.start_all(0.0)] == ["started", "started"]
    crash.proc.wait(20), config.proc.wait(20)
    events = {e.child.name: e for e in sup.tick(0.1)}
    assert events["crash"].kind == "down" and "DOWN (exit 3); restart 1 in 0.5 s; its last line: boom" \
        in events["crash"].text
    assert events["config"].kind == "config_error" and events["config"].text == "x: Invalid setting a.b"
    assert sup.tick(0.5) == [] and crash.restart_at_s == pytest.approx(0.6)
    assert [e.kind for e in sup.tick(0.6)] == ["started"] and crash.restarts == 1
    crash.proc.wait(20)
    assert "restart 2 in 1.0 s" in sup.tick(0.7)[0].text  # doubled
    assert [e.kind for e in sup.tick(1.7)] == ["started"]
    crash.proc.wait(20)
    assert "restart 3 in 0.5 s" in sup.tick(70.0)[0].text  # seen dead 68 s after its start: a stable minute, forgiven
    assert "--- anchorbot: restart 2 of crash (the last run ended: exit 3) ---" in crash.log_path.read_text()
    assert config.restarts == 0 and config.given_up
    sup.stop_all()


def test_the_dashboard_shows_a_service_without_its_token_as_down():
    """Its last Health said 'running' for as long as the dashboard ran; the token's loss wins."""
    from anchorbot.common import messages as m
    from anchorbot.tools.ops.dashboard_state import DashboardView, build_snapshot

    view = DashboardView("sim")
    view.ingest("health/status/vision", m.Health(stamp_ns=1, service="vision"), received_ns=1)
    view.set_alive("vision", True)
    assert build_snapshot(view, 2)["services"][0]["state"] == "running"
    view.set_alive("vision", False)
    assert build_snapshot(view, 3)["services"][0]["state"] == "down"
    view.set_alive("vision", True)  # restarted
    assert build_snapshot(view, 4)["services"][0]["state"] == "running"


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM], ids=["SIGHUP", "SIGTERM"])
def test_a_stop_signal_to_up_stops_every_child_cleanly(tmp_path, sig):
    """SIGHUP (the terminal closed) used to kill `up` and orphan all its services."""
    robot, env = robot_env(tmp_path)
    up = scans_up(tmp_path, env, free_port())
    try:
        up.wait_line(ALL_TOKENS, 60)
        kids = children_of(robot, {up.proc.pid})
        assert len(kids) == 2, kids
        up.proc.send_signal(sig)
        assert up.finish() == 0, "\n".join(up.seen[-20:])  # 0: every child ended on its SIGTERM
        assert wait_gone(list(kids), 10) == [], f"children outlived up's {sig.name}: {kids}"
    finally:
        _kill_all(robot, up)


def test_closing_the_terminal_of_up_leaves_no_child_running(tmp_path):
    """The tester's case itself: `up` in a terminal (a pty, `up` its session leader) that is closed.
    The kernel hangs up the session (SIGHUP) and `up`'s terminal output then fails; it must still stop
    every child."""
    import pty

    robot, env = robot_env(tmp_path)
    scans = write_scan_folder(tmp_path / "walk", n_scans=40)
    argv = [sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(scans), "--period", "0.3",
            "--port", str(free_port()), "--log-dir", str(tmp_path / "logs")]
    pid, master = pty.fork()
    if pid == 0:  # the child: up on the terminal
        os.chdir(ROOT)
        os.execve(sys.executable, argv, env)
    try:
        seen, deadline = b"", time.monotonic() + 60
        while b"anchoring:up base:up\r\n" not in seen.replace(b"\x1b[2J\x1b[H", b"") and time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], max(deadline - time.monotonic(), 0.0))
            if ready:
                seen += os.read(master, 65536)
        assert b"anchoring:up base:up\r\n" in seen, seen[-2000:].decode(errors="replace")
        kids = children_of(robot, {pid})
        assert len(kids) == 2, kids
        os.close(master)  # the terminal window is closed
        master = -1
        assert wait_gone([pid], 20) == [], "up did not stop on the hang-up"
        os.waitpid(pid, 0)
        assert wait_gone(list(kids), 10) == [], f"children outlived the closed terminal: {kids}"
    finally:
        if master >= 0:
            os.close(master)
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
        _kill_all(robot, None)


def test_sigkill_of_up_takes_the_children_with_it(tmp_path):
    """Nothing can run in `up` after SIGKILL: the children get their death signal from the kernel."""
    robot, env = robot_env(tmp_path)
    up = scans_up(tmp_path, env, free_port())
    try:
        up.wait_line(ALL_TOKENS, 60)
        kids = children_of(robot, {up.proc.pid})
        assert len(kids) == 2, kids
        up.proc.kill()
        up.finish()
        # the death signal is SIGTERM: a child shuts down cleanly, which took over 10 s at load 25
        assert wait_gone(list(kids), 30) == [], f"children outlived SIGKILL of up: {kids}"
    finally:
        _kill_all(robot, up)


def test_a_second_up_of_the_same_robot_refuses_to_start(tmp_path):
    robot, env = robot_env(tmp_path)
    port = free_port()
    first = scans_up(tmp_path, env, port)
    try:
        first.wait_line(ALL_TOKENS, 60)
        second = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(tmp_path / "walk"),
                                 "--headless", "--duration", "4", "--port", str(port)],
                                cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr[-2000:]
        assert f"robot '{robot}' is already running" in second.stderr and str(first.proc.pid) in second.stderr
        assert first.proc.poll() is None, "the first up must not be disturbed"
        first.proc.send_signal(signal.SIGINT)
        assert first.finish() == 0
    finally:
        _kill_all(robot, first)


def test_up_refuses_a_port_already_in_use(tmp_path):
    """Before, the hub skipped a taken listen port silently and the services joined whoever held it."""
    robot, env = robot_env(tmp_path)
    with socket.socket() as squatter:
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(write_scan_folder(
            tmp_path / "walk", n_scans=10)), "--headless", "--duration", "4", "--port", str(port)],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    _kill_all(robot, None)
    assert res.returncode == 2, res.stderr[-2000:]
    assert f"tcp 127.0.0.1:{port} is in use (Zenoh)" in res.stderr, res.stderr[-2000:]


def test_a_settings_error_of_a_child_is_printed_as_its_paragraph(tmp_path):
    """Before: 'base exited (see /tmp/...); stopping', exit 1. Now the base's own paragraph, exit 2,
    and the base is not restarted (a configuration error does not heal by itself)."""
    robot, env = robot_env(tmp_path, ANCHORBOT_BASE__SCAN_TIMEOUT_S="-1")
    up = scans_up(tmp_path, env, free_port())
    try:
        rc = up.finish(60)
    finally:
        _kill_all(robot, up)
    err = "\n".join(up.seen) + "\n".join(up.lines.queue)
    assert rc == 2, err[-3000:]
    assert "Invalid setting 'base.scan_timeout_s' = '-1' in environment variable ANCHORBOT_BASE__SCAN_TIMEOUT_S" \
        in err, err[-3000:]
    assert "exited with 2" not in err
    assert len(re.findall(r"base started \(pid", err)) == 1, err[-3000:]


def test_a_killed_vision_is_restarted_and_the_rest_keeps_following(tmp_path):
    """kill -9 vision under `up`: before, `up` stopped everything ('vision exited; stopping', exit 1).
    Now vision is DOWN, restarted after its back-off, and legs keep flowing meanwhile."""
    can, visca = free_udp_port(), free_udp_port()
    robot, env = robot_env(
        tmp_path, ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
        ANCHORBOT_SIM__CAN_CHANNEL="239.74.165.11", ANCHORBOT_BASE__CAN__CHANNEL="239.74.165.11",
        ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
        ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"))
    up = Up(["--setup", "1", "--seed", "0", "--headless", "--period", "0.3", "--port", str(free_port()),
             "--log-dir", str(tmp_path / "logs")], env)
    try:
        up.wait_line(r"^out: .*services  sim:up base:up anchoring:up vision:up \|.*percept/faces=", 60)
        vision = [pid for pid, cmd in children_of(robot, {up.proc.pid}).items() if "anchorbot.services.vision" in cmd]
        assert len(vision) == 1, children_of(robot, {up.proc.pid})
        os.kill(vision[0], signal.SIGKILL)
        up.wait_line(r"^err: anchorbot up: vision DOWN \(killed by SIGKILL\); restart 1 in 0.5 s", 20)
        # legs only: person anchors keep coming while vision is down or not yet back on the bus
        up.wait_line(r"^out: .*vision:(DOWN\[restart 1 in[^|]*|up\[1 restart[^|]*\(no token\)).*anchor/persons=", 20)
        up.wait_line(r"^out: .*vision:up\[1 restart, last killed by SIGKILL\] \|.*percept/legs=", 60)
        assert up.proc.poll() is None, "up must keep running"
        again = [pid for pid, cmd in children_of(robot, {up.proc.pid}).items() if "anchorbot.services.vision" in cmd]
        assert len(again) == 1 and again != vision
        up.proc.send_signal(signal.SIGINT)
        assert up.finish() == 0, "\n".join(up.seen[-30:])
    finally:
        _kill_all(robot, up)


def _kill_all(robot: str, up: Up | None) -> None:
    """Cleanup whatever a failing run left behind (the bug under test leaves orphans)."""
    if up is not None and up.proc.poll() is None:
        up.proc.kill()
        up.proc.wait()
    for pid in children_of(robot, set()):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
