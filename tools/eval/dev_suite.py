"""`anchorbot dev-suite --out DIR`: labelled multi-person laser sequences built from real recordings.

The shared real data holds one walking person per labelled recording (Leigh et al.'s positive sets)
and leg-free backgrounds. This tool composites people's real leg returns into real backgrounds with
tools/eval/scan_composite.py (per beam, nearest return wins, so occlusion is real) and writes each
sequence in the `anchorbot eval track` folder format (scans.csv, meta.json, gt_people.csv
[, odom.csv]). Output is deterministic per seed; meta.json records the source files, the seed, the
placements and the generator hash. `anchorbot eval track --suite dev` generates the suite into
build/dev-suite/ (gitignored, never copied into the repo) when it is missing or stale and runs it.

People: a person track is a clean stretch of one positive set (1-2 labelled legs per scan, legs at
most 0.8 m apart, the person centre moving < 0.4 m between scans, >= 20 scans). Per scan its points
are the returns within 0.25 m of the labelled legs minus the recording's static background (returns
within 4 cm of that beam's median range over the set). A track is placed by a rigid 2D transform of
its labels (rotation about its centroid, a shift), played from a start time, and optionally stands
still for 3-8 s. Each scan's points are moved with
scan_composite.place (same side towards the sensor) to the transformed label and inserted.
A standing person: where the track has a stretch of >= 6 scans moving < 3 cm per scan (positive_1,
3, 4, 7 have such), the person stands there going back and forth over those real frames (real
jitter); elsewhere one scan's points are held.
The walking direction relative to the line of sight is that of the recording (legs are not
re-rendered), a documented limitation.

Labels: person label = mean of the person's labelled legs in the source scan (one labelled leg:
that leg), transformed like the track, laser frame of the output scan. A label is kept only if the
person has >= 3 returns in the composited scan (beams where the final range is the person's own
cast range): fully occluded people and people behind walls are not labelled, as a human labeller
labels what is visible.

Sequences (N = --scans per sequence):
  static-negative2-<k>  one of negative_2's three lasers (768 beams over 270 deg), 2-4 people at
                        0.5-8 m placed in the laser frame as seen from a standing robot (the first
                        mostly in Leigh's scored sector, -80..12 deg), paths crossing (later people
                        are placed through an earlier person's path), some standing still. NOTE: the robot that recorded negative_2 was not standing:
                        in ~400 of its 435 scans the median range change to the previous scan is
                        > 5 cm (it drives/turns), and there is no odometry. So the scenery sweeps
                        through the laser frame while the people walk as from a standing robot; no
                        odom.csv (the evaluation frame is the laser frame, labels and anchors alike).
  moving-negative2-<k>  the same backgrounds with the laser's own motion estimated by scan matching
                        (tools/eval/scan_matcher.py, ICP scan to scan: median residual 1-2 cm), 3-5 people
                        placed in that world frame near the laser's path as on the Intel log; odom.csv
                        carries the scan-matched laser poses (a real robot's odometry would be worse).
  moving-intel-<k>      the Intel CARMEN log with its corrected poses (robot driving): the log has a
                        scan every ~3 s, so the background at 7.5 Hz is re-rendered at poses
                        interpolated between scans by casting the robot laser's beams (361 over
                        180 deg, 0.5 deg) against the polylines of the 3 recorded scans nearest in
                        time, moved into the laser frame at that pose. People are placed in the world
                        frame near the robot's path, 3-5 of them, walking along the robot's heading
                        (towards or away) or now and then across it (in free space: placements that
                        put a person behind walls most of the time are rejected); odom.csv carries
                        the poses.
  stationary-demo-<k>   demo_stationary_simple_environment (512 beams over 180 deg, 10 Hz). It has
                        real unlabelled people walking past and eval track has no "don't care", so
                        the window of N scans with the fewest foreground returns is used and every
                        remaining foreground return (>= 0.12 m nearer than that beam's 90th-percentile
                        range; or a missing return on a beam that usually has one) is replaced by the
                        same beam's range in the nearest scan where that beam saw background.
                        Walkers within 0.12 m of the background can survive.
  following-<k>         one target (meta.json "target": "T") walking ahead of the robot along the
                        Intel robot's own future path (1.0-1.5 m ahead in path length), legs from
                        looped positive tracks, plus 1-2 people passing near the target; moving
                        background as moving-intel; the laser is mounted off the base's origin
                        (meta.json "laser_pose"), odom.csv is the base pose.
  following-crowd-<k>   the same with 2-3 people near the target and one more walking across
                        between the robot and the target (it hides the target for a moment).
  moving-<bg>-<scenario>-<k>  moving-robot scenes (--scene-scans, default 200 scans each; SCENES lists
                        them): the Intel log re-rendered as moving-intel-*, or a negative_2 laser with
                        scan-matched poses (three lasers x three stretches), 1-4 people scripted
                        around the robot's path in the world frame. Scenarios: cross (two walkers
                        cross each other's path ahead of the robot, 2.5-6 m, within +-0.5 s; maybe a
                        third walking towards the robot and one standing), pass (two walkers along
                        the robot's heading in opposite directions passing 0.5-0.9 m apart, 3-6 m
                        ahead), stand (1-3 people standing still for the whole sequence, alternately
                        sideways - legs along the line of sight to the robot's mid-sequence
                        position, so one hides the other - and facing, plus maybe a walker), far
                        (2-4 people at 5.5-8 m ahead, walking along or across, maybe one standing),
                        turn (the window of its part of the log where the robot turns most; a
                        person standing near the path and walkers in any direction). A standing
                        person with a leg axis has each leg placed on its own (same side towards
                        the sensor) at the recorded legs' spacing; the label stays the centre of
                        the legs. Each placement is the best of 40 draws (in view <= 8 m, in free
                        space, >= 0.45 m from other people and 0.7 m from the laser), kept when
                        at least half of it is; a scene is drawn again (up to 6 times) when a
                        role is left out. A scene person farther than 8 m from the laser, or
                        with the centre within 0.3 m of a background return (in a wall or
                        table), is left out of that scan (neither drawn nor labelled); the other
                        families keep the older free-space check only. Lateral offsets lean to the
                        robot's right, where Leigh's moving convention scores (-80..+12 deg). meta.json says the scenario, each person's role, the
                        robot's path length and turn, and how far the labels lie from the
                        centroid of the person's visible returns (median about 2 cm, p95 about
                        15 cm: one leg hidden).
  sim-setup<1|2>        two simulator sequences (tools/ops/export_sequence.py), the robot following P1.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from anchorbot.common.angle import wrap_angle
from anchorbot.tools.eval import scan_composite as sc
from anchorbot.tools.progress_line import ProgressLine

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / ".." / "shared" / "data"
DEFAULT_OUT = REPO / "build" / "dev-suite"
MANIFEST = "suite.json"
GENERATOR_VERSION = 1
POSITIVE_SETS = (1, 2, 3, 4, 6, 7)
GT_HEADER = "scan_idx,bag_time,person_id,x,y"
ODOM_HEADER = "stamp,x,y,yaw"
MIN_RETURNS = 3
SECTOR_RAD = (math.radians(-80.0), math.radians(12.0))  # Leigh's moving-robot scoring sector
DEMO_FOREGROUND_M = 0.12  # a demo return this much nearer than its beam's usual range is a walker
INTEL_PERIOD_S = 0.1333  # output rate of the moving sequences (the positive sets' 7.5 Hz)
INTEL_ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 361)
INTEL_RANGE_MAX_M = 30.0


class SuiteConfig(BaseModel):
    """What the suite is generated from; its hash names a generated folder's contents."""

    model_config = ConfigDict(frozen=True)
    seed: int = 0
    scans_per_sequence: int = Field(300, ge=10, le=5000)
    static_negative2: int = Field(2, ge=0, le=9)
    moving_negative2: int = Field(2, ge=0, le=9)
    moving_intel: int = Field(2, ge=0, le=9)
    stationary_demo: int = Field(2, ge=0, le=9)
    following: int = Field(2, ge=0, le=9)
    following_crowd: int = Field(2, ge=0, le=9)  # following-crowd-<k>: more people, one crossing
    moving_scenes: int = Field(20, ge=0, le=20)  # the first N of SCENES (moving robot, scripted people)
    scene_scans: int = Field(200, ge=10, le=5000)  # scans per scene
    sim_duration_s: float = Field(40.0, ge=0.0)  # 0 = no simulator sequences


