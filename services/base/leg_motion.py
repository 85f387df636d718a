"""Motion of leg-sized segments between scans (issue 10): features of the learned leg detector.

A walking leg is where the laser saw free space a few scans before; a table leg is where it saw the
same table leg. For each segment centre of the current scan: the distance to the nearest return of
an earlier scan, after moving that scan into the current laser frame by the laser's motion in
between (odometry on the robot, scan matching on recordings), capped; and the largest such motion
among the other segments within a radius (the other leg of a walker, whose stance leg stands
still). On the shared data (lag 2 scans, ICP for negative_2): more than 5 cm for 75 % of the
labelled legs, 17-23 % of negative_2's leg-like segments and 4 % of the positive sets' backgrounds.

A model trained with MOTION_FEATURES makes the detector keep a ScanMotion (services/base/leg_model_file);
measured and not shipped (README, issue 10): more legs found alone, worse tracking through the leg
tracker. free_space_features is the other measure tried (train-legs --motion-kind free).

Pure: points, stamps and poses come in as arguments.
"""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common.kernel_library import kernel

MOTION_FEATURES: tuple[str, ...] = ("motion_m", "partner_motion_m")
MOTION_CAP_M = 0.5
MOTION_LAG_S = 0.27  # 2 scans of the shared data at 7.5 Hz: the lag measured (train-legs --motion-lag)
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
    current frame is `earlier_in_now` (relative_pose). Without earlier points every motion is the cap.
    motion_kernel does the work (the detector calls it directly)."""
    c = np.ascontiguousarray(np.asarray(centres_xy, np.float64).reshape(-1, 2))
    p = np.ascontiguousarray(np.asarray(earlier_points_xy, np.float64).reshape(-1, 2))
    x, y, t = earlier_in_now
    return motion_kernel(c, p, float(x), float(y), float(t), float(cap_m), float(partner_radius_m), NO_MOTION)


FREE_SPACE_FEATURES: tuple[str, ...] = ("free_fraction", "partner_free_fraction")
FREE_MARGIN_M = 0.1
FREE_WINDOW_RAD = 0.0  # > 0: a point is seen through only if every earlier beam this near its bearing was


def free_space_features(points_xy: np.ndarray, segment_of_point: np.ndarray, n_segments: int,
                        earlier_ranges_m: np.ndarray | None, earlier_angle_min_rad: float,
                        earlier_increment_rad: float,
                        earlier_in_now: tuple[float, float, float] = (0.0, 0.0, 0.0),
                        centres_xy: np.ndarray | None = None, margin_m: float = FREE_MARGIN_M,
                        partner_radius_m: float = 0.5, window_rad: float = 0.0) -> np.ndarray:
    """(n_segments, 2): per segment the fraction of its points (current laser frame) that lay in space
    the earlier scan saw through (its beam at that bearing returned more than `margin_m` farther, or
    nothing), and the largest such fraction among its partners within `partner_radius_m` (NO_MOTION
    without partners or without `centres_xy`); NO_MOTION in both without an earlier scan.

    Leigh et al.'s local occupancy grid, with one earlier scan for memory: a walking leg stands where
    the laser saw free space a moment ago, a table leg where it saw the table leg. A lookup per
    point (no nearest-neighbour search), so it is cheap enough for every scan."""
    out = np.full((n_segments, 2), NO_MOTION)
    if n_segments == 0 or earlier_ranges_m is None:
        return out
    p = np.asarray(points_xy, np.float64).reshape(-1, 2)
    seg = np.asarray(segment_of_point, np.intp)
    x, y, t = earlier_in_now
    ct, st = math.cos(t), math.sin(t)
    dx, dy = p[:, 0] - x, p[:, 1] - y
    ex, ey = ct * dx + st * dy, -st * dx + ct * dy          # the points in the earlier laser frame
    rho = np.hypot(ex, ey)
    j = np.rint((np.arctan2(ey, ex) - earlier_angle_min_rad) / earlier_increment_rad).astype(np.intp)
    r = np.asarray(earlier_ranges_m, np.float64)
    r = np.where(np.isfinite(r) & (r > 0.0), r, np.inf)
    w = int(round(window_rad / abs(earlier_increment_rad))) if window_rad > 0.0 else 0
    if w > 0 and r.size > 2 * w:
        pad = np.concatenate([np.full(w, np.inf), r, np.full(w, np.inf)])
        r = np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1).min(axis=1)
    inside = (j >= 0) & (j < r.size)
    re = np.where(inside, r[np.clip(j, 0, max(r.size - 1, 0))], -np.inf)
    seen_through = inside & (re > rho + margin_m)
    cnt = np.bincount(seg, minlength=n_segments).astype(np.float64)
    free = np.bincount(seg, weights=seen_through.astype(np.float64), minlength=n_segments)
    frac = np.where(cnt > 0, free / np.maximum(cnt, 1.0), NO_MOTION)
    out[:, 0] = frac
    if centres_xy is not None and n_segments > 1:
        c = np.asarray(centres_xy, np.float64).reshape(-1, 2)
        dd = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
        np.fill_diagonal(dd, np.inf)
        near = dd < partner_radius_m
        out[:, 1] = np.where(near.any(axis=1), np.where(near, frac[None, :], NO_MOTION).max(axis=1), NO_MOTION)
    return out


@kernel("f8[:, ::1]", "f8[:, ::1]", "f8", "f8", "f8", "f8", "f8", "f8")
def motion_kernel(centres, earlier, x, y, t, cap, partner_radius, no_motion):
    """motion_features, compiled: centres (k, 2) current laser frame, earlier (n, 2) returns in the
    earlier laser frame whose pose in the current one is (x, y, t); distances capped at `cap`."""
    k = centres.shape[0]
    n = earlier.shape[0]
    out = np.full((k, 2), no_motion)
    ct, st = math.cos(t), math.sin(t)
    qx = np.empty(n)
    qy = np.empty(n)
    for i in range(n):
        qx[i] = ct * earlier[i, 0] - st * earlier[i, 1] + x
        qy[i] = st * earlier[i, 0] + ct * earlier[i, 1] + y
    cap2 = cap * cap
    for a in range(k):
        best = cap2
        cx, cy = centres[a, 0], centres[a, 1]
        for i in range(n):
            dx = qx[i] - cx
            if dx * dx >= best:
                continue
            dy = qy[i] - cy
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
        out[a, 0] = math.sqrt(best)
    r2 = partner_radius * partner_radius
    for a in range(k):
        for b in range(k):
            if a != b:
                dx = centres[a, 0] - centres[b, 0]
                dy = centres[a, 1] - centres[b, 1]
                if dx * dx + dy * dy < r2 and out[b, 0] > out[a, 1]:
                    out[a, 1] = out[b, 0]
    return out


class ScanMotion:
    """The detector's memory for the motion features: the returns of the last scans with their laser
    poses (odometry frame); for a new scan, its segments against the scan nearest `lag_s` earlier.

    State, but pure: stamps and poses come in as arguments (a standing laser: pose None = fixed).
    Lag in seconds, so a laser at another rate than the training data (7.5 Hz) sees the same motion."""

    def __init__(self, lag_s: float, cap_m: float = MOTION_CAP_M, partner_radius_m: float = 0.5,
                 tolerance: float = 0.5):
        if not (lag_s > 0.0 and math.isfinite(lag_s)):
            raise ValueError(f"motion lag must be a positive time, got {lag_s!r}")
        self.lag_s, self.cap_m, self.partner_radius_m = float(lag_s), float(cap_m), float(partner_radius_m)
        self.tolerance = float(tolerance)   # accept an earlier scan aged lag_s * (1 +- tolerance), ends excluded
        self._history: list[tuple[float, np.ndarray, tuple[float, float, float]]] = []

    def reset(self) -> None:
        self._history.clear()

    def features(self, centres_xy: np.ndarray, points_xy: np.ndarray, stamp_s: float | None,
                 laser_pose: tuple[float, float, float] | None) -> np.ndarray:
        """(k, 2) motion columns of this scan's segment centres, then remember this scan's returns."""
        k = len(centres_xy)
        if stamp_s is None or not math.isfinite(stamp_s):
            return np.full((k, 2), NO_MOTION)
        pose = (0.0, 0.0, 0.0) if laser_pose is None else tuple(float(v) for v in laser_pose)
        h = self._history
        if h and stamp_s <= h[-1][0]:   # time went back (a replay restarted, a clock step): start again
            h.clear()
        best, err = None, self.lag_s * self.tolerance
        for entry in h:
            e = abs((stamp_s - entry[0]) - self.lag_s)
            if e < err:
                best, err = entry, e
        if best is None or k == 0:
            out = np.full((k, 2), NO_MOTION)
        else:
            x, y, t = relative_pose(best[2], pose)  # type: ignore[arg-type]
            out = motion_kernel(np.ascontiguousarray(centres_xy, np.float64), best[1], x, y, t, self.cap_m,
                                self.partner_radius_m, NO_MOTION)
        h.append((float(stamp_s), np.ascontiguousarray(points_xy, np.float64), pose))  # type: ignore[arg-type]
        horizon = self.lag_s * (1.0 + self.tolerance)
        while len(h) > 1 and stamp_s - h[0][0] > horizon:
            h.pop(0)
        return out
