"""The base service's follow behaviour and motion watchdog (shell around services/base/follow.py).

Event-driven: a new AnchorOfInterest or LaserScan computes a command (follow.follow_step) that goes
to the drives and, for the record, onto VELOCITY_COMMAND. A watchdog timer on the runtime clock
stops the robot when no anchor of interest arrived for `interest_timeout_s`, when no scan arrived
for `scan_timeout_s` (never drive blind), and when the drives report a fault (lost heartbeat or
drive FAULT: WheelDrives has already quick-stopped them). The target is moved from its acquisition
time to now with the odometry (PoseHistory), since the anchor is relative to the robot at its stamp.
With [base.follow].stale_legs_slowdown, the robot slows and then stops when the anchor's legs were
last seen long ago (AnchorOfInterest.legs_last_stamp_ns against the stamp time of the answered input).
The laser's obstacle points are moved into the base frame with the laser's full mounting pose.

Answers: every AnchorOfInterest, and every LaserScan once an anchor of interest has arrived (in
lockstep, [runtime].clock = "sim": every scan), gets exactly one VelocityCommand (a follow command
or a stop) whose responds_to_ns is that input's stamp; the lockstep simulator waits for these.
Stops of the watchdog's own (responds_to_ns None) are published once per reason.
"""
from __future__ import annotations

import logging
import math
import threading

import numpy as np

from anchorbot.common import keys
from anchorbot.common.messages import AnchorOfInterest, LaserScan, Odometry, VelocityCommand
from anchorbot.common.runtime import Service
from anchorbot.services.base.drive_link import DriveLink
from anchorbot.services.base.follow import (
    FollowParams,
    PoseHistory,
    Target,
    Trail,
    follow_step,
    scan_points,
    target_now,
)
from anchorbot.services.base.laser_mount import LaserMount

log = logging.getLogger(__name__)


def _control_ns(service: Service, input_stamp_ns: int | None = None) -> int:
    """The time base of the controller and its watchdog: the real monotonic clock on a robot (a
    wall-clock step must never delay a stop), the simulated time when the service runs on the sim
    clock (lockstep: the same commands on every run, however fast the machine is; never before the
    stamp of the input being answered, which is the sim time the sim holds while it waits)."""
    if service.options.clock == "sim":
        return max(service.now_ns(), input_stamp_ns or 0)
    return service.clock.monotonic_ns()