DEFAULT_CONFIG = SuiteConfig()


class DevSuiteError(ValueError):
    """The real data is missing or unreadable (one line, for the CLI)."""


def config_hash(cfg: SuiteConfig) -> str:
    src = b"".join((REPO / "tools" / "eval" / f).read_bytes()
                   for f in ("dev_suite.py", "scan_composite.py", "scan_matcher.py"))
    blob = json.dumps({"config": cfg.model_dump(), "version": GENERATOR_VERSION}, sort_keys=True).encode()
    return hashlib.sha256(blob + hashlib.sha256(src).digest()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------- sources
@dataclass
class Track:
    """One person's clean stretch of a positive set: per scan the label and the person's points."""

    source: str
    first_scan: int
    labels: np.ndarray  # (m, 2) source laser frame
    points: list  # m arrays (k, 2), source laser frame
    period_s: float
    legs: list | None = None  # m arrays (1-2, 2): the labelled legs, source laser frame, nearer leg first

    def __len__(self) -> int:
        return len(self.labels)

    def still_stretches(self, step_m: float = 0.03, min_scans: int = 6) -> list[tuple[int, int]]:
        """(first, last) frames of runs where the person moves < step_m per scan: really standing."""
        slow = np.hypot(*np.diff(self.labels, axis=0).T) < step_m
        out, a = [], None
        for k, v in enumerate(np.append(slow, False)):
            if v and a is None:
                a = k
            elif not v and a is not None:
                if k - a >= min_scans:
                    out.append((a, k))
                a = None
        return out


def _rel(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(DATA.resolve()))
    except ValueError:
        return str(p)


def load_tracks(data: Path = DATA, min_len: int = 20) -> list[Track]:
    from anchorbot.services.base.scan_file import ScanFileError, read_scan_folder

    tracks = []
    for k in POSITIVE_SETS:
        folder = data / "laser" / "leg_tracker" / "training" / f"positive_{k}_extracted"
        try:
            s = read_scan_folder(folder)[0]
        except ScanFileError as exc:
            raise DevSuiteError(str(exc)) from None
        ang = s.angles_rad()
        r = np.where(sc.valid_returns(s.ranges_m, s.range_min_m, s.range_max_m), s.ranges_m, np.inf)
        with np.errstate(invalid="ignore"):
            bg = np.median(r, axis=0)
        period = float(np.median(np.diff(s.stamps_s)))
        run: list[tuple[int, np.ndarray, np.ndarray]] = []

        def flush():
            if len(run) >= min_len:
                tracks.append(Track(f"{_rel(folder)}", run[0][0], np.array([q[1] for q in run]),
                                    [q[2] for q in run], period, [q[3] for q in run]))
            run.clear()

        for i in range(s.n_scans):
            legs = s.legs_in_scan(i)
            ok = 1 <= len(legs) <= 2 and (len(legs) == 1 or np.hypot(*(legs[0] - legs[1])) <= 0.8)
            c = legs.mean(axis=0) if len(legs) else None
            if ok and run and np.hypot(*(c - run[-1][1])) >= 0.4:
                flush()
            if not ok:
                flush()
                continue
            pts = sc.person_points(s.ranges_m[i], ang, legs, 0.25)
            if len(pts):
                rr = np.hypot(pts[:, 0], pts[:, 1])
                beam = np.clip(np.round((np.arctan2(pts[:, 1], pts[:, 0]) - s.angle_min_rad)
                                        / s.angle_increment_rad).astype(int), 0, s.n_beams - 1)
                fg = ~(np.abs(rr - bg[beam]) < 0.04)
                if fg.sum() >= max(3, len(pts) // 2):
                    pts = pts[fg]
            run.append((i, c, pts, legs[np.argsort(np.hypot(legs[:, 0], legs[:, 1]), kind="stable")]))
        flush()
    if not tracks:
        raise DevSuiteError(f"{data}: no usable person tracks in the positive sets")
    return tracks


@dataclass
class Background:
    name: str
    source: str
    ranges: np.ndarray  # (n, beams)
    stamps: np.ndarray
    angles: np.ndarray
    range_min_m: float
    range_max_m: float
    laser_poses: np.ndarray | None = None  # (n, 3) world frame; None = standing robot
    xy_cache: np.ndarray | None = None  # (n, beams, 2) the returns as points (NaN: none), see _near_surface

    def points(self) -> np.ndarray:
        if self.xy_cache is None:
            ok = sc.valid_returns(self.ranges, self.range_min_m, self.range_max_m)
            r = np.where(ok, self.ranges, np.nan)
            self.xy_cache = np.stack([r * np.cos(self.angles), r * np.sin(self.angles)], axis=2)
        return self.xy_cache


def negative2_background(data: Path, which: int, start: int, n: int) -> Background:
    from anchorbot.services.base.scan_file import ScanFileError, read_scan_folder

    folder = data / "laser" / "leg_tracker" / "training" / "negative_2"
    try:
        sets = read_scan_folder(folder)
    except ScanFileError as exc:
        raise DevSuiteError(str(exc)) from None
    s = sets[which % len(sets)]
    start = int(np.clip(start, 0, max(s.n_scans - n, 0)))
    rows = np.arange(start, min(start + n, s.n_scans))
    return Background(s.name, f"{_rel(Path(s.path))} scans {rows[0]}-{rows[-1]}", s.ranges_m[rows].copy(),
                      s.stamps_s[rows] - s.stamps_s[rows[0]], s.angles_rad(), s.range_min_m, s.range_max_m)


def demo_background(data: Path, n: int, rank: int = 0) -> Background:
    """The quietest window of the stationary demo with its remaining walkers removed (module doc)."""
    from anchorbot.services.base.scan_file import ScanFileError, read_scan_folder

    folder = data / "laser" / "leg_tracker" / "demos" / "demo_stationary_simple_environment"
    try:
        s = read_scan_folder(folder)[0]
    except ScanFileError as exc:
        raise DevSuiteError(str(exc)) from None
    r = np.where(sc.valid_returns(s.ranges_m, s.range_min_m, s.range_max_m), s.ranges_m, np.inf)
    fin = np.isfinite(r)
    ref = np.array([np.percentile(r[fin[:, b], b], 90) if fin[:, b].mean() > 0.5 else np.inf
                    for b in range(r.shape[1])])
    with np.errstate(invalid="ignore"):
        fg = r < ref - DEMO_FOREGROUND_M
    # background = what the beam usually sees (a return near ref, or no return where ref is none)
    bgmask = ~fg & (np.isfinite(r) == np.isfinite(ref)[None, :])
    n = min(n, s.n_scans)
    per = fg.sum(axis=1)
    window = np.convolve(per, np.ones(n), "valid")
    order = np.argsort(window, kind="stable")
    starts: list[int] = []
    for st in order:  # the rank-th quietest, windows not overlapping by more than half
        if all(abs(int(st) - o) >= n // 2 for o in starts):
            starts.append(int(st))
        if len(starts) > rank:
            break
    start = starts[min(rank, len(starts) - 1)]
    rows = np.arange(start, start + n)
    out = r[rows].copy()
    f = ~bgmask[rows]
    for b in np.flatnonzero(f.any(axis=0)):
        good = np.flatnonzero(bgmask[:, b])
        for i in np.flatnonzero(f[:, b]):
            if len(good):
                j = good[np.argmin(np.abs(good - rows[i]))]
                out[i, b] = r[j, b]
            else:
                out[i, b] = ref[b]
    return Background("demo_stationary", f"{_rel(folder / 'scan.csv')} scans {rows[0]}-{rows[-1]} "
                      f"({int(per[rows].sum())} foreground returns removed)", out,
                      s.stamps_s[rows] - s.stamps_s[rows[0]], s.angles_rad(), s.range_min_m, s.range_max_m)


@dataclass
class IntelLog:
    ranges: np.ndarray
    stamps: np.ndarray
    poses: np.ndarray  # corrected laser poses (x, y, yaw unwrapped)
    angles: np.ndarray
    range_max_m: float
    path: Path


def read_intel(data: Path) -> IntelLog:
    from anchorbot.services.base.scan_file import ScanFileError, read_carmen_log

    path = data / "laser" / "carmen" / "intel-corrected.log"
    try:
        s = read_carmen_log(path)
    except ScanFileError as exc:
        raise DevSuiteError(str(exc)) from None
    poses = []
    with open(path, encoding="ascii", errors="replace") as fh:
        for line in fh:
            if line.startswith("FLASER"):
                p = line.split()
                n = int(p[1])
                poses.append([float(v) for v in p[2 + n:5 + n]])
    poses = np.array(poses)
    poses[:, 2] = np.unwrap(poses[:, 2])
    return IntelLog(s.ranges_m, s.stamps_s, poses, s.angles_rad(), s.range_max_m, path)


def intel_windows(log: IntelLog, duration_s: float) -> list[int]:
    """Start indices of windows where the robot drives (>= 0.1 m/s) with no gap > 6 s between scans."""
    out = []
    t = log.stamps
    for i in range(len(t)):
        j = np.searchsorted(t, t[i] + duration_s)
        if j >= len(t):
            break
        seg = slice(i, j + 1)
        gaps = np.diff(t[seg])
        dist = np.hypot(*np.diff(log.poses[seg, :2], axis=0).T).sum()
        if gaps.max() <= 6.0 and dist / duration_s >= 0.1:
            out.append(i)
    return out


def intel_background(log: IntelLog, start: int, n: int, period_s: float = INTEL_PERIOD_S,
                     neighbours: int = 3) -> Background:
    """The Intel log re-rendered at 7.5 Hz along its corrected poses (module doc)."""
    t0 = log.stamps[start]
    stamps = t0 + period_s * np.arange(n)
    poses = np.column_stack([np.interp(stamps, log.stamps, log.poses[:, k]) for k in range(3)])
    ranges = np.empty((n, len(INTEL_ANGLES)))
    gap_per_m = 3 * (log.angles[1] - log.angles[0])
    for i in range(n):
        near = np.argsort(np.abs(log.stamps - stamps[i]))[:neighbours]
        best = np.full(len(INTEL_ANGLES), np.inf)
        for j in near:
            seen = sc.transform_scan(log.ranges[j], log.angles, tuple(log.poses[j]), tuple(poses[i]), 0.0,
                                     min(log.range_max_m, 80.0), INTEL_ANGLES, 0.2, gap_per_m)
            best = np.minimum(best, np.where(seen < INTEL_RANGE_MAX_M, seen, np.inf))
        ranges[i] = best
    last = int(np.searchsorted(log.stamps, stamps[-1]))
    return Background("intel", f"{_rel(log.path)} scans {start}-{min(last, len(log.stamps) - 1)} "
                      f"re-rendered at {1 / period_s:.1f} Hz", ranges, stamps - t0, INTEL_ANGLES, 0.0,
                      INTEL_RANGE_MAX_M, poses)


# ---------------------------------------------------------------------------------------- people
@dataclass
class Person:
    pid: str
    track: Track
    frames: np.ndarray  # per output scan: track frame index, -1 = absent
    world: np.ndarray  # per output scan: label in the placement frame (laser of a standing robot or world)
    note: dict
    leg_axis: float | None = None  # standing people: the leg pair's direction in the placement frame


def _timeline(track: Track, n: int, period_s: float, start: int, freeze_at: int | None, freeze_scans: int,
              loop: bool = False) -> np.ndarray:
    fr = -np.ones(n, dtype=np.int64)
    m = len(track)
    step = period_s / track.period_s
    held = 0
    pos = 0.0
    # standing: inside a stretch where the recorded person really stood, go back and forth over it
    # (real jitter of legs and label); elsewhere hold the one frame
    still = next(((a, b) for a, b in track.still_stretches() if a <= (freeze_at or 0) <= b), None)
    for i in range(start, n):
        j = int(round(pos))
        if loop:
            j %= m
        if j >= m:
            break
        if freeze_at is not None and j == freeze_at and held < freeze_scans:
            if still is not None:
                a, b = still
                k = (j - a + held) % (2 * (b - a))
                fr[i] = a + (k if k <= b - a else 2 * (b - a) - k)
            else:
                fr[i] = j
            held += 1
            continue
        fr[i] = j
        pos += step
    return fr


def _rigid(track: Track, rng: np.random.Generator, centre: np.ndarray, heading: float | None = None) -> np.ndarray:
    """The track's labels rotated about their centroid and moved to centre: at random, or (heading
    given) with the walking direction along the heading, either way, or now and then across it."""
    phi = rng.uniform(-math.pi, math.pi)
    if heading is not None:
        q = track.labels - track.labels.mean(axis=0)
        w, v = np.linalg.eigh(q.T @ q)
        axis = math.atan2(v[1, -1], v[0, -1])
        turn = float(rng.choice([0.0, math.pi, math.pi / 2, -math.pi / 2], p=[0.35, 0.35, 0.15, 0.15]))
        phi = heading - axis + turn + rng.normal(0.0, 0.15)
    c, s = math.cos(phi), math.sin(phi)
    q = track.labels - track.labels.mean(axis=0)
    return np.column_stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]]) + centre


