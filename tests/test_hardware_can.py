"""CANopen master and emulated CiA 402 drives over python-can's udp_multicast, across processes.

Each test uses its own multicast group and UDP port (a socket bound to a port on Linux receives
every group joined on that port, so the port is what keeps parallel tests apart).
"""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import canopen
import pytest

from anchorbot.common.cia402 import DriveState
from anchorbot.services.base.odometry import DiffDriveOdometry
from anchorbot.services.base.wheel_drives import DriveError, WheelDrives
from anchorbot.services.sim.drive_emulator import DriveEmulator
from anchorbot.tools.ops import launcher

ROOT = Path(__file__).resolve().parents[1]
R, B, CPR = 0.1, 0.4, 4096
pytestmark = pytest.mark.timeout(30)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


@pytest.fixture
def channel():
    group = f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}"
    kwargs = {"interface": "udp_multicast", "channel": group, "port": _free_udp_port()}
    try:
        can.Bus(**kwargs).shutdown()
    except can.CanError as exc:
        pytest.skip(f"udp_multicast not usable here ({exc}); see services/sim/drive_emulator.py notes")
    return kwargs


def _spawn(module: str, channel: dict, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--interface", "udp_multicast", "--channel", channel["channel"],
           "--port", str(channel["port"]), *args]
    return launcher.spawn(cmd, subprocess.PIPE, {**os.environ, "PYTHONPATH": str(ROOT)}, ROOT, new_session=False,
                          stdin=None, stderr=subprocess.PIPE, text=True)


