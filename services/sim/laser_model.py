"""The simulated planar laser (paper 6.1, 7): 0.30 m above the floor, 180 degrees at 0.5 degrees
(361 beams), 4.6 Hz, Gaussian range noise, no return beyond the maximum range (inf).

Exact, vectorised ray casting against line segments (walls, box footprints) and circles (legs).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from anchorbot.common.messages import LaserScan


@dataclass(frozen=True)
class LaserParams:
    n_beams: int = 361
    angle_min_rad: float = -math.pi / 2
    angle_increment_rad: float = math.radians(0.5)
    range_min_m: float = 0.02
    range_max_m: float = 8.0
    noise_sigma_m: float = 0.01
    resolution_m: float = 0.001  # SICK-like millimetre output
    rate_hz: float = 4.6
    height_m: float = 0.30
    frame_id: str = "laser"

    def angles_rad(self) -> np.ndarray:
        return self.angle_min_rad + self.angle_increment_rad * np.arange(self.n_beams)


def visible_segments(origin_xy, heading_rad: float | None, segments: np.ndarray) -> np.ndarray:
    """The segments (S, 4) a fan of at most 180 degrees around heading_rad can hit, culled.

    Rows of an (S, 5) array with a last column of 1 are one-sided (box footprints ordered
    counter-clockwise, outward normal (ey, -ex)): dropped when facing away from the origin.
    With heading_rad given, segments wholly behind the origin are dropped too."""
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    keep = np.ones(len(segments), dtype=bool)
    ax, ay = segments[:, 0] - ox, segments[:, 1] - oy
    if segments.shape[1] > 4:
        ex, ey = segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1]
        keep &= (segments[:, 4] < 0.5) | (ax * ey - ay * ex < 0)
    if heading_rad is not None:
        c, s = np.cos(heading_rad), np.sin(heading_rad)
        f0 = ax * c + ay * s
        f1 = (segments[:, 2] - ox) * c + (segments[:, 3] - oy) * s
        keep &= (f0 > -1e-6) | (f1 > -1e-6)
    return segments[keep, :4]


def cast(origin_xy, directions: np.ndarray, segments: np.ndarray, circles: np.ndarray,
         max_range_m: float = np.inf) -> np.ndarray:
    """Distance along each unit direction (N, 2) from origin_xy to the first hit among segments
    (S, 4: x0 y0 x1 y1) and circles (C, 3: x y r); inf when nothing is hit within max_range_m."""
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    segments = segments[:, :4]
    dx = directions[:, 0:1]
    dy = directions[:, 1:2]
    best = np.full(directions.shape[0], np.inf)
    if len(segments):
        ax = segments[None, :, 0] - ox
        ay = segments[None, :, 1] - oy
        ex = (segments[:, 2] - segments[:, 0])[None]
        ey = (segments[:, 3] - segments[:, 1])[None]
        denom = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = 1.0 / denom
            t = (ax * ey - ay * ex) * inv
            s = (ax * dy - ay * dx) * inv
        ok = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= 0.0) & (s <= 1.0)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    if len(circles):
        fx = ox - circles[None, :, 0]
        fy = oy - circles[None, :, 1]
        b = dx * fx + dy * fy
        cc = fx * fx + fy * fy - circles[None, :, 2] ** 2
        disc = b * b - cc
        with np.errstate(invalid="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
        t = -b - root
        t = np.where(t > 1e-9, t, -b + root)  # origin inside a circle: the far wall of it
        ok = (disc >= 0.0) & (t > 1e-9)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    best[best > max_range_m] = np.inf
    return best


def scan_ranges(laser_xy, laser_yaw_rad: float, params: LaserParams, segments: np.ndarray,
                circles: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """One scan's ranges (float32, inf = no return) with noise from rng (None: noiseless)."""
    ang = laser_yaw_rad + params.angles_rad()
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    span = params.angle_increment_rad * (params.n_beams - 1)
    heading = laser_yaw_rad + params.angle_min_rad + span / 2 if span <= np.pi + 1e-9 else None
    r = cast(laser_xy, dirs, visible_segments(laser_xy, heading, segments), circles, np.inf)
    finite = np.isfinite(r)
    if rng is not None and params.noise_sigma_m > 0:
        noise = rng.standard_normal(r.shape[0]) * params.noise_sigma_m
        r = np.where(finite, r + noise, r)
    if params.resolution_m > 0:
        r = np.where(finite, np.round(r / params.resolution_m) * params.resolution_m, r)
    r[(r > params.range_max_m) | (r < params.range_min_m)] = np.inf
    return r.astype(np.float32)


def to_message(ranges_m: np.ndarray, stamp_ns: int, seq: int, params: LaserParams) -> LaserScan:
    return LaserScan(stamp_ns=stamp_ns, seq=seq, frame_id=params.frame_id, angle_min_rad=params.angle_min_rad,
                     angle_increment_rad=params.angle_increment_rad, range_min_m=params.range_min_m,
                     range_max_m=params.range_max_m, ranges_m=ranges_m)
