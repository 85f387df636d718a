"""Leg percepts from one planar laser scan (paper 6.1): segmentation, classification, grouping.

Pure: no file, clock or bus. The per-beam work (segmentation, the features of the segments, the
gate, the tree scores and their calibration) is numba-compiled in leg_segments; pairing and
percepts stay Python. The paper preset computes only the rule's features; the learned preset the
shape and context features (after Arras et al., ICRA 2007, and Leigh et al., ICRA 2015) of the
segments passing its loose gate, scored by a tree ensemble trained with scikit-learn
(leg_classifier), calibrated to a probability. With ``candidate_min_score`` below the threshold,
LegDetection also lists weaker candidates for a leg tracker (``is_leg`` False, no percepts).

Definitions (all lengths in metres, angles in radians, REP 103 laser frame):

* no return: a range that is NaN, inf, <= 0, < range_min or > range_max. Such beams are skipped
  and always end the segment they interrupt.
* segment: a maximal run of consecutive valid beams whose consecutive ranges differ by at most
  ``jump_m`` (paper: 75 mm); with ``euclid_m`` > 0 also consecutive points at most that far apart
  (learned preset: 0.13 m, as the labels were clustered), bridging up to ``max_gap_beams`` no-return
  beams (paper: 0, every no-return beam ends a segment).
* n: number of beams; mean, std: mean and (population) standard deviation of the ranges.
* width: end-to-end extent perpendicular to the beam, |(p_last - p_first) x u| with u the unit
  vector towards the segment's centroid.
* d1, d2: signed range jumps to the neighbours, d1 = r(beam before the first) - r(first),
  d2 = r(beam after the last) - r(last); positive = the neighbour is farther away (the segment
  stands in front of it). A neighbour without a return, and the edge of the scan, count as
  ``range_max`` (open space); both are capped at JUMP_CAP_M (1 m). The paper rule uses
  max(d1, d2) > 250 mm and min(d1, d2) > -50 mm.
* curvature: mean Menger curvature 2|(p1-p0) x (p2-p1)| / (|p1-p0| |p2-p1| |p2-p0|) over consecutive
  point triples; turn: mean signed angle between consecutive boundary vectors (Arras's mean
  angular difference); occluded_before/after: the neighbouring beam is a nearer return (d1, d2 < 0).
* context (shape rows only): other leg-sized segments (width < 0.45 m, >= 3 points) by centroid
  distance (nearest, counts within 0.5, 1 and 2 m, the nearest one's width); clearance: nearest end
  point or centroid of any other segment (walls, furniture), capped at 2 m.
* pairing: legs whose centres are closer than ``pair_max_distance_m`` (paper: 500 mm) are paired
  greedily, closest pair first; a leg is in at most one pair.
* leg position: centroid of the segment's points. Covariance (documented noise model): along the
  beam ``range_sigma_m**2 + std**2``, across it ``(range * bearing_sigma_rad)**2 + width**2 / 12``;
  a pair's centre is the mean of two independent leg estimates, so its covariance is (C1 + C2) / 4.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from anchorbot.common.messages import Covariance2, LaserScan, LegPercept, construct_trusted
from anchorbot.services.base import leg_segments
from anchorbot.services.base.leg_classifier import TreeEnsemble
from anchorbot.services.base.leg_motion import NO_MOTION, ScanMotion
from anchorbot.services.base.leg_segments import (
    SHAPE_ALL,
    SHAPE_GATED,
    SHAPE_NONE,
    gate_kernel,
    leg_decision_kernel,
    score_kernel,
    segment_features_kernel,
)

MAX_INCREMENT_RAD = math.radians(10.0)
# Jumps to the neighbours are capped: "open space behind" looks the same whether the background
# is 1 m or 10 m behind or gives no return (the labelled sets blank their background to no return,
# and a classifier must not learn that artefact).
JUMP_CAP_M = 1.0

FEATURE_NAMES: tuple[str, ...] = (
    "n",            # beams in the segment
    "mean_m",       # mean range
    "std_m",        # standard deviation of the ranges
    "width_m",      # extent perpendicular to the beam
    "jump_max_m",   # max(d1, d2)
    "jump_min_m",   # min(d1, d2)
    "length_m",     # end-to-end distance first -> last point
    "boundary_m",   # sum of the distances between consecutive points (boundary length)
    "line_rms_m",   # rms distance of the points to their best-fit line (linearity)
    "spread_m",     # rms extent along the best-fit line
    "bulge_m",      # centroid distance in front of the chord (towards the sensor): convexity
    "depth_m",      # mean range minus the nearest range
    "fill",         # n / beams an object of this width would cover at this range
    "arc_m",        # n * mean * angle increment: the count normalised by range and beam step
    "radius_m",     # algebraic (Kasa) circle-fit radius, capped at 1 m (lines)
    "circle_rms_m",  # rms distance of the points to that circle (circularity)
    "step_std_m",   # standard deviation of the consecutive point distances (boundary regularity)
    "iav_mean_rad",  # mean inscribed angle at interior points between first and last point
    "iav_std_rad",  # its standard deviation (a circle arc has a constant inscribed angle)
    "context_m",    # distance to the nearest other leg-sized segment centroid (a second leg), capped 1 m
    "curvature_per_m",  # mean Menger curvature of consecutive point triples, capped 100 /m (Arras 2007)
    "turn_mean_rad",    # mean signed angle between consecutive boundary vectors (mean angular difference)
    "occluded_before",  # 1 if the beam before the first is a nearer return (the segment is occluded there)
    "occluded_after",   # 1 if the beam after the last is a nearer return
    "distance_m",       # range of the centroid
    "near_0.5m",        # other leg-sized segments within 0.5 m (a person has one, furniture often more)
    "near_1m",          # ... within 1 m
    "partner_width_m",  # width of the nearest other leg-sized segment (0 if none within 1 m)
    "clearance_m",      # nearest end point or centroid of a segment that is not leg-sized (walls), capped 2 m
    "near_2m",          # other leg-sized segments within 2 m (clutter around)
)
N_FEATURES = len(FEATURE_NAMES)
assert N_FEATURES == leg_segments.N_FEATURES


class ScanError(ValueError):
    """A scan whose geometry cannot be right (lengths, angles, increment), with the reason."""


class LegParams(BaseModel):
    """Thresholds of the leg detector; the defaults are the paper's (6.1), all configurable."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    jump_m: float = Field(0.075, gt=0.0, description="segment break when consecutive ranges differ more")
    euclid_m: float = Field(0.0, ge=0.0, description="also break when consecutive valid points are farther "
                            "apart (0 = off; Leigh et al.'s cluster_dist_euclid is 0.13)")
    max_gap_beams: int = Field(0, ge=0, description="no-return beams a segment may bridge (paper: 0)")
    min_points: int = Field(5, ge=1, description="n > 4  ->  n >= 5")
    max_mean_range_m: float = Field(3.0, gt=0.0)
    max_std_m: float = Field(0.04, gt=0.0)
    min_width_m: float = Field(0.05, ge=0.0)
    max_width_m: float = Field(0.25, gt=0.0)
    min_jump_max_m: float = Field(0.25, description="max(d1, d2) must exceed this")
    min_jump_min_m: float = Field(-0.05, description="min(d1, d2) must exceed this")
    pair_max_distance_m: float = Field(0.5, gt=0.0)
    score_threshold: float = Field(0.5, ge=0.0, le=1.0, description="learned classifier: leg if p >= this")
    pair_score_threshold: float = Field(1.0, ge=0.0, le=1.0, description=(
        "learned classifier: also a leg if p >= this and another segment with p >= this lies nearer than "
        "pair_max_distance_m (a person's second leg: pairs are far rarer in leg-free scans than single "
        "leg-like segments, so a paired leg may score lower); >= score_threshold = off"))
    candidate_min_score: float = Field(1.0, ge=0.0, le=1.0, description=(
        "learned classifier: also list segments with p >= this (below score_threshold) in LegDetection's "
        "leg_xy / leg_score, marked is_leg False, for a leg tracker; they make no pairs or percepts "
        "(1 = list only the legs)"))
    range_sigma_m: float = Field(0.03, ge=0.0, description="range noise of the scanner (covariance model)")
    bearing_sigma_rad: float = Field(0.01, ge=0.0, description="bearing noise (covariance model)")


