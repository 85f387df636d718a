"""Compiled per-beam core of the leg detector: segmentation + segment features, gate, tree scores.

One pass over the beams cuts the scan into segments (paper 6.1: a range jump > jump_m; the learned
preset: Euclidean gap between consecutive valid points > euclid_m, as Leigh et al.'s
cluster_dist_euclid, bridging up to max_gap_beams no-return beams), a second pass per segment
computes its features. numba-compiled (cache=True: the first process compiles once, ~seconds, and
later ones load the cached machine code); `compile_kernels()` warms them up and says how long it took.
The definitions of every feature are in leg_detection's module docstring.
"""
from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

# Feature columns (order is the model file's contract; see leg_detection.FEATURE_NAMES)
N_FEATURES = 20
# neighbour-context: nearest other leg-sized segment centroid, capped
CONTEXT_CAP_M = 1.0
CONTEXT_MAX_WIDTH_M = 0.45
RADIUS_CAP_M = 1.0


@njit(cache=True, fastmath=False)
def segment_features_kernel(r, cos_a, sin_a, inc, lo, hi, far, jump_m, euclid_m, max_gap, cap):
    """(first, last, features (m x N_FEATURES), centre (m x 2)) of one scan; see module docstring."""
    nb = r.shape[0]
    starts = np.empty(nb, np.int64)
    ends = np.empty(nb, np.int64)
    valid = np.zeros(nb, np.bool_)
    for i in range(nb):
        ri = r[i]
        valid[i] = ri > lo and ri <= hi and ri < np.inf
    m = 0
    prev = -1
    e2 = euclid_m * euclid_m
    for i in range(nb):
        if not valid[i]:
            continue
        if prev < 0:
            starts[m] = i
        else:
            brk = i - prev - 1 > max_gap or abs(r[i] - r[prev]) > jump_m
            if not brk and euclid_m > 0.0:
                dx = r[i] * cos_a[i] - r[prev] * cos_a[prev]
                dy = r[i] * sin_a[i] - r[prev] * sin_a[prev]
                brk = dx * dx + dy * dy > e2
            if brk:
                ends[m] = prev
                m += 1
                starts[m] = i
        prev = i
    if prev >= 0:
        ends[m] = prev
        m += 1
    feats = np.zeros((m, N_FEATURES))
    centre = np.zeros((m, 2))
    for k in range(m):
        s = starts[k]
        e = ends[k]
        n = 0
        sr = 0.0
        srr = 0.0
        rmin = np.inf
        # coordinates relative to the first point (numerically stable second moments)
        x0 = r[s] * cos_a[s]
        y0 = r[s] * sin_a[s]
        sx = 0.0
        sy = 0.0
        sxx = 0.0
        syy = 0.0
        sxy = 0.0
        sxz = 0.0
        syz = 0.0
        sz = 0.0
        bnd = 0.0
        bnd2 = 0.0
        px = 0.0
        py = 0.0
        for i in range(s, e + 1):
            if not valid[i]:
                continue
            ri = r[i]
            x = ri * cos_a[i] - x0
            y = ri * sin_a[i] - y0
            n += 1
            sr += ri
            srr += ri * ri
            if ri < rmin:
                rmin = ri
            z = x * x + y * y
            sx += x
            sy += y
            sxx += x * x
            syy += y * y
            sxy += x * y
            sxz += x * z
            syz += y * z
            sz += z
            if n > 1:
                st = math.sqrt((x - px) ** 2 + (y - py) ** 2)
                bnd += st
                bnd2 += st * st
            px = x
            py = y
        fn = float(n)
        mean = sr / fn
        cx = sx / fn
        cy = sy / fn
        ex = px  # last point relative to the first
        ey = py
        gx = cx + x0
        gy = cy + y0
        cn = math.sqrt(gx * gx + gy * gy)
        if cn == 0.0:
            cn = 1.0
        ux = gx / cn
        uy = gy / cn
        width = abs(ex * uy - ey * ux)
        # neighbour jumps (raw adjacent beams; no return / scan edge = far), capped
        rb = r[s - 1] if s > 0 and valid[s - 1] else far
        ra = r[e + 1] if e + 1 < nb and valid[e + 1] else far
        d1 = min(rb - r[s], cap)
        d2 = min(ra - r[e], cap)
        vxx = max(sxx / fn - cx * cx, 0.0)
        vyy = max(syy / fn - cy * cy, 0.0)
        vxy = sxy / fn - cx * cy
        half_tr = 0.5 * (vxx + vyy)
        disc = math.sqrt(0.25 * (vxx - vyy) ** 2 + vxy * vxy)
        line_rms = math.sqrt(max(half_tr - disc, 0.0))
        f = feats[k]
        f[0] = fn
        f[1] = mean
        f[2] = math.sqrt(max(srr / fn - mean * mean, 0.0))
        f[3] = width
        f[4] = max(d1, d2)
        f[5] = min(d1, d2)
        f[6] = math.sqrt(ex * ex + ey * ey)
        f[7] = bnd
        f[8] = line_rms
        f[9] = math.sqrt(half_tr + disc)
        f[10] = (0.5 * ex - cx) * ux + (0.5 * ey - cy) * uy
        f[11] = mean - rmin
        f[12] = fn / (width / (max(mean, 1e-6) * max(inc, 1e-9)) + 1.0)
        f[13] = fn * mean * inc
        # circle (Kasa algebraic fit: x^2 + y^2 + a x + b y + c = 0), radius capped (lines)
        rad = RADIUS_CAP_M
        crms = line_rms
        if n >= 3:
            a11 = sxx
            a12 = sxy
            a13 = sx
            a22 = syy
            a23 = sy
            a33 = fn
            b1 = -sxz
            b2 = -syz
            b3 = -sz
            det = (a11 * (a22 * a33 - a23 * a23) - a12 * (a12 * a33 - a23 * a13)
                   + a13 * (a12 * a23 - a22 * a13))
            if abs(det) > 1e-18:
                da = (b1 * (a22 * a33 - a23 * a23) - a12 * (b2 * a33 - a23 * b3) + a13 * (b2 * a23 - a22 * b3))
                db = (a11 * (b2 * a33 - a23 * b3) - b1 * (a12 * a33 - a23 * a13) + a13 * (a12 * b3 - b2 * a13))
                dc = (a11 * (a22 * b3 - b2 * a23) - a12 * (a12 * b3 - b2 * a13) + b1 * (a12 * a23 - a22 * a13))
                aa = da / det
                bb = db / det
                cc = dc / det
                ccx = -0.5 * aa
                ccy = -0.5 * bb
                rr2 = ccx * ccx + ccy * ccy - cc
                if rr2 > 0.0 and rr2 < RADIUS_CAP_M * RADIUS_CAP_M:
                    rad = math.sqrt(rr2)
                    acc = 0.0
                    for i in range(s, e + 1):
                        if valid[i]:
                            x = r[i] * cos_a[i] - x0 - ccx
                            y = r[i] * sin_a[i] - y0 - ccy
                            q = math.sqrt(x * x + y * y) - rad
                            acc += q * q
                    crms = math.sqrt(acc / fn)
        f[14] = rad
        f[15] = crms
        f[16] = math.sqrt(max(bnd2 / (fn - 1.0) - (bnd / (fn - 1.0)) ** 2, 0.0)) if n > 1 else 0.0
        # inscribed angle at the interior points between the chords to the first and the last point
        if n >= 3:
            sa = 0.0
            saa = 0.0
            cnt = 0
            for i in range(s + 1, e):
                if valid[i]:
                    x = r[i] * cos_a[i] - x0
                    y = r[i] * sin_a[i] - y0
                    ang = abs(math.atan2(x * (ey - y) - y * (ex - x), -x * (ex - x) - y * (ey - y)))
                    sa += ang
                    saa += ang * ang
                    cnt += 1
            ma = sa / cnt
            f[17] = ma
            f[18] = math.sqrt(max(saa / cnt - ma * ma, 0.0))
        else:
            f[17] = math.pi
            f[18] = 0.0
        centre[k, 0] = gx
        centre[k, 1] = gy
    # local context: distance to the nearest other leg-sized segment (a possible second leg)
    for k in range(m):
        best = CONTEXT_CAP_M
        for j in range(m):
            if j != k and feats[j, 3] < CONTEXT_MAX_WIDTH_M and feats[j, 0] >= 3.0:
                d = math.sqrt((centre[k, 0] - centre[j, 0]) ** 2 + (centre[k, 1] - centre[j, 1]) ** 2)
                if d < best:
                    best = d
        feats[k, 19] = best
    return starts[:m].copy(), ends[:m].copy(), feats, centre


