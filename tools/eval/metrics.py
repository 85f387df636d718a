"""Tracking and following metrics as a library, apart from the tools that print them: CLEAR-MOT
(Bernardin & Stiefelhagen 2008) and IDF1 (Ristani et al. 2016) from per-frame ids and positions,
the one-to-one association of anchors to true people, and the following columns of the paper's
Tables 1 and 2 (section 7: lost, failure, grounded %, path length)."""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

# what the experiment reports of CLEAR-MOT (motmetrics' names)
EXPERIMENT_METRICS = ("mota", "motp", "num_switches", "idf1")


def distances(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """Euclidean distances (len(a), len(b)) between two sets of 2-D points, in their units."""
    a, b = np.asarray(a_xy, float).reshape(-1, 2), np.asarray(b_xy, float).reshape(-1, 2)
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def gated_distances(truth_xy: np.ndarray, hyp_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """The CLEAR-MOT distance matrix of one frame: metres, NaN (no match possible) beyond radius_m;
    zeros of the right shape when either side is empty (motmetrics' convention)."""
    n, k = len(truth_xy), len(hyp_xy)
    if not n or not k:
        return np.zeros((n, k))
    d = distances(truth_xy, hyp_xy)
    d[d > radius_m] = np.nan
    return d


def one_to_one(a_xy: np.ndarray, b_xy: np.ndarray, radius_m: float) -> list[tuple[int, int]]:
    """Pairs (i, j) of a minimum-cost one-to-one assignment (Hungarian) among the pairs closer than
    radius_m; farther pairs are never matched."""
    from scipy.optimize import linear_sum_assignment

    if not len(a_xy) or not len(b_xy):
        return []
    d = distances(a_xy, b_xy)
    rows, cols = linear_sum_assignment(np.where(d <= radius_m, d, 1e6))
    return [(int(i), int(j)) for i, j in zip(rows, cols) if d[i, j] <= radius_m]


def mot_events(frames: Iterable[tuple[Sequence, Sequence, np.ndarray]]):
    """CLEAR-MOT events (a motmetrics accumulator) of frames (object ids, hypothesis ids, gated
    distance matrix); object ids may be any hashable, they are numbered in order of appearance."""
    from anchorbot.tools.eval.mot_accumulator import FastMOTAccumulator

    acc = FastMOTAccumulator(auto_id=True)
    code: dict = {}
    for oids, hids, d in frames:
        acc.update([code.setdefault(o, len(code)) for o in oids], list(hids), d)
    return acc


def clear_mot(events, names: Sequence[str] = EXPERIMENT_METRICS) -> dict[str, float]:
    """motmetrics' figures (MOTA, MOTP in the distances' unit, switches, IDF1, ...) of the events."""
    import motmetrics as mm

    row = mm.metrics.create().compute(events, metrics=list(names), name="run").iloc[0]
    return {k: float(row[k]) for k in names}


def percent(flags: Sequence[bool]) -> float:
    """Share of true flags in percent; 0 for none."""
    return 100.0 * sum(flags) / len(flags) if flags else 0.0


def path_length_m(xy: np.ndarray) -> float:
    """Length of a polyline of (x, y) points in metres; 0 for fewer than two points."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


@dataclass(frozen=True)
class FollowOutcome:
    """How the anchor of interest followed the target over a run (paper section 7)."""

    lost: int  # times it stopped being the target's for at least lost_after_s after having been it
    switches: int  # changes of the anchor id of interest (to or from none included, none -> id not)
    followed_other: str | None  # the first other person followed for failure_after_s in a row


def follow_outcome(aoi: Iterable[tuple[int, object, str | None]], start_ns: int, lost_after_s: float,
                   failure_after_s: float, target: str = "P1") -> FollowOutcome:
    """Lost count, switches and failure from the anchor of interest over time: aoi is (stamp_ns,
    anchor id or None, the true person it is or None) in stamp order; items before start_ns are
    skipped. "Lost" is debounced: off the target for lost_after_s, once per stretch; a failure is
    the anchor of interest being the same other person for failure_after_s ("The robot lost P1
    and tried to follow Pk")."""
    lost, was_target, off_since = 0, False, None
    other_since: dict[str, int] = {}
    followed_other = None
    switches, prev_id = 0, None
    for s, aid, who in aoi:
        if s < start_ns:
            continue
        if aid != prev_id:
            switches += 1 if prev_id is not None else 0
            prev_id = aid
        if who == target:
            was_target, off_since = True, None
        else:
            if was_target and off_since is None:
                off_since = s
            if was_target and off_since is not None and s - off_since >= lost_after_s * 1e9:
                lost += 1
                was_target = False
        if who is not None and who != target:
            first = other_since.setdefault(who, s)
            if followed_other is None and s - first >= failure_after_s * 1e9:
                followed_other = who
        else:
            other_since.clear()
    return FollowOutcome(lost, switches, followed_other)
