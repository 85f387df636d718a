"""Wheel odometry of a differential drive: encoder counts to pose (x, y, yaw) in the odometry frame.

Pure: the encoder readings and their stamps come in as arguments; no clock. Counts are the drives'
int32 position values (0x6064), so a wrap-around between two readings is unwrapped. Each step moves
along the exact arc of constant curvature between the two readings (exact for constant wheel speeds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_INT32 = 1 << 32


def count_delta(previous: int, current: int) -> int:
    """current - previous of two int32 encoder values, unwrapped (|true delta| < 2^31)."""
    return (current - previous + (1 << 31)) % _INT32 - (1 << 31)


@dataclass(frozen=True)
class OdometryPose:
    """Robot pose in the odometry frame at stamp_ns, with the twist over the last step."""

    stamp_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    linear_mps: float = 0.0
    angular_radps: float = 0.0


class DiffDriveOdometry:
    """Integrates left/right encoder deltas into x, y, yaw (REP 103: x forward, yaw CCW)."""

    def __init__(self, wheel_radius_m: float, wheel_base_m: float, counts_per_rev: int,
                 x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0):
        if wheel_radius_m <= 0 or wheel_base_m <= 0 or counts_per_rev <= 0:
            raise ValueError("wheel_radius_m, wheel_base_m and counts_per_rev must be positive")
        self.metres_per_count = 2.0 * math.pi * wheel_radius_m / counts_per_rev
        self.wheel_base_m = wheel_base_m
        self._last: tuple[int, int, int] | None = None
        self.pose = OdometryPose(0, x_m, y_m, yaw_rad)

    def update(self, left_counts: int, right_counts: int, stamp_ns: int) -> OdometryPose:
        """Add one encoder reading; the first reading only sets the reference."""
        if self._last is None:
            self._last = (left_counts, right_counts, stamp_ns)
            self.pose = OdometryPose(stamp_ns, self.pose.x_m, self.pose.y_m, self.pose.yaw_rad)
            return self.pose
        last_left, last_right, last_stamp = self._last
        if stamp_ns < last_stamp:
            raise ValueError(f"stamp_ns went backwards: {stamp_ns} < {last_stamp}")
        d_left = count_delta(last_left, left_counts) * self.metres_per_count
        d_right = count_delta(last_right, right_counts) * self.metres_per_count
        self._last = (left_counts, right_counts, stamp_ns)
        distance = 0.5 * (d_left + d_right)
        d_yaw = (d_right - d_left) / self.wheel_base_m
        p = self.pose
        if abs(d_yaw) < 1e-9:
            dx = distance * math.cos(p.yaw_rad + 0.5 * d_yaw)
            dy = distance * math.sin(p.yaw_rad + 0.5 * d_yaw)
        else:
            radius = distance / d_yaw
            dx = radius * (math.sin(p.yaw_rad + d_yaw) - math.sin(p.yaw_rad))
            dy = -radius * (math.cos(p.yaw_rad + d_yaw) - math.cos(p.yaw_rad))
        yaw = math.atan2(math.sin(p.yaw_rad + d_yaw), math.cos(p.yaw_rad + d_yaw))
        dt_s = (stamp_ns - last_stamp) * 1e-9
        linear = distance / dt_s if dt_s > 0 else 0.0
        angular = d_yaw / dt_s if dt_s > 0 else 0.0
        self.pose = OdometryPose(stamp_ns, p.x_m + dx, p.y_m + dy, yaw, linear, angular)
        return self.pose
