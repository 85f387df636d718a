"""The motion watchdog (services/base/motion_control.py) on a manual clock: stale inputs and faults stop."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common import keys
from anchorbot.common.clock import ManualClock
from anchorbot.common.codec import decode
from anchorbot.common.messages import AnchorOfInterest, LaserScan, Odometry, VelocityCommand
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.base.follow import FollowParams
from anchorbot.services.base.motion_control import MotionControl

MS = 1_000_000


class FakeDrives:
    def __init__(self):
        self.enabled = True
        self.status = "enabled"
        self.sent: list[tuple[float, float]] = []

    def send(self, v, w):
        if not self.enabled:
            return False
        self.sent.append((v, w))
        return True


def _setup():
    clock = ManualClock(10_000 * MS)
    bus = MemoryBus()
    t, watcher = MemoryTransport(bus), MemoryTransport(bus)
    records: list[VelocityCommand] = []
    watcher.subscribe(keys.VELOCITY_COMMAND.key("w"), lambda k, p: records.append(decode(p, VelocityCommand, k)))
    service = Service(ServiceSpec("base", outputs=[keys.VELOCITY_COMMAND]), t, "w", clock=clock)
    drives = FakeDrives()
    motion = MotionControl(FollowParams(), drives, interest_timeout_s=0.5, scan_timeout_s=1.0)
    return clock, service, drives, motion, records


def _scan(clock):
    return LaserScan(stamp_ns=clock.now_ns(), angle_min_rad=-math.pi / 2, angle_increment_rad=math.radians(1),
                     range_max_m=8.0, ranges_m=np.full(181, 6.0))


def _aoi(clock, **kw):
    return AnchorOfInterest(stamp_ns=clock.now_ns(), anchor_id=kw.pop("anchor_id", 1), bearing_rad=0.0,
                            distance_m=3.0, **kw)


def test_stale_anchor_of_interest_stops_within_timeout_plus_one_period():
    clock, service, drives, motion, records = _setup()
    motion.on_scan(service, _scan(clock))
    for k in range(10):  # 10 Hz anchor of interest, 5 Hz laser: accelerating forward
        clock.advance_ns(100 * MS)
        if k % 2:
            motion.on_scan(service, _scan(clock))
        motion.on_interest(service, _aoi(clock))
    assert drives.sent[-1][0] > 0.3
    period = 50 * MS
    t_last = clock.now_ns()
    stopped_at = None
    for k in range(1, 30):  # watchdog ticks every 50 ms, the laser keeps coming
        clock.advance_ns(period)
        if k % 4 == 0:
            motion.on_scan(service, _scan(clock))
        motion.tick(service)
        if drives.sent[-1] == (0.0, 0.0):
            stopped_at = clock.now_ns()
            break
    assert stopped_at is not None
    assert 500 * MS < stopped_at - t_last <= 500 * MS + period
    assert records[-1].linear_mps == 0.0 and "no anchor of interest" in records[-1].source
    assert all(r.linear_mps <= 0.5 for r in records)


def test_no_laser_means_no_motion_and_nobody_means_stop():
    clock, service, drives, motion, records = _setup()
    motion.on_interest(service, _aoi(clock))  # no scan yet: never drive blind
    assert drives.sent == [(0.0, 0.0)] and "laser" in records[-1].source
    motion.on_scan(service, _scan(clock))
    clock.advance_ns(200 * MS)
    motion.on_interest(service, _aoi(clock))
    assert drives.sent[-1][0] > 0
    clock.advance_ns(200 * MS)
    motion.on_interest(service, _aoi(clock, anchor_id=None, searching=True))
    assert drives.sent[-1] == (0.0, 0.0) and records[-1].source == "stop: searching"


def test_drive_fault_stops_and_following_resumes_only_after_reenable():
    clock, service, drives, motion, records = _setup()
    motion.on_scan(service, _scan(clock))
    for _ in range(3):
        clock.advance_ns(100 * MS)
        motion.on_interest(service, _aoi(clock))
    drives.enabled = False  # WheelDrives quick-stopped after a lost heartbeat
    motion.on_fault(2, "heartbeat lost (230 ms)")
    motion.tick(service)
    assert "drive fault" in records[-1].source and records[-1].linear_mps == 0.0
    n = len(drives.sent)
    clock.advance_ns(100 * MS)
    motion.on_interest(service, _aoi(clock))
    assert len(drives.sent) == n  # refused while not enabled
    drives.enabled = True
    motion.tick(service)
    clock.advance_ns(100 * MS)
    motion.on_interest(service, _aoi(clock))
    v = drives.sent[-1][0]
    assert 0 < v <= FollowParams().max_linear_accel_mps2 * 0.1 + 1e-9  # from zero, within the ramp


def test_target_is_moved_by_the_odometry_since_its_stamp():
    clock, service, drives, motion, records = _setup()
    motion.on_scan(service, _scan(clock))
    t0 = clock.now_ns()
    motion.on_odometry(Odometry(stamp_ns=t0, x_m=0.0, y_m=0.0, yaw_rad=0.0))
    clock.advance_ns(300 * MS)
    # the robot turned 60 deg left since the anchor's stamp: the person is now to its right
    motion.on_odometry(Odometry(stamp_ns=clock.now_ns(), x_m=0.0, y_m=0.0, yaw_rad=math.radians(60)))
    for _ in range(2):  # the first command after start has no time to accelerate in
        motion.on_interest(service, AnchorOfInterest(stamp_ns=t0, anchor_id=1, bearing_rad=0.0, distance_m=3.0))
        clock.advance_ns(100 * MS)
    assert drives.sent[-1][1] < 0
