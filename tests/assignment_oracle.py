"""The assignment list by enumeration, a test oracle for services/anchoring/assignment.py (paper,
section 5: the supervisor's best assignment of percepts to anchors) on small cases."""
from __future__ import annotations

import numpy as np

from anchorbot.services.anchoring.assignment import NO_PERCEPT, Assignment


def brute_force_assignment(scores: np.ndarray) -> Assignment:
    """Every assignment list enumerated (for tests on small cases)."""
    s = np.asarray(scores, dtype=float)
    s = np.where(np.isnan(s), -np.inf, s)
    n, m = s.shape
    best: tuple[float, tuple[int, ...]] = (0.0, (NO_PERCEPT,) * n)

    def rec(a: int, used: frozenset[int], acc: float, picks: tuple[int, ...]) -> None:
        nonlocal best
        if a == n:
            if acc > best[0]:
                best = (acc, picks)
            return
        rec(a + 1, used, acc, picks + (NO_PERCEPT,))
        for j in range(m):
            if j not in used and np.isfinite(s[a, j]):
                rec(a + 1, used | {j}, acc + s[a, j], picks + (j,))

    rec(0, frozenset(), 0.0, ())
    return Assignment(best[1], float(best[0]))