def place_people(rng: np.random.Generator, tracks: list[Track], n_people: int, bg: Background, period_s: float,
                 ids: list[str], around=None, tries: int = 60, heading=None) -> list[Person]:
    """Placements of n_people different tracks: in range 0.5-8 m, in view, in free space, crossing."""
    n = len(bg.ranges)
    fov_lo, fov_hi = bg.angles[0] + 0.1, bg.angles[-1] - 0.1
    people: list[Person] = []
    for pid in ids[:n_people]:
        best, best_score = None, -1.0
        used = {p.track.source for p in people}
        fresh = [t for t in tracks if t.source not in used] or tracks  # different recordings first
        for _ in range(tries):
            w = np.array([len(t) for t in fresh], dtype=np.float64)
            tr = fresh[int(rng.choice(len(fresh), p=w / w.sum()))]  # longer stretches more often
            span = min(len(tr) * tr.period_s / period_s, n)
            start = int(rng.integers(0, max(int(n - span), 1)))
            freeze = rng.random() < 0.5
            stills = tr.still_stretches()
            if freeze and stills and rng.random() < 0.7:  # where the recorded person stood, if anywhere
                a, b = stills[int(rng.integers(len(stills)))]
                fz_at = int(rng.integers(a, b + 1))
            else:
                fz_at = int(rng.integers(0, len(tr))) if freeze else None
            fz_n = int(rng.uniform(3.0, 8.0) / period_s) if freeze else 0
            frames = _timeline(tr, n, period_s, start, fz_at, fz_n)
            act = np.flatnonzero(frames >= 0)
            if len(act) < 10:
                continue
            mid = act[len(act) // 2]
            if around is not None:
                centre = around(rng, mid)
            elif people and rng.random() < 0.8:
                other = people[int(rng.integers(len(people)))]
                oa = np.flatnonzero(other.frames >= 0)
                centre = other.world[oa[int(rng.integers(len(oa)))]] + rng.normal(0, 0.6, 2)
            else:
                # mostly in Leigh's scored sector (-80..12 deg), else anywhere in view
                lo, hi = (max(fov_lo + 0.3, SECTOR_RAD[0]), min(fov_hi - 0.3, SECTOR_RAD[1])) \
                    if rng.random() < 0.7 else (fov_lo + 0.3, fov_hi - 0.3)
                rr, bb = rng.uniform(1.5, 5.0), rng.uniform(lo, hi)
                centre = np.array([rr * math.cos(bb), rr * math.sin(bb)])
            placed = _rigid(tr, rng, centre, None if heading is None else heading(mid))
            world = np.full((n, 2), np.nan)
            world[act] = placed[frames[act]]
            local = _local(world[act], bg, act)
            rng_ = np.hypot(local[:, 0], local[:, 1])
            if rng_.min() < 0.5:
                continue
            bear = np.arctan2(local[:, 1], local[:, 0])
            inview = (bear > fov_lo) & (bear < fov_hi) & (rng_ <= 8.0)
            beam = np.clip(np.round((bear - bg.angles[0]) / (bg.angles[1] - bg.angles[0])).astype(int), 0,
                           len(bg.angles) - 1)
            with np.errstate(invalid="ignore"):
                free = bg.ranges[act, beam] > rng_ + 0.15
            free |= ~sc.valid_returns(bg.ranges[act, beam], bg.range_min_m, bg.range_max_m)
            if bg.laser_poses is None and not inview.all():
                continue
            score = float(np.mean(inview & free))
            if score > best_score:
                best, best_score = (tr, frames, world, start, fz_at, fz_n, centre), score
            if score >= 0.95:
                break
        if best is None or best_score < 0.3:
            continue
        tr, frames, world, start, fz_at, fz_n, centre = best
        people.append(Person(pid, tr, frames, world,
                             {"person_id": pid, "source": tr.source, "source_scans": [tr.first_scan,
                                                                                      tr.first_scan + len(tr) - 1],
                              "start_scan": int(start), "frozen_at_track_frame": fz_at,
                              "frozen_scans": int(fz_n), "free_view_fraction": round(best_score, 3)}))
    return people


def _local(world_xy: np.ndarray, bg: Background, rows: np.ndarray) -> np.ndarray:
    if bg.laser_poses is None:
        return world_xy
    out = np.empty_like(world_xy)
    for k, (i, w) in enumerate(zip(rows, world_xy)):
        out[k] = sc.to_local(w[None], tuple(bg.laser_poses[i]))[0]
    return out


def _person_scan(p: Person, i: int, bg: Background) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Person p's points in scan i (laser frame), their contour links and the label there. With a
    leg axis (a standing person turned, e.g. sideways) each leg is placed on its own (same side
    towards the sensor) at the real legs' spacing along that axis; else the person is moved whole."""
    j = p.frames[i]
    to = _local(p.world[i][None], bg, np.array([i]))[0]
    legs = p.track.legs[j] if p.track.legs is not None else None
    if p.leg_axis is None or legs is None or len(legs) != 2:
        pts = sc.place(p.track.points[j], p.track.labels[j], to)
        return pts, sc.contour_links(pts, 0.1), to
    src = p.track.points[j]
    c = p.track.labels[j]
    half = float(np.hypot(*(legs[0] - c)))
    u = np.array([math.cos(p.leg_axis), math.sin(p.leg_axis)])
    near = np.argmin(((src[:, None, :] - legs[None, :, :]) ** 2).sum(axis=2), axis=1) if len(src) else np.zeros(0, int)
    parts, links = [], []
    for k, sign in ((0, 1.0), (1, -1.0)):  # the nearer recorded leg towards +axis
        to_k = _local((p.world[i] + sign * half * u)[None], bg, np.array([i]))[0]
        q = sc.place(src[near == k], legs[k], to_k)
        if len(q):
            if parts:
                links.append(np.zeros(1, dtype=bool))
            parts.append(q)
            links.append(sc.contour_links(q, 0.1))
    if not parts:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool), to
    return np.vstack(parts), np.concatenate(links), to


