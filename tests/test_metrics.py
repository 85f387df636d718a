"""tools/eval/metrics.py on hand-computed cases: gated distances, the one-to-one association (not
greedy), CLEAR-MOT and IDF1 of three frames, and the paper's following figures (lost, switches,
failure) of a hand-made anchor-of-interest timeline."""
from __future__ import annotations

import math

import numpy as np
import pytest

from anchorbot.tools.eval import metrics

S = 1_000_000_000  # ns per second


def test_gated_distances_are_nan_beyond_the_gate_and_zeros_when_a_side_is_empty():
    d = metrics.gated_distances(np.array([[0.0, 0.0], [3.0, 0.0]]), np.array([[0.0, 0.5], [3.0, 1.0]]), 0.75)
    assert d[0, 0] == pytest.approx(0.5)
    assert np.isnan(d[0, 1]) and np.isnan(d[1, 0]) and np.isnan(d[1, 1])  # 1.0 m and more: no match
    assert metrics.gated_distances(np.zeros((0, 2)), np.array([[1.0, 1.0]]), 0.75).shape == (0, 1)
    assert metrics.gated_distances(np.array([[1.0, 1.0]]), np.zeros((0, 2)), 0.75).tolist() == [[]]


def test_one_to_one_is_the_minimum_cost_assignment_not_the_greedy_nearest():
    # nearest pair first (a1-b0, 0.05 m) would leave a0 with b1 at 1.2 m (beyond the gate): one pair;
    # the assignment takes a0-b0 (0.45) and a1-b1 (0.7): two pairs
    a = np.array([[0.0, 0.0], [0.5, 0.0]])
    b = np.array([[0.45, 0.0], [1.2, 0.0]])
    assert metrics.one_to_one(a, b, 0.75) == [(0, 0), (1, 1)]
    assert metrics.one_to_one(a, b, 0.5) == [(1, 0)]  # a1-b1 (0.7) beyond a 0.5 m gate: one pair, the nearer
    assert metrics.one_to_one(a, np.zeros((0, 2)), 0.75) == []


def test_clear_mot_and_idf1_of_three_hand_made_frames():
    nan = math.nan
    frames = [
        (["A", "B"], [1, 2], np.array([[0.1, nan], [nan, 0.2]])),  # both matched
        (["A", "B"], [1], np.array([[0.3], [nan]])),  # B missed
        (["A", "B"], [2, 3], np.array([[nan, 0.1], [0.1, nan]])),  # A now on 3: one switch
    ]
    m = metrics.clear_mot(metrics.mot_events(frames),
                          ("mota", "motp", "num_switches", "num_misses", "num_false_positives", "idf1"))
    assert m["num_misses"] == 1 and m["num_false_positives"] == 0 and m["num_switches"] == 1
    assert m["mota"] == pytest.approx(1 - (1 + 0 + 1) / 6)  # 6 objects
    assert m["motp"] == pytest.approx((0.1 + 0.2 + 0.3 + 0.1 + 0.1) / 5)
    # IDF1: A<->1 (frames 1, 2) and B<->2 (frames 1, 3): 4 ID true positives of 6 truths, 5 hypotheses
    assert m["idf1"] == pytest.approx(2 * 4 / (6 + 5))


def test_a_false_positive_counts_against_mota():
    frames = [(["A"], [1, 2], np.array([[0.0, math.nan]]))]
    m = metrics.clear_mot(metrics.mot_events(frames), ("mota", "num_false_positives"))
    assert m["num_false_positives"] == 1 and m["mota"] == pytest.approx(0.0)


def test_percent_and_path_length():
    assert metrics.percent([True, False, True, True]) == 75.0
    assert metrics.percent([]) == 0.0
    assert metrics.path_length_m(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    assert metrics.path_length_m(np.array([[1.0, 1.0]])) == 0.0


def test_follow_outcome_counts_debounced_losses_switches_and_the_first_other_followed():
    aoi = [(0, 1, "P1"), (S // 2, 1, "P1"),
           (1 * S, 2, "P2"), (3 * S // 2, 2, "P2"), (21 * S // 10, 2, "P2"),  # off P1 1.1 s: lost 1
           (3 * S, 1, "P1"),
           (4 * S, None, None),  # off again (no anchor of interest) ...
           (5 * S, 3, "P3"),  # ... 1 s later: lost 2; P3 followed from here
           (10 * S, 3, "P3"), (105 * S // 10, 3, "P3")]  # 5.5 s on P3: the failure
    out = metrics.follow_outcome(aoi, 0, lost_after_s=1.0, failure_after_s=5.0)
    assert out == metrics.FollowOutcome(lost=2, switches=3, followed_other="P3")  # 1->2, 2->1, 1->none
    # P3 for 5.0 s only (to 10 s): no failure yet; before start_ns nothing counts
    assert metrics.follow_outcome(aoi[:-1], 0, 1.0, 5.0).followed_other == "P3"  # 10 - 5 = 5.0 >= 5
    assert metrics.follow_outcome(aoi[:-1], 0, 1.0, 5.5).followed_other is None
    assert metrics.follow_outcome(aoi, 4 * S, 1.0, 5.0) == metrics.FollowOutcome(0, 0, "P3")


def test_a_short_stretch_off_the_target_is_not_lost():
    aoi = [(0, 1, "P1"), (S, 2, "P2"), (19 * S // 10, 1, "P1"), (3 * S, 1, "P1")]
    assert metrics.follow_outcome(aoi, 0, 1.0, 5.0) == metrics.FollowOutcome(lost=0, switches=2, followed_other=None)


def test_following_another_person_only_counts_in_one_stretch():
    # P2 for 3 s, P1, then P2 again for 3 s: never 5 s in a row, no failure
    aoi = [(0, 1, "P1"), (S, 2, "P2"), (4 * S, 2, "P2"), (5 * S, 1, "P1"), (6 * S, 2, "P2"), (9 * S, 2, "P2")]
    assert metrics.follow_outcome(aoi, 0, 1.0, 5.0).followed_other is None
