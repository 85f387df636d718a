"""The base service's link to the wheel drives: the CAN bus, the CANopen master, (re-)enabling, odometry.

Shell around services/base/wheel_drives.py WheelDrives: a thread opens the python-can bus, enables
the drives and, after a fault (lost heartbeat, drive FAULT), re-enables them when they answer again
(`auto_reenable`), so the service loop never blocks on SDO timeouts. The loop sends velocities with
`send()` (refused, not raised, while the drives are not enabled) and calls `poll_odometry()` at the
SYNC rate: encoder positions -> DiffDriveOdometry, stamped with the SYNC the drives sampled at.
In lockstep (`sync_on_request`) the loop calls `sample_odometry(stamp_ns)` at the simulator's
sample times instead: one SYNC, stamped with that sim time, answered while the sim holds it.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Literal

import can
from pydantic import Field

from anchorbot.common.clock import Clock
from anchorbot.common.messages import Odometry
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.settings import Section
from anchorbot.services.base.odometry import DiffDriveOdometry
from anchorbot.services.base.wheel_drives import DriveError, WheelDrives

log = logging.getLogger(__name__)


class CanSection(Section):
    """[base.can]: the wheel drives' bus and timing (defaults: the simulator's drives); the wheels, encoders
    and node ids are the robot's geometry ([robot.geometry], common/robot_geometry.py)."""

    enabled: bool = Field(True, description="false: no drives (no velocity output, no odometry)")
    interface: str = Field("udp_multicast", description="python-can interface: udp_multicast (simulation), "
                                                         "socketcan (robot), virtual (tests)")
    channel: str = Field("239.74.163.2", description="multicast group (udp_multicast) or can0 (socketcan)")
    port: int = Field(43113, ge=1, le=65535, description="UDP port, udp_multicast only")
    master_node_id: int = Field(0x7F, ge=1, le=127)
    sync_period_s: float = Field(0.02, gt=0.0, le=1.0, description="SYNC (encoder sampling) and odometry period")
    heartbeat_period_s: float = Field(0.05, gt=0.0, le=1.0, description="master and drive heartbeat period")
    drive_heartbeat_timeout_s: float = Field(0.2, gt=0.0, le=5.0, description="a drive silent this long: quick stop")
    master_heartbeat_timeout_s: float = Field(0.2, gt=0.0, le=5.0, description="drives stop without the master this long")
    acceleration_mps2: float = Field(1.0, gt=0.0, description="drive profile ramp")
    quick_stop_deceleration_mps2: float = Field(4.0, gt=0.0)
    retry_period_s: float = Field(1.0, gt=0.0, le=60.0, description="wait between attempts to enable")
    auto_reenable: bool = Field(True, description="re-enable after a fault once the drives answer again "
                                                  "(the follow command restarts from zero)")

    def bus_kwargs(self) -> dict:
        kwargs: dict = {"interface": self.interface, "channel": self.channel}
        if self.interface == "udp_multicast":
            kwargs["port"] = self.port
        return kwargs


State = Literal["connecting", "enabled", "fault", "closed"]


