"""Motion of leg-sized segments between scans (issue 10's next step, measured, not yet in the detector).

A walking leg is where the laser saw free space a few scans before; a table leg is where it saw the
same table leg. For each segment centre of the current scan: the distance to the nearest return of
an earlier scan, after moving that scan into the current laser frame by the laser's motion in
between (odometry on the robot, scan matching on recordings), capped; and the largest such motion
among the other segments within a radius (the other leg of a walker, whose stance leg stands
still). On the shared data (lag 2 scans, ICP for negative_2): more than 5 cm for 75 % of the
labelled legs, 17-23 % of negative_2's leg-like segments and 4 % of the positive sets' backgrounds.

Pure: points and poses come in as arguments.
"""
from __future__ import annotations

import math

import numpy as np

MOTION_FEATURES: tuple[str, ...] = ("motion_m", "partner_motion_m")
MOTION_CAP_M = 0.5
NO_MOTION = -1.0  # no earlier scan (the first scans, or data without a sequence)


def relative_pose(earlier: tuple[float, float, float], now: tuple[float, float, float]) -> tuple[float, float, float]:
    """The earlier laser pose (x, y, yaw in a common frame) seen from the current one."""
    x0, y0, t0 = earlier
    x1, y1, t1 = now
    c, s = math.cos(t1), math.sin(t1)
    dx, dy = x0 - x1, y0 - y1
    return (c * dx + s * dy, -s * dx + c * dy, t0 - t1)


def motion_features(centres_xy: np.ndarray, earlier_points_xy: np.ndarray,
                    earlier_in_now: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    cap_m: float = MOTION_CAP_M, partner_radius_m: float = 0.5) -> np.ndarray:
    """(k, 2): per segment centre (current laser frame) its motion and its partners' largest motion
    (NO_MOTION without partners); `earlier_points_xy` in the earlier laser frame, whose pose in the
    current frame is `earlier_in_now` (relative_pose). Without earlier points every motion is the cap."""
    c = np.asarray(centres_xy, np.float64).reshape(-1, 2)
    out = np.full((len(c), 2), NO_MOTION)
    if not len(c):
        return out
    p = np.asarray(earlier_points_xy, np.float64).reshape(-1, 2)
    if len(p):
        x, y, t = earlier_in_now
        ct, st = math.cos(t), math.sin(t)
        q = np.column_stack([ct * p[:, 0] - st * p[:, 1] + x, st * p[:, 0] + ct * p[:, 1] + y])
        d = np.sqrt(((c[:, None, :] - q[None, :, :]) ** 2).sum(-1)).min(axis=1)
        m = np.minimum(d, cap_m)
    else:
        m = np.full(len(c), cap_m)
    out[:, 0] = m
    dd = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(dd, np.inf)
    near = dd < partner_radius_m
    out[:, 1] = np.where(near.any(axis=1), np.where(near, m[None, :], NO_MOTION).max(axis=1), NO_MOTION)
    return out