def _wait_line(proc: subprocess.Popen, text: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            raise AssertionError(f"{proc.args} exited: {proc.stderr.read()}")
    raise AssertionError(f"no '{text}' from {proc.args}")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _drive_for(drives: WheelDrives, odo: DiffDriveOdometry, linear: float, angular: float, duration_s: float):
    start = time.monotonic()
    while (elapsed := time.monotonic() - start) < duration_s:
        drives.set_velocity(linear, angular)
        odo.update(*drives.read_encoders())
        time.sleep(0.02)
    drives.set_velocity(0.0, 0.0)
    return elapsed


def _settle(drives: WheelDrives, odo: DiffDriveOdometry, settle_s: float = 0.6):
    end = time.monotonic() + settle_s
    while time.monotonic() < end:
        odo.update(*drives.read_encoders())
        time.sleep(0.02)
    return odo.update(*drives.read_encoders())


def test_master_drives_emulated_drives_in_another_process_and_odometry_matches(channel):
    """Commanded twist -> CAN -> drives (other process) -> encoders -> odometry.

    Symmetric acceleration ramps make the distance exactly v * (time between the start and stop
    commands); the tolerance (1.5 cm, 1.5 deg) covers frame latency jitter on a loaded machine.
    """
    proc = _spawn("anchorbot.services.sim.drive_emulator", channel, "--node-id", "1", "--node-id", "2", "--print-period", "0")
    bus = None
    drives = None
    try:
        _wait_line(proc, "ready")
        bus = can.Bus(**channel)
        drives = WheelDrives(bus, wheel_radius_m=R, wheel_base_m=B, counts_per_rev=CPR)
        drives.enable()
        assert set(drives.states().values()) == {DriveState.OPERATION_ENABLED}
        odo = DiffDriveOdometry(R, B, CPR)
        odo.update(*drives.read_encoders())
        elapsed = _drive_for(drives, odo, 0.3, 0.0, 1.0)
        pose = _settle(drives, odo)
        assert pose.x_m == pytest.approx(0.3 * elapsed, abs=0.015)
        assert pose.y_m == pytest.approx(0.0, abs=0.005)
        assert pose.yaw_rad == pytest.approx(0.0, abs=math.radians(1.0))
        elapsed = _drive_for(drives, odo, 0.0, 1.0, 0.8)  # turn in place
        pose = _settle(drives, odo)
        assert pose.yaw_rad == pytest.approx(1.0 * elapsed, abs=math.radians(1.5))
        assert pose.x_m == pytest.approx(0.3 * 1.0, abs=0.02)
        assert drives.read_velocities_cps() == (0, 0)
        assert not drives.faults
    finally:
        if drives is not None:
            drives.close()
        if bus is not None:
            bus.shutdown()
        _stop(proc)


def _local_drives(channel: dict):
    bus = can.Bus(**channel)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.1
    network.connect()
    return bus, network, [DriveEmulator(network, n) for n in (1, 2)]


def _close_local(bus, network, emulators):
    for e in emulators:
        e.close()
    network.notifier.stop(2.0)
    bus.shutdown()


def test_drives_stop_when_the_master_process_dies(channel):
    """kill -9 of the master: the drives miss its heartbeat (consumer time 200 ms) and quick-stop."""
    bus, network, emulators = _local_drives(channel)
    master = _spawn("anchorbot.services.base.wheel_drives", channel, "--linear", "0.3", "--duration", "20")
    try:
        _wait_line(master, "enabled")
        target_cps = 0.3 / (2 * math.pi * 0.1) * 4096
        deadline = time.monotonic() + 5.0
        while min(e.velocity_cps for e in emulators) < 0.99 * target_cps:
            assert time.monotonic() < deadline, "drives never reached speed"
            time.sleep(0.005)
        master.kill()
        killed = time.monotonic()
        stopped_at = None
        while time.monotonic() - killed < 3.0:
            if all(e.velocity_cps == 0.0 for e in emulators):
                stopped_at = time.monotonic()
                break
            time.sleep(0.001)
        assert stopped_at is not None, "drives kept turning after the master died"
        latency_s = stopped_at - killed
        print(f"master kill -> both wheels stopped: {latency_s * 1000:.0f} ms")
        # consumer time 0.2 s after the last beat (beats every 50 ms) + 0.3 m/s at 4 m/s^2 (75 ms)
        assert 0.1 < latency_s < 1.0
        assert all(e.state is DriveState.FAULT for e in emulators)
        assert all(e.model.fault_reason == "master heartbeat lost" for e in emulators)
    finally:
        master.kill()
        master.wait()
        _close_local(bus, network, emulators)


def test_master_quick_stops_both_drives_when_one_drive_goes_silent(channel):
    bus, network, emulators = _local_drives(channel)
    master_bus = can.Bus(**channel)
    faults = []
    drives = WheelDrives(master_bus, wheel_radius_m=R, wheel_base_m=B, counts_per_rev=CPR,
                         on_fault=lambda n, reason: faults.append((time.monotonic(), n, reason)))
    try:
        drives.enable()
        drives.set_velocity(0.2, 0.0)
        time.sleep(0.4)
        assert min(e.velocity_cps for e in emulators) > 0
        emulators[1].suspend_heartbeat()
        silenced = time.monotonic()
        while not faults and time.monotonic() - silenced < 3.0:
            time.sleep(0.002)
        assert faults, "master did not notice the silent drive"
        detect_s = faults[0][0] - silenced
        print(f"drive heartbeat silenced -> master fault: {detect_s * 1000:.0f} ms")
        assert faults[0][1] == 2 and "heartbeat lost" in faults[0][2]
        assert 0.1 < detect_s < 1.0  # timeout 200 ms after the last beat (period 50 ms)
        deadline = time.monotonic() + 1.0
        while any(e.velocity_cps for e in emulators) and time.monotonic() < deadline:
            time.sleep(0.002)
        assert all(e.velocity_cps == 0.0 for e in emulators)
        assert all(e.state is DriveState.QUICK_STOP_ACTIVE for e in emulators)
        with pytest.raises(DriveError):
            drives.set_velocity(0.2, 0.0)
        emulators[1].suspend_heartbeat(False)
        drives.enable()  # re-enable from QUICK STOP ACTIVE once the drive is back
        drives.set_velocity(0.1, 0.0)
        assert drives.enabled and not drives.faults
    finally:
        drives.close()
        master_bus.shutdown()
        _close_local(bus, network, emulators)


def test_enable_without_drives_fails_clearly(channel):
    bus = can.Bus(**channel)
    drives = WheelDrives(bus, wheel_radius_m=R, wheel_base_m=B, counts_per_rev=CPR)
    try:
        with pytest.raises(DriveError, match="node 1"):
            drives.enable()
        with pytest.raises(DriveError):
            drives.set_velocity(0.1, 0.0)
    finally:
        drives.close()
        bus.shutdown()


def test_lockstep_emulator_on_the_virtual_interface():
    """The simulator's lockstep use: no emulator thread, the caller steps the drives (here 5 ms a tick)."""
    name = f"lockstep-{os.getpid()}-{random.randint(0, 1 << 30)}"
    dbus, mbus = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
    network = canopen.Network(dbus)
    network.NOTIFIER_CYCLE = 0.1
    network.connect()
    emulators = [DriveEmulator(network, n, start_thread=False) for n in (1, 2)]
    stop = threading.Event()

    def ticks():
        while not stop.wait(0.005):
            for e in emulators:
                e.step(0.005)

    ticker = threading.Thread(target=ticks, daemon=True)
    ticker.start()
    drives = WheelDrives(mbus, wheel_radius_m=R, wheel_base_m=B, counts_per_rev=CPR)
    try:
        drives.enable()
        drives.set_velocity(0.2, 0.0)
        time.sleep(0.5)
        left, right, _ = drives.read_encoders()
        assert left > 0 and right > 0 and abs(left - right) <= 2
        assert emulators[0].model.time_s > 0.3
    finally:
        drives.close()
        stop.set()
        ticker.join(1.0)
        _close_local(dbus, network, emulators)
        mbus.shutdown()
