"""Supervisor's overall selection (paper, section 5): A* == brute force == linear_sum_assignment."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.anchoring.assignment import NO_PERCEPT, assign, lsa_assignment
from tests.assignment_oracle import brute_force_assignment


def _matrix(seed: int, n: int, m: int, p_impossible: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1.0, 5.0, (n, m))
    s[rng.random((n, m)) < p_impossible] = -np.inf
    return s


def _valid(a, scores):
    used = [p for p in a.percept_of_anchor if p != NO_PERCEPT]
    assert len(used) == len(set(used))
    total = sum(scores[i, p] for i, p in enumerate(a.percept_of_anchor) if p != NO_PERCEPT)
    assert np.isclose(total, a.total_score)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 5), st.integers(0, 6), st.floats(0, 0.8))
def test_astar_equals_brute_force(seed, n, m, p_imp):
    s = _matrix(seed, n, m, p_imp)
    a = assign(s)
    _valid(a, s)
    assert np.isclose(a.total_score, brute_force_assignment(s).total_score)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(5, 30), st.integers(5, 60), st.floats(0, 0.95))
def test_astar_total_equals_linear_sum_assignment(seed, n, m, p_imp):
    s = _matrix(seed, n, m, p_imp)
    a = assign(s)
    _valid(a, s)
    assert np.isclose(a.total_score, lsa_assignment(s).total_score)


def test_node_budget_fallback_stays_exact():
    s = _matrix(7, 12, 14, 0.0)
    a = assign(s, node_budget=10)
    _valid(a, s)
    assert a.fallback_clusters >= 1
    assert np.isclose(a.total_score, lsa_assignment(s).total_score)


def test_no_percept_better_than_negative_score_and_clusters():
    s = np.array([[-1.0, -np.inf, -np.inf], [-np.inf, 2.0, 1.0], [-np.inf, 3.0, -np.inf]])
    a = assign(s)
    assert a.percept_of_anchor == (NO_PERCEPT, 2, 1) and np.isclose(a.total_score, 4.0)
    assert a.clusters == 1
    assert assign(np.zeros((0, 3))).percept_of_anchor == ()
    assert assign(np.zeros((2, 0))).percept_of_anchor == (NO_PERCEPT, NO_PERCEPT)
    assert assign(np.full((2, 2), np.nan)).percept_of_anchor == (NO_PERCEPT, NO_PERCEPT)
