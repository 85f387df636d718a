"""A synthetic 2D world for the leg tracker's tests: walls, static posts and walking people's legs as
circles, a robot driving through it, and per scan the returns and the visible leg centres."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Walker:
    """A person walking from start to end (odom) at speed, legs swinging along the path."""

    start: tuple[float, float]
    end: tuple[float, float]
    speed_mps: float = 1.0
    t0_s: float = 0.0
    stance_m: float = 0.2  # lateral distance between the legs
    sideways_one_leg: bool = False  # the second leg hidden behind the first (seen from the side)
    appears_s: float = 0.0  # not in the world before this time (walks in from out of sight)
    sideways_from_s: float = math.inf  # from this time on one leg hides the other (stops, turns sideways)

    def centre(self, t: float) -> tuple[float, float, float]:
        dx, dy = self.end[0] - self.start[0], self.end[1] - self.start[1]
        length = math.hypot(dx, dy)
        a = min(max((t - self.t0_s) * self.speed_mps / length, 0.0), 1.0)
        return self.start[0] + a * dx, self.start[1] + a * dy, math.atan2(dy, dx)

    def legs(self, t: float) -> list[tuple[float, float]]:
        if t < self.appears_s:
            return []
        x, y, h = self.centre(t)
        moving = 0.0 < (t - self.t0_s) * self.speed_mps < math.hypot(self.end[0] - self.start[0],
                                                                     self.end[1] - self.start[1])
        swing = 0.15 * math.sin(2 * math.pi * 0.9 * t) if moving else 0.0
        c, s = math.cos(h), math.sin(h)
        if self.sideways_one_leg or t >= self.sideways_from_s:
            return [(x + c * swing, y + s * swing)]
        half = self.stance_m / 2
        return [(x + c * swing - s * half, y + s * swing + c * half),
                (x - c * swing + s * half, y - s * swing - c * half)]


@dataclass
class World:
    walkers: list[Walker] = field(default_factory=list)
    posts: list[tuple[float, float]] = field(default_factory=list)  # static leg-like objects (odom)
    wall_x_m: float = 8.0  # a wall at x = wall_x_m in odom
    leg_radius_m: float = 0.06
    n_beams: int = 361
    fov_rad: float = math.pi

    def scan(self, t: float, pose: tuple[float, float, float], rng: np.random.Generator | None = None):
        """(points_base (n, 2), legs_base (k, 2) visible leg/post centres, is_person (k,), truth of
        each walker's centre in odom)."""
        px, py, yaw = pose
        a = -self.fov_rad / 2 + self.fov_rad * np.arange(self.n_beams) / (self.n_beams - 1)
        ga = a + yaw
        c, s = np.cos(ga), np.sin(ga)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(c > 1e-6, (self.wall_x_m - px) / c, np.inf)
        circles = [(q, False) for q in self.posts] + [(q, True) for w in self.walkers for q in w.legs(t)]
        owner = np.full(self.n_beams, -1)
        for k, ((cx, cy), _) in enumerate(circles):
            ox, oy = cx - px, cy - py
            b = c * ox + s * oy
            disc = b * b - (ox * ox + oy * oy - self.leg_radius_m ** 2)
            hit = (disc >= 0) & (b > 0)
            tt = b - np.sqrt(np.where(hit, disc, 0.0))
            closer = hit & (tt < r)
            r = np.where(closer, tt, r)
            owner = np.where(closer, k, owner)
        if rng is not None:
            r = r + rng.normal(0.0, 0.01, r.shape)
        ok = np.isfinite(r)
        pts = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])
        cy_, sy_ = math.cos(yaw), math.sin(yaw)
        legs, person = [], []
        for k, ((cx, cy), is_p) in enumerate(circles):
            if (owner == k).sum() >= 2:
                ox, oy = cx - px, cy - py
                legs.append((cy_ * ox + sy_ * oy, -sy_ * ox + cy_ * oy))
                person.append(is_p)
        truth = [w.centre(t)[:2] for w in self.walkers]  # (also before a walker appears)
        return pts, np.array(legs).reshape(-1, 2), np.array(person, bool), truth
