"""Synthetic scan folders in the ../shared/data format (scans.csv + meta.json) with a walking person."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def leg_scan(angles: np.ndarray, legs: list[tuple[float, float]], wall_m: float = 4.0,
             radius_m: float = 0.06) -> np.ndarray:
    """Exact ranges to a wall at x = wall_m (beams that miss it: inf) and leg circles."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        r = np.where(c > 1e-6, wall_m / np.maximum(c, 1e-9), np.inf)
    for cx, cy in legs:
        b = c * cx + s * cy
        disc = b * b - (cx * cx + cy * cy - radius_m * radius_m)
        hit = (disc >= 0) & (b > 0)
        t = b - np.sqrt(np.where(hit, disc, 0.0))
        r = np.where(hit & (t < r), t, r)
    return r


def walking_person(t_s: float, start=(2.6, 0.5), end=(0.7, 0.0), duration_s: float = 8.0) -> tuple[float, float]:
    a = min(t_s / duration_s, 1.0)
    return start[0] + (end[0] - start[0]) * a, start[1] + (end[1] - start[1]) * a


def write_scan_folder(folder: Path, n_scans: int = 60, rate_hz: float = 4.6, seed: int = 1) -> Path:
    """A person walking towards the laser (ending < 1 m in front), legs swinging 0.2 m apart."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    n = 361
    angle_min, inc = -math.pi / 2, math.radians(0.5)
    angles = angle_min + inc * np.arange(n)
    rows = []
    for i in range(n_scans):
        t = i / rate_hz
        x, y = walking_person(t)
        swing = 0.12 * math.sin(2 * math.pi * 0.9 * t)
        legs = [(x + swing, y + 0.1), (x - swing, y - 0.1)]
        r = leg_scan(angles, legs) + rng.normal(0, 0.005, n)
        rows.append([i, t, t] + list(r))
    header = "idx,stamp,bag_time," + ",".join(f"r{k}" for k in range(n))
    np.savetxt(folder / "scans.csv", np.array(rows), delimiter=",", header=header, comments="", fmt="%.5f")
    meta = {"scans": {"frame_id": "laser", "angle_min": angle_min, "angle_max": angle_min + inc * (n - 1),
                      "angle_increment": inc, "range_min": 0.02, "range_max": 8.0, "n_ranges": n,
                      "n_scans": n_scans, "file": "scans.csv"}}
    (folder / "meta.json").write_text(json.dumps(meta))
    return folder
