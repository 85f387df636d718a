"""A ground-truth follower for the simulator alone: drives the robot along P1's own trail, keeping
about follow_m behind. It stands in for the base service's follow behaviour in tests, previews and
demos; it sees the truth, so it is no measure of the real system.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.sim.robot_model import TwistCommand


@dataclass
class OracleFollower:
    """Pure pursuit on the breadcrumbs P1 left, slowing to a stop at follow_m from P1."""

    follow_m: float = 1.0
    lookahead_m: float = 0.45
    max_linear_mps: float = 0.5
    gain_turn: float = 2.0
    trail: list = field(default_factory=list)
    active: bool = True

    def command(self, robot_xy, robot_yaw_rad: float, target_xy) -> TwistCommand:
        rx, ry = float(robot_xy[0]), float(robot_xy[1])
        tx, ty = float(target_xy[0]), float(target_xy[1])
        if not self.trail or math.hypot(tx - self.trail[-1][0], ty - self.trail[-1][1]) > 0.05:
            self.trail.append((tx, ty))
        if not self.active:
            return TwistCommand(0.0, 0.0)
        pts = np.asarray(self.trail)
        d = np.hypot(pts[:, 0] - rx, pts[:, 1] - ry)
        nearest = int(np.argmin(d))
        # the first crumb after the nearest one that is at least lookahead_m away
        ahead = np.nonzero(d[nearest:] >= self.lookahead_m)[0]
        gx, gy = pts[nearest + ahead[0]] if len(ahead) else (tx, ty)
        dist = math.hypot(tx - rx, ty - ry)
        err = wrap_angle(math.atan2(gy - ry, gx - rx) - robot_yaw_rad)
        v = max(0.0, min(self.max_linear_mps, 0.8 * (dist - self.follow_m)))
        if abs(err) > math.radians(50):
            v = 0.0
        return TwistCommand(v * math.cos(err), self.gain_turn * err)
