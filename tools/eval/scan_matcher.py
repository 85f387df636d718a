"""Laser odometry by scan matching (point-to-point ICP), for recordings without odometry.

negative_2 of the shared data was recorded from a robot that drives and turns (about 0.6 m/s and
15-45 deg/s) but comes without odometry. The dev suite (tools/eval/dev_suite.py) needs the laser's poses
to place people in the world frame; this estimates them scan to scan: each scan is aligned to the
previous one (nearest neighbours within 0.5 m, then 0.2 m; Kabsch/SVD per iteration), starting
from the previous step's motion. On negative_2 the median residual is 1-2 cm with > 90 % of the
points matched; the poses drift slowly (a few degrees per minute), which does not matter for
placing people over a 40 s sequence. Pure numpy/scipy on arrays.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial import cKDTree

from anchorbot.tools.eval.scan_composite import valid_returns


def _points(ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float,
            keep: np.ndarray | None = None) -> np.ndarray:
    ok = valid_returns(ranges_m, range_min_m, range_max_m)
    if keep is not None:
        ok &= keep
    return np.column_stack([ranges_m[ok] * np.cos(angles_rad[ok]), ranges_m[ok] * np.sin(angles_rad[ok])])


def align(src: np.ndarray, dst: np.ndarray, init=(0.0, 0.0, 0.0), iterations: int = 30,
          tree: cKDTree | None = None) -> tuple[tuple[float, float, float], float, float]:
    """The pose (x, y, yaw) of src's frame in dst's frame; median residual (m) and matched fraction."""
    tree = tree if tree is not None else cKDTree(dst)
    x, y, t = (float(v) for v in init)
    med, frac = np.inf, 0.0
    for k in range(iterations):
        c, s = np.cos(t), np.sin(t)
        p = src @ np.array([[c, s], [-s, c]]) + (x, y)
        d, j = tree.query(p, distance_upper_bound=0.5 if k < iterations // 3 else 0.2)
        m = np.isfinite(d)
        if m.sum() < 10:
            break
        a, b = src[m], dst[j[m]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = vt.T @ u.T
        if np.linalg.det(r) < 0:
            vt[1] *= -1
            r = vt.T @ u.T
        t = float(np.arctan2(r[1, 0], r[0, 0]))
        x, y = (cb - r @ ca).tolist()
        med, frac = float(np.median(d[m])), float(m.mean())
    return (x, y, t), med, frac


def self_beams(ranges_m: np.ndarray, steady_m: float = 0.03, fraction: float = 0.8) -> np.ndarray:
    """Beams that see the robot itself: their range stays within steady_m of its median in at
    least `fraction` of the scans while the robot moves (negative_2: 18-48 beams at 0.1-0.7 m)."""
    r = np.where(valid_returns(ranges_m), ranges_m, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN beams (never a return)
        med = np.nanmedian(r, axis=0)
        return np.nanmean(np.abs(r - med) < steady_m, axis=0) >= fraction


def laser_odometry(ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float,
                   range_max_m: float, min_range_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) laser poses (the first scan at the origin, yaw unwrapped) and (n,) median residuals (m).
    Returns nearer than min_range_m and the robot's own beams (self_beams) are left out: they
    move with the laser and would pull every match towards standing still."""
    n = len(ranges_m)
    poses = np.zeros((n, 3))
    resid = np.zeros(n)
    keep = ~self_beams(ranges_m)
    with np.errstate(invalid="ignore"):
        far = np.where(np.isfinite(ranges_m), ranges_m, np.inf) >= min_range_m
    prev = _points(ranges_m[0], angles_rad, range_min_m, range_max_m, keep & far[0])
    tree = cKDTree(prev) if len(prev) else None
    step = (0.0, 0.0, 0.0)
    for i in range(1, n):
        cur = _points(ranges_m[i], angles_rad, range_min_m, range_max_m, keep & far[i])
        if tree is None or len(cur) < 10:
            rel, resid[i] = step, np.inf  # nothing to match: keep moving as before
        else:
            rel, resid[i], _ = align(cur, prev, step, tree=tree)
        px, py, pt = poses[i - 1]
        c, s = np.cos(pt), np.sin(pt)
        poses[i] = (px + c * rel[0] - s * rel[1], py + s * rel[0] + c * rel[1], pt + rel[2])
        step = rel
        if len(cur) >= 10:
            prev, tree = cur, cKDTree(cur)
    return poses, resid
