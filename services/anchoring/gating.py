"""Compiled gating of the supervisor's scores (paper, section 5): the squared Mahalanobis distance
of every prediction x percept pair and the pairs inside the gate, in one loop.

The arithmetic is mahalanobis2's, operation for operation (fastmath off, so no reassociation or
fused multiply-add): the same distances bit for bit, without the ~25 numpy calls whose fixed cost
dominated small steps. numba-compiled with cache=True (the first process compiles once)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def gated_pairs_kernel(pred, finding, z, r, findable, gate_chi2):
    """pred (k, 6) x, y, cov xx, xy, yx, yy; finding (k,) bool; z (m, 2); r (m, 4); findable (m,)
    bool. Returns (row index, percept index, d^2) of the pairs with d^2 < gate that a component in
    find may take (find-description match), rows major, percepts ascending (np.nonzero order)."""
    k, m = pred.shape[0], z.shape[0]
    pi = np.empty(k * m, np.int64)
    pj = np.empty(k * m, np.int64)
    d2 = np.empty(k * m, np.float64)
    n = 0
    for i in range(k):
        mx, my = pred[i, 0], pred[i, 1]
        p0, p1, p2, p3 = pred[i, 2], pred[i, 3], pred[i, 4], pred[i, 5]
        fi = finding[i]
        for j in range(m):
            if fi and not findable[j]:
                continue
            a = p0 + r[j, 0]
            b = p1 + r[j, 1]
            c = p2 + r[j, 2]
            d = p3 + r[j, 3]
            det = a * d - b * c
            if not det > 1e-12:
                det = 1e-12
            dx = z[j, 0] - mx
            dy = z[j, 1] - my
            v = (d * dx * dx - (b + c) * dx * dy + a * dy * dy) / det
            if v < gate_chi2:
                pi[n] = i
                pj[n] = j
                d2[n] = v
                n += 1
    return pi[:n], pj[:n], d2[:n]


def warm_up() -> None:
    """Compile (or load from numba's cache) now rather than on the first scan."""
    gated_pairs_kernel(np.zeros((1, 6)), np.zeros(1, np.bool_), np.zeros((1, 2)), np.zeros((1, 4)),
                       np.ones(1, np.bool_), 1.0)