def composite(bg: Background, people: list[Person]) -> tuple[np.ndarray, list[tuple[int, str, float, float]], dict]:
    """Every scan: people inserted (nearest wins); labels of people with >= MIN_RETURNS own returns.
    The stats say how far each kept label lies from the centroid of the person's visible returns."""
    n = len(bg.ranges)
    out = np.empty_like(bg.ranges)
    labels = []
    dropped = 0
    off = []
    for i in range(n):
        scan = np.where(sc.valid_returns(bg.ranges[i], bg.range_min_m, bg.range_max_m), bg.ranges[i], np.inf)
        own = {}
        for p in people:
            if p.frames[i] < 0:
                continue
            pts, links, to = _person_scan(p, i, bg)
            cast = sc.cast(bg.angles, pts, links, bg.range_max_m)
            own[p.pid] = (cast, to)
            scan = np.minimum(scan, cast)
        for pid, (cast, to) in own.items():
            mine = np.isfinite(cast) & (scan == cast)
            seen = int(np.sum(mine))
            if seen >= MIN_RETURNS:
                labels.append((i, pid, float(to[0]), float(to[1])))
                a = bg.angles[mine]
                off.append(float(np.hypot(np.mean(cast[mine] * np.cos(a)) - to[0], np.mean(cast[mine] * np.sin(a)) - to[1])))
            else:
                dropped += 1
        out[i] = scan
    stats = {"labels_dropped_as_not_visible": dropped}
    if off:
        stats["label_to_visible_returns_centroid_m"] = {q: round(float(np.percentile(off, v)), 3)
                                                        for q, v in (("median", 50), ("p95", 95), ("max", 100))}
    return out, labels, stats


# ---------------------------------------------------------------------------------------- sequences
def _mount_base(laser_poses: np.ndarray, mount: tuple[float, float, float]) -> np.ndarray:
    """Base poses from laser poses and the laser's pose on the base."""
    mx, my, myaw = mount
    yaw = laser_poses[:, 2] - myaw
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([laser_poses[:, 0] - (c * mx - s * my), laser_poses[:, 1] - (s * mx + c * my),
                            wrap_angle(yaw)])


def write_sequence(folder: Path, bg: Background, ranges: np.ndarray, labels, meta: dict,
                   mount: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict:
    from anchorbot.services.base.scan_file import write_scan_folder

    if folder.exists():
        shutil.rmtree(folder)
    stamps = bg.stamps
    meta = dict(meta)
    if any(mount):
        meta["laser_pose"] = {"x_m": mount[0], "y_m": mount[1], "yaw_rad": mount[2]}
        if mount[1] == 0 and mount[2] == 0:
            meta["laser_x_m"] = mount[0]
    meta["gt"] = {"file": "gt_people.csv", "frame": "laser", "position": "mean of the labelled legs",
                  "min_returns": MIN_RETURNS}
    if bg.laser_poses is not None:
        meta["odom"] = {"file": "odom.csv", "pose": "robot base in the world frame (corrected poses)",
                        "clock": "same as scans.csv stamp"}
    write_scan_folder(folder, ranges, stamps, angle_min_rad=float(bg.angles[0]),
                      angle_increment_rad=float(bg.angles[1] - bg.angles[0]), range_min_m=bg.range_min_m,
                      range_max_m=bg.range_max_m, extra_meta=meta, range_decimals=3)
    with open(folder / "gt_people.csv", "w", encoding="ascii") as fh:
        fh.write(GT_HEADER + "\n")
        fh.writelines(f"{k},{stamps[k]:.6f},{pid},{x:.4f},{y:.4f}\n" for k, pid, x, y in labels)
    if bg.laser_poses is not None:
        base = _mount_base(bg.laser_poses, mount)
        with open(folder / "odom.csv", "w", encoding="ascii") as fh:
            fh.write(ODOM_HEADER + "\n")
            fh.writelines(f"{t:.6f},{x:.5f},{y:.5f},{yaw:.6f}\n" for t, (x, y, yaw) in zip(stamps, base))
    return {"name": folder.name, "scans": len(ranges), "labels": len(labels),
            "people": sorted({lab[1] for lab in labels})}


def _ids(k: int) -> list[str]:
    return [f"P{i + 1}" for i in range(k)]


def build_static(out: Path, cfg: SuiteConfig, k: int, tracks, data: Path) -> dict:
    rng = np.random.default_rng([cfg.seed, 1, k])
    bg = negative2_background(data, k, int(rng.integers(0, 200)), cfg.scans_per_sequence)
    period = float(np.median(np.diff(bg.stamps))) if len(bg.stamps) > 1 else 0.1333
    people = place_people(rng, tracks, int(rng.integers(2, 5)), bg, period, _ids(4))
    ranges, labels, stats = composite(bg, people)
    meta = {"source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source,
                       "people": [p.note for p in people], **stats}}
    return write_sequence(out / f"static-negative2-{k + 1}", bg, ranges, labels, meta)


