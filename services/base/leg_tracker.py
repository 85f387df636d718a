"""Leg tracks and persons from leg tracks in the odometry frame, after Leigh et al.'s joint leg tracker
(ICRA 2015): the stage between the leg detector (paper 6.1) and the anchoring core (paper 5-6).

Every scan: a constant-velocity Kalman filter per leg in the odometry frame (ego-motion is removed
by working in odom), one global assignment of the scan's legs to the leg tracks (Hungarian, gated
by the Mahalanobis distance and a distance cap), new leg tracks from the left-over legs, deletion
after misses or when a track's confidence (a running mean of its legs' scores, which the detector
gives as probabilities) sinks. A leg track may found a person only if it started in cells the local
occupancy grid (occupancy_grid.py) had seen free (or never hit, near the robot at start-up), or it has
moved away from where it started: table legs and bins do not found persons when the robot moves; and
(robot-pc1) only with no occupied cell right around it: clutter against walls and furniture does not
found either. A person standing since the robot started (static_founds, robot-pc1): a leg track seen
for a while as the robot drove past, its surroundings seen free, scoring well enough (more so near
the laser). Founding: two such tracks closer than a
pair distance whose velocities agree (both fresh in free space: a pair seen in one scan founds at
once); one such track and a confident partner within 0.5 m (the other leg of a walker); or one
track alone that moved like a person for a while (a person seen sideways shows one leg). A person
keeps its id while it has legs, adopts free leg tracks near it, and coasts a while without. Without
static_founds, people who stand still since the robot started are not founded until they move (as in
Leigh's trackers).
Output: one LegPercept per person with a leg seen in this scan, in the base frame, `is_pair=True`
(a confirmed person candidate, which the core's find takes), `track_id` = the person track's id (the
core keeps an anchor on its track when people cross), `score` = the person's confidence (its
legs' confidences, ramped up over its first second); with `emit_candidates`, the leg tracks in no
person too, `is_pair=False` (the core only tracks with them). Pure: no clock, no file; time and
poses come in as arguments.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from anchorbot.common.messages import Covariance2, LegPercept
from anchorbot.services.base.occupancy_grid import OccupancyGrid, OccupancyGridParams, warm_up

NS_PER_S = 1e9
_BIG = 1e9


class LegTrackerParams(BaseModel):
    """Leg filter, assignment, founding and confidence of the leg tracker (defaults measured on the
    real positive sets and the simulator; Leigh et al.'s values where they give them)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    # detections
    candidate_score_min: float = Field(0.02, ge=0.0, le=1.0, description=(
        "legs scoring below this are ignored; below the detector's decision threshold (the detector "
        "lists candidates down to it: with_candidate_threshold)"))
    measurement_sigma_m: float = Field(0.06, gt=0.0, description="std of a leg centre about the true leg")
    # leg filter (constant velocity, white-noise acceleration)
    accel_sigma_mps2: float = Field(4.0, gt=0.0, description="white-noise acceleration std of a leg")
    initial_speed_sigma_mps: float = Field(1.0, gt=0.0, description="velocity std of a new leg track")
    max_speed_mps: float = Field(3.0, gt=0.0, description="leg speeds are clipped to this (a swinging leg)")
    gate_chi2: float = Field(13.8, gt=0.0, description="Mahalanobis gate of leg assignment (99.9 %, 2 dof)")
    max_assoc_distance_m: float = Field(0.5, gt=0.0, description="no leg is assigned farther than this")
    leg_coast_s: float = Field(0.5, gt=0.0, description="a leg track without a detection this long is deleted")
    leg_confidence_rate: float = Field(0.3, gt=0.0, le=1.0, description=(
        "confidence += rate * (score - confidence) per detection; -= rate * confidence per miss"))
    leg_min_confidence: float = Field(0.01, ge=0.0, le=1.0, description=(
        "a leg track below this is deleted (below candidate_score_min: weak legs are tracked, misses end them)"))
    # founding (occupancy grid, motion)
    grid: OccupancyGridParams = Field(default_factory=OccupancyGridParams, description="local occupancy grid")
    free_log_odds_max: float = Field(-2.5, description=(
        "a leg track starts in free space if every cell around it had log-odds below this before the "
        "scan (about six more beam passes through it than hits: seen free in several scans; -0.7, two "
        "passes, let static objects that a turning robot had glimpsed past found on the dev suite)"))
    min_displacement_m: float = Field(0.4, ge=0.0, description=(
        "a leg track farther than this from where it started may found a person anywhere"))
    odom_drift_per_m: float = Field(0.02, ge=0.0, description=(
        "a static object drifts in odom with the odometry's error: its track must move this much more "
        "per metre the robot drove since the track started before it counts as moved"))
    odom_drift_per_rad: float = Field(0.0, ge=0.0, description=(
        "...and this fraction of the robot's net turn since then times the object's range (off: 0.02 "
        "delayed people seen while the robot turned on the dev suite, moving MOTA 0.39 -> 0.36 at 8 m find)"))
    unknown_founds_within_m: float = Field(0.0, ge=0.0, description=(
        "a leg track that starts this close to the robot in cells never hit (unknown: nothing seen there "
        "yet, e.g. at start-up) may found too; static objects are seen from farther before they come this "
        "close (0: off)"))
    unknown_founds_max_travel_m: float = Field(math.inf, ge=0.0, description=(
        "...only while the robot has travelled less than this since the tracker started (start-up: later, "
        "cells never hit within reach are places the robot turns towards, with their clutter)"))
    found_ring_occupied_max: float = Field(math.inf, description=(
        "a leg track founds only if no grid cell on a circle of ring_m around it (less the cells near leg "
        "tracks seen now: the other leg) is above this log-odds: a leg-like thing against a wall or "
        "furniture is clutter (inf: off)"))
    ring_m: float = Field(0.3, gt=0.0, description="a leg track's surroundings: the grid cells on a circle this far")
    ring_exclude_m: float = Field(0.22, ge=0.0, description=(
        "...less the cells this close to a leg track seen in this scan (the person's other leg)"))
    found_confidence_min: float = Field(0.1, ge=0.0, le=1.0, description=(
        "a leg track founds only above this (low: the calibrated detector scores real legs in moving "
        "scans at a median 0.1; the grid and the motion decide, the score weighs)"))
    # founding of people standing still: the grid around them seen free while the robot moved past
    static_founds: bool = Field(False, description=(
        "a leg track that neither started free nor moved may found once the robot has moved past it and "
        "the grid saw its surroundings free (a person standing since the robot started; leg-like clutter "
        "stands against walls and furniture, and weak clutter near the laser is vetoed by its score)"))
    static_min_age_s: float = Field(2.0, ge=0.0, description="...after this age")
    static_min_seen: int = Field(15, ge=1, description="...seen in this many scans")
    static_confidence_min: float = Field(0.1, ge=0.0, le=1.0, description="...above this confidence")
    static_near_within_m: float = Field(2.5, ge=0.0, description=(
        "...and closer to the robot than this above static_near_confidence_min (the detector scores real "
        "legs near the laser high; a weak leg-like track there is clutter)"))
    static_near_confidence_min: float = Field(0.3, ge=0.0, le=1.0, description="see static_near_within_m")
    static_min_travel_m: float = Field(1.5, ge=0.0, description=(
        "...if the robot travelled this far since the track started (the grid saw it from other places)"))
    static_ring_free_log_odds: float = Field(-1.0, le=0.0, description=(
        "...and its surroundings (ring_m) seen free: below this log-odds on static_ring_free_min of them"))
    static_ring_free_min: float = Field(0.9, ge=0.0, le=1.0, description="see static_ring_free_log_odds")
    static_ring_occupied_max: float = Field(0.0, description="...and none above this log-odds")
    static_single_founds: bool = Field(True, description=(
        "such a track founds a person alone (a standing person seen sideways shows one leg)"))
    # persons
    pair_max_distance_m: float = Field(0.7, gt=0.0, description="two leg tracks closer than this are one person")
    pair_velocity_tol_mps: float = Field(1.2, gt=0.0, description="...if their velocities differ by less")
    single_min_age_s: float = Field(0.8, ge=0.0, description="a lone leg track founds a person after this age")
    single_min_displacement_m: float = Field(0.7, ge=0.0, description=(
        "...if it moved at least this far from where it started (more than min_displacement_m: a lone "
        "track that jumps between clutter must not found)"))
    single_min_speed_mps: float = Field(0.1, ge=0.0, description=(
        "...if it moves at least this fast (mean since it started) or started in free space"))
    single_needs_motion: bool = Field(True, description=(
        "a lone leg track founds only if it moved (displacement and speed), even if it started free"))
    pair_partner_founds: bool = Field(True, description=(
        "a pair founds if one of its leg tracks may found and the other is confident and seen twice (the "
        "second leg of a walker who moved; static objects do not move)"))
    pair_partner_max_distance_m: float = Field(0.5, gt=0.0, description=(
        "...if the two are closer than this (a moved clutter track next to a static one is farther)"))
    pair_founds_in_free_space: bool = Field(True, description=(
        "two fresh leg tracks that started free found a person at once (a pair seen in one scan)"))
    person_break_distance_m: float = Field(1.0, gt=0.0, description="a person's legs farther apart: one is dropped")
    person_adopt_distance_m: float = Field(0.6, gt=0.0, description=(
        "a person with fewer than two legs takes a free leg track this close to its position"))
    person_leg_hold_s: float = Field(0.3, ge=0.0, description=(
        "a person's position is the mean of its legs where last seen within this (one leg hidden behind the other)"))
    person_coast_s: float = Field(1.0, ge=0.0, description="a person without legs this long is deleted")
    person_velocity_rate: float = Field(0.3, gt=0.0, le=1.0, description="smoothing of a person's velocity")
    person_sigma_m: float = Field(0.1, ge=0.0, description="std of the person centre about its legs' mean")
    confidence_age_s: float = Field(1.0, gt=0.0, description="a person's confidence reaches its legs' after this")
    emit_candidates: bool = Field(True, description=(
        "also emit leg tracks not in a person (is_pair=False: the core only tracks with them)"))
    reset_after_backwards_s: float = Field(1.0, gt=0.0, description="time going back more than this resets")


@dataclass
class LegTrack:
    """One leg: state (x, y, vx, vy) in odom with covariance, its confidence and founding evidence."""

    track_id: int
    x: np.ndarray
    p: np.ndarray
    created_ns: int
    last_seen_ns: int
    start_xy: tuple[float, float]
    started_free: bool
    started_unknown_near: bool
    confidence: float
    max_displacement_m: float = 0.0
    seen: int = 1
    person_id: int | None = None
    seen_now: bool = True
    last_xy: tuple[float, float] = (0.0, 0.0)  # filtered position at the last detection
    ring_max: float = 0.0  # the most occupied grid cell around it (ring_m), this scan
    isolated: bool = False  # standing in surroundings seen free (static founding), this scan
    odom_at_start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # robot travel (m), heading (rad), range (m)

    def displacement(self) -> float:
        return math.hypot(self.x[0] - self.start_xy[0], self.x[1] - self.start_xy[1])


@dataclass
class PersonTrack:
    """A person: up to two leg tracks, a smoothed velocity for coasting, its id kept across scans."""

    person_id: int
    legs: list[int]
    xy: tuple[float, float]
    created_ns: int
    last_seen_ns: int
    velocity: tuple[float, float] = (0.0, 0.0)
    confidence: float = 0.0
    founded_by: str = ""  # "pair" or "single", and what made its legs eligible (for diagnosis)


@dataclass(frozen=True)
class PersonEstimate:
    """A person seen in this scan in odom (for tests and drawing): id, position, covariance, confidence."""

    person_id: int
    x_m: float
    y_m: float
    cov: tuple[float, float, float]
    confidence: float
    n_legs: int


class LegTracker:
    """Leg tracks -> person tracks; `update` once per scan, in stamp order."""

    def __init__(self, params: LegTrackerParams | None = None) -> None:
        self.params = params or LegTrackerParams()
        self.grid = OccupancyGrid(self.params.grid)
        warm_up()  # compile (or load numba's cache) now, not on the first scan
        self.legs: dict[int, LegTrack] = {}
        self.persons: dict[int, PersonTrack] = {}
        self._next_leg = 0
        self._next_person = 0
        self._last_ns: int | None = None
        self._pose: tuple[float, float, float] | None = None
        self._travel_m = 0.0  # the robot's path length so far (odometry drift allowance)
        self.estimates: tuple[PersonEstimate, ...] = ()
        self.counters = {"scans": 0, "legs_created": 0, "persons_created": 0, "resets": 0}

    def reset(self) -> None:
        self.grid = OccupancyGrid(self.params.grid)
        self.legs.clear()
        self.persons.clear()
        self._last_ns = None
        self._pose = None

    # ------------------------------------------------------------------ leg filter
    def _predict(self, dt: float) -> None:
        p = self.params
        q = p.accel_sigma_mps2 ** 2
        f = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]], float)
        d3, d2 = dt ** 3 / 3.0, dt ** 2 / 2.0
        qm = q * np.array([[d3, 0, d2, 0], [0, d3, 0, d2], [d2, 0, dt, 0], [0, d2, 0, dt]])
        for t in self.legs.values():
            t.x = f @ t.x
            t.p = f @ t.p @ f.T + qm
            t.seen_now = False

    def _associate(self, z: np.ndarray, r: np.ndarray) -> tuple[dict[int, int], list[int]]:
        """Detection index of each assigned track id, and the unassigned detections."""
        ids = list(self.legs)
        k, m = len(ids), len(z)
        if k == 0 or m == 0:
            return {}, list(range(m))
        p = self.params
        mean = np.array([self.legs[i].x[:2] for i in ids])
        cov = np.array([self.legs[i].p[:2, :2] for i in ids])
        s = cov[:, None, :, :] + r[None, :, :, :]  # (k, m, 2, 2)
        a, b, d = s[..., 0, 0], s[..., 0, 1], s[..., 1, 1]
        det = np.maximum(a * d - b * b, 1e-12)
        dx = z[None, :, 0] - mean[:, None, 0]
        dy = z[None, :, 1] - mean[:, None, 1]
        d2 = (d * dx * dx - 2 * b * dx * dy + a * dy * dy) / det
        ok = (d2 < p.gate_chi2) & (np.hypot(dx, dy) < p.max_assoc_distance_m)
        cost = np.where(ok, d2 + np.log(det), _BIG)
        from scipy.optimize import linear_sum_assignment  # here: only with [base.tracker] on (~45 MB, issue 15)
        rows, cols = linear_sum_assignment(cost)
        out = {ids[i]: int(j) for i, j in zip(rows, cols) if ok[i, j]}
        used = set(out.values())
        return out, [j for j in range(m) if j not in used]

    def _correct(self, t: LegTrack, z: np.ndarray, r: np.ndarray, score: float, stamp_ns: int) -> None:
        p = self.params
        s = t.p[:2, :2] + r
        det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
        k = t.p[:, :2] @ (np.array([[s[1, 1], -s[0, 1]], [-s[1, 0], s[0, 0]]]) / det)  # 2x2 inverse
        t.x = t.x + k @ (z - t.x[:2])
        t.p = t.p - k @ t.p[:2, :]  # (I - K H) P with H = [I 0]
        t.p = 0.5 * (t.p + t.p.T)
        sp = math.hypot(t.x[2], t.x[3])
        if sp > p.max_speed_mps:
            t.x[2:] *= p.max_speed_mps / sp
        t.confidence += p.leg_confidence_rate * (score - t.confidence)
        t.last_seen_ns = stamp_ns
        t.last_xy = (float(t.x[0]), float(t.x[1]))
        t.seen += 1
        t.seen_now = True
        t.max_displacement_m = max(t.max_displacement_m, t.displacement())

    # ------------------------------------------------------------------ founding evidence
    def _moved_m(self, t: LegTrack) -> float:
        """How far the track got from where it started, less what odometry drift explains."""
        p = self.params
        travel0, yaw0, range0 = t.odom_at_start
        yaw = self._pose[2] if self._pose is not None else yaw0
        turn = abs(math.atan2(math.sin(yaw - yaw0), math.cos(yaw - yaw0)))
        drift = p.odom_drift_per_m * (self._travel_m - travel0) + p.odom_drift_per_rad * turn * range0
        return t.max_displacement_m - drift

    def _eligible(self, t: LegTrack) -> bool:
        """May this leg track found a person: confident, clear of occupied cells around it, and started
        free (or unknown near the robot at start-up) or moved away; or standing isolated (static_founds)."""
        p = self.params
        unknown = t.started_unknown_near and t.odom_at_start[0] <= p.unknown_founds_max_travel_m
        return t.isolated or t.confidence >= p.found_confidence_min and t.ring_max <= p.found_ring_occupied_max \
            and (t.started_free or unknown or self._moved_m(t) >= p.min_displacement_m)

    def _mark_surroundings(self, free: list[LegTrack], stamp_ns: int) -> None:
        """The grid around the free leg tracks (ring_max: its most occupied cell, the cells near leg
        tracks seen now aside) and the static founding evidence (isolated): old, seen often, confident
        enough (more so near the robot), the robot moved since it started, its surroundings seen free."""
        p = self.params
        for t in free:
            t.ring_max, t.isolated = 0.0, False
        if not free or (math.isinf(p.found_ring_occupied_max) and not p.static_founds):
            return
        others = np.array([t.x[:2] for t in self.legs.values() if t.seen_now])
        most, share = self.grid.around(np.array([t.x[:2] for t in free]), p.ring_m, others, p.ring_exclude_m,
                                       p.static_ring_free_log_odds)
        px, py = self._pose[:2] if self._pose is not None else (0.0, 0.0)
        for t, m, f in zip(free, most.tolist(), share.tolist()):
            t.ring_max = m
            t.isolated = p.static_founds and (stamp_ns - t.created_ns) / NS_PER_S >= p.static_min_age_s \
                and t.seen >= p.static_min_seen and t.confidence >= p.static_confidence_min \
                and self._travel_m - t.odom_at_start[0] >= p.static_min_travel_m \
                and (t.confidence >= p.static_near_confidence_min
                     or math.hypot(t.x[0] - px, t.x[1] - py) >= p.static_near_within_m) \
                and f >= p.static_ring_free_min and m <= p.static_ring_occupied_max

    def _moves_like_person(self, t: LegTrack, stamp_ns: int) -> bool:
        p = self.params
        age = (stamp_ns - t.created_ns) / NS_PER_S
        if age < p.single_min_age_s:
            return False
        moved = self._moved_m(t) >= max(p.single_min_displacement_m, p.min_displacement_m) and \
            t.displacement() / max(age, 1e-3) >= p.single_min_speed_mps
        if p.single_needs_motion:
            return moved
        return moved or t.started_free or t.started_unknown_near

    # ------------------------------------------------------------------ persons
    def _person_xy(self, pt: PersonTrack, stamp_ns: int) -> tuple[float, float]:
        """The mean of its legs: where each was last seen, if within person_leg_hold_s (a coasting
        leg's prediction drifts with its last swing)."""
        hold = self.params.person_leg_hold_s * NS_PER_S
        xy = [t.last_xy for t in (self.legs[i] for i in pt.legs) if stamp_ns - t.last_seen_ns <= hold]
        if not xy:
            return pt.xy
        return (float(np.mean([q[0] for q in xy])), float(np.mean([q[1] for q in xy])))

    def _update_persons(self, stamp_ns: int, dt: float) -> None:
        p = self.params
        # legs that died leave their persons; far-apart legs: the one moving unlike the person leaves
        for pt in self.persons.values():
            pt.legs = [i for i in pt.legs if i in self.legs]
            if len(pt.legs) == 2:
                a, b = self.legs[pt.legs[0]], self.legs[pt.legs[1]]
                if math.hypot(a.x[0] - b.x[0], a.x[1] - b.x[1]) > p.person_break_distance_m:
                    v = np.array(pt.velocity)
                    drop = max((a, b), key=lambda t: float(np.hypot(*(t.x[2:] - v))))
                    pt.legs.remove(drop.track_id)
                    drop.person_id = None
        # persons coast on their velocity; those with fewer than two legs adopt free leg tracks
        free = [t for t in self.legs.values() if t.person_id is None and t.seen_now
                and t.confidence >= p.candidate_score_min]
        cand = []
        for pt in self.persons.values():
            if len(pt.legs) >= 2:
                continue
            if pt.legs:
                ref = self.legs[pt.legs[0]].x[:2]
                lim = p.pair_max_distance_m
            else:
                ref = np.array(pt.xy) + np.array(pt.velocity) * dt
                lim = p.person_adopt_distance_m
            for t in free:
                d = math.hypot(t.x[0] - ref[0], t.x[1] - ref[1])
                if d < lim:
                    cand.append((d, pt.person_id, t.track_id))
        cand.sort()
        for _, pid, tid in cand:
            pt, t = self.persons[pid], self.legs[tid]
            if t.person_id is not None or len(pt.legs) >= 2:
                continue
            pt.legs.append(tid)
            t.person_id = pid
        # new persons: pairs of eligible free leg tracks, closest first, then single movers
        fmin = min(p.found_confidence_min, p.static_confidence_min) if p.static_founds else p.found_confidence_min
        free = [t for t in self.legs.values() if t.person_id is None and t.seen_now and t.confidence >= fmin]
        self._mark_surroundings(free, stamp_ns)
        eligible = {t.track_id: self._eligible(t) for t in free}
        pairs = []
        for i, a in enumerate(free):
            for b in free[i + 1:]:
                n_eligible = eligible[a.track_id] + eligible[b.track_id]
                if n_eligible == 0 or (n_eligible == 1 and not p.pair_partner_founds):
                    continue
                if n_eligible == 1 and min(a.confidence, b.confidence) < p.found_confidence_min:
                    continue  # the partner of one eligible track must be confident
                d = math.hypot(a.x[0] - b.x[0], a.x[1] - b.x[1])
                if d >= (p.pair_max_distance_m if n_eligible == 2 else p.pair_partner_max_distance_m):
                    continue
                if float(np.hypot(*(a.x[2:] - b.x[2:]))) >= p.pair_velocity_tol_mps:
                    continue
                fresh_free = (a.started_free or a.started_unknown_near) and (b.started_free or b.started_unknown_near)
                if not (fresh_free and p.pair_founds_in_free_space) and not (
                        self._settled(a) and self._settled(b)):
                    continue
                pairs.append((d, a.track_id, b.track_id))
        pairs.sort()
        for _, ia, ib in pairs:
            a, b = self.legs[ia], self.legs[ib]
            if a.person_id is None and b.person_id is None:
                self._found(stamp_ns, [a, b])
        for t in free:
            if t.person_id is None and eligible[t.track_id] and (
                    self._moves_like_person(t, stamp_ns) or t.isolated and p.static_single_founds):
                self._found(stamp_ns, [t])
        # positions, velocities, confidences; delete persons coasting too long
        gone = []
        for pt in self.persons.values():
            if any(self.legs[i].seen_now for i in pt.legs):
                xy = self._person_xy(pt, stamp_ns)
                if dt > 0 and pt.last_seen_ns < stamp_ns:
                    gap = (stamp_ns - pt.last_seen_ns) / NS_PER_S
                    v = ((xy[0] - pt.xy[0]) / gap, (xy[1] - pt.xy[1]) / gap)  # type: ignore[assignment]
                    w = p.person_velocity_rate
                    pt.velocity = (pt.velocity[0] + w * (v[0] - pt.velocity[0]),
                                   pt.velocity[1] + w * (v[1] - pt.velocity[1]))
                pt.xy = xy
                pt.last_seen_ns = stamp_ns
            elif (stamp_ns - pt.last_seen_ns) / NS_PER_S > p.person_coast_s:
                gone.append(pt.person_id)
            else:
                pt.xy = (pt.xy[0] + pt.velocity[0] * dt, pt.xy[1] + pt.velocity[1] * dt)
            legs_c = [self.legs[i].confidence for i in pt.legs]
            c_legs = 1.0 - float(np.prod([1.0 - c for c in legs_c])) if legs_c else 0.0
            age = (stamp_ns - pt.created_ns) / NS_PER_S + max(dt, 0.0)
            pt.confidence = min(max(c_legs * min(1.0, age / p.confidence_age_s), 0.0), 1.0)
        for pid in gone:
            for i in self.persons[pid].legs:
                self.legs[i].person_id = None
            del self.persons[pid]

    def _settled(self, t: LegTrack) -> bool:
        """Seen in two scans at least (a pair of tracks that both moved or started free keeps founding)."""
        return t.seen >= 2

    def _found(self, stamp_ns: int, legs: list[LegTrack]) -> None:
        why = ",".join("free" if t.started_free else "unknown-near" if t.started_unknown_near else
                       "isolated" if t.isolated else f"moved {t.max_displacement_m:.2f} m" for t in legs)
        pid = self._next_person
        self._next_person += 1
        self.counters["persons_created"] += 1
        xy = (float(np.mean([t.x[0] for t in legs])), float(np.mean([t.x[1] for t in legs])))
        v = (float(np.mean([t.x[2] for t in legs])), float(np.mean([t.x[3] for t in legs])))
        self.persons[pid] = PersonTrack(pid, [t.track_id for t in legs], xy, stamp_ns, stamp_ns, v,
                                        founded_by=("pair: " if len(legs) == 2 else "single: ") + why)
        for t in legs:
            t.person_id = pid

    # ------------------------------------------------------------------ one scan
    def update(self, stamp_ns: int, base_pose_odom: tuple[float, float, float], leg_xy_base: np.ndarray,
               leg_score: np.ndarray, scan_points_base: np.ndarray,
               origin_base: tuple[float, float] = (0.0, 0.0)) -> tuple[LegPercept, ...]:
        """One scan: legs (k, 2) with scores (k,) and every return (n, 2), all in the base frame at
        `base_pose_odom` (x, y, yaw in odom) at stamp_ns; `origin_base`: where the beams start (the
        laser on the base). Returns a percept per person seen in this scan, in the base frame."""
        p = self.params
        if self._last_ns is not None and stamp_ns < self._last_ns - p.reset_after_backwards_s * NS_PER_S:
            self.reset()
            self.counters["resets"] += 1
        if self._last_ns is not None and stamp_ns <= self._last_ns:
            return ()  # a duplicate or slightly stale scan: nothing new
        dt = 0.0 if self._last_ns is None else (stamp_ns - self._last_ns) / NS_PER_S
        self._last_ns = stamp_ns
        self.counters["scans"] += 1
        px, py, yaw = (float(v) for v in base_pose_odom)
        if self._pose is not None:
            self._travel_m += math.hypot(px - self._pose[0], py - self._pose[1])
        self._pose = (px, py, yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        lxy = np.asarray(leg_xy_base, dtype=np.float64).reshape(-1, 2)
        lsc = np.asarray(leg_score, dtype=np.float64).reshape(-1)
        keep = (lsc >= p.candidate_score_min) & np.isfinite(lxy).all(axis=1)
        lxy, lsc = lxy[keep], lsc[keep]
        z = lxy @ rot.T + np.array([px, py])
        r = np.broadcast_to(p.measurement_sigma_m ** 2 * np.eye(2), (len(z), 2, 2))
        # legs: predict, assign, correct; new tracks from the rest; delete the stale
        self._predict(dt)
        assigned, rest = self._associate(z, r)
        for tid, j in assigned.items():
            self._correct(self.legs[tid], z[j], r[j], float(lsc[j]), stamp_ns)
        if rest:
            occ = self.grid.max_log_odds_near(z[rest], 1).tolist()
            near = (np.hypot(lxy[rest, 0], lxy[rest, 1]) < p.unknown_founds_within_m).tolist()
            ranges = np.hypot(lxy[rest, 0], lxy[rest, 1]).tolist()
            for j, lo, close, rng in zip(rest, occ, near, ranges):
                self._new_leg(stamp_ns, z[j], float(lsc[j]), lo < p.free_log_odds_max, close and lo <= 0.0, rng)
        for t in self.legs.values():
            if not t.seen_now:
                t.confidence -= p.leg_confidence_rate * t.confidence
        dead = [i for i, t in self.legs.items()
                if (stamp_ns - t.last_seen_ns) / NS_PER_S > p.leg_coast_s or t.confidence < p.leg_min_confidence]
        for i in dead:
            del self.legs[i]
        self._update_persons(stamp_ns, dt)
        # grid: every return ends its ray; returns at legs of persons or of movers add no hit
        pts = np.asarray(scan_points_base, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        hit = np.ones(len(pts), np.bool_)
        movers = np.array([t.x[:2] for t in self.legs.values()
                           if t.seen_now and (t.person_id is not None or self._moved_m(t) >= p.min_displacement_m)])
        if len(movers) and len(pts):
            mb = (movers - np.array([px, py])) @ rot  # odom -> base
            d2 = ((pts[:, None, :] - mb[None, :, :]) ** 2).sum(axis=2)
            hit = d2.min(axis=1) > 0.25 ** 2
        self.grid.update((px, py, yaw), pts, origin_base, hit)
        return self._percepts((px, py, yaw), rot)

    def _new_leg(self, stamp_ns: int, z: np.ndarray, score: float, started_free: bool,
                 started_unknown_near: bool, range_m: float = 0.0) -> None:
        p = self.params
        v0 = p.initial_speed_sigma_mps ** 2
        m0 = p.measurement_sigma_m ** 2
        t = LegTrack(self._next_leg, np.array([z[0], z[1], 0.0, 0.0]), np.diag([m0, m0, v0, v0]), stamp_ns,
                     stamp_ns, (float(z[0]), float(z[1])), started_free,
                     started_unknown_near, score, last_xy=(float(z[0]), float(z[1])),
                     odom_at_start=(self._travel_m, self._pose[2] if self._pose is not None else 0.0, range_m))
        self.legs[t.track_id] = t
        self._next_leg += 1
        self.counters["legs_created"] += 1

    def _percepts(self, pose: tuple[float, float, float], rot: np.ndarray) -> tuple[LegPercept, ...]:
        p = self.params
        out, est = [], []
        org = np.array(pose[:2])
        for pt in self.persons.values():
            legs = [self.legs[i] for i in pt.legs if self.legs[i].seen_now]
            if not legs:
                continue
            allp = [self.legs[i] for i in pt.legs]
            cov = sum(t.p[:2, :2] for t in allp) / (len(allp) ** 2) + p.person_sigma_m ** 2 * np.eye(2)
            est.append(PersonEstimate(pt.person_id, pt.xy[0], pt.xy[1], (cov[0, 0], cov[0, 1], cov[1, 1]),
                                      pt.confidence, len(allp)))
            out.append(self._percept(np.array(pt.xy), cov, True, pt.confidence, org, rot,
                                     self._width(allp), pt.person_id))
        if p.emit_candidates:
            for t in self.legs.values():
                if t.person_id is None and t.seen_now:
                    cov = t.p[:2, :2] + p.person_sigma_m ** 2 * np.eye(2)
                    out.append(self._percept(t.x[:2], cov, False, min(t.confidence, 1.0), org, rot, 0.0))
        self.estimates = tuple(est)
        return tuple(out)

    @staticmethod
    def _width(legs: list[LegTrack]) -> float:
        if len(legs) < 2:
            return 0.0
        return float(math.hypot(legs[0].x[0] - legs[1].x[0], legs[0].x[1] - legs[1].x[1]))

    @staticmethod
    def _percept(xy_odom: np.ndarray, cov_odom: np.ndarray, is_pair: bool, score: float, org: np.ndarray,
                 rot: np.ndarray, width: float, track_id: int | None = None) -> LegPercept:
        x, y = ((xy_odom - org) @ rot).tolist()  # odom -> base
        cb = rot.T @ cov_odom @ rot
        xx, xy_, yy = float(max(cb[0, 0], 0.0)), float(cb[0, 1]), float(max(cb[1, 1], 0.0))
        lim = math.sqrt(xx * yy)
        xy_ = min(max(xy_, -lim), lim)
        return LegPercept.model_construct(
            bearing_rad=math.atan2(y, x), range_m=math.hypot(x, y), is_pair=is_pair, x_m=x, y_m=y,
            covariance=Covariance2.model_construct(xx_m2=xx, xy_m2=xy_, yy_m2=yy), width_m=width,
            score=min(max(float(score), 0.0), 1.0), track_id=track_id)


def scan_points(ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float = 0.0,
                range_max_m: float = math.inf) -> np.ndarray:
    """(n, 2) laser-frame points of the beams with a return (NaN, inf, 0 and out-of-range: none)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    a = np.asarray(angles_rad, dtype=np.float64)
    ok = np.isfinite(r) & (r > max(range_min_m, 0.0)) & (r < range_max_m)
    return np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])


def with_candidate_threshold(detector, params: LegTrackerParams):
    """The detector listing legs down to the tracker's candidate floor (only a learned detector has
    a decision threshold): rebuilt with its `candidate_min_score` there where it has one (the
    decision threshold and the detector's own percepts stay), else with its threshold lowered. The
    tracker weighs low-scoring legs by their scores instead of dropping them. A new detector: the
    detector derives its kernels' floors from the parameters it was built with."""
    p = getattr(detector, "params", None)
    if getattr(detector, "classifier", None) is None or p is None or not hasattr(p, "score_threshold"):
        return detector
    floor = params.candidate_score_min
    if "candidate_min_score" in type(p).model_fields:
        if floor >= p.candidate_min_score:
            return detector
        update = {"candidate_min_score": floor}
    elif floor < p.score_threshold:
        update = {"score_threshold": floor}
    else:
        return detector
    extra = {"motion": detector.motion} if getattr(detector, "motion", None) is not None else {}
    return type(detector)(p.model_copy(update=update), detector.classifier, name=detector.name, **extra)