class DriveLink:
    """Owns the bus and WheelDrives; thread-safe status for the loop and Health."""

    def __init__(self, section: CanSection, clock: Clock, on_fault: Callable[[int, str], None] | None = None,
                 bus_factory: Callable[[], can.BusABC] | None = None, sync_on_request: bool = False,
                 geometry: RobotGeometry = PAPER_ROBOT):
        self.section = section
        self.geometry = geometry
        self.clock = clock
        self.on_fault = on_fault
        self.sync_on_request = sync_on_request
        self._bus_factory = bus_factory or (lambda: can.Bus(**section.bus_kwargs()))
        self.bus: can.BusABC | None = None
        self.drives: WheelDrives | None = None
        self.state: State = "connecting"
        self.status = "connecting"
        self.last_fault: str | None = None
        self.enable_count = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._odometry: DiffDriveOdometry | None = None
        self._odo_epoch = -1
        self._last_stamp_ns = -1
        self._pose = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="drive-link", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.drives is not None:
            try:
                self.drives.close()  # quick stop if enabled, stop the master loop
            except Exception as exc:
                log.warning("closing the wheel drives: %s", exc)
        if self.bus is not None:
            self.bus.shutdown()
        self.state = self.status = "closed"

    def _run(self) -> None:
        s, g = self.section, self.geometry
        while not self._stop.is_set():
            try:
                if self.drives is None:
                    self.bus = self._bus_factory()
                    self.drives = WheelDrives(
                        self.bus, g.node_ids, wheel_radius_m=g.wheel_radius_m, wheel_base_m=g.wheel_base_m,
                        counts_per_rev=g.counts_per_rev, master_node_id=s.master_node_id,
                        sync_period_s=s.sync_period_s, heartbeat_period_s=s.heartbeat_period_s,
                        drive_heartbeat_period_s=s.heartbeat_period_s,
                        drive_heartbeat_timeout_s=s.drive_heartbeat_timeout_s,
                        master_heartbeat_timeout_s=s.master_heartbeat_timeout_s,
                        acceleration_mps2=s.acceleration_mps2,
                        quick_stop_deceleration_mps2=s.quick_stop_deceleration_mps2,
                        max_wheel_speed_mps=g.max_wheel_speed_mps, on_fault=self._fault,
                        clock_ns=self.clock.now_ns, sync_on_request=self.sync_on_request)
                    log.info("CANopen master on %s %s (nodes %s)", s.interface, s.channel, g.node_ids)
                if not self.drives.enabled and (self.state != "fault" or s.auto_reenable):
                    self.drives.enable()
                    self.enable_count += 1
                    self.state, self.status = "enabled", "enabled"
                    log.info("wheel drives %s enabled (operation enabled, profile velocity)", g.node_ids)
            except (DriveError, can.CanError, OSError) as exc:
                msg = str(exc)
                if self.status != msg:
                    log.warning("wheel drives not enabled: %s (retrying every %.1f s)", msg, s.retry_period_s)
                self.status = msg
            self._wake.wait(s.retry_period_s)
            self._wake.clear()

    def _fault(self, node_id: int, reason: str) -> None:
        """WheelDrives on_fault (its loop thread): the drives are already quick-stopped."""
        self.state = "fault"
        self.last_fault = f"node {node_id}: {reason}"
        self.status = f"fault, {self.last_fault}"
        log.error("wheel drive fault: %s; drives quick-stopped", self.last_fault)
        if self.on_fault is not None:
            self.on_fault(node_id, reason)

    # ------------------------------------------------------------------ loop side
    @property
    def enabled(self) -> bool:
        return self.drives is not None and self.drives.enabled

    def send(self, linear_mps: float, angular_radps: float) -> bool:
        """Command the twist if the drives are enabled; False if refused."""
        drives = self.drives
        if drives is None or not drives.enabled:
            return False
        try:
            drives.set_velocity(linear_mps, angular_radps)
            return True
        except (DriveError, can.CanError, OSError) as exc:
            log.debug("velocity refused: %s", exc)
            return False

    def quick_stop(self, reason: str) -> None:
        if self.drives is not None and self.drives.enabled:
            self.drives.quick_stop(reason)

    def poll_odometry(self) -> Odometry | None:
        """The odometry of a new encoder sample (None if there is none since the last call).

        After a (re-)enable the encoder reference is taken anew (a restarted drive counts from 0),
        keeping the pose."""
        drives = self.drives
        if drives is None or not drives.enabled:
            return None
        try:
            left, right, stamp_ns = drives.read_encoders()
        except DriveError:
            return None
        return self._odometry_of(left, right, stamp_ns)

    def sample_odometry(self, stamp_ns: int, timeout_s: float = 1.0) -> Odometry | None:
        """Lockstep: the odometry of an encoder sample taken now by a SYNC stamped `stamp_ns`
        (None while the drives are not enabled or do not answer)."""
        drives = self.drives
        if drives is not None and not drives.enabled and self.enable_count == 0:
            # the sim starts once its drives are enabled, which the master may notice a SYNC later
            deadline = time.monotonic() + timeout_s
            while not drives.enabled and self.enable_count == 0 and time.monotonic() < deadline:
                time.sleep(0.0005)
        if drives is None or not drives.enabled:
            return None
        try:
            left, right, stamp_ns = drives.sample(stamp_ns, timeout_s)
        except (DriveError, can.CanError, OSError) as exc:
            log.warning("encoder sample at %d failed: %s", stamp_ns, exc)
            return None
        return self._odometry_of(left, right, stamp_ns)

    def _odometry_of(self, left: int, right: int, stamp_ns: int) -> Odometry | None:
        if stamp_ns <= self._last_stamp_ns:
            return None
        g = self.geometry
        if self._odometry is None or self._odo_epoch != self.enable_count:
            x, y, yaw = self._pose
            self._odometry = DiffDriveOdometry(g.wheel_radius_m, g.wheel_base_m, g.counts_per_rev, x, y, yaw)
            self._odo_epoch = self.enable_count
        self._last_stamp_ns = stamp_ns
        pose = self._odometry.update(left, right, stamp_ns)
        self._pose = (pose.x_m, pose.y_m, pose.yaw_rad)
        return Odometry(stamp_ns=stamp_ns, x_m=pose.x_m, y_m=pose.y_m, yaw_rad=pose.yaw_rad,
                        linear_mps=pose.linear_mps, angular_radps=pose.angular_radps)