def build_moving_negative2(out: Path, cfg: SuiteConfig, k: int, tracks, data: Path) -> dict:
    from anchorbot.tools.eval.scan_matcher import laser_odometry

    rng = np.random.default_rng([cfg.seed, 5, k])
    bg = negative2_background(data, k + 1, int(rng.integers(0, 130)), cfg.scans_per_sequence)
    poses, resid = laser_odometry(bg.ranges, bg.angles, bg.range_min_m, bg.range_max_m)
    bg.laser_poses = poses
    period = float(np.median(np.diff(bg.stamps))) if len(bg.stamps) > 1 else 0.1333
    people = place_people(rng, tracks, int(rng.integers(3, 6)), bg, period, _ids(5), around=_ahead(bg),
                          heading=lambda i: float(bg.laser_poses[i, 2]))
    ranges, labels, stats = composite(bg, people)
    fin = resid[np.isfinite(resid)]
    meta = {"source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source,
                       "odometry": "scan matching (tools/eval/scan_matcher.py), laser poses",
                       "scan_match_median_residual_m": round(float(np.median(fin[1:])) if len(fin) > 1 else 0.0, 4),
                       "people": [p.note for p in people], **stats}}
    return write_sequence(out / f"moving-negative2-{k + 1}", bg, ranges, labels, meta)


def build_demo(out: Path, cfg: SuiteConfig, k: int, tracks, data: Path) -> dict:
    rng = np.random.default_rng([cfg.seed, 3, k])
    bg = demo_background(data, cfg.scans_per_sequence, k)
    period = float(np.median(np.diff(bg.stamps))) if len(bg.stamps) > 1 else 0.1
    people = place_people(rng, tracks, int(rng.integers(2, 4)), bg, period, _ids(3))
    ranges, labels, stats = composite(bg, people)
    meta = {"source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source,
                       "background_people": "real walkers removed (see tools/eval/dev_suite.py)",
                       "people": [p.note for p in people], **stats}}
    return write_sequence(out / f"stationary-demo-{k + 1}", bg, ranges, labels, meta)


def _ahead(bg: Background):
    def around(rng, mid):
        x, y, yaw = bg.laser_poses[mid]
        d, lat = rng.uniform(2.0, 5.0), rng.uniform(-1.5, 1.5)
        return np.array([x + d * math.cos(yaw) - lat * math.sin(yaw), y + d * math.sin(yaw) + lat * math.cos(yaw)])
    return around


def _chunk(wins: list[int], k: int, of: int) -> list[int]:
    """The k-th of `of` equal parts of the candidate windows (sequences k do not share a stretch)."""
    parts = np.array_split(np.array(wins, dtype=np.int64), max(of, 1))
    part = parts[k % len(parts)]
    return [int(v) for v in (part if len(part) else wins)]


def build_moving(out: Path, cfg: SuiteConfig, k: int, tracks, log: IntelLog) -> dict:
    rng = np.random.default_rng([cfg.seed, 2, k])
    wins = intel_windows(log, cfg.scans_per_sequence * INTEL_PERIOD_S)
    if not wins:
        raise DevSuiteError(f"{log.path}: no stretch of {cfg.scans_per_sequence} scans where the robot drives")
    start = int(rng.choice(_chunk(wins, k, cfg.moving_intel)))
    bg = intel_background(log, start, cfg.scans_per_sequence)
    people = place_people(rng, tracks, int(rng.integers(3, 6)), bg, INTEL_PERIOD_S, _ids(5), around=_ahead(bg),
                          heading=lambda i: float(bg.laser_poses[i, 2]))
    ranges, labels, stats = composite(bg, people)
    meta = {"source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source,
                       "people": [p.note for p in people], **stats}}
    return write_sequence(out / f"moving-intel-{k + 1}", bg, ranges, labels, meta)


FOLLOW_MOUNTS = ((0.2, 0.0, 0.0), (0.15, 0.1, 0.3))