@njit(cache=True)
def gate_kernel(feats, min_points, max_mean, max_std, min_w, max_w, min_jmax, min_jmin):
    """Indices of the rows passing the paper's rule (6.1) with these thresholds."""
    m = feats.shape[0]
    out = np.empty(m, np.int64)
    k = 0
    for i in range(m):
        f = feats[i]
        if (f[0] >= min_points and f[1] < max_mean and f[2] < max_std and f[3] > min_w and f[3] < max_w
                and f[4] > min_jmax and f[5] > min_jmin):
            out[k] = i
            k += 1
    return out[:k].copy()


@njit(cache=True)
def oblivious_kernel(feats, rows, feature, threshold, leaf, bias):
    """Log-odds of boosted oblivious trees for feats[rows]: bias + sum_t leaf[t, bits_t(x)]."""
    t_n, depth = feature.shape
    out = np.empty(rows.shape[0])
    for q in range(rows.shape[0]):
        f = feats[rows[q]]
        z = bias
        for t in range(t_n):
            k = 0
            for d in range(depth):
                k = 2 * k + (1 if f[feature[t, d]] > threshold[t, d] else 0)
            z += leaf[t, k]
        out[q] = z
    return out


COMPILE_S: float | None = None


def compile_kernels() -> float:
    """Compile (or load from numba's cache) every kernel once; seconds it took in this process."""
    global COMPILE_S
    if COMPILE_S is not None:
        return 0.0
    t0 = time.perf_counter()
    a = np.linspace(-0.5, 0.5, 16)
    r = np.full(16, 2.0)
    first, last, feats, centre = segment_features_kernel(r, np.cos(a), np.sin(a), 0.066, 0.0, 10.0, 10.0,
                                                         0.075, 0.0, 0, 1.0)
    rows = gate_kernel(feats, 1.0, 8.0, 1.0, 0.0, 10.0, -10.0, -10.0)
    oblivious_kernel(feats, rows, np.zeros((1, 1), np.int64), np.zeros((1, 1)), np.zeros((1, 2)), 0.0)
    COMPILE_S = time.perf_counter() - t0
    return COMPILE_S
