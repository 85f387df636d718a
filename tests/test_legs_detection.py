"""Leg detection (paper 6.1): segmentation, features, rule, pairing, bad input, properties."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from anchorbot.common.messages import LaserScan, LegPercept
from anchorbot.services.base.leg_detection import (
    FEATURE_NAMES,
    PAPER_PARAMS,
    LegDetector,
    LegParams,
    ScanError,
    detect_legs,
    gate,
    pair_legs,
    segment_scan,
)
from anchorbot.services.base.leg_detection_reference import detect_legs_reference, segment_features

INC = math.radians(0.5)


def scene(legs: list[tuple[float, float]], n: int = 361, wall_m: float = 4.0, radius_m: float = 0.06,
          inc: float = INC, noise: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Ranges of a wall at wall_m with circular legs at (bearing, distance)."""
    a = -0.5 * inc * (n - 1) + inc * np.arange(n)
    r = np.full(n, wall_m) + np.random.default_rng(seed).normal(0, noise, n)
    for b, d in legs:
        cx, cy = d * math.cos(b), d * math.sin(b)
        proj = cx * np.cos(a) + cy * np.sin(a)
        disc = proj ** 2 - (cx * cx + cy * cy - radius_m ** 2)
        hit = (disc > 0) & (proj > 0)
        r[hit] = np.minimum(r[hit], proj[hit] - np.sqrt(disc[hit]))
    return r, a


def test_segmentation_breaks_at_jumps_and_no_returns():
    r = np.array([1.0, 1.01, 1.02, 1.2, 1.21, np.nan, 1.22, 1.23, 0.0, 2.0, np.inf, 2.0])
    a = np.arange(len(r)) * 0.01
    seg = segment_scan(r, np.cos(a), np.sin(a), PAPER_PARAMS)
    assert seg.first.tolist() == [0, 3, 6, 9, 11]
    assert seg.last.tolist() == [2, 4, 7, 9, 11]
    assert seg.features[:, 0].tolist() == [3, 2, 2, 1, 1]


def test_features_of_one_leg_in_front_of_wall():
    r, a = scene([(0.0, 1.5)])
    seg = segment_scan(r, np.cos(a), np.sin(a), PAPER_PARAMS)
    f = dict(zip(FEATURE_NAMES, seg.features[1]))   # wall left, leg, wall right
    assert f["n"] > 4 and abs(f["mean_m"] - 1.45) < 0.02
    assert 0.08 < f["width_m"] < 0.125              # a 12 cm leg seen from the front
    assert f["jump_max_m"] == pytest.approx(1.0)    # capped: wall 2.5 m behind
    assert f["jump_min_m"] > 0.9
    assert f["bulge_m"] > 0                          # convex towards the sensor
    assert gate(seg.features, PAPER_PARAMS).tolist() == [False, True, False]


def test_rule_rejects_wide_far_and_occluded_segments():
    p = PAPER_PARAMS
    row = np.array([[10, 1.5, 0.01, 0.1, 0.5, 0.3] + [0] * 7], float)
    assert gate(row, p)[0]
    for col, bad in ((0, 4), (1, 3.5), (2, 0.05), (3, 0.3), (3, 0.04), (4, 0.2), (5, -0.1)):
        b = row.copy()
        b[0, col] = bad
        assert not gate(b, p)[0], FEATURE_NAMES[col]
    assert gate(row, LegParams(max_width_m=0.05, min_width_m=0.0))[0] == False  # noqa: E712 configurable


def test_pairing_greedy_closest_first():
    xy = np.array([[1.0, 0.0], [1.0, 0.3], [1.0, 0.55], [3.0, 0.0]])
    assert pair_legs(xy, 0.5) == ((1, 2), )          # 0.25 apart wins over 0.3
    assert pair_legs(xy, 0.2) == ()
    many = np.random.default_rng(1).uniform(0, 3, (20, 2))   # numpy path for many legs
    got = pair_legs(many, 0.5)
    cand = sorted((math.dist(many[i], many[j]), i, j) for i in range(20) for j in range(i + 1, 20))
    used: set[int] = set()
    want = []
    for dij, i, j in cand:
        if dij < 0.5 and i not in used and j not in used:
            used.update((i, j))
            want.append((i, j))
    assert got == tuple(want) and len(got) > 2


def test_two_legs_make_one_pair_percept():
    r, a = scene([(0.1, 1.5), (0.25, 1.5)])
    ps = detect_legs(r, a)
    assert len(ps) == 1 and ps[0].is_pair
    p = ps[0]
    assert abs(p.bearing_rad - 0.175) < 0.02 and abs(p.range_m - 1.47) < 0.05
    assert p.covariance.xx_m2 > 0 and p.covariance.yy_m2 > 0
    LegPercept.model_validate(p.model_dump())        # constructed without validation, but valid


def test_single_leg_far_from_the_other_stays_single():
    r, a = scene([(-0.5, 1.5), (0.5, 2.0)])
    ps = detect_legs(r, a, PAPER_PARAMS)
    assert sorted(p.is_pair for p in ps) == [False, False]


@pytest.mark.parametrize("bad", [np.nan, np.inf, 0.0, -1.0])
def test_no_return_values_never_make_legs(bad):
    r = np.full(361, bad)
    a = -1.5 + INC * np.arange(361)
    assert detect_legs(r, a) == ()
    r2, a2 = scene([(0.0, 1.5)])
    r2[170:190] = bad                                # blank the leg
    assert all(abs(p.bearing_rad) > 0.1 for p in detect_legs(r2, a2))


def test_empty_scan_gives_no_percepts():
    assert detect_legs(np.zeros(0), np.zeros(0)) == ()
    scan = LaserScan(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=0.01, range_max_m=10.0, ranges_m=[])
    assert LegDetector().detect(scan) == ()


