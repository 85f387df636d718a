"""The base service with its hardware: emulated CiA 402 drives over udp_multicast, the simulated VISCA
camera, and a real Zenoh session between the service and the test (which plays the anchoring
service and the laser)."""
from __future__ import annotations

import json
import math
import random
import socket
import threading
import time
import uuid
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import (
    AnchorOfInterest,
    Health,
    LaserScan,
    Odometry,
    PanTiltCommand,
    PanTiltState,
    VelocityCommand,
)
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import ZenohTransport
from anchorbot.services.base.service import BaseSettings, build_service
from anchorbot.services.sim.drive_emulator import DriveEmulator
from anchorbot.services.sim.visca_camera import ViscaCameraServer

pytestmark = [pytest.mark.timeout(60), pytest.mark.zenoh]


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1" if kind == socket.SOCK_STREAM else "", 0))
        return s.getsockname()[1]


class Inbox:
    def __init__(self):
        self.items = []
        self.cond = threading.Condition()

    def add(self, stamp_mono, x):
        with self.cond:
            self.items.append((stamp_mono, x))
            self.cond.notify_all()

    def wait(self, pred, timeout=10.0):
        with self.cond:
            return self.cond.wait_for(lambda: pred([x for _, x in self.items]), timeout)

    def last(self):
        with self.cond:
            return self.items[-1][1] if self.items else None


class Rig:
    """Drives, camera, the base service (thread) and a test-side Zenoh session."""

    def __init__(self, tmp_path: Path):
        self.robot = "hw" + uuid.uuid4().hex[:8]
        group = f"239.75.{random.randint(0, 255)}.{random.randint(1, 254)}"
        can_port = _free_port(socket.SOCK_DGRAM)
        try:
            can.Bus(interface="udp_multicast", channel=group, port=can_port).shutdown()
        except can.CanError as exc:
            pytest.skip(f"udp_multicast not usable here ({exc})")
        self.drive_buses = {}  # one bus per drive, so that one can die alone
        self.emulators = []
        for n in (1, 2):
            bus = can.Bus(interface="udp_multicast", channel=group, port=can_port)
            network = canopen.Network(bus)
            network.NOTIFIER_CYCLE = 0.1
            network.connect()
            self.emulators.append(DriveEmulator(network, n))
            self.drive_buses[n] = (bus, network)
        self.camera = ViscaCameraServer(port=0)
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        cfg = tmp_path / "base.toml"
        cfg.write_text(
            f'[robot]\nname = "{self.robot}"\n[zenoh]\nmode = "peer"\nlisten = {json.dumps([endpoint])}\n'
            f'connect = []\nmulticast_scouting = false\n[runtime]\nhealth_period_s = 0.1\n'
            f'[base]\nleg_preset = "paper"\n'
            f'[base.can]\nchannel = "{group}"\nport = {can_port}\nretry_period_s = 0.3\n'
            f'[base.ptz]\nport = {self.camera.port}\npoll_hz = 25\n')
        settings = load_settings(BaseSettings, cfg, env={})
        self.service_transport = ZenohTransport.from_settings(settings.zenoh)
        self.service = build_service(settings, self.service_transport)
        self.thread = threading.Thread(target=self.service.run, kwargs={"install_signals": False}, daemon=True)
        self.thread.start()
        self.t = ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint],
                                multicast_scouting=False)
        self.odom, self.vel, self.ptz, self.health = Inbox(), Inbox(), Inbox(), Inbox()
        for inbox, topic_key, cls in ((self.odom, keys.ODOMETRY.key(self.robot), Odometry),
                                      (self.vel, keys.VELOCITY_COMMAND.key(self.robot), VelocityCommand),
                                      (self.ptz, keys.PAN_TILT_STATE.key(self.robot), PanTiltState),
                                      (self.health, keys.health_status(self.robot, "base"), Health)):
            self.t.subscribe(topic_key, lambda k, p, i=inbox, c=cls: i.add(time.monotonic(), decode(p, c, k)))
        self._stop_feed = threading.Event()
        self.feed_interest = threading.Event()
        self.last_interest_mono = None
        self.feeder = threading.Thread(target=self._feed, daemon=True)
        self.feeder.start()

    def _feed(self):
        """Scans at 5 Hz (a wall 6 m ahead), the anchor of interest at 10 Hz while feed_interest is set."""
        n = 361
        a0, inc = -math.pi / 2, math.radians(0.5)
        k = 0
        while not self._stop_feed.wait(0.1):
            now = time.time_ns()
            if k % 2 == 0:
                self.t.publish(keys.LASER_SCAN.key(self.robot), encode(LaserScan(
                    stamp_ns=now, seq=k, angle_min_rad=a0, angle_increment_rad=inc, range_max_m=8.0,
                    ranges_m=np.full(n, 6.0))))
            if self.feed_interest.is_set():
                self.t.publish(keys.ANCHOR_OF_INTEREST.key(self.robot), encode(AnchorOfInterest(
                    stamp_ns=now, anchor_id=3, reason="test", bearing_rad=0.0, distance_m=3.0)))
                self.last_interest_mono = time.monotonic()
            k += 1

    def wheels_cps(self):
        return [e.velocity_cps for e in self.emulators]

    def targets_cps(self):
        return [e.model.target_velocity_cps for e in self.emulators]

    def close(self):
        self._stop_feed.set()
        self.feeder.join(2)
        self.service.stop()
        self.thread.join(10)
        self.t.close()
        self.service_transport.close()
        self.camera.close()
        for n in list(self.drive_buses):
            self.kill_drive(n)

    def kill_drive(self, node_id: int):
        """The drive is gone from the bus: no heartbeat, no PDO, no SDO answer."""
        bus, network = self.drive_buses.pop(node_id)
        self.emulators[node_id - 1].close()
        network.notifier.stop(2.0)
        bus.shutdown()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _wait_for(pred, timeout_s, step_s=0.005):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return time.monotonic()
        time.sleep(step_s)
    return None


