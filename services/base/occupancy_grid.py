"""A local occupancy grid in the odometry frame around the robot (Leigh et al., ICRA 2015).

Log-odds per cell, updated from every scan: the cells of the returns are hits, the cells along each
beam up to its return are free. The leg tracker asks whether a new leg track starts in a cell seen
free before: a person walks into space the laser saw through, a table leg stands where the laser
always hit. Fixed-size numpy arrays re-centred on the robot by whole cells when it moves away; the
ray walk is one compiled loop (common/kernel_library: ahead of time, else numba), a few hundred
microseconds for a 768-beam scan.
Pure: poses and points come in as arguments.
"""
from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from anchorbot.common.kernel_library import kernel


class OccupancyGridParams(BaseModel):
    """Size, resolution and evidence of the local grid (defaults after Leigh et al.'s local map)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    resolution_m: float = Field(0.1, gt=0.0, le=1.0, description="cell side")
    size_m: float = Field(20.0, gt=1.0, le=200.0, description="side of the square grid around the robot")
    recentre_m: float = Field(2.0, ge=0.0, description="re-centre when the robot is this far from the centre")
    hit_log_odds: float = Field(0.85, ge=0.0, description="evidence of a return in a cell (p 0.7)")
    free_log_odds: float = Field(-0.4, le=0.0, description="evidence of a beam passing through (p 0.4)")
    min_log_odds: float = Field(-4.0, le=0.0, description="clamp: how free a cell can get")
    max_log_odds: float = Field(3.0, ge=0.0, description="clamp: how occupied a cell can get (low: recovers "
                                "quickly once a person walked away)")
    max_ray_m: float = Field(10.0, gt=0.0, description="free space is marked along beams up to this range")


@kernel("f4[:, ::1]", "i4[:, ::1]", "i4[:, ::1]", "i8", "f8", "f8", "f8", "f8[::1]", "f8[::1]", "b1[:]", "f8", "f8",
        "f8", "f8", "f8", fastmath=False)
def update_kernel(grid, hit_stamp, free_stamp, sid, res, sx, sy, px, py, is_hit,
                  hit_lo, free_lo, lo_min, lo_max, max_ray):
    """One scan: sensor at (sx, sy), returns (px, py) in grid coordinates (odom - origin, metres);
    cells along each ray (its last cell excluded) get free_lo once per scan, returns with is_hit get
    hit_lo once (a cell both hit and passed through counts as a hit). Returns the ray cells visited."""
    ny, nx = grid.shape
    n = px.shape[0]
    inv = 1.0 / res
    # hits first: mark them so that rays do not free them in this scan
    for k in range(n):
        if not is_hit[k]:
            continue
        fx, fy = px[k] * inv, py[k] * inv
        if fx < 0.0 or fy < 0.0 or fx >= nx or fy >= ny:
            continue
        cx, cy = int(fx), int(fy)
        if hit_stamp[cy, cx] != sid:
            hit_stamp[cy, cx] = sid
            v = grid[cy, cx] + hit_lo
            grid[cy, cx] = lo_max if v > lo_max else v
    visited = 0
    x0, y0 = sx * inv, sy * inv
    lim = max_ray * inv
    for k in range(n):
        ex, ey = px[k] * inv, py[k] * inv
        dx, dy = ex - x0, ey - y0
        length = math.sqrt(dx * dx + dy * dy)
        if length <= 1.0:
            continue
        end_cx = int(math.floor(ex))
        end_cy = int(math.floor(ey))
        if length > lim:
            dx *= lim / length
            dy *= lim / length
            length = lim
        steps = int(length * 1.5)  # 2/3-cell steps: few cells skipped on diagonals
        ix, iy = dx / steps, dy / steps
        x, y = x0, y0
        for _ in range(steps):
            x += ix
            y += iy
            if x < 0.0 or y < 0.0 or x >= nx or y >= ny:
                continue
            cx, cy = int(x), int(y)
            if cx == end_cx and cy == end_cy:
                break
            visited += 1
            if free_stamp[cy, cx] == sid or hit_stamp[cy, cx] == sid:
                continue
            free_stamp[cy, cx] = sid
            v = grid[cy, cx] + free_lo
            grid[cy, cx] = lo_min if v < lo_min else v
    return visited


class OccupancyGrid:
    """Log-odds grid in the odometry frame, centred near the robot; 0 = unknown."""

    def __init__(self, params: OccupancyGridParams | None = None) -> None:
        self.params = params or OccupancyGridParams()
        self.n = max(int(round(self.params.size_m / self.params.resolution_m)), 2)
        self.log_odds = np.zeros((self.n, self.n), np.float32)
        self._hit_stamp = np.zeros((self.n, self.n), np.int32)
        self._free_stamp = np.zeros((self.n, self.n), np.int32)
        self._sid = 0
        self.origin = None  # odom xy of cell (0, 0)'s corner; set by the first update

    def _centre_on(self, x: float, y: float) -> None:
        res, half = self.params.resolution_m, 0.5 * self.n * self.params.resolution_m
        if self.origin is None:
            self.origin = np.array([math.floor((x - half) / res) * res, math.floor((y - half) / res) * res])
            return
        cx, cy = self.origin[0] + half, self.origin[1] + half
        if math.hypot(x - cx, y - cy) <= self.params.recentre_m:
            return
        sx = int(round((x - cx) / res))
        sy = int(round((y - cy) / res))
        new = np.zeros_like(self.log_odds)
        n = self.n
        if abs(sx) < n and abs(sy) < n:  # copy the overlap of the old grid into the shifted one
            new[max(-sy, 0):n - max(sy, 0), max(-sx, 0):n - max(sx, 0)] = \
                self.log_odds[max(sy, 0):n - max(-sy, 0), max(sx, 0):n - max(-sx, 0)]
        self.log_odds = new
        self._hit_stamp[:] = 0
        self._free_stamp[:] = 0
        self._sid = 0
        self.origin = self.origin + np.array([sx * res, sy * res])

    def update(self, pose_odom: tuple[float, float, float], points_base: np.ndarray,
               origin_base: tuple[float, float] = (0.0, 0.0), hit: np.ndarray | None = None) -> int:
        """One scan: `points_base` (n, 2) returns in the base frame at `pose_odom`, rays from the
        sensor at `origin_base`; `hit` (n,) False = the point ends its ray but adds no hit (a
        moving person's legs). Returns the ray cells visited."""
        x, y, yaw = pose_odom
        self._centre_on(x, y)
        pts = np.asarray(points_base, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(yaw), math.sin(yaw)
        ox, oy = float(self.origin[0]), float(self.origin[1])
        px = x + c * pts[:, 0] - s * pts[:, 1] - ox
        py = y + s * pts[:, 0] + c * pts[:, 1] - oy
        sx = x + c * origin_base[0] - s * origin_base[1] - ox
        sy = y + s * origin_base[0] + c * origin_base[1] - oy
        mask = np.ones(len(pts), np.bool_) if hit is None else np.asarray(hit, np.bool_)
        self._sid += 1
        p = self.params
        return int(update_kernel(self.log_odds, self._hit_stamp, self._free_stamp, self._sid,
                                 p.resolution_m, sx, sy, np.ascontiguousarray(px), np.ascontiguousarray(py),
                                 mask, p.hit_log_odds, p.free_log_odds, p.min_log_odds, p.max_log_odds,
                                 p.max_ray_m))

    def log_odds_at(self, xy_odom: np.ndarray) -> np.ndarray:
        """Log-odds of the cells at odom points (k, 2); 0 (unknown) outside the grid."""
        q = np.asarray(xy_odom, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(q))
        if self.origin is None or not len(q):
            return out
        inv = 1.0 / self.params.resolution_m  # as the ray kernel computes cells (same cell at boundaries)
        cx = np.floor((q[:, 0] - self.origin[0]) * inv).astype(np.int64)
        cy = np.floor((q[:, 1] - self.origin[1]) * inv).astype(np.int64)
        ok = (cx >= 0) & (cx < self.n) & (cy >= 0) & (cy < self.n)
        out[ok] = self.log_odds[cy[ok], cx[ok]]
        return out

    def max_log_odds_near(self, xy_odom: np.ndarray, radius_cells: int = 1) -> np.ndarray:
        """The most occupied cell within radius_cells (a square) of each point: 'seen free' must hold
        around the point, not only in the one cell a leg centre falls in."""
        q = np.asarray(xy_odom, dtype=np.float64).reshape(-1, 2)
        if not len(q):
            return np.zeros(0)
        res = self.params.resolution_m
        d = np.arange(-radius_cells, radius_cells + 1) * res
        offsets = np.stack(np.meshgrid(d, d), axis=-1).reshape(-1, 2)
        return self.log_odds_at((q[:, None, :] + offsets[None, :, :]).reshape(-1, 2)).reshape(len(q), -1).max(axis=1)


    def around(self, xy_odom: np.ndarray, radius_m: float, exclude_xy: np.ndarray, exclude_radius_m: float,
               free_below: float = 0.0, samples: int = 24) -> tuple[np.ndarray, np.ndarray]:
        """Per point (k, 2), over `samples` points on a circle of radius_m around it less those within
        exclude_radius_m of any exclude_xy (m, 2) (a person's other leg): the highest log-odds and the
        share below free_below (seen free); (0, 0) when none is left. A person stands in space seen
        free; a leg-like piece of clutter often stands against a wall or furniture (occupied cells)."""
        q = np.asarray(xy_odom, dtype=np.float64).reshape(-1, 2)
        if not len(q):
            return np.zeros(0), np.zeros(0)
        a = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
        ring = q[:, None, :] + radius_m * np.stack([np.cos(a), np.sin(a)], axis=-1)[None, :, :]  # (k, s, 2)
        lo = self.log_odds_at(ring.reshape(-1, 2)).reshape(len(q), samples)
        ex = np.asarray(exclude_xy, dtype=np.float64).reshape(-1, 2)
        keep = np.ones(lo.shape, np.bool_)
        if len(ex):
            keep = ((ring[:, :, None, :] - ex[None, None, :, :]) ** 2).sum(axis=-1).min(axis=-1) > exclude_radius_m ** 2
        n = keep.sum(axis=1)
        most = np.where(n > 0, np.where(keep, lo, -np.inf).max(axis=1), 0.0)
        free = np.where(n > 0, ((lo < free_below) & keep).sum(axis=1) / np.maximum(n, 1), 0.0)
        return most, free


def warm_up() -> None:
    """Compile (or load from numba's cache) the ray kernel now, not on the first scan."""
    g = np.zeros((4, 4), np.float32)
    st = np.zeros((4, 4), np.int32)
    update_kernel(g, st, st.copy(), 1, 0.05, 0.01, 0.01, np.array([0.15]), np.array([0.15]),
                  np.ones(1, np.bool_), 0.85, -0.4, -4.0, 3.0, 10.0)