def build_following(out: Path, cfg: SuiteConfig, k: int, tracks, log: IntelLog, crowd: bool = False) -> dict:
    """The robot following a target T along its own path, 1-2 others near T; crowd: 2-3 others near T
    and one more walker crossing between the robot and T (following-crowd-<k>)."""
    rng = np.random.default_rng([cfg.seed, 7 if crowd else 4, k])
    n = cfg.scans_per_sequence
    wins = intel_windows(log, n * INTEL_PERIOD_S)
    # the target ahead on the robot's own path; windows where it stays within +-60 deg of the laser
    seg = np.hypot(*np.diff(log.poses[:, :2], axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    choice = None
    mine = _chunk(wins, k, cfg.following_crowd if crowd else cfg.following)
    for start in list(rng.permutation(mine)) + [w for w in rng.permutation(wins) if w not in set(mine)]:
        stamps = log.stamps[start] + INTEL_PERIOD_S * np.arange(n)
        poses = np.column_stack([np.interp(stamps, log.stamps, log.poses[:, j]) for j in range(3)])
        s_now = np.interp(stamps, log.stamps, arc)
        ahead = 1.25 + 0.25 * np.sin(2 * math.pi * np.arange(n) * INTEL_PERIOD_S / 17.0)
        s_t = s_now + ahead
        if s_t[-1] > arc[-1]:
            continue
        tx, ty = np.interp(s_t, arc, log.poses[:, 0]), np.interp(s_t, arc, log.poses[:, 1])
        loc = np.array([sc.to_local(np.array([[a, b]]), tuple(p))[0] for a, b, p in zip(tx, ty, poses)])
        bear = np.arctan2(loc[:, 1], loc[:, 0])
        if np.mean(np.abs(bear) < math.radians(60)) >= 0.97:
            choice = (int(start), np.column_stack([tx, ty]))
            break
    if choice is None:
        raise DevSuiteError(f"{log.path}: no stretch where a target can walk ahead of the robot")
    start, target_world = choice
    bg = intel_background(log, start, n)
    longest = sorted(tracks, key=len, reverse=True)[:3]
    tr = longest[int(rng.integers(len(longest)))]
    frames = _timeline(tr, n, INTEL_PERIOD_S, 0, None, 0, loop=True)
    target = Person("T", tr, frames, target_world, {"person_id": "T", "source": tr.source, "role": "target",
                                                    "path": "1.0-1.5 m ahead on the robot's own path",
                                                    "looped": True})

    def near_target(rng, mid):
        return target_world[mid] + rng.normal(0, 0.5, 2)

    others = place_people(rng, [t for t in tracks if t is not tr], int(rng.integers(2, 4) if crowd else rng.integers(1, 3)),
                          bg, INTEL_PERIOD_S, ["P1", "P2", "P3"], around=near_target,
                          heading=lambda i: float(bg.laser_poses[i, 2]))
    if crowd:  # one more walker crossing between the robot and the target (hides the target a moment)
        best, best_score = None, -1.0
        pool = [t for t in tracks if t is not tr and len(t) >= 40] or tracks
        for _ in range(40):
            i = int(rng.integers(n // 5, n - n // 5))
            point = 0.5 * (bg.laser_poses[i, :2] + target_world[i]) + rng.normal(0, 0.15, 2)
            direction = float(bg.laser_poses[i, 2] + float(rng.choice([-1, 1])) * math.pi / 2 + rng.normal(0, 0.2))
            cr = pool[int(rng.integers(len(pool)))]
            frames, world = _walk_through(cr, n, INTEL_PERIOD_S, i, point, direction)
            score = _visible_score(bg, world, frames, others)
            if score > best_score:
                best, best_score = (cr, frames, world, i, direction), score
            if score >= 0.95:
                break
        if best is not None and best_score >= 0.5:
            cr, frames, world, i, direction = best
            pid = f"P{len(others) + 1}"
            act = np.flatnonzero(frames >= 0)
            others.append(Person(pid, cr, frames, world, {
                "person_id": pid, "source": cr.source, "source_scans": [cr.first_scan, cr.first_scan + len(cr) - 1],
                "scans": [int(act[0]), int(act[-1])], "role": "crosses between the robot and the target",
                "through_scan": i, "direction_rad": round(float(wrap_angle(direction)), 3),
                "free_view_fraction": round(best_score, 3)}))
    ranges, labels, stats = composite(bg, [target] + others)
    meta = {"target": "T", "source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source,
                                      "people": [target.note] + [p.note for p in others], **stats}}
    name = f"following-crowd-{k + 1}" if crowd else f"following-{k + 1}"
    return write_sequence(out / name, bg, ranges, labels, meta, FOLLOW_MOUNTS[k % 2])


# ---------------------------------------------------------------------------------------- scenes
# Moving-robot scenes: a scripted choreography of 1-4 people around a robot that drives (and turns)
# along real odometry. (background, scenario) in order; SuiteConfig.moving_scenes takes the first N.
# Lateral offsets lean to the robot's right: Leigh's moving-robot convention scores -80..+12 deg only.
SCENES = (("intel", "cross"), ("negative2", "stand"), ("intel", "pass"), ("negative2", "cross"),
          ("intel", "stand"), ("intel", "far"), ("negative2", "pass"), ("intel", "turn"),
          ("intel", "cross"), ("negative2", "far"), ("intel", "stand"), ("intel", "pass"),
          ("negative2", "stand"), ("intel", "far"), ("negative2", "turn"), ("intel", "turn"),
          ("negative2", "cross"), ("intel", "cross"), ("negative2", "pass"), ("intel", "stand"))
MIN_CLEARANCE_M = 0.45  # two people's centres never closer (they pass, they do not merge)
MIN_ROBOT_RANGE_M = 0.7  # nobody walks into the laser
BACKGROUND_TRIES = 4  # a scene nobody can be placed in is drawn again (another stretch of the Intel log)
MAX_RANGE_M = 8.0  # scene people farther from the laser are left out of that scan (not drawn, not labelled)
WALL_CLEARANCE_M = 0.3  # nor drawn where their centre is this near a background return


def scene_names(cfg: SuiteConfig) -> list[tuple[str, str, str, int]]:
    """(name, background, scenario, index among that background's scenes) of the first
    cfg.moving_scenes scenes: moving-<background>-<scenario>-<k>."""
    seen: dict = {}
    per_bg: dict = {}
    out = []
    for bg, scen in SCENES[:cfg.moving_scenes]:
        seen[(bg, scen)] = seen.get((bg, scen), 0) + 1
        per_bg[bg] = per_bg.get(bg, 0) + 1
        out.append((f"moving-{bg}-{scen}-{seen[(bg, scen)]}", bg, scen, per_bg[bg] - 1))
    return out


def _yaw_change(log: IntelLog, start: int, duration_s: float) -> float:
    j = int(np.searchsorted(log.stamps, log.stamps[start] + duration_s))
    return float(np.abs(np.diff(log.poses[start:j + 1, 2])).sum())


def _walk_through(track: Track, n: int, period_s: float, at_scan: int, point: np.ndarray, direction: float,
                  through: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(frames, world labels): the track played so that its frame `through` (default its middle) is at
    `point` at output scan at_scan, walking there along `direction` (placement-frame angle)."""
    m = len(track)
    step = period_s / track.period_s
    jc = m // 2 if through is None else int(np.clip(through, 0, m - 1))
    start = at_scan - int(round(jc / step))
    frames = -np.ones(n, dtype=np.int64)
    for i in range(max(start, 0), n):
        j = int(round((i - start) * step))
        if j >= m:
            break
        frames[i] = j
    d = track.labels[min(jc + 4, m - 1)] - track.labels[max(jc - 4, 0)]
    phi = direction - math.atan2(d[1], d[0])
    c, s = math.cos(phi), math.sin(phi)
    q = track.labels - track.labels[jc]
    placed = np.column_stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]]) + point
    world = np.full((n, 2), np.nan)
    act = frames >= 0
    world[act] = placed[frames[act]]
    return frames, world


def _stand(track: Track, n: int, point: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(frames, world labels): the person stands at `point` for the whole sequence, going back and
    forth over a stretch where the recorded person really stood (real jitter of legs and label)."""
    stills = track.still_stretches()
    a, b = stills[int(rng.integers(len(stills)))] if stills else (len(track) // 2, len(track) // 2)
    k = (np.arange(n) + int(rng.integers(0, 2 * max(b - a, 1)))) % (2 * max(b - a, 1))
    frames = (a + np.where(k <= b - a, k, 2 * (b - a) - k)).astype(np.int64) if b > a else np.full(n, a, np.int64)
    world = track.labels[frames] - track.labels[a:b + 1].mean(axis=0) + point
    return frames, world


def _visible_score(bg: Background, world: np.ndarray, frames: np.ndarray, people: list[Person]) -> float:
    """Fraction of the person's frames in view (<= 8 m) and in free space (also 0.3 m from every
    background return); -1 when the person comes
    nearer than MIN_ROBOT_RANGE_M to the laser or MIN_CLEARANCE_M to a person placed before."""
    act = np.flatnonzero(frames >= 0)
    if len(act) < 10:
        return -1.0
    local = _local(world[act], bg, act)
    rng_ = np.hypot(local[:, 0], local[:, 1])
    if rng_.min() < MIN_ROBOT_RANGE_M:
        return -1.0
    for p in people:
        both = act[p.frames[act] >= 0]
        if len(both) and np.hypot(*(world[both] - p.world[both]).T).min() < MIN_CLEARANCE_M:
            return -1.0
    bear = np.arctan2(local[:, 1], local[:, 0])
    inview = (bear > bg.angles[0] + 0.1) & (bear < bg.angles[-1] - 0.1) & (rng_ <= 8.0)
    beam = np.clip(np.round((bear - bg.angles[0]) / (bg.angles[1] - bg.angles[0])).astype(int), 0, len(bg.angles) - 1)
    with np.errstate(invalid="ignore"):
        free = bg.ranges[act, beam] > rng_ + 0.15
    free |= ~sc.valid_returns(bg.ranges[act, beam], bg.range_min_m, bg.range_max_m)
    return float(np.mean(inview & free & ~_near_surface(bg, local, act)))


def _near_surface(bg: Background, local: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Per frame in act: the person's centre (laser frame) within WALL_CLEARANCE_M of a background
    return (a person there would be drawn into a wall or table)."""
    xy = bg.points()[act]
    with np.errstate(invalid="ignore"):
        d2 = ((xy - local[:, None, :]) ** 2).sum(axis=2)
    return np.where(np.isnan(d2), np.inf, d2).min(axis=1) < WALL_CLEARANCE_M ** 2


def _out_of_scene(bg: Background, world: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Which of a person's frames `act` to leave out: beyond MAX_RANGE_M (people are placed and
    labelled out to 8 m) or near a surface (_near_surface; a person behind a surface is simply
    hidden by it, nearest return wins)."""
    local = _local(world[act], bg, act)
    return (np.hypot(local[:, 0], local[:, 1]) > MAX_RANGE_M) | _near_surface(bg, local, act)


def scene_people(rng: np.random.Generator, tracks: list[Track], bg: Background, period_s: float,
                 scenario: str, tries: int = 40) -> tuple[list[Person], int]:
    """The people of one scene (module doc): roles drawn per scenario, each placement the best of
    `tries` (in view, in free space, apart from the others and the robot), kept if >= 0.5 of it is;
    also how many roles the scenario drew."""
    n = len(bg.ranges)
    poses = bg.laser_poses

    def ahead(i: int, d: float, lat: float) -> np.ndarray:
        x, y, yaw = poses[i]
        return np.array([x + d * math.cos(yaw) - lat * math.sin(yaw), y + d * math.sin(yaw) + lat * math.cos(yaw)])

    def walk(r, d: tuple, lat: tuple, turn: float, spread: float = 0.2):
        """A walker through a point d ahead of the robot (lat to its left) when the robot is there."""
        i = int(r.integers(0, n))
        return i, ahead(i, r.uniform(*d), r.uniform(*lat)), poses[i, 2] + turn + r.normal(0, spread)

    def stand(r, d: tuple, lat: tuple, sideways: bool | None = None):
        i = int(r.integers(0, n))
        return ahead(i, r.uniform(*d), r.uniform(*lat)), (r.random() < 0.5) if sideways is None else sideways

    walkers = [t for t in tracks if len(t) >= 40] or tracks
    standers = [t for t in tracks if t.still_stretches()] or tracks
    # roles: (kind, parameters drawn per try); kind walk: (scan, point, direction); stand: (point, sideways)
    mid = int(rng.integers(int(0.3 * n), int(0.7 * n) + 1))
    roles: list = []
    if scenario == "cross":
        d, lat, dt = rng.uniform(2.5, 6.0), rng.uniform(-1.5, 0.5), int(rng.integers(-4, 5))
        roles += [("walk", lambda r: (mid, ahead(mid, d, lat) + r.normal(0, 0.2, 2), poses[mid, 2] + math.pi / 2 + r.normal(0, 0.2))),
                  ("walk", lambda r: (mid + dt, ahead(mid, d, lat) + r.normal(0, 0.3, 2), poses[mid, 2] - math.pi / 2 + r.normal(0, 0.2)))]
        if rng.random() < 0.6:
            roles.append(("walk", lambda r: walk(r, (3, 7), (-2.0, 1.0), math.pi, 0.3)))
        if rng.random() < 0.4:
            roles.append(("stand", lambda r: stand(r, (2, 7), (-3.0, 1.0))))
    elif scenario == "pass":
        d, lat, gap = rng.uniform(3.0, 6.0), rng.uniform(-1.6, 0.4), rng.uniform(0.5, 0.9)
        roles += [("walk", lambda r: (mid, ahead(mid, d, lat + gap / 2), poses[mid, 2] + r.normal(0, 0.1))),
                  ("walk", lambda r: (mid, ahead(mid, d, lat - gap / 2), poses[mid, 2] + math.pi + r.normal(0, 0.1)))]
        if rng.random() < 0.5:
            roles.append(("walk", lambda r: walk(r, (2, 6), (-1.5, 0.5), float(r.choice([-1, 1])) * math.pi / 2)))
        if rng.random() < 0.4:
            roles.append(("stand", lambda r: stand(r, (2, 7), (-3.0, 1.0))))
    elif scenario == "stand":
        k = int(rng.integers(1, 4))
        roles += [("stand", lambda r, q=q: stand(r, (1.5, 6.0), (-3.0, 1.0), q % 2 == 0)) for q in range(k)]
        if rng.random() < 0.7:
            roles.append(("walk", lambda r: walk(r, (2, 6), (-1.5, 0.5), float(r.choice([-1, 1])) * math.pi / 2, 0.3)))
    elif scenario == "far":
        k = int(rng.integers(2, 5))
        for q in range(k):
            if q == k - 1 and rng.random() < 0.6:
                roles.append(("stand", lambda r: stand(r, (6.0, 8.0), (-3.5, 0.5))))
            else:
                roles.append(("walk", lambda r: walk(r, (5.5, 8.0), (-3.5, 0.5),
                                                     float(r.choice([0.0, math.pi, math.pi / 2, -math.pi / 2])))))
    elif scenario == "turn":
        k = int(rng.integers(2, 5))
        roles.append(("stand", lambda r: stand(r, (1.5, 4.0), (-2.0, 1.0))))
        roles += [("walk", lambda r: walk(r, (2, 6), (-2.5, 1.0), float(r.uniform(-math.pi, math.pi)))) for _ in range(k - 1)]
    else:
        raise ValueError(f"unknown scenario {scenario!r}")
    people: list[Person] = []
    for kind, draw in roles:
        best, best_score = None, -1.0
        used = {p.track.source for p in people}
        for _ in range(tries):
            pool = standers if kind == "stand" else walkers
            fresh = [t for t in pool if t.source not in used] or pool
            tr = fresh[int(rng.integers(len(fresh)))]
            if kind == "walk":
                at, point, direction = draw(rng)
                frames, world = _walk_through(tr, n, period_s, int(at), point, float(direction))
                axis, note = None, {"role": "walks", "through_scan": int(at), "direction_rad": round(float(wrap_angle(direction)), 3)}
            else:
                point, sideways = draw(rng)
                frames, world = _stand(tr, n, point, rng)
                to_robot = poses[n // 2, :2] - point
                axis = math.atan2(to_robot[1], to_robot[0]) + (0.0 if sideways else math.pi / 2) + float(rng.normal(0, 0.2))
                note = {"role": "stands sideways" if sideways else "stands facing", "leg_axis_rad": round(float(wrap_angle(axis)), 3)}
            score = _visible_score(bg, world, frames, people)
            if score > best_score:
                best, best_score = (tr, frames, world, axis, note), score
            if score >= 0.95:
                break
        if best is None or best_score < 0.5:
            continue
        tr, frames, world, axis, note = best
        act = np.flatnonzero(frames >= 0)
        frames = frames.copy()
        frames[act[_out_of_scene(bg, world, act)]] = -1
        act = np.flatnonzero(frames >= 0)
        if len(act) < 10:
            continue
        pid = f"P{len(people) + 1}"
        people.append(Person(pid, tr, frames, world, {
            "person_id": pid, "source": tr.source, "source_scans": [tr.first_scan, tr.first_scan + len(tr) - 1],
            "scans": [int(act[0]), int(act[-1])], **note, "free_view_fraction": round(best_score, 3)}, axis))
    return people, len(roles)


def build_scene(out: Path, cfg: SuiteConfig, q: int, spec: tuple[str, str, str, int], tracks, data: Path,
                log: IntelLog | None, wins: dict) -> dict:
    """One moving-robot scene: its background stretch (the Intel log re-rendered, or a negative_2
    laser with scan-matched poses) and its people (scene_people)."""
    from anchorbot.tools.eval.scan_matcher import laser_odometry

    name, kind, scenario, k = spec
    rng = np.random.default_rng([cfg.seed, 6, q])
    n = cfg.scene_scans
    tried: set[int] = set()
    for attempt in range(BACKGROUND_TRIES):  # nobody placed in a cluttered stretch: another Intel stretch
        extra: dict = {}
        if kind == "intel":
            cands = wins["intel"][k]
            if scenario == "turn":  # the window of its part where the robot turns most
                start = max(cands, key=lambda w: (_yaw_change(log, w, n * INTEL_PERIOD_S), -w))
            else:
                left = [c for c in cands if int(c) not in tried] or list(cands)
                start = int(rng.choice(left))
            tried.add(start)
            bg = intel_background(log, start, n)
            period = INTEL_PERIOD_S
        else:
            sets = 3
            start = [0, 217, 108][(k // sets) % 3]
            bg = negative2_background(data, k % sets, start, n)
            poses, resid = laser_odometry(bg.ranges, bg.angles, bg.range_min_m, bg.range_max_m)
            bg.laser_poses = poses
            period = float(np.median(np.diff(bg.stamps))) if len(bg.stamps) > 1 else 0.1333
            fin = resid[np.isfinite(resid)]
            extra = {"odometry": "scan matching (tools/eval/scan_matcher.py), laser poses",
                     "scan_match_median_residual_m": round(float(np.median(fin[1:])) if len(fin) > 1 else 0.0, 4)}
        yaw = np.abs(np.diff(bg.laser_poses[:, 2])).sum()
        dist = np.hypot(*np.diff(bg.laser_poses[:, :2], axis=0).T).sum()
        people: list[Person] = []
        for _ in range(6):  # a cluttered stretch may leave roles unplaced: draw the scene again, keep the fullest
            got, wanted = scene_people(rng, tracks, bg, period, scenario)
            if len(got) > len(people):
                people = got
            if len(people) == wanted:
                break
        if people:
            break
        if attempt + 1 < BACKGROUND_TRIES:
            print(f"dev-suite: {name}: nobody could be placed in view (background {bg.source}), drawing again",
                  file=sys.stderr)
    if not people:
        raise DevSuiteError(f"{name}: nobody could be placed in view in {BACKGROUND_TRIES} tries (last background "
                            f"{bg.source})")
    ranges, labels, stats = composite(bg, people)
    meta = {"source": {"generator": "anchorbot dev-suite", "seed": cfg.seed, "background": bg.source, **extra,
                       "scenario": scenario, "robot_path_m": round(float(dist), 2),
                       "robot_turn_deg": round(math.degrees(yaw), 1),
                       "people": [p.note for p in people], **stats}}
    return write_sequence(out / name, bg, ranges, labels, meta)


def build_sim(out: Path, cfg: SuiteConfig, setup: int) -> dict:
    from anchorbot.tools.ops.export_sequence import export_sequence

    folder = out / f"sim-setup{setup}"
    if folder.exists():
        shutil.rmtree(folder)
    s = export_sequence(folder, setup=setup, seed=cfg.seed + setup - 1, duration_s=cfg.sim_duration_s)
    return {"name": folder.name, "scans": s["scans"], "labels": s["labels"], "people": s["people"]}


# ---------------------------------------------------------------------------------------- suite
def generate(out: Path = DEFAULT_OUT, cfg: SuiteConfig | None = None, data: Path = DATA,
             progress: bool = True) -> dict:
    """Write every sequence of cfg into out (replacing what was there) and the manifest suite.json."""
    cfg = cfg or DEFAULT_CONFIG
    out = Path(out)
    data = Path(data)
    if not (data / "laser").is_dir():
        raise DevSuiteError(f"{data}: the shared real data is not there (see ../shared/data/README.md)")
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).unlink(missing_ok=True)
    t0 = time.perf_counter()
    jobs: list[tuple[str, object]] = []
    tracks = load_tracks(data)
    log = read_intel(data) if cfg.moving_intel or cfg.following or cfg.following_crowd or cfg.moving_scenes else None
    jobs += [(f"static-negative2-{k + 1}", lambda k=k: build_static(out, cfg, k, tracks, data))
             for k in range(cfg.static_negative2)]
    jobs += [(f"moving-negative2-{k + 1}", lambda k=k: build_moving_negative2(out, cfg, k, tracks, data))
             for k in range(cfg.moving_negative2)]
    jobs += [(f"moving-intel-{k + 1}", lambda k=k: build_moving(out, cfg, k, tracks, log)) for k in range(cfg.moving_intel)]
    scenes = scene_names(cfg)
    if scenes:
        wins: dict = {}
        n_intel = sum(1 for s in scenes if s[1] == "intel")
        if n_intel:
            wins["intel"] = [_chunk(intel_windows(log, cfg.scene_scans * INTEL_PERIOD_S), k, n_intel)
                             for k in range(n_intel)]
        jobs += [(s[0], lambda q=q, s=s: build_scene(out, cfg, q, s, tracks, data, log, wins))
                 for q, s in enumerate(scenes)]
    jobs += [(f"stationary-demo-{k + 1}", lambda k=k: build_demo(out, cfg, k, tracks, data))
             for k in range(cfg.stationary_demo)]
    jobs += [(f"following-{k + 1}", lambda k=k: build_following(out, cfg, k, tracks, log)) for k in range(cfg.following)]
    jobs += [(f"following-crowd-{k + 1}", lambda k=k: build_following(out, cfg, k, tracks, log, crowd=True))
             for k in range(cfg.following_crowd)]
    if cfg.sim_duration_s > 0:
        jobs += [(f"sim-setup{s}", lambda s=s: build_sim(out, cfg, s)) for s in (1, 2)]
    for name, _ in jobs:  # only the suite's own folders are replaced; anything else in out is left alone
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    made = []
    line = ProgressLine(enabled=progress, tty_period_s=0.0, plain_period_s=0.0)  # a line per sequence
    for n, (name, job) in enumerate(jobs, 1):
        line.update(f"dev-suite: [{n}/{len(jobs)}] {name}")
        made.append(job())
    line.close(f"dev-suite: {len(jobs)} sequences in {out} ({time.perf_counter() - t0:.1f} s)")
    manifest = {"hash": config_hash(cfg), "config": cfg.model_dump(), "generator_version": GENERATOR_VERSION,
                "data": str(data), "sequences": made}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def ensure(out: Path = DEFAULT_OUT, cfg: SuiteConfig | None = None, data: Path = DATA,
           progress: bool = True) -> list[Path]:
    """The suite's sequence folders, generated first if out is missing or was made otherwise."""
    import fcntl

    cfg = cfg or DEFAULT_CONFIG
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as lock:  # engineers running the suite at once: one generates, the rest wait
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            manifest = json.loads((out / MANIFEST).read_text())
        except (OSError, json.JSONDecodeError):
            manifest = None
        if manifest is None or manifest.get("hash") != config_hash(cfg) or not all(
                (out / s["name"] / "meta.json").is_file() for s in manifest.get("sequences", [])):
            manifest = generate(out, cfg, data, progress)
    return [out / s["name"] for s in manifest["sequences"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot dev-suite", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    ap.add_argument("--data", type=Path, default=DATA, help="the shared real data (default ../shared/data)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scans", type=int, default=DEFAULT_CONFIG.scans_per_sequence, help="scans per sequence")
    ap.add_argument("--scene-scans", type=int, default=DEFAULT_CONFIG.scene_scans,
                    help="scans per moving-robot scene (moving-<bg>-<scenario>-<k>)")
    ap.add_argument("--scenes", type=int, default=DEFAULT_CONFIG.moving_scenes,
                    help=f"how many moving-robot scenes (the first N of {len(SCENES)})")
    ap.add_argument("--force", action="store_true", help="regenerate even if the folder is up to date")
    args = ap.parse_args(argv)
    try:
        cfg = DEFAULT_CONFIG.model_copy(update={"seed": args.seed, "scans_per_sequence": args.scans,
                                                  "scene_scans": args.scene_scans, "moving_scenes": args.scenes})
        cfg = SuiteConfig(**cfg.model_dump())  # validated
    except ValidationError as exc:
        e = exc.errors()[0]
        print(f"dev-suite: {'.'.join(str(x) for x in e['loc'])}: {e['msg']}", file=sys.stderr)
        return 2
    if not (args.data / "laser").is_dir():
        print(f"dev-suite: {args.data}: the shared real data is not there (see ../shared/data/README.md)",
              file=sys.stderr)
        return 2
    import resource
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = 4 << 30  # generation needs well under 1 GB; a runaway is stopped, not the machine
    if soft == resource.RLIM_INFINITY or soft > cap:
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        if args.force:
            (args.out / MANIFEST).unlink(missing_ok=True)  # stale: ensure regenerates under its lock
        paths = ensure(args.out, cfg, args.data)
    except (DevSuiteError, OSError) as exc:
        print(f"dev-suite: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