def test_follows_an_anchor_ahead_stops_when_it_goes_stale_and_points_the_camera(rig):
    assert _wait_for(lambda: rig.service.drives.enabled, 10), rig.service.drives.status
    assert rig.odom.wait(lambda xs: len(xs) > 5), "no odometry"
    x0 = rig.odom.last().x_m
    rig.feed_interest.set()
    assert _wait_for(lambda: min(rig.wheels_cps()) > 1000, 5), rig.service.detail
    time.sleep(1.0)
    moved = rig.odom.last().x_m - x0
    assert moved > 0.15 and abs(rig.odom.last().y_m) < 0.01, moved
    cmds = [v for v in (x for _, x in rig.vel.items) if v.source.startswith("follow")]
    assert cmds and max(c.linear_mps for c in cmds) <= 0.5 + 1e-9
    # the anchoring service goes quiet: zero within interest_timeout_s (0.5 s) + one watchdog period
    rig.feed_interest.clear()
    time.sleep(0.12)  # the feeder's last publish
    last = rig.last_interest_mono
    stopped = _wait_for(lambda: rig.targets_cps() == [0, 0], 3, 0.001)
    assert stopped is not None, "wheels still commanded after the anchor of interest went stale"
    latency = stopped - last
    print(f"last anchor of interest -> drive target zero: {latency * 1000:.0f} ms")
    assert latency < 0.5 + 0.05 + 0.1
    assert _wait_for(lambda: max(abs(v) for v in rig.wheels_cps()) == 0, 2), "wheels did not stop"
    assert any("no anchor of interest" in v.source for _, v in rig.vel.items)
    # pan-tilt: a command, and the polled state converges to it
    rig.t.publish(keys.PAN_TILT_COMMAND.key(rig.robot), encode(PanTiltCommand(stamp_ns=time.time_ns(), pan_rad=0.5,
                                                                              tilt_rad=0.1, anchor_id=3)))
    t_cmd = time.monotonic()
    assert rig.ptz.wait(lambda xs: abs(xs[-1].pan_rad - 0.5) < 0.005 and abs(xs[-1].tilt_rad - 0.1) < 0.005
                        and not xs[-1].moving, timeout=5), rig.ptz.last()
    with rig.ptz.cond:
        recent = [(m, s) for m, s in rig.ptz.items if m > t_cmd]
    rate = (len(recent) - 1) / (recent[-1][0] - recent[0][0])
    print(f"pan-tilt state rate {rate:.1f} Hz, converged in {recent[-1][0] - t_cmd:.2f} s")
    assert 12 < rate < 40
    assert any(s.moving for _, s in recent)
    stamps = [s.stamp_ns for _, s in recent]
    assert stamps == sorted(stamps)
    assert rig.camera.device.pan_rad == pytest.approx(0.5, abs=0.005)


def test_a_dead_drive_is_a_fault_in_health_and_the_robot_stops(rig):
    assert _wait_for(lambda: rig.service.drives.enabled, 10), rig.service.drives.status
    rig.feed_interest.set()
    assert _wait_for(lambda: min(rig.wheels_cps()) > 1000, 5), rig.service.detail
    rig.kill_drive(2)  # the right drive dies: its heartbeat stops
    killed = time.monotonic()
    stopped = _wait_for(lambda: rig.emulators[0].velocity_cps == 0.0, 3, 0.001)
    assert stopped is not None, "the left wheel kept turning"
    print(f"drive heartbeat lost -> other wheel stopped: {(stopped - killed) * 1000:.0f} ms")
    assert stopped - killed < 1.0
    assert rig.health.wait(lambda xs: any(h.state == "degraded" and "fault" in h.detail and "node 2" in h.detail
                                          for h in xs), timeout=3), rig.health.last()
    assert rig.vel.wait(lambda xs: any(v.linear_mps == 0 and "drive fault" in v.source for v in xs), timeout=3)
    time.sleep(0.5)  # the anchor of interest still arrives: the robot must stay stopped
    assert rig.emulators[0].velocity_cps == 0.0
    follow_after = [v for m, v in rig.vel.items if m > killed + 0.3 and v.linear_mps > 0]
    assert not follow_after, follow_after[:3]