class MotionControl:
    """Handlers and the watchdog tick; all but on_fault run on the service loop thread."""

    def __init__(self, params: FollowParams, drives: DriveLink, interest_timeout_s: float = 0.5,
                 scan_timeout_s: float = 1.0, follow_enabled: bool = True, compensate_motion: bool = True,
                 laser: LaserMount | None = None):
        self.params = params
        self.laser = laser if laser is not None else LaserMount(x_m=params.laser_x_m)
        self.drives = drives
        self.interest_timeout_ns = int(interest_timeout_s * 1e9)
        self.interest_clock_offset_ns = 0  # anchoring's clock minus the base's (both on pc1: 0)
        self.scan_timeout_ns = int(scan_timeout_s * 1e9)
        self.follow_enabled = follow_enabled
        self.compensate_motion = compensate_motion
        self.history = PoseHistory()
        self.trail = Trail(params.trail_spacing_m, params.trail_jump_m)
        self.interest: AnchorOfInterest | None = None
        self.interest_mono_ns: int | None = None
        self.points = np.zeros((0, 2))
        self.scan_mono_ns: int | None = None
        self.prev = (0.0, 0.0)
        self.prev_mono_ns: int | None = None
        self.reason = "idle"
        self.stop_reason: str | None = "no anchor of interest yet"
        self._published_stop: str | None = None
        self._fault_lock = threading.Lock()
        self._faults: list[str] = []
        self.stops = 0

    # ------------------------------------------------------------------ inputs
    def on_interest(self, service: Service, msg: AnchorOfInterest) -> None:
        refusal = self.interest_refusal(service, msg)
        if refusal is not None:  # never acted on, never an answer: counted in Health, logged rate-limited
            service.reject(keys.ANCHOR_OF_INTEREST.key(service.robot), refusal)
            return
        self.interest = msg
        self.interest_mono_ns = _control_ns(service, msg.stamp_ns)
        self._control(service, msg.stamp_ns)

    def interest_refusal(self, service: Service, msg: AnchorOfInterest) -> str | None:
        """Why an anchor of interest must not move the robot (None: it may). Only fresh data moves
        it (issue 14): the stamp must lie within the watchdog window (interest_timeout_s) of the
        base's stamp clock (the sim clock in lockstep), after removing interest_clock_offset_ns, the
        anchoring computer's clock minus the base's where one is measured (same computer: 0). That
        it comes from the anchoring service is the routers' access control (deploy/access_matrix.py)."""
        age_ns = service.now_ns() - (msg.stamp_ns - self.interest_clock_offset_ns)
        if abs(age_ns) <= self.interest_timeout_ns:
            return None
        when = "old" if age_ns > 0 else "in the future"
        return (f"anchor of interest stamped {abs(age_ns) * 1e-9:.3g} s {when} on the base's clock "
                f"(window {self.interest_timeout_ns * 1e-9:.2f} s): not acted on")

    def on_scan(self, service: Service, scan: LaserScan) -> None:
        self.points = scan_points(scan.ranges_m, scan.angles_rad(), scan.range_min_m, scan.range_max_m,
                                  mount=self.laser)
        self.scan_mono_ns = _control_ns(service, scan.stamp_ns)
        if self.interest is not None or service.options.clock == "sim":
            self._control(service, scan.stamp_ns)

    def on_odometry(self, odom: Odometry) -> None:
        self.history.add(odom.stamp_ns, odom.x_m, odom.y_m, odom.yaw_rad)

    def on_fault(self, node_id: int, reason: str) -> None:
        """WheelDrives' loop thread: remembered, acted on in the next tick (drives already stopped)."""
        with self._fault_lock:
            self._faults.append(f"node {node_id}: {reason}")

    # ------------------------------------------------------------------ control
    def _stale(self, service: Service, input_stamp_ns: int | None = None) -> str | None:
        now = _control_ns(service, input_stamp_ns)
        if self.interest_mono_ns is None:
            return "no anchor of interest yet"
        age = now - self.interest_mono_ns
        if age > self.interest_timeout_ns:
            return f"no anchor of interest for {age * 1e-9:.2f} s"
        if self.scan_mono_ns is None or now - self.scan_mono_ns > self.scan_timeout_ns:
            return "no fresh laser scan"
        return None

    def _control(self, service: Service, responds_to_ns: int) -> None:
        """One answer (command or stop) to the input stamped responds_to_ns."""
        if not self.follow_enabled:
            return
        stale = self._stale(service, responds_to_ns)
        if stale is not None:
            self._stop(service, stale, responds_to_ns=responds_to_ns)
            return
        msg = self.interest
        assert msg is not None
        if msg.anchor_id is None:
            self.trail.clear()
            self._stop(service, "searching" if msg.searching else "nobody to follow", responds_to_ns=responds_to_ns)
            return
        target = None
        latest = self.history.latest()
        if self.compensate_motion and latest is not None:
            target = target_now(msg.bearing_rad, msg.distance_m, self.history.at(msg.stamp_ns), latest[1:])
        else:
            target = target_now(msg.bearing_rad, msg.distance_m, None, None)
        steer = self._steer(msg, latest)
        now = _control_ns(service, responds_to_ns)
        dt = 0.0 if self.prev_mono_ns is None else (now - self.prev_mono_ns) * 1e-9
        cmd = follow_step(target, self.points, self.prev[0], self.prev[1], dt, self.params, steer,
                          self.legs_age_s(service, msg, responds_to_ns))
        self.reason = cmd.reason
        if not self.drives.send(cmd.linear_mps, cmd.angular_radps):
            self._stop(service, f"drives not enabled ({self.drives.status})", send=False,
                       responds_to_ns=responds_to_ns)
            return
        self.prev, self.prev_mono_ns = (cmd.linear_mps, cmd.angular_radps), now
        self.stop_reason = self._published_stop = None
        service.publish(keys.VELOCITY_COMMAND, VelocityCommand(
            stamp_ns=max(service.now_ns(), responds_to_ns), linear_mps=cmd.linear_mps, angular_radps=cmd.angular_radps,
            source=f"follow:{cmd.reason} free={min(cmd.free_path_m, 99.0):.2f}m anchor={msg.anchor_id}",
            responds_to_ns=responds_to_ns))

    @staticmethod
    def legs_age_s(service: Service, msg: AnchorOfInterest, responds_to_ns: int) -> float | None:
        """How long ago the anchor's legs were seen, on the stamp clock (never before the answered
        input's stamp: the sim time in lockstep); None when the anchor carries no legs stamp."""
        if msg.legs_last_stamp_ns is None:
            return None
        return max(max(service.now_ns(), responds_to_ns) - msg.legs_last_stamp_ns, 0) * 1e-9

    def _steer(self, msg: AnchorOfInterest, latest) -> Target | None:
        """The trail point to steer at (robot frame now); None: steer at the person."""
        if not self.params.trail or latest is None:
            return None
        then = self.history.at(msg.stamp_ns)
        if then is None:
            return None
        # the person in the odometry frame, from the anchor's bearing and distance at its stamp
        tx, ty, tyaw = then
        ang = tyaw + msg.bearing_rad
        self.trail.add(tx + msg.distance_m * math.cos(ang), ty + msg.distance_m * math.sin(ang))
        _, x, y, yaw = latest
        pt = self.trail.steer_point(x, y, self.params.trail_lookahead_m)
        if pt is None:
            return None
        dx, dy = pt[0] - x, pt[1] - y
        rx, ry = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
        return Target(math.atan2(ry, rx), math.hypot(rx, ry))

    def _stop(self, service: Service, reason: str, send: bool = True, responds_to_ns: int | None = None) -> None:
        """Zero velocity to the drives; VELOCITY_COMMAND zero as the answer to an input, or (the
        watchdog's own) once per stop reason."""
        moving = self.prev != (0.0, 0.0)
        self.prev, self.prev_mono_ns = (0.0, 0.0), _control_ns(service, responds_to_ns)
        self.stop_reason = reason
        if send:
            self.drives.send(0.0, 0.0)
        if moving:
            self.stops += 1
            log.info("robot stopped: %s", reason)
        if reason != self._published_stop or responds_to_ns is not None:
            self._published_stop = reason
            service.publish(keys.VELOCITY_COMMAND, VelocityCommand(
                stamp_ns=max(service.now_ns(), responds_to_ns or 0), linear_mps=0.0, angular_radps=0.0,
                source=f"stop: {reason}",
                responds_to_ns=responds_to_ns))

    def tick(self, service: Service) -> None:
        """Watchdog (every watchdog_period_s): faults, stale inputs; keeps a stopped robot at zero."""
        with self._fault_lock:
            faults, self._faults = self._faults, []
        for fault in faults:
            self._stop(service, f"drive fault ({fault})", send=False)  # already quick-stopped
        if not self.follow_enabled:
            return
        stale = self._stale(service)
        if stale is not None:
            self._stop(service, stale)
        elif self.stop_reason is not None and self.stop_reason.startswith("drive fault") and self.drives.enabled:
            self.stop_reason = None  # re-enabled: the next event drives again, from zero

    def shutdown(self, service: Service) -> None:
        """Last word for the record: zero (the drive link then quick-stops and closes)."""
        try:
            self._stop(service, "base service stopping")
        except Exception as exc:  # the transport may be closing
            log.debug("final stop publish failed: %s", exc)

    def describe(self) -> str:
        if self.stop_reason is not None:
            return f"stopped ({self.stop_reason})"
        v, w = self.prev
        return f"{self.reason} v={v:.2f} m/s w={w:.2f} rad/s"

