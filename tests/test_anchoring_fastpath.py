"""The supervisor's fast paths equal the reference formulas: the gate (float loop and arrays) vs
mahalanobis2 (bit for bit), closed-form 2x2 fusion vs the matrix form (to rounding), stacked frame changes vs
robot_to_odom (bit for bit), the find test on floats vs match over the grounding relation."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.anchoring import gating
from anchorbot.services.anchoring.component_anchor import (
    find_matches,
    find_matches_fast,
    grounding_relation,
    mahalanobis2,
)
from anchorbot.services.anchoring.composition_model import CompositionModel
from anchorbot.services.anchoring.frame import robot_to_odom, robot_to_odom_many
from anchorbot.services.anchoring.fusion_list import FACE, LEGS
from anchorbot.services.anchoring.fusion_model import fuse_gaussian, fuse_gaussian_2d
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, Pose2D


def _spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    a = rng.normal(size=(2, 2)) * scale
    c = a @ a.T + np.eye(2) * 1e-4
    return 0.5 * (c + c.T)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 8), st.integers(1, 12))
def test_gate_equals_mahalanobis2_bit_for_bit(seed, k, m):
    rng = np.random.default_rng(seed)
    pred = np.hstack([rng.normal(size=(k, 2)), np.stack([_spd(rng, 0.3).ravel() for _ in range(k)])])
    z = rng.normal(size=(m, 2))
    r = np.stack([_spd(rng, 0.1).ravel() for _ in range(m)])
    finding, findable = rng.random(k) < 0.3, rng.random(m) < 0.5
    d2 = mahalanobis2(pred[:, :2], pred[:, 2:].reshape(-1, 2, 2), z, r.reshape(-1, 2, 2))
    ri, rj = np.nonzero((d2 < 9.21) & (~finding[:, None] | findable[None, :]))
    for kernel in (gating.gated_pairs_kernel, gating._gated_pairs_loop, gating._gated_pairs_arrays):
        pi, pj, dv = kernel(pred, finding, z, r, findable, 9.21)
        assert np.array_equal(pi, ri) and np.array_equal(pj, rj) and np.array_equal(dv, d2[ri, rj])


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_closed_form_fusion_equals_matrix_form(seed):
    rng = np.random.default_rng(seed)
    p, r = _spd(rng, rng.uniform(0.01, 2.0)), _spd(rng, rng.uniform(0.01, 1.0))
    mean, z = rng.normal(size=2), rng.normal(size=2)
    ref_m, ref_c = fuse_gaussian(mean, p, z, r)
    got = fuse_gaussian_2d((*mean.tolist(), *p.ravel().tolist()), (*z.tolist(), *r.ravel().tolist()))
    assert got is not None
    assert np.allclose(got[:2], ref_m, rtol=0, atol=1e-9) and np.allclose(np.reshape(got[2:], (2, 2)), ref_c, rtol=0, atol=1e-9)


def test_closed_form_fusion_declines_a_singular_sum():
    assert fuse_gaussian_2d((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0, 0.0, 0.0)) is None


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10))
def test_stacked_frame_change_equals_robot_to_odom_bit_for_bit(seed, m):
    rng = np.random.default_rng(seed)
    pose = Pose2D(*(rng.normal(size=3) * [3.0, 3.0, 2.0]).tolist())
    xy, cov = rng.normal(size=(m, 2)) * 3.0, np.stack([_spd(rng, 0.2) for _ in range(m)])
    mean, c = robot_to_odom_many(xy, cov, pose)
    for j in range(m):
        m1, c1 = robot_to_odom(tuple(xy[j]), cov[j], pose)
        assert np.array_equal(m1, mean[j]) and np.array_equal(c1, c[j])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.booleans()), max_size=12))
def test_find_on_floats_equals_match_over_g(pts):
    p = AnchoringParameters()
    legs = [LegPercept(x, y, is_pair=b) for x, y, b in pts]
    fast = find_matches_fast(LEGS, [lp.bearing_rad for lp in legs], [lp.range_m for lp in legs],
                             [lp.is_pair for lp in legs], p)
    assert fast == find_matches(legs, LEGS, grounding_relation(p)).tolist()
    faces = [FacePercept(math.atan2(y, x), math.hypot(x, y), 1.6) for x, y, _ in pts]
    fast = find_matches_fast(FACE, [f.bearing_rad for f in faces], [f.distance_m for f in faces], None, p)
    assert fast == find_matches(faces, FACE, grounding_relation(p)).tolist()


def test_pairwise_composition_test_equals_the_matrix():
    rng = np.random.default_rng(3)
    comp = CompositionModel(AnchoringParameters())
    pb, pd, ph = rng.uniform(-1, 1, 6), rng.uniform(0.5, 4, 6), np.where(rng.random(6) < 0.5, np.nan, 1.7)
    b, r, h = rng.uniform(-1, 1, 9), rng.uniform(0.5, 4, 9), rng.uniform(0.9, 2.2, 9)
    for component, heights in ((LEGS, None), (FACE, h)):
        full = comp.consistent(component, pb, pd, ph, b, r, heights)
        i, j = np.meshgrid(np.arange(6), np.arange(9), indexing="ij")
        pairs = comp.consistent_pairs(component, pb[i.ravel()], pd[i.ravel()], ph[i.ravel()], b[j.ravel()],
                                      r[j.ravel()], None if heights is None else heights[j.ravel()])
        assert np.array_equal(full.ravel(), pairs)