@pytest.mark.parametrize("angles,msg", [
    (np.zeros(5), "ranges but"),
    (np.array([0.0, 0.1, np.nan, 0.3, 0.4, 0.5]), "NaN"),
    (np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.0]), "positive"),
    (np.array([0.0, 0.1, 0.1, 0.2, 0.3, 0.4]), "positive"),
    (np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.5]), "absurd"),
])
def test_bad_geometry_raises_scan_error(angles, msg):
    with pytest.raises(ScanError, match=msg):
        LegDetector().detect_arrays(np.ones(6), angles)


def test_scan_error_is_a_value_error_and_scan_message_rejects_bad_increment():
    assert issubclass(ScanError, ValueError)
    for inc in (-0.01, 0.0, 1.0, math.inf):
        with pytest.raises(ValidationError):
            LaserScan(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=inc, range_max_m=10.0, ranges_m=[1, 2])


def test_fast_matches_reference_on_synthetic_scene():
    r, a = scene([(0.1, 1.5), (0.25, 1.6), (-0.6, 2.5)], noise=0.005)
    d = LegDetector(all_features=True).detect_detail(r, a)
    ref = segment_features(r.tolist(), a.tolist(), PAPER_PARAMS)
    assert len(ref) == len(d.segments.first)
    np.testing.assert_allclose(np.array([f for _, _, f, _ in ref]), d.segments.features, rtol=1e-7, atol=1e-9)
    legs, pairs, percepts = detect_legs_reference(r.tolist(), a.tolist())
    assert_same_percepts(percepts, d.percepts)


def assert_same_percepts(ref, fast, tol=1e-7):
    """Same percepts in the same order, numbers equal up to float rounding."""
    assert len(ref) == len(fast)
    for p, q in zip(ref, fast):
        assert p.is_pair == q.is_pair
        np.testing.assert_allclose(
            [p.x_m, p.y_m, p.bearing_rad, p.range_m, p.width_m, p.score, p.covariance.xx_m2, p.covariance.xy_m2],
            [q.x_m, q.y_m, q.bearing_rad, q.range_m, q.width_m, q.score, q.covariance.xx_m2, q.covariance.xy_m2],
            rtol=tol, atol=tol)


# ---------------------------------------------------------------- properties

leg_lists = st.lists(st.tuples(st.floats(-1.2, 1.2), st.floats(0.6, 3.0)), min_size=1, max_size=4)


def _key(ps):
    return sorted((round(p.x_m, 6), round(p.y_m, 6), p.is_pair) for p in ps)


@settings(max_examples=40, deadline=None)
@given(leg_lists, st.floats(-0.5, 0.5))
def test_shifting_angle_origin_rotates_percepts(legs, delta):
    r, a = scene(legs)
    det = LegDetector()
    p0 = det.detect_arrays(r, a)
    p1 = LegDetector().detect_arrays(r, a + delta)
    assert len(p0) == len(p1)
    c, s = math.cos(delta), math.sin(delta)
    rotated = [(p.x_m * c - p.y_m * s, p.x_m * s + p.y_m * c, p.is_pair) for p in p0]
    got = sorted((p.x_m, p.y_m, p.is_pair) for p in p1)
    for (x0, y0, q0), (x1, y1, q1) in zip(sorted(rotated), got):
        assert abs(x0 - x1) < 1e-6 and abs(y0 - y1) < 1e-6 and q0 == q1


@settings(max_examples=40, deadline=None)
@given(leg_lists)
def test_reversed_beams_mirror_percepts(legs):
    r, a = scene(legs)
    p0 = LegDetector().detect_arrays(r, a)
    p1 = LegDetector().detect_arrays(r[::-1].copy(), -a[::-1])
    mirrored = sorted((round(p.x_m, 6), round(-p.y_m, 6), p.is_pair) for p in p0)
    assert mirrored == _key(p1)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from([np.nan, np.inf, 0.0, -0.5, 50.0]), min_size=0, max_size=400))
def test_no_return_beams_never_produce_percepts(values):
    r = np.array(values, dtype=float)
    a = INC * np.arange(len(r)) - 1.0
    assert LegDetector().detect_arrays(r, a, 0.02, 30.0) == ()


def test_euclidean_segmentation_bridges_dropouts_and_matches_reference():
    """Learned-preset segmentation: a no-return beam inside a leg does not split it (max_gap_beams),
    a 0.2 m step does (euclid_m 0.13), and the compiled features equal the plain-Python ones."""
    from anchorbot.services.base.leg_detection import LEARNED_GATES
    r, a = scene([(0.0, 1.5)], noise=0.002, seed=3)
    on_leg = np.flatnonzero(r < 2.0)
    r[on_leg[len(on_leg) // 2]] = np.nan
    paper = segment_scan(r, np.cos(a), np.sin(a), PAPER_PARAMS)
    learned = segment_scan(r, np.cos(a), np.sin(a), LEARNED_GATES)
    assert len(paper.first) == 4 and len(learned.first) == 3     # wall | leg | wall; paper splits the leg
    leg = learned.features[1]
    assert leg[FEATURE_NAMES.index("radius_m")] == pytest.approx(0.06, abs=0.02)
    assert leg[FEATURE_NAMES.index("circle_rms_m")] < 0.005
    ref = segment_features(r.tolist(), a.tolist(), LEARNED_GATES)
    assert [s[0] for s in ref] == learned.first.tolist()
    np.testing.assert_allclose(np.array([s[2] for s in ref]), learned.features, atol=1e-9)


def test_detector_compiles_at_construction():
    det = LegDetector()
    assert det.compile_s >= 0.0
    from anchorbot.services.base import leg_segments
    assert leg_segments.COMPILE_S is not None and leg_segments.COMPILE_S > 0.0
