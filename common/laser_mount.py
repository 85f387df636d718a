"""Where the laser sits on the robot base: its 2D pose (x, y, yaw) in the base frame.

The detector and the follow controller's obstacle points work in the laser's own frame (REP 103:
x along the laser's 0-degree beam, y to its left); everything published or controlled is in the
base frame (axle centre, x forward). Real robots mount lasers offset and yawed (two front lasers at
about +-40 deg are common), so this is a full rigid transform, not only an x offset. Pure: no IO.
"""
from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from anchorbot.common.messages import Covariance2, LegPercept

DEFAULT_LASER_X_M = 0.10  # the paper's robot (and the simulated one): the laser 0.10 m ahead of the axle


class LaserMount(BaseModel):
    """[robot.geometry.laser]: the laser's pose on the base (metres, radians; REP 103, yaw counter-clockwise).

    Defaults: the paper's (and the simulated) robot's mounting, 0.10 m straight ahead of the axle centre,
    looking forward. Part of common/robot_geometry.py's RobotGeometry; [base.laser] is a deprecated alias.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    x_m: float = Field(DEFAULT_LASER_X_M, ge=-5.0, le=5.0, allow_inf_nan=False,
                       description="laser ahead of the axle centre (m)")
    y_m: float = Field(0.0, ge=-5.0, le=5.0, allow_inf_nan=False,
                       description="laser left of the axle centre (m)")
    yaw_rad: float = Field(0.0, ge=-math.pi, le=math.pi, allow_inf_nan=False,
                           description="laser's 0-degree beam, counter-clockwise from the base's x axis (rad)")

    @property
    def is_identity(self) -> bool:
        return self.x_m == 0.0 and self.y_m == 0.0 and self.yaw_rad == 0.0

    def points_to_base(self, x_m, y_m):
        """Laser-frame coordinates (floats or arrays) in the base frame. Without yaw only the offset
        is added (bit-identical to the former x-only shift, so the simulator's runs do not change)."""
        if self.yaw_rad == 0.0:
            return x_m + self.x_m, (y_m + self.y_m if self.y_m else y_m)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return c * x_m - s * y_m + self.x_m, s * x_m + c * y_m + self.y_m

    def covariance_to_base(self, cov: Covariance2) -> Covariance2:
        """R C R^T: a position covariance in the laser frame, rotated into the base frame."""
        if self.yaw_rad == 0.0:
            return cov
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        xx, xy, yy = cov.xx_m2, cov.xy_m2, cov.yy_m2
        rxx = c * c * xx - 2.0 * c * s * xy + s * s * yy
        ryy = s * s * xx + 2.0 * c * s * xy + c * c * yy
        rxy = c * s * (xx - yy) + (c * c - s * s) * xy
        rxx, ryy = max(rxx, 0.0), max(ryy, 0.0)
        bound = math.sqrt(rxx * ryy)  # rounding must not make it look indefinite
        return Covariance2(xx_m2=rxx, xy_m2=min(max(rxy, -bound), bound), yy_m2=ryy)

    def percept_to_base(self, p: LegPercept) -> LegPercept:
        """One leg percept in the base frame: position, bearing and range from it, covariance rotated."""
        if self.is_identity:
            return p
        x, y = self.points_to_base(p.x_m, p.y_m)
        return p.model_copy(update={"x_m": x, "y_m": y, "bearing_rad": math.atan2(y, x), "range_m": math.hypot(x, y),
                                    "covariance": self.covariance_to_base(p.covariance)})

    def pose_in_odom(self, base_pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """The laser's pose (x, y, yaw) in the odometry frame, given the base's pose there."""
        x, y, t = base_pose
        c, s = math.cos(t), math.sin(t)
        return (x + c * self.x_m - s * self.y_m, y + s * self.x_m + c * self.y_m, t + self.yaw_rad)

    def scan_points_to_base(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) laser-frame points in the base frame."""
        if self.is_identity or len(points) == 0:
            return points
        x, y = self.points_to_base(points[:, 0], points[:, 1])
        return np.stack([x, y], axis=1)
