"""Segment feature rows with leg / non-leg labels from recorded scan sets (training and evaluation).

A gated segment of a labelled scan is a leg if its centroid lies within POS_RADIUS_M of a labelled
leg centre, a non-leg if it is farther than NEG_RADIUS_M from every label (the real background
around the labelled person), and ignored between. Scans of labelled sets without any label are
skipped (the person may be there unlabelled). Every gated segment of an unlabelled (negative) set
is a non-leg, except in sets marked `static_only` (demo_stationary: people walk past unlabelled),
where only segments whose beams stay at their per-beam median range are (static background).

Augmentation (`paste_people`): the labelled people's leg returns (polylines of their points) moved
to other ranges and bearings (rotation about the laser plus a shift along the line of sight, so the
side seen stays the same) and ray-cast into real background scans per beam, nearest return wins
(occlusion is real), optionally resampled to another scanner's beam geometry (the robot's 361 beams
at 0.5 deg). Randomness: a numpy Generator passed in.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from anchorbot.services.base.leg_detection import LEARNED_GATES, N_FEATURES, LegParams, segment_scan
from anchorbot.services.base.scan_file import ScanSet, read_scans

POS_RADIUS_M = 0.1
NEG_RADIUS_M = 0.5
STATIC_TOLERANCE_M = 0.05   # demo_stationary: a beam is background if within this of its median range
STATIC_FRACTION = 0.8       # ... and a segment is background if this many of its beams are
DATA_ROOT = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
DEMO_STATIONARY = DATA_ROOT / "laser" / "leg_tracker" / "demos" / "demo_stationary_simple_environment"
ROBOT_BEAMS = 361
ROBOT_INCREMENT_RAD = math.radians(0.5)
PASTE_EVAL_CLEARANCE_M = 0.4  # eval legs: held-out people pasted only into free space (paste_people)
RESAMPLED_GROUP = "resampled"  # group of the labelled sets resampled to the robot's 0.5 deg (train-legs, eval legs)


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


def static_only(s: ScanSet) -> ScanSet:
    """The same set marked: only its static background segments are negatives (people unlabelled)."""
    return ScanSet(s.name, s.path, s.ranges_m, s.stamps_s, s.angle_min_rad, s.angle_increment_rad,
                   s.range_min_m, s.range_max_m, s.frame_id, None, s.group or s.name.split("/")[0],
                   {**s.extra, "static_only": True})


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
    source: np.ndarray | None = None  # (m,) index of the set the pasted person came from (-1: none)
    scan: np.ndarray | None = None    # (m,) scan index within its set
    xy: np.ndarray | None = None      # (m, 2) segment centre, laser frame (pairs of legs within a scan)


def _valid(r: np.ndarray, s: ScanSet) -> np.ndarray:
    lo = max(s.range_min_m, 0.0)
    return np.isfinite(r) & (r > lo) & (r <= s.range_max_m)


def collect(sets: list[ScanSet], gates: LegParams = LEARNED_GATES, progress: bool = True) -> Rows:
    """Feature rows of every gated segment of every set, labelled as the module docstring says."""
    X, y, g, src, sc, cxy = [], [], [], [], [], []
    for k, s in enumerate(sets):
        if progress:
            print(f"  features of {s.name} ({s.n_scans} scans)", file=sys.stderr)
        a = s.angles_rad()
        ca, sa = np.cos(a), np.sin(a)
        labelled = s.legs is not None
        static = bool(s.extra.get("static_only"))
        median = None
        if static:
            R = np.where(_valid(s.ranges_m, s), s.ranges_m, np.nan)
            median = np.nanmedian(R, axis=0)
        source = int(s.extra.get("source_index", k if labelled else -1))
        by_scan = None
        if labelled and len(s.legs):
            order = np.argsort(s.legs[:, 0], kind="stable")
            idx = s.legs[order, 0].astype(int)
            cuts = np.searchsorted(idx, np.arange(s.n_scans + 1))
            by_scan = (s.legs[order, 1:3], cuts)
        for i in range(s.n_scans):
            if labelled:
                if by_scan is None:
                    continue
                L = by_scan[0][by_scan[1][i]:by_scan[1][i + 1]]
                if len(L) == 0:
                    continue
            seg = segment_scan(s.ranges_m[i], ca, sa, gates, s.range_min_m, s.range_max_m, extras=False)
            c = seg.gated
            if c.size == 0:
                continue
            F = seg.features[c]
            if labelled:
                xy = seg.centre_xy[c]
                d = np.hypot(xy[:, None, 0] - L[None, :, 0], xy[:, None, 1] - L[None, :, 1]).min(1)
                lab = np.where(d < POS_RADIUS_M, 1, np.where(d > NEG_RADIUS_M, 0, -1))
            elif static:
                r = s.ranges_m[i]
                near = np.abs(r - median) < STATIC_TOLERANCE_M
                ok = _valid(r, s)
                lab = np.full(len(c), -1)
                for q, j in enumerate(c):
                    b0, b1 = seg.first[j], seg.last[j] + 1
                    v = ok[b0:b1]
                    if near[b0:b1][v].mean() >= STATIC_FRACTION:
                        lab[q] = 0
            else:
                lab = np.zeros(len(F), int)
            keep = lab >= 0
            X.append(F[keep])
            y.append(lab[keep])
            g.append(np.full(int(keep.sum()), k))
            src.append(np.full(int(keep.sum()), source))
            sc.append(np.full(int(keep.sum()), i))
            cxy.append(seg.centre_xy[c][keep])
    if not X:
        z = np.zeros(0, int)
        return Rows(np.zeros((0, N_FEATURES)), z, z, z, z, np.zeros((0, 2)))
    return Rows(np.vstack(X), np.concatenate(y), np.concatenate(g), np.concatenate(src), np.concatenate(sc),
                np.vstack(cxy))


# ---------------------------------------------------------------- augmentation: people pasted into backgrounds

@dataclass(frozen=True)
class Person:
    """One labelled person of one scan: the polylines of its leg returns and the label centres (laser frame)."""

    legs: tuple[np.ndarray, ...]   # each (k, 2) points in beam order
    labels: np.ndarray             # (j, 2)
    source: int                    # index of the set it came from


def extract_people(s: ScanSet, source: int, gates: LegParams = LEARNED_GATES, every: int = 1) -> list[Person]:
    """The labelled legs of every `every`-th scan: the segment (as gates segment) nearest each label."""
    out = []
    a = s.angles_rad()
    ca, sa = np.cos(a), np.sin(a)
    for i in range(0, s.n_scans, every):
        L = s.legs_in_scan(i)
        if len(L) == 0:
            continue
        r = s.ranges_m[i]
        seg = segment_scan(r, ca, sa, gates, s.range_min_m, s.range_max_m, extras=False)
        if len(seg.first) == 0:
            continue
        d = np.hypot(seg.centre_xy[:, None, 0] - L[None, :, 0], seg.centre_xy[:, None, 1] - L[None, :, 1])
        legs = []
        ok = _valid(r, s)
        for j in np.unique(np.flatnonzero(d.min(axis=1) < POS_RADIUS_M)):
            b = np.arange(seg.first[j], seg.last[j] + 1)
            b = b[ok[b]]
            if len(b) >= 2:
                legs.append(np.column_stack([r[b] * ca[b], r[b] * sa[b]]))
        if legs:
            out.append(Person(tuple(legs), L.copy(), source))
    return out


def render_polyline(poly: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Ranges at which each beam (angles) first meets the polyline; inf where it misses."""
    out = np.full(len(angles), np.inf)
    p0, p1 = poly[:-1], poly[1:]
    ang = np.arctan2(poly[:, 1], poly[:, 0])
    lo, hi = ang.min(), ang.max()
    if hi - lo > math.pi:
        return out
    sel = np.flatnonzero((angles >= lo - 1e-9) & (angles <= hi + 1e-9))
    if sel.size == 0:
        return out
    dx, dy = np.cos(angles[sel])[:, None], np.sin(angles[sel])[:, None]
    ex, ey = (p1 - p0)[:, 0][None, :], (p1 - p0)[:, 1][None, :]
    # t * d = p0 + u * e  ->  solve for t, u
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p0[:, 0][None, :] * ey - p0[:, 1][None, :] * ex) / den
        u = (p0[:, 0][None, :] * dy - p0[:, 1][None, :] * dx) / den
    hit = (np.abs(den) > 1e-12) & (u >= 0) & (u <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    out[sel] = t.min(axis=1)
    return out


def resample(ranges: np.ndarray, src_angles: np.ndarray, dst_angles: np.ndarray) -> np.ndarray:
    """Nearest-beam resampling of scans (n x src) to other beam angles; no return outside the source span."""
    inc = src_angles[1] - src_angles[0]
    idx = np.rint((dst_angles - src_angles[0]) / inc).astype(int)
    inside = (idx >= 0) & (idx < len(src_angles))
    out = np.full((ranges.shape[0], len(dst_angles)), np.nan)
    out[:, inside] = ranges[:, idx[inside]]
    return out


def robot_geometry(s: ScanSet) -> ScanSet:
    """The set resampled to the robot's laser (361 beams over 180 deg at 0.5 deg, centred ahead); a
    labelled set keeps the labels inside that field of view (a coarser laser seeing the same people)."""
    dst = -0.5 * ROBOT_INCREMENT_RAD * (ROBOT_BEAMS - 1) + ROBOT_INCREMENT_RAD * np.arange(ROBOT_BEAMS)
    R = resample(s.ranges_m, s.angles_rad(), dst)
    legs = None
    if s.legs is not None:
        bearing = np.arctan2(s.legs[:, 2], s.legs[:, 1])
        legs = s.legs[(bearing > dst[0]) & (bearing < dst[-1])].copy()
    return ScanSet(s.name + "@0.5deg", s.path, R, s.stamps_s, float(dst[0]), ROBOT_INCREMENT_RAD,
                   s.range_min_m, s.range_max_m, s.frame_id, legs, s.group, dict(s.extra))


def paste_people(background: ScanSet, people: list[Person], n_scans: int, rng: np.random.Generator,
                 range_m: tuple[float, float] = (0.5, 9.0), max_people: int = 3, noise_m: float = 0.005,
                 name: str | None = None, leg_scale: tuple[float, float] = (1.0, 1.0),
                 clearance_m: float = 0.0, tries: int = 5) -> ScanSet:
    """`n_scans` scans: random background scans with 1..max_people random people pasted at random
    ranges (uniform in range_m) and bearings inside the field of view; labels are the moved label
    centres of the people whose legs still give >= 1 return (and a labelled background's own). extra: source_index of the people's set
    (one source per output set: pass people of one set), background's name. `leg_scale`: each pasted
    person's legs scaled about their own centres by a factor uniform in this range (thinner and
    thicker legs and trousers than the few recorded people wear; (1, 1) = as recorded).
    `clearance_m`: a person is placed only where no background return lies nearer than this to its
    centre (people stand in free space, not inside walls and furniture; up to `tries` draws, else
    the person is left out of that scan; 0 = anywhere, the shipped model's training data). Without
    it, legs pasted into cluttered rooms land on walls and tables: the shipped model finds 15 % of
    in-sample people pasted 2-4 m into negative_2, 34 % with 0.5 m clearance, 69 % into an empty
    scan (`eval legs` pastes its held-out people with PASTE_EVAL_CLEARANCE_M)."""
    a = background.angles_rad()
    amin, amax = a[0] + 0.05, a[-1] - 0.05
    R = np.empty((n_scans, background.n_beams))
    legs_out: list[tuple[float, float, float]] = []
    for i in range(n_scans):
        src_scan = int(rng.integers(background.n_scans))
        r = background.ranges_m[src_scan].copy()
        r = np.where(_valid(r, background), r, np.inf)
        fin = np.isfinite(r)
        bg_xy = np.column_stack([r[fin] * np.cos(a[fin]), r[fin] * np.sin(a[fin])])
        placed: list[np.ndarray] = []
        for lab in background.legs_in_scan(src_scan):   # a labelled background keeps its own people
            legs_out.append((i, float(lab[0]), float(lab[1])))
            placed.append(lab)
        for _ in range(int(rng.integers(1, max_people + 1))):
            p = people[int(rng.integers(len(people)))]
            c = p.labels.mean(axis=0)
            rc, bc = float(np.hypot(*c)), float(np.arctan2(c[1], c[0]))
            for _try in range(tries):
                r_new = float(rng.uniform(*range_m))
                b_new = float(rng.uniform(amin, amax))
                centre = np.array([r_new * math.cos(b_new), r_new * math.sin(b_new)])
                free = clearance_m <= 0.0 or not len(bg_xy) or \
                    float(np.min(np.hypot(bg_xy[:, 0] - centre[0], bg_xy[:, 1] - centre[1]))) >= clearance_m
                if free and all(np.hypot(*(centre - q)) > 0.8 for q in placed):
                    break
            else:
                continue
            placed.append(centre)
            rot = b_new - bc
            cr, sr = math.cos(rot), math.sin(rot)
            shift = (r_new - rc) * np.array([math.cos(b_new), math.sin(b_new)])

            def move(xy: np.ndarray) -> np.ndarray:
                return xy @ np.array([[cr, sr], [-sr, cr]]) + shift

            k = float(rng.uniform(*leg_scale)) if leg_scale != (1.0, 1.0) else 1.0
            for leg in p.legs:
                if k != 1.0:
                    m = leg.mean(axis=0)
                    leg = m + k * (leg - m)
                hit = render_polyline(move(leg), a)
                hit = hit + rng.normal(0.0, noise_m, hit.shape)
                r = np.minimum(r, hit)
            for lab in move(p.labels):
                legs_out.append((i, float(lab[0]), float(lab[1])))
        R[i] = np.where(np.isfinite(r), r, np.nan)
    legs = np.array(legs_out, dtype=np.float64).reshape(-1, 3)
    # a label whose leg got no return near it (occluded by the background or another person) is dropped
    keep = np.ones(len(legs), bool)
    for q, (i, x, y) in enumerate(legs):
        r = R[int(i)]
        ok = np.isfinite(r)
        d = np.hypot(r[ok] * np.cos(a[ok]) - x, r[ok] * np.sin(a[ok]) - y)
        keep[q] = d.size > 0 and d.min() < 0.15
    src = people[0].source if people else -1
    return ScanSet(name or f"{background.name}+people", background.path, R, np.arange(n_scans, dtype=float),
                   background.angle_min_rad, background.angle_increment_rad, background.range_min_m,
                   background.range_max_m, background.frame_id, legs[keep], background.group,
                   {"source_index": src, "background": background.name})


def simulated_set(n_scans: int = 300, seed: int = 0, name: str = "sim") -> ScanSet:
    """Labelled scans of the simulator (services/sim: the office, 5 people, 0.5 deg beams, 1 cm noise).

    Every scan puts the robot and the people at random places (people facing anywhere, random gait
    phase and stride), so walls, furniture legs and people legs are seen from many ranges and sides.
    A leg is labelled (its circle centre, laser frame) when >= 3 beams hit it; the rest of each scan
    gives the negatives. Randomness: numpy Generator from `seed`."""
    from anchorbot.services.sim.people import LEG_RADIUS_M
    from anchorbot.services.sim.robot_model import RobotState
    from anchorbot.services.sim.world import World, WorldConfig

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


def earlier_scan(stamps_s: np.ndarray, lag_s: float, tolerance: float = 0.5) -> np.ndarray:
    """Per scan the index of the earlier scan aged nearest `lag_s`, inside lag_s * (1 +- tolerance),
    -1 where there is none (as services/base/leg_motion.ScanMotion picks it on the robot)."""
    t = np.asarray(stamps_s, np.float64)
    out = np.full(len(t), -1, np.intp)
    for i in range(len(t)):
        age = t[i] - t[:i]
        if not len(age):
            continue
        e = np.abs(age - lag_s)
        j = int(np.argmin(e))
        if e[j] < lag_s * tolerance:
            out[i] = j
    return out


def sequence_kind(s: ScanSet) -> bool | None:
    """How the motion columns see a set: True a standing laser's sequence (the labelled sets and the
    stationary demo, also resampled), False a moving laser's (negative_2, the Intel log: poses by scan
    matching), None no sequence (pasted and simulated scans: every scan drawn on its own)."""
    if s.group in ("sim", "pasted") or "source_index" in s.extra:
        return None
    return s.legs is not None or bool(s.extra.get("static_only"))


_MATCHED: dict[tuple, np.ndarray] = {}   # laser_poses of moving sets, by set name and scans (ICP is slow)


def laser_poses(s: ScanSet, standing: bool, progress: bool = True) -> np.ndarray:
    """(n_scans, 3) laser poses of a sequence: fixed for a standing laser, else by scan matching."""
    if standing:
        return np.zeros((s.n_scans, 3))
    from anchorbot.tools.eval.scan_matcher import laser_odometry
    key = (s.name, s.ranges_m.shape, s.ranges_m.tobytes()[:4096], s.ranges_m.tobytes()[-4096:])
    if key not in _MATCHED:
        if progress:
            print(f"  scan matching {s.name} for the motion features", file=sys.stderr)
        _MATCHED[key], _ = laser_odometry(s.ranges_m, s.angles_rad(), s.range_min_m, s.range_max_m)
    return _MATCHED[key]


def with_motion(rows: Rows, sets: list[ScanSet], standing: list[bool | None], lag_s: float, progress: bool = True,
                kind: str = "nearest", gates: LegParams = LEARNED_GATES) -> Rows:
    """The rows with two motion columns appended (issue 10): each row's segment against the scan aged
    nearest `lag_s` seconds in its set (earlier_scan; NO_MOTION without one: the Intel log's 3 s gaps), the laser's motion in between taken as none for a standing laser
    (`standing[i]`: the labelled sets, the stationary demo) and from scan matching for the others
    (tools/eval/scan_matcher.py: negative_2 drives). kind "nearest": services/base/leg_motion's
    motion_features (distance to the nearest earlier return); "free": its free_space_features (share
    of the segment's points in space the earlier scan saw through). Sets that are no sequence (pasted,
    simulated: `standing[i]` None) get NO_MOTION."""
    from anchorbot.services.base import leg_motion
    from anchorbot.services.base.leg_motion import NO_MOTION, free_space_features, motion_features, relative_pose

    if kind not in ("nearest", "free"):
        raise ValueError(f"unknown motion kind {kind!r} (nearest, free)")
    extra = np.full((len(rows.y), 2), NO_MOTION)
    for g, (s, stand) in enumerate(zip(sets, standing)):
        sel = np.flatnonzero(rows.group == g)
        if stand is None or not len(sel) or rows.scan is None or rows.xy is None:
            continue
        a = s.angles_rad()
        ca, sa = np.cos(a), np.sin(a)
        poses = laser_poses(s, stand, progress)
        scans = rows.scan[sel]
        before = earlier_scan(s.stamps_s, lag_s)
        for i in np.unique(scans):
            e = int(before[i])
            if e < 0:
                continue
            r = s.ranges_m[e]
            ok = _valid(r, s)
            k = sel[scans == i]
            pose = relative_pose(tuple(poses[e]), tuple(poses[i]))
            if kind == "nearest":
                extra[k] = motion_features(rows.xy[k], np.column_stack([r[ok] * ca[ok], r[ok] * sa[ok]]), pose)
                continue
            ri = s.ranges_m[i]
            seg = segment_scan(ri, ca, sa, gates, s.range_min_m, s.range_max_m, extras=False)
            d = np.hypot(rows.xy[k, None, 0] - seg.centre_xy[None, :, 0], rows.xy[k, None, 1] - seg.centre_xy[None, :, 1])
            j = d.argmin(axis=1)
            oki = _valid(ri, s)
            beams = [np.arange(seg.first[q], seg.last[q] + 1) for q in j]
            beams = [b[oki[b]] for b in beams]
            pts_b = np.concatenate(beams) if beams else np.zeros(0, np.intp)
            seg_of = np.concatenate([np.full(len(b), n) for n, b in enumerate(beams)]) if beams else pts_b
            pts = np.column_stack([ri[pts_b] * ca[pts_b], ri[pts_b] * sa[pts_b]])
            earlier = np.where(ok, r, np.inf)
            extra[k] = free_space_features(pts, seg_of, len(k), earlier, s.angle_min_rad, s.angle_increment_rad,
                                           pose, centres_xy=rows.xy[k], margin_m=leg_motion.FREE_MARGIN_M,
                                           window_rad=leg_motion.FREE_WINDOW_RAD)
    return Rows(np.hstack([rows.X, extra]), rows.y, rows.group, rows.source, rows.scan, rows.xy)