PAPER_PARAMS = LegParams()
# Loose gates for the learned preset: the classifier decides, the gates only drop the hopeless.
# Segmentation as the labels were made (Leigh et al.: Euclidean 0.13 m, no-return beams skipped).
LEARNED_GATES = LegParams(jump_m=10.0, euclid_m=0.13, max_gap_beams=3, min_points=3, max_mean_range_m=9.5,
                          max_std_m=0.2, min_width_m=0.02, max_width_m=0.45, min_jump_max_m=-1.0,
                          min_jump_min_m=-2.0)

PRESET_NAMES: tuple[str, ...] = ("paper", "learned")
DEFAULT_PRESET = "learned"


class SegmentClassifier(Protocol):
    """Vectorised leg probability for feature rows (m x N_FEATURES) -> (m,) in [0, 1]."""

    def predict_proba(self, features: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Segments:
    """Segments of one scan: beam indices (inclusive, into the raw scan) and feature rows."""

    first: np.ndarray      # raw beam index of the first point
    last: np.ndarray       # raw beam index of the last point
    features: np.ndarray   # (m, N_FEATURES)
    centre_xy: np.ndarray  # (m, 2) centroid of the points
    gated: np.ndarray | None = None  # indices of the rows passing the gate of the detector's params


@dataclass(frozen=True)
class LegDetection:
    """Everything one scan produced: segments, which are legs, their pairing and the percepts."""

    segments: Segments
    leg_index: np.ndarray      # indices into segments of the leg-classified ones (and candidates)
    leg_xy: np.ndarray         # (k, 2)
    leg_score: np.ndarray      # (k,) calibrated probability (learned preset) or 1 (paper rule)
    pairs: tuple[tuple[int, int], ...]  # positions into leg_index (legs only)
    percepts: tuple[LegPercept, ...]
    is_leg: np.ndarray | None = None  # (k,) score >= score_threshold; None = all are legs

    @property
    def n_legs(self) -> int:
        """Legs (score >= the decision threshold), not counting listed candidates below it."""
        return len(self.leg_index) if self.is_leg is None else int(self.is_leg.sum())


_EMPTY_SEGMENTS = Segments(np.zeros(0, np.intp), np.zeros(0, np.intp),
                           np.zeros((0, N_FEATURES)), np.zeros((0, 2)))


def check_geometry(n_ranges: int, angles_rad: np.ndarray) -> None:
    """Raise ScanError unless the angles fit the ranges: same length, finite, steps in (0, 10 deg]."""
    if angles_rad.ndim != 1:
        raise ScanError(f"angles must be 1-D, got shape {angles_rad.shape}")
    if len(angles_rad) != n_ranges:
        raise ScanError(f"{n_ranges} ranges but {len(angles_rad)} angles")
    if not np.isfinite(angles_rad).all():
        raise ScanError("angles contain NaN or inf")
    if n_ranges > 1:
        steps = np.diff(angles_rad)
        if steps.min() <= 0.0:
            raise ScanError(f"angle increment must be positive (found {steps.min():.6g} rad)")
        if steps.max() > MAX_INCREMENT_RAD:
            raise ScanError(f"angle increment {steps.max():.6g} rad is absurd (> 10 deg)")
        if angles_rad[-1] - angles_rad[0] > 2 * math.pi + 1e-6:
            raise ScanError("scan spans more than 360 deg")


def _gate_array(p: LegParams) -> np.ndarray:
    return np.array([p.min_points, p.max_mean_range_m, p.max_std_m, p.min_width_m, p.max_width_m,
                     p.min_jump_max_m, p.min_jump_min_m], np.float64)


def _increment(cos_a: np.ndarray, sin_a: np.ndarray) -> float:
    # the angle increment is |sin(step)| up to O(step^3): fine for steps up to 10 deg
    return float(abs(cos_a[1] * sin_a[0] - sin_a[1] * cos_a[0])) if cos_a.size > 1 else 1.0


def segment_scan(ranges_m: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray, params: LegParams,
                 range_min_m: float = 0.0, range_max_m: float = math.inf, extras: bool = True) -> Segments:
    """Paper 6.1 segmentation and the per-segment features (compiled loop, leg_segments).

    extras: every feature of every segment; False: the shape features (columns 6+) only for the
    segments passing the gate of `params` (the others keep zeros there)."""
    r = ranges_m if ranges_m.dtype == np.float64 else ranges_m.astype(np.float64)
    lo = range_min_m if range_min_m > 0.0 else 0.0
    far = range_max_m if math.isfinite(range_max_m) else 1e3
    first, last, feats, centre, gated = segment_features_kernel(
        r, cos_a, sin_a, _increment(cos_a, sin_a), float(lo), float(range_max_m), float(far), params.jump_m,
        params.euclid_m, params.max_gap_beams, JUMP_CAP_M, _gate_array(params), SHAPE_ALL if extras else SHAPE_GATED)
    return Segments(first, last, feats, centre, gated)


def gate(features: np.ndarray, p: LegParams) -> np.ndarray:
    """The paper's classification rule (6.1) as a boolean mask over feature rows."""
    f = features
    return ((f[:, 0] >= p.min_points) & (f[:, 1] < p.max_mean_range_m) & (f[:, 2] < p.max_std_m)
            & (f[:, 3] > p.min_width_m) & (f[:, 3] < p.max_width_m)
            & (f[:, 4] > p.min_jump_max_m) & (f[:, 5] > p.min_jump_min_m))


def gate_rows(features: np.ndarray, p: LegParams) -> np.ndarray:
    """Indices of the rows passing the rule (same as flatnonzero(gate(...)), compiled)."""
    return gate_kernel(features, float(p.min_points), p.max_mean_range_m, p.max_std_m, p.min_width_m,
                       p.max_width_m, p.min_jump_max_m, p.min_jump_min_m)


def pair_legs(leg_xy: np.ndarray, max_distance_m: float) -> tuple[tuple[int, int], ...]:
    """Paper 6.1 grouping: greedy, closest pair first, each leg in at most one pair (< max distance)."""
    k = len(leg_xy)
    if k < 2:
        return ()
    if k <= 12:  # plain Python beats numpy call overhead for the usual handful of legs
        pts = leg_xy.tolist()
        cand = []
        for i in range(k):
            xi, yi = pts[i]
            for j in range(i + 1, k):
                dij = math.hypot(xi - pts[j][0], yi - pts[j][1])
                if dij < max_distance_m:
                    cand.append((dij, i, j))
        cand.sort()
        used_: set[int] = set()
        out = []
        for _, i, j in cand:
            if i not in used_ and j not in used_:
                used_.update((i, j))
                out.append((i, j))
        return tuple(out)
    d = np.hypot(leg_xy[:, None, 0] - leg_xy[None, :, 0], leg_xy[:, None, 1] - leg_xy[None, :, 1])
    iu, ju = np.triu_indices(k, 1)
    dd = d[iu, ju]
    close = np.flatnonzero(dd < max_distance_m)
    if close.size == 0:
        return ()
    order = close[np.argsort(dd[close], kind="stable")]
    used: set[int] = set()
    pairs = []
    for o in order.tolist():
        i, j = int(iu[o]), int(ju[o])
        if i in used or j in used:
            continue
        used.add(i)
        used.add(j)
        pairs.append((i, j))
    return tuple(pairs)


def _leg_cov(x: float, y: float, std: float, width: float, p: LegParams) -> tuple[float, float, float]:
    rng = math.hypot(x, y)
    c, s = (x / rng, y / rng) if rng > 0 else (1.0, 0.0)
    a = p.range_sigma_m ** 2 + std * std                       # along the beam
    b = (rng * p.bearing_sigma_rad) ** 2 + width * width / 12.0  # across
    return a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c


_PERCEPT_KEYS = frozenset({"bearing_rad", "range_m", "is_pair", "x_m", "y_m", "covariance", "width_m", "score"})
_COV_KEYS = frozenset({"xx_m2", "xy_m2", "yy_m2"})


def _plain_defaults(cls, given: frozenset) -> dict | None:
    """Defaults of the fields the detector does not set, or None if one has none or a factory."""
    out = {}
    for name, f in cls.model_fields.items():
        if name in given:
            continue
        if f.is_required() or f.default_factory is not None:
            return None
        out[name] = f.default
    return out if given <= set(cls.model_fields) else None


_PERCEPT_DEFAULTS = _plain_defaults(LegPercept, _PERCEPT_KEYS)
_COV_DEFAULTS = _plain_defaults(Covariance2, _COV_KEYS)


def _percept(x: float, y: float, cov: tuple[float, float, float], is_pair: bool, width: float,
             score: float) -> LegPercept:
    # values are valid by construction (atan2 in [-pi, pi], cov PSD): skip pydantic validation
    xx, xy, yy = cov
    return construct_trusted(LegPercept, {
        "bearing_rad": math.atan2(y, x), "range_m": math.hypot(x, y), "is_pair": is_pair, "x_m": x, "y_m": y,
        "covariance": construct_trusted(Covariance2, {"xx_m2": xx, "xy_m2": xy, "yy_m2": yy}, _COV_DEFAULTS),
        "width_m": width, "score": min(max(score, 0.0), 1.0)}, _PERCEPT_DEFAULTS)


def make_percepts(leg_xy: np.ndarray, leg_feats: np.ndarray, leg_score: np.ndarray,
                  pairs: Sequence[tuple[int, int]], p: LegParams) -> tuple[LegPercept, ...]:
    """Percepts = every pair plus every single leg not in a pair (paper 6.1)."""
    xy = leg_xy.tolist()
    std = leg_feats[:, 2].tolist()
    width = leg_feats[:, 3].tolist()
    score = leg_score.tolist()
    covs = [_leg_cov(xy[i][0], xy[i][1], std[i], width[i], p) for i in range(len(xy))]
    out = []
    paired: set[int] = set()
    for i, j in pairs:
        paired.add(i)
        paired.add(j)
        cx = 0.5 * (xy[i][0] + xy[j][0])
        cy = 0.5 * (xy[i][1] + xy[j][1])
        cov = tuple(0.25 * (a + b) for a, b in zip(covs[i], covs[j]))
        sep = math.hypot(xy[i][0] - xy[j][0], xy[i][1] - xy[j][1])
        out.append(_percept(cx, cy, cov, True, sep, min(score[i], score[j])))  # type: ignore[arg-type]
    for i in range(len(xy)):
        if i not in paired:
            out.append(_percept(xy[i][0], xy[i][1], covs[i], False, width[i], score[i]))
    return tuple(out)


class LegDetector:
    """Paper 6.1 leg detector; with a classifier, the paper rule becomes a loose gate before it."""

    def __init__(self, params: LegParams | None = None, classifier: SegmentClassifier | None = None,
                 name: str = "", all_features: bool = False, motion: ScanMotion | None = None):
        self.params = params if params is not None else (LEARNED_GATES if classifier else PAPER_PARAMS)
        self.classifier = classifier
        self.name = name or ("learned" if classifier is not None else "paper")
        self.all_features = all_features  # compute every feature even without a classifier
        # the motion columns (leg_motion) after the segment features, for a classifier trained with them:
        # the detector then remembers the last scans, and a scan without a stamp gets NO_MOTION
        self.motion = motion
        self._geom_key: tuple | None = None
        self._angles_ref: np.ndarray | None = None
        self._cos = self._sin = np.zeros(0)
        self._inc = 1.0
        # compiled classifier arrays when the classifier is a flattened tree ensemble
        self._trees = classifier.kernel_args() if isinstance(classifier, TreeEnsemble) else None
        self._knots = (classifier.knots_x, classifier.knots_y) if isinstance(classifier, TreeEnsemble) else None
        pp = self.params
        self._floor = min(pp.candidate_min_score, pp.score_threshold, pp.pair_score_threshold)
        self._raw_floor = classifier.raw_floor(self._floor) if isinstance(classifier, TreeEnsemble) else -math.inf
        # The pair rule's lower floor matters only for a segment with a possible partner: the kernel
        # scores a segment without a leg-sized neighbour within 0.5 m (feature near_0.5m, which counts
        # every gated segment when the gates are inside the context's leg size) only down to the
        # higher floor, so its trees stop early (bench legs: 42 -> 30 us per 361-beam scan).
        self._near_col = -1
        self._floor_alone, self._raw_floor_alone = self._floor, self._raw_floor
        if (isinstance(classifier, TreeEnsemble) and pp.pair_score_threshold < min(pp.score_threshold,
                                                                                     pp.candidate_min_score)
                and pp.pair_max_distance_m <= 0.5 and pp.max_width_m <= leg_segments.CONTEXT_MAX_WIDTH_M
                and pp.min_points >= 3):
            self._near_col = FEATURE_NAMES.index("near_0.5m")
            self._floor_alone = min(pp.candidate_min_score, pp.score_threshold)
            self._raw_floor_alone = classifier.raw_floor(self._floor_alone)
        self._gates = _gate_array(self.params)
        self._shape = SHAPE_ALL if all_features else (SHAPE_GATED if classifier is not None else SHAPE_NONE)
        # the whole compiled work of a scan in one call (a compiled kernel's call costs, and each array
        # it returns); a classifier other than a tree ensemble scores in Python after segmentation, and
        # one with motion columns between segmentation and scoring (the motion needs the segments)
        self._scan_kernel = None
        if (classifier is None or self._trees is not None) and motion is None:
            self._scan_kernel = leg_segments.ScanKernel(
                (pp.jump_m, pp.euclid_m, pp.max_gap_beams, JUMP_CAP_M), self._gates, self._shape, self._trees,
                self._knots, (self._raw_floor_alone, self._floor_alone, self._raw_floor, self._floor, self._near_col),
                (pp.score_threshold, pp.pair_score_threshold, pp.pair_max_distance_m)
                if self._trees is not None and self._floor < pp.score_threshold else None)
        # compile (or load numba's cache) now, not on the first scan; seconds, 0.0 if already done
        self.compile_s = leg_segments.compile_kernels()

    # ------------------------------------------------------------------ geometry cache
    def _trig_for_scan(self, n: int, angle_min: float, inc: float) -> None:
        key = (n, angle_min, inc)
        if key != self._geom_key:
            a = angle_min + inc * np.arange(n)
            self._cos, self._sin = np.cos(a), np.sin(a)
            self._inc = _increment(self._cos, self._sin)
            self._geom_key, self._angles_ref = key, None

    def _trig_for_angles(self, angles: np.ndarray, n: int) -> None:
        if angles is self._angles_ref and self._cos.size == n:
            return
        check_geometry(n, angles)
        self._cos, self._sin = np.cos(angles), np.sin(angles)
        self._inc = _increment(self._cos, self._sin)
        self._angles_ref, self._geom_key = angles, None

    # ------------------------------------------------------------------ entry points
    def detect(self, scan: LaserScan, laser_pose: tuple[float, float, float] | None = None) -> tuple[LegPercept, ...]:
        """Leg percepts of one LaserScan message (its validation already bounds the geometry);
        `laser_pose` (x, y, yaw in the odometry frame at the scan's stamp; None: a standing laser)
        removes the laser's own motion from the motion columns."""
        return self.detect_scan(scan, laser_pose).percepts

    def detect_scan(self, scan: LaserScan, laser_pose: tuple[float, float, float] | None = None) -> LegDetection:
        r = np.asarray(scan.ranges_m, dtype=np.float64)
        self._trig_for_scan(r.size, scan.angle_min_rad, scan.angle_increment_rad)
        return self._run(r, scan.range_min_m, scan.range_max_m, scan.stamp_ns * 1e-9, laser_pose)

    def detect_arrays(self, ranges_m: np.ndarray, angles_rad: np.ndarray,
                      range_min_m: float = 0.0, range_max_m: float = math.inf, stamp_s: float | None = None,
                      laser_pose: tuple[float, float, float] | None = None) -> tuple[LegPercept, ...]:
        return self.detect_detail(ranges_m, angles_rad, range_min_m, range_max_m, stamp_s, laser_pose).percepts

    def detect_detail(self, ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float = 0.0,
                      range_max_m: float = math.inf, stamp_s: float | None = None,
                      laser_pose: tuple[float, float, float] | None = None) -> LegDetection:
        """Like detect_arrays, with the segments, legs and pairs (for evaluation and drawing). A
        detector with motion columns needs the scans in time order with their stamps (stamp_s None:
        this scan gets no motion and is not remembered)."""
        r = np.asarray(ranges_m, dtype=np.float64)
        if r.ndim != 1:
            raise ScanError(f"ranges must be 1-D, got shape {r.shape}")
        a = angles_rad if isinstance(angles_rad, np.ndarray) else np.asarray(angles_rad, np.float64)
        self._trig_for_angles(a, r.size)
        return self._run(r, range_min_m, range_max_m, stamp_s, laser_pose)

    def _run(self, r: np.ndarray, range_min_m: float, range_max_m: float, stamp_s: float | None = None,
             laser_pose: tuple[float, float, float] | None = None) -> LegDetection:
        p = self.params
        if r.size == 0:
            if self.motion is not None:
                self.motion.features(np.zeros((0, 2)), np.zeros((0, 2)), stamp_s, laser_pose)
            return LegDetection(_EMPTY_SEGMENTS, np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros(0), (), ())
        lo = range_min_m if range_min_m > 0.0 else 0.0
        far = range_max_m if math.isfinite(range_max_m) else 1e3
        if self._scan_kernel is not None:
            if not (r.flags.c_contiguous and r.flags.writeable and r.flags.aligned):
                r = r.copy()
            first, last, feats, centre, gated, cand, score, is_leg = self._scan_kernel.run(
                r, self._cos, self._sin, self._inc, float(lo), float(range_max_m), float(far))
            return self._legs(Segments(first, last, feats, centre, gated), cand, score, is_leg)
        first, last, feats, centre, cand = segment_features_kernel(
            r, self._cos, self._sin, self._inc, float(lo), float(range_max_m), float(far), p.jump_m, p.euclid_m,
            p.max_gap_beams, JUMP_CAP_M, self._gates, self._shape)
        seg = Segments(first, last, feats, centre, cand)
        is_leg = None
        scored = feats
        if self.motion is not None:
            ok = np.isfinite(r) & (r > lo) & (r <= range_max_m)
            moved = self.motion.features(centre[cand], np.column_stack([r[ok] * self._cos[ok], r[ok] * self._sin[ok]]),
                                         stamp_s, laser_pose)
            scored = np.full((feats.shape[0], feats.shape[1] + moved.shape[1]), NO_MOTION)
            scored[:, :feats.shape[1]] = feats
            scored[cand, feats.shape[1]:] = moved
        if cand.size and self.classifier is not None:
            floor = self._floor
            if self._trees is not None:
                cand, score = score_kernel(scored, cand, *self._trees, self._raw_floor_alone,  # type: ignore[misc]
                                           *self._knots, self._floor_alone, self._raw_floor, floor, self._near_col)
            else:
                prob = np.asarray(self.classifier.predict_proba(scored[cand]), np.float64)
                keep = prob >= floor
                cand, score = cand[keep], prob[keep]
            if floor < p.score_threshold:
                is_leg = leg_decision_kernel(centre, cand, score, p.score_threshold, p.pair_score_threshold,
                                             p.pair_max_distance_m)
        else:
            score = np.ones(cand.size)
        return self._legs(seg, cand, score, is_leg)

    def _legs(self, seg: Segments, cand: np.ndarray, score: np.ndarray, is_leg: np.ndarray | None) -> LegDetection:
        """Pairs and percepts of the scored rows `cand` (paper 6.1)."""
        p = self.params
        feats = seg.features
        leg_xy = seg.centre_xy[cand]
        if is_leg is None:
            pairs = pair_legs(leg_xy, p.pair_max_distance_m)
            percepts = make_percepts(leg_xy, feats[cand], score, pairs, p) if cand.size else ()
        else:
            pos = np.flatnonzero(is_leg)
            local = pair_legs(leg_xy[pos], p.pair_max_distance_m)
            percepts = make_percepts(leg_xy[pos], feats[cand[pos]], score[pos], local, p) if pos.size else ()
            pairs = tuple((int(pos[i]), int(pos[j])) for i, j in local)
        return LegDetection(seg, cand, leg_xy, score, pairs, percepts, is_leg)


def detect_legs(ranges_m: np.ndarray, angles_rad: np.ndarray,
                detector: "LegDetector | LegParams | None" = None) -> tuple[LegPercept, ...]:
    """Leg percepts of one scan given as arrays; detector None = the paper's rule."""
    if detector is None or isinstance(detector, LegParams):
        detector = LegDetector(detector)
    return detector.detect_arrays(ranges_m, angles_rad)
