"""Segment feature rows with leg / non-leg labels from recorded scan sets (training and evaluation).

A gated segment of a labelled scan is a leg if its centroid lies within POS_RADIUS_M of a labelled
leg centre, a non-leg if it is farther than NEG_RADIUS_M from every label, and ignored between.
Scans of labelled sets without any label are skipped (the person may be there unlabelled). Every
gated segment of an unlabelled (negative) set is a non-leg.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.base.leg_detection import LEARNED_GATES, N_FEATURES, LegDetector, LegParams, gate
from services.base.scan_file import ScanSet, read_scans

POS_RADIUS_M = 0.1
NEG_RADIUS_M = 0.5
DATA_ROOT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def default_paths(root: Path = DATA_ROOT) -> list[Path]:
    """The evaluation sets of issue 2: the six labelled positive sets, negative_2, the Intel log."""
    tr = root / "laser" / "leg_tracker" / "training"
    pos = sorted(p for p in tr.glob("positive_*_extracted") if p.is_dir() and p.name[9:10].isdigit())
    return pos + [tr / "negative_2", root / "laser" / "carmen" / "intel-corrected.log"]


def load_sets(paths: list[Path | str], progress: bool = True) -> list[ScanSet]:
    out: list[ScanSet] = []
    for p in paths:
        if progress:
            print(f"reading {p}", file=sys.stderr)
        out.extend(read_scans(p))
    return out


def split_halves(s: ScanSet) -> tuple[ScanSet, ScanSet]:
    """First and second half of a set's scans in time (the negative sets' train/test split)."""
    h = s.n_scans // 2
    return (s.subset(np.arange(h), s.name + "[:half]"),
            s.subset(np.arange(h, s.n_scans), s.name + "[half:]"))


@dataclass
class Rows:
    X: np.ndarray        # (m, N_FEATURES)
    y: np.ndarray        # (m,) 1 leg, 0 non-leg
    group: np.ndarray    # (m,) index of the set each row came from


def collect(sets: list[ScanSet], gates: LegParams = LEARNED_GATES, progress: bool = True) -> Rows:
    det = LegDetector(gates, all_features=True)
    X, y, g = [], [], []
    for k, s in enumerate(sets):
        if progress:
            print(f"  features of {s.name} ({s.n_scans} scans)", file=sys.stderr)
        a = s.angles_rad()
        labelled = s.legs is not None
        for i in range(s.n_scans):
            L = s.legs_in_scan(i)
            if labelled and len(L) == 0:
                continue
            seg = det.detect_detail(s.ranges_m[i], a, s.range_min_m, s.range_max_m).segments
            c = np.flatnonzero(gate(seg.features, gates))
            if c.size == 0:
                continue
            F = seg.features[c]
            if labelled:
                xy = seg.centre_xy[c]
                d = np.hypot(xy[:, None, 0] - L[None, :, 0], xy[:, None, 1] - L[None, :, 1]).min(1)
                lab = np.where(d < POS_RADIUS_M, 1, np.where(d > NEG_RADIUS_M, 0, -1))
                F, lab = F[lab >= 0], lab[lab >= 0]
            else:
                lab = np.zeros(len(F), int)
            X.append(F)
            y.append(lab)
            g.append(np.full(len(F), k))
    if not X:
        return Rows(np.zeros((0, N_FEATURES)), np.zeros(0, int), np.zeros(0, int))
    return Rows(np.vstack(X), np.concatenate(y), np.concatenate(g))


def simulated_set(n_scans: int = 300, seed: int = 0, name: str = "sim") -> ScanSet:
    """Labelled scans of the simulator (services/sim: the office, 5 people, 0.5 deg beams, 1 cm noise).

    Every scan puts the robot and the people at random places (people facing anywhere, random gait
    phase and stride), so walls, furniture legs and people legs are seen from many ranges and sides.
    A leg is labelled (its circle centre, laser frame) when >= 3 beams hit it; the rest of each scan
    gives the negatives. Randomness: numpy Generator from `seed`."""
    import math

    from services.sim.people import LEG_RADIUS_M
    from services.sim.robot_model import RobotState
    from services.sim.world import World, WorldConfig

    rng = np.random.default_rng(seed)
    world = World(WorldConfig(setup="setup2"), seed=seed)
    room = world.room
    lp = world.config.laser
    ang = lp.angles_rad()
    ranges = np.empty((n_scans, lp.n_beams))
    legs: list[tuple[float, float, float]] = []
    for i in range(n_scans):
        while True:
            x, y = rng.uniform(room.x_min_m + 0.3, room.x_max_m - 0.3), rng.uniform(room.y_min_m + 0.3, room.y_max_m - 0.3)
            if world.clearance(x, y) > 0.35:
                break
        world.robot = RobotState(x, y, rng.uniform(-math.pi, math.pi))
        for p in world.people:
            p.x_m = rng.uniform(room.x_min_m + 0.2, room.x_max_m - 0.2)
            p.y_m = rng.uniform(room.y_min_m + 0.2, room.y_max_m - 0.2)
            p.yaw_rad = rng.uniform(-math.pi, math.pi)
            p.move_dir_rad = p.yaw_rad
            p.speed_mps = rng.choice([0.0, rng.uniform(0.2, 1.2)])
            p.phase_rad = rng.uniform(-math.pi, math.pi)
            p.leg_half_sep_m = rng.uniform(0.06, 0.12)
            p.sway_m = (0.0, 0.0)
        r = world.scan_ranges().astype(np.float64)
        ranges[i] = r
        lx, ly, yaw = world.laser_pose()
        c, s_ = math.cos(yaw), math.sin(yaw)
        ok = np.isfinite(r)
        px, py = np.where(ok, r, 0.0) * np.cos(ang), np.where(ok, r, 0.0) * np.sin(ang)
        for cx, cy, _ in world.leg_circles():
            dx, dy = cx - lx, cy - ly
            lxm, lym = c * dx + s_ * dy, -s_ * dx + c * dy
            hits = int((ok & (np.hypot(px - lxm, py - lym) < LEG_RADIUS_M + 0.03)).sum())
            if hits >= 3:
                legs.append((i, lxm, lym))
    return ScanSet(name, f"sim(seed={seed})", ranges, np.arange(n_scans) / lp.rate_hz, lp.angle_min_rad,
                   lp.angle_increment_rad, lp.range_min_m, lp.range_max_m, "laser",
                   np.array(legs, dtype=np.float64).reshape(-1, 3), "sim")
