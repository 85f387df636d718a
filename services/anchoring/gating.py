"""Gating of the supervisor's scores (paper, section 5): the squared Mahalanobis distance of every
prediction x percept pair and the pairs inside the gate.

The arithmetic is mahalanobis2's, operation for operation: the same distances bit for bit (Python
floats and numpy's elementwise operations are both IEEE doubles without fused multiply-add). Small
problems (the usual few anchors x few percepts) run as one loop on Python floats, which avoids the
~25 numpy calls whose fixed cost dominated small steps; larger ones as array operations. No numba:
its import and JIT cost the anchoring service ~100 MB resident (issue 15)."""
from __future__ import annotations

import numpy as np

LOOP_MAX_PAIRS = 48  # up to this many anchors x percepts the float loop is faster than numpy


def gated_pairs_kernel(pred, finding, z, r, findable, gate_chi2):
    """pred (k, 6) x, y, cov xx, xy, yx, yy; finding (k,) bool; z (m, 2); r (m, 4); findable (m,)
    bool. Returns (row index, percept index, d^2) of the pairs with d^2 < gate that a component in
    find may take (find-description match), rows major, percepts ascending (np.nonzero order)."""
    k, m = len(pred), len(z)
    if k * m <= LOOP_MAX_PAIRS:
        return _gated_pairs_loop(pred, finding, z, r, findable, gate_chi2)
    return _gated_pairs_arrays(pred, finding, z, r, findable, gate_chi2)


def _gated_pairs_loop(pred, finding, z, r, findable, gate_chi2):
    """gated_pairs_kernel as one loop on Python floats (small problems)."""
    pred_l, z_l, r_l = np.asarray(pred).tolist(), np.asarray(z).tolist(), np.asarray(r).reshape(-1, 4).tolist()
    finding_l, findable_l = np.asarray(finding).tolist(), np.asarray(findable).tolist()
    gate = float(gate_chi2)
    pi: list[int] = []
    pj: list[int] = []
    d2: list[float] = []
    for i, (mx, my, p0, p1, p2, p3) in enumerate(pred_l):
        fi = finding_l[i]
        for j, (zx, zy) in enumerate(z_l):
            if fi and not findable_l[j]:
                continue
            r0, r1, r2, r3 = r_l[j]
            a = p0 + r0
            b = p1 + r1
            c = p2 + r2
            d = p3 + r3
            det = a * d - b * c
            if not det > 1e-12:
                det = 1e-12
            dx = zx - mx
            dy = zy - my
            v = (d * dx * dx - (b + c) * dx * dy + a * dy * dy) / det
            if v < gate:
                pi.append(i)
                pj.append(j)
                d2.append(v)
    return np.array(pi, dtype=np.int64), np.array(pj, dtype=np.int64), np.array(d2, dtype=np.float64)


def _gated_pairs_arrays(pred, finding, z, r, findable, gate_chi2):
    """gated_pairs_kernel as array operations (mahalanobis2's, large problems)."""
    pred = np.asarray(pred, dtype=float)
    z = np.asarray(z, dtype=float)
    rc = np.asarray(r, dtype=float).reshape(-1, 4)
    a = pred[:, 2, None] + rc[None, :, 0]
    b = pred[:, 3, None] + rc[None, :, 1]
    c = pred[:, 4, None] + rc[None, :, 2]
    d = pred[:, 5, None] + rc[None, :, 3]
    det = a * d - b * c
    det = np.where(det > 1e-12, det, 1e-12)
    dx = z[None, :, 0] - pred[:, 0, None]
    dy = z[None, :, 1] - pred[:, 1, None]
    v = (d * dx * dx - (b + c) * dx * dy + a * dy * dy) / det
    ok = (v < gate_chi2) & (~np.asarray(finding, dtype=bool)[:, None] | np.asarray(findable, dtype=bool)[None, :])
    pi, pj = np.nonzero(ok)
    return pi.astype(np.int64), pj.astype(np.int64), v[pi, pj]
