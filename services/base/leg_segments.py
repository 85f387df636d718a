"""Compiled per-beam core of the leg detector: segmentation + segment features, gate, tree scores.

One pass over the beams cuts the scan into segments (paper 6.1: a range jump > jump_m; the learned
preset: Euclidean gap between consecutive valid points > euclid_m, as Leigh et al.'s
cluster_dist_euclid, bridging up to max_gap_beams no-return beams). The cheap features (count,
ranges, width, jumps, centroid) of every segment come from one loop over its points; the shape
features (after Arras et al., ICRA 2007 and Leigh et al., ICRA 2015: linearity, circularity,
radius, boundary length and regularity, curvature, angular difference, occlusion, context) only
for the segments that pass the gate (or every segment when asked), which keeps the scan cheap.
Compiled ahead of time (common/kernel_library, `anchorbot build-kernels`: the base then imports no
numba, about 110 MB resident less), else numba (cache=True) as before; `compile_kernels()` warms
them up and says how long it took. The detector calls scan_kernel, all of a scan in one call
(issue 15: a compiled call costs per call and per array it returns).
The definitions of every feature are in leg_detection's module docstring.
"""
from __future__ import annotations

import math
import time

import numpy as np

from anchorbot.common.kernel_library import kernel

# Feature columns (order is the model file's contract; see leg_detection.FEATURE_NAMES)
N_FEATURES = 30
N_CHEAP = 6            # columns 0..5 (the paper rule's) and the centroid are computed for every segment
# neighbour-context: nearest other leg-sized segment centroid, capped
CONTEXT_CAP_M = 1.0
CONTEXT_MAX_WIDTH_M = 0.45
RADIUS_CAP_M = 1.0
CLEAR_CAP_M = 2.0
CURVATURE_CAP_PER_M = 100.0
# which segments get the shape features
SHAPE_NONE, SHAPE_GATED, SHAPE_ALL = 0, 1, 2


@kernel(fastmath=False)
def _shape_features(f, r, cos_a, sin_a, valid, s, e, inc, x0, y0, cx, cy, ux, uy, mean, rmin, fn):
    """Columns 6..18 and 20, 21, 24 of one segment (points s..e, relative to point s)."""
    n = 0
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
    dxp = 0.0
    dyp = 0.0
    lp = 0.0
    ppx = 0.0
    ppy = 0.0
    curv = 0.0
    turn = 0.0
    n_tri = 0
    for i in range(s, e + 1):
        if not valid[i]:
            continue
        ri = r[i]
        x = ri * cos_a[i] - x0
        y = ri * sin_a[i] - y0
        n += 1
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
            dx = x - px
            dy = y - py
            st = math.sqrt(dx * dx + dy * dy)
            bnd += st
            bnd2 += st * st
            if n > 2:
                # Menger curvature of (pp, p, x) and the signed turn between consecutive boundary vectors
                cr = dxp * dy - dyp * dx
                dt = dxp * dx + dyp * dy
                ch = math.sqrt((x - ppx) ** 2 + (y - ppy) ** 2)
                den = lp * st * ch
                k = 2.0 * abs(cr) / den if den > 1e-12 else CURVATURE_CAP_PER_M
                curv += min(k, CURVATURE_CAP_PER_M)
                turn += math.atan2(cr, dt)
                n_tri += 1
            dxp = dx
            dyp = dy
            lp = st
        ppx = px
        ppy = py
        px = x
        py = y
    ex = px  # last point relative to the first
    ey = py
    vxx = max(sxx / fn - cx * cx, 0.0)
    vyy = max(syy / fn - cy * cy, 0.0)
    vxy = sxy / fn - cx * cy
    half_tr = 0.5 * (vxx + vyy)
    disc = math.sqrt(0.25 * (vxx - vyy) ** 2 + vxy * vxy)
    line_rms = math.sqrt(max(half_tr - disc, 0.0))
    width = f[3]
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
        f[20] = curv / n_tri
        f[21] = turn / n_tri
    else:
        f[17] = math.pi
        f[18] = 0.0
        f[20] = 0.0
        f[21] = 0.0
    f[24] = math.sqrt((cx + x0) ** 2 + (cy + y0) ** 2)


@kernel("f8[::1]", "f8[::1]", "f8[::1]", "f8", "f8", "f8", "f8", "f8", "f8", "i8", "f8", "f8[::1]", "i8",
        fastmath=False)
def segment_features_kernel(r, cos_a, sin_a, inc, lo, hi, far, jump_m, euclid_m, max_gap, cap, gates, shape):
    """(first, last, features (m x N_FEATURES), centre (m x 2), gated row indices) of one scan.

    gates: (min_points, max_mean, max_std, min_width, max_width, min_jump_max, min_jump_min), the
    paper rule's thresholds; shape: SHAPE_NONE / SHAPE_GATED / SHAPE_ALL (which rows get columns 6+).
    """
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
    cand = np.empty(m, np.int64)
    shaped = np.zeros(m, np.bool_)
    n_cand = 0
    g_min_n, g_max_mean, g_max_std, g_min_w, g_max_w, g_min_jmax, g_min_jmin = (
        gates[0], gates[1], gates[2], gates[3], gates[4], gates[5], gates[6])
    for k in range(m):
        s = starts[k]
        e = ends[k]
        n = 0
        sr = 0.0
        srr = 0.0
        rmin = np.inf
        x0 = r[s] * cos_a[s]
        y0 = r[s] * sin_a[s]
        sx = 0.0
        sy = 0.0
        ex = 0.0
        ey = 0.0
        for i in range(s, e + 1):
            if not valid[i]:
                continue
            ri = r[i]
            ex = ri * cos_a[i] - x0
            ey = ri * sin_a[i] - y0
            n += 1
            sr += ri
            srr += ri * ri
            if ri < rmin:
                rmin = ri
            sx += ex
            sy += ey
        fn = float(n)
        mean = sr / fn
        cx = sx / fn
        cy = sy / fn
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
        f = feats[k]
        f[0] = fn
        f[1] = mean
        f[2] = math.sqrt(max(srr / fn - mean * mean, 0.0))
        f[3] = width
        f[4] = max(d1, d2)
        f[5] = min(d1, d2)
        f[19] = CONTEXT_CAP_M
        f[22] = 1.0 if d1 < 0.0 else 0.0   # the beam before is nearer: the segment is occluded there
        f[23] = 1.0 if d2 < 0.0 else 0.0
        centre[k, 0] = gx
        centre[k, 1] = gy
        passed = (fn >= g_min_n and mean < g_max_mean and f[2] < g_max_std and width > g_min_w
                  and width < g_max_w and f[4] > g_min_jmax and f[5] > g_min_jmin)
        if passed:
            cand[n_cand] = k
            n_cand += 1
        if shape == SHAPE_ALL or (shape == SHAPE_GATED and passed):
            _shape_features(f, r, cos_a, sin_a, valid, s, e, inc, x0, y0, cx, cy, ux, uy, mean, rmin, fn)
            shaped[k] = True
    # local context: other leg-sized segments around (a second leg, furniture), clearance to the rest
    if shape != SHAPE_NONE:
        cap2 = CONTEXT_CAP_M * CONTEXT_CAP_M
        for k in range(m):
            if not shaped[k]:
                continue
            ckx = centre[k, 0]
            cky = centre[k, 1]
            best2 = cap2
            partner_w = 0.0
            near_half = 0.0
            near_one = 0.0
            near_two = 0.0
            clear2 = CLEAR_CAP_M * CLEAR_CAP_M
            for j in range(m):
                if j == k:
                    continue
                dxc = centre[j, 0] - ckx
                dyc = centre[j, 1] - cky
                dc2 = dxc * dxc + dyc * dyc
                if feats[j, 3] < CONTEXT_MAX_WIDTH_M and feats[j, 0] >= 3.0:
                    if dc2 < best2:
                        best2 = dc2
                        partner_w = feats[j, 3]
                    if dc2 < 0.25 * cap2:
                        near_half += 1.0
                    if dc2 < cap2:
                        near_one += 1.0
                    if dc2 < 4.0 * cap2:
                        near_two += 1.0
                    continue
                # clearance: nearest end point or centroid of a large segment (a wall, a table edge)
                if dc2 < clear2:
                    clear2 = dc2
                b = starts[j]
                dx = r[b] * cos_a[b] - ckx
                dy = r[b] * sin_a[b] - cky
                if dx * dx + dy * dy < clear2:
                    clear2 = dx * dx + dy * dy
                b = ends[j]
                dx = r[b] * cos_a[b] - ckx
                dy = r[b] * sin_a[b] - cky
                if dx * dx + dy * dy < clear2:
                    clear2 = dx * dx + dy * dy
            feats[k, 19] = math.sqrt(best2) if best2 < cap2 else CONTEXT_CAP_M
            feats[k, 25] = near_half
            feats[k, 26] = near_one
            feats[k, 27] = partner_w
            feats[k, 28] = math.sqrt(clear2)
            feats[k, 29] = near_two
    return starts[:m].copy(), ends[:m].copy(), feats, centre, cand[:n_cand].copy()


@kernel("f8[:, ::1]", "f8", "f8", "f8", "f8", "f8", "f8", "f8")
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


@kernel("f8[:, ::1]", "i8[::1]", "i4[::1]", "i4[::1]", "i4[::1]", "f8[::1]", "f8", "b1", "f8[::1]")
def forest_rows_kernel(feats, rows, roots, feature, child, split, bias, mean_of_trees, raw_floors):
    """Raw score of flattened binary trees for feats[rows]. Node q: child[q] < 0 is a leaf whose value
    is split[q]; otherwise go to child[q] if x[feature[q]] <= split[q], else to child[q] + 1 (siblings
    are adjacent). Sum of leaves + bias (gradient boosting, log-odds) or their mean (random forest,
    probability) when mean_of_trees; forests compare the features rounded to float32, as
    scikit-learn's trees do. A forest's leaves are in [0, 1], so a row whose mean cannot reach its
    raw_floors[q] any more even if every remaining tree voted 1 stops early with -inf (exact pruning)."""
    t_n = roots.shape[0]
    nf = feats.shape[1]
    out = np.empty(rows.shape[0])
    f = np.empty(nf)
    for q in range(rows.shape[0]):
        row = feats[rows[q]]
        for j in range(nf):
            f[j] = np.float64(np.float32(row[j])) if mean_of_trees else row[j]
        z = 0.0
        pruned = False
        need = raw_floors[q] * t_n
        for t in range(t_n):
            node = roots[t]
            c = child[node]
            while c >= 0:
                node = c + (1 if f[feature[node]] > split[node] else 0)
                c = child[node]
            z += split[node]
            if mean_of_trees and z + (t_n - 1 - t) < need:
                pruned = True
                break
        if pruned:
            out[q] = -np.inf
        else:
            out[q] = z / t_n if mean_of_trees else z + bias
    return out


@kernel("f8[:, ::1]", "i8[::1]", "i4[::1]", "i4[::1]", "i4[::1]", "f8[::1]", "f8", "b1", "f8")
def forest_kernel(feats, rows, roots, feature, child, split, bias, mean_of_trees, raw_floor=-np.inf):
    """forest_rows_kernel with one floor for every row."""
    return forest_rows_kernel(feats, rows, roots, feature, child, split, bias, mean_of_trees,
                              np.full(rows.shape[0], raw_floor))


@kernel("f8[:, ::1]", "i8[::1]", "i4[::1]", "i4[::1]", "i4[::1]", "f8[::1]", "f8", "b1", "f8", "f8[::1]", "f8[::1]",
        "f8", "f8", "f8", "i8")
def score_kernel(feats, rows, roots, feature, child, split, bias, mean_of_trees, raw_floor, knots_x, knots_y,
                 floor, raw_floor_near=-np.inf, floor_near=2.0, near_col=-1):
    """forest_kernel + calibrate_kernel + the floor in one call: (rows kept, their probabilities).
    With near_col >= 0, rows whose feature near_col is >= 1 (a leg-sized neighbour: a possible
    partner for the pair rule) have the lower floor_near (raw_floor_near) instead."""
    floors = np.empty(rows.shape[0])
    near = np.zeros(rows.shape[0], np.bool_)
    for q in range(rows.shape[0]):
        near[q] = near_col >= 0 and feats[rows[q], near_col] >= 1.0
        floors[q] = raw_floor_near if near[q] else raw_floor
    raw = forest_rows_kernel(feats, rows, roots, feature, child, split, bias, mean_of_trees, floors)
    prob = calibrate_kernel(raw, knots_x, knots_y)
    keep = np.empty(rows.shape[0], np.int64)
    score = np.empty(rows.shape[0])
    n = 0
    for q in range(rows.shape[0]):
        if raw[q] > -np.inf and prob[q] >= (floor_near if near[q] else floor):
            keep[n] = rows[q]
            score[n] = prob[q]
            n += 1
    return keep[:n].copy(), score[:n].copy()


@kernel("f8[:, ::1]", "i8[::1]", "f8[::1]", "f8", "f8", "f8")
def leg_decision_kernel(centre, rows, score, threshold, pair_threshold, max_distance_m):
    """(k,) leg or not per scored row: score >= threshold, or score >= pair_threshold with another row
    scoring >= pair_threshold whose centre is nearer than max_distance_m (the pair rule)."""
    k = rows.shape[0]
    out = np.empty(k, np.bool_)
    lim = max_distance_m * max_distance_m
    for q in range(k):
        out[q] = score[q] >= threshold
    if pair_threshold >= threshold:
        return out
    for q in range(k):
        if out[q] or score[q] < pair_threshold:
            continue
        xq = centre[rows[q], 0]
        yq = centre[rows[q], 1]
        for j in range(k):
            if j != q and score[j] >= pair_threshold:
                dx = centre[rows[j], 0] - xq
                dy = centre[rows[j], 1] - yq
                if dx * dx + dy * dy < lim:
                    out[q] = True
                    break
    return out


@kernel("f8[::1]", "f8[::1]", "f8[::1]")
def calibrate_kernel(raw, knots_x, knots_y):
    """Piecewise-linear monotone map raw score -> probability (clamped at the end knots)."""
    out = np.empty(raw.shape[0])
    nk = knots_x.shape[0]
    for q in range(raw.shape[0]):
        z = raw[q]
        if z <= knots_x[0]:
            out[q] = knots_y[0]
        elif z >= knots_x[nk - 1]:
            out[q] = knots_y[nk - 1]
        else:
            lo = 0
            hi = nk - 1
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if knots_x[mid] <= z:
                    lo = mid
                else:
                    hi = mid
            w = (z - knots_x[lo]) / (knots_x[hi] - knots_x[lo])
            out[q] = knots_y[lo] + w * (knots_y[hi] - knots_y[lo])
    return out


# scan_kernel's parameter vector (float64; counts and flags as whole numbers)
(P_INC, P_LO, P_HI, P_FAR, P_JUMP, P_EUCLID, P_MAX_GAP, P_CAP) = range(8)
P_GATES = 8            # 7 gate thresholds, as segment_features_kernel's `gates`
(P_SHAPE, P_TREES, P_BIAS, P_MEAN_OF_TREES, P_RAW_FLOOR_ALONE, P_FLOOR_ALONE, P_RAW_FLOOR, P_FLOOR, P_NEAR_COL,
 P_DECIDE, P_THRESHOLD, P_PAIR_THRESHOLD, P_PAIR_MAX_M) = range(15, 28)
N_PARAMS = 28
# columns of scan_kernel's float output after the features: centre x, y, score of the kept rows
OUT_F_COLS = N_FEATURES + 3
# rows of its integer output: first, last, gated, kept, is_leg
OUT_I_ROWS = 5


@kernel("f8[::1]", "f8[::1]", "f8[::1]", "f8[::1]", "i4[::1]", "f8[::1]", "f8[:, ::1]", "i8[:, ::1]")
def scan_kernel(r, cos_a, sin_a, par, model_i, model_f, out_f, out_i):
    """One scan's whole compiled work in one call: segment_features_kernel, then (P_TREES) score_kernel
    and (P_DECIDE) leg_decision_kernel, written into out_f (nb x OUT_F_COLS) and out_i (OUT_I_ROWS x
    nb); returns (segments, gated, kept). One call with no arrays returned because a compiled (pycc)
    call costs per call and about 2 us per array it returns (issue 15: 7-10 us per scan as 3 calls).
    model_i = [trees, nodes, knots, roots, feature, child], model_f = [split, knots_x, knots_y]."""
    first, last, feats, centre, cand = segment_features_kernel(
        r, cos_a, sin_a, par[P_INC], par[P_LO], par[P_HI], par[P_FAR], par[P_JUMP], par[P_EUCLID],
        int(par[P_MAX_GAP]), par[P_CAP], par[P_GATES:P_GATES + 7], int(par[P_SHAPE]))
    m = first.shape[0]
    nc = cand.shape[0]
    for k in range(m):
        out_i[0, k] = first[k]
        out_i[1, k] = last[k]
        row = out_f[k]
        f = feats[k]
        for j in range(N_FEATURES):
            row[j] = f[j]
        row[N_FEATURES] = centre[k, 0]
        row[N_FEATURES + 1] = centre[k, 1]
    for q in range(nc):
        out_i[2, q] = cand[q]
    nk = nc
    if par[P_TREES] != 0.0 and nc > 0:
        t_n = model_i[0]
        n_nodes = model_i[1]
        n_knots = model_i[2]
        roots = model_i[3:3 + t_n]
        feature = model_i[3 + t_n:3 + t_n + n_nodes]
        child = model_i[3 + t_n + n_nodes:3 + t_n + 2 * n_nodes]
        split = model_f[:n_nodes]
        knots_x = model_f[n_nodes:n_nodes + n_knots]
        knots_y = model_f[n_nodes + n_knots:n_nodes + 2 * n_knots]
        keep, score = score_kernel(feats, cand, roots, feature, child, split, par[P_BIAS],
                                   par[P_MEAN_OF_TREES] != 0.0, par[P_RAW_FLOOR_ALONE], knots_x, knots_y,
                                   par[P_FLOOR_ALONE], par[P_RAW_FLOOR], par[P_FLOOR], int(par[P_NEAR_COL]))
        nk = keep.shape[0]
        for q in range(nk):
            out_i[3, q] = keep[q]
            out_f[q, N_FEATURES + 2] = score[q]
        if par[P_DECIDE] != 0.0:
            is_leg = leg_decision_kernel(centre, keep, score, par[P_THRESHOLD], par[P_PAIR_THRESHOLD],
                                         par[P_PAIR_MAX_M])
            for q in range(nk):
                out_i[4, q] = 1 if is_leg[q] else 0
    else:
        for q in range(nc):
            out_i[3, q] = cand[q]
            out_f[q, N_FEATURES + 2] = 1.0
    return m, nc, nk


class ScanKernel:
    """scan_kernel with its packed parameters, model and output buffers, for one detector: the
    outputs of one scan as fresh arrays (the buffers are reused, so they are copied)."""

    def __init__(self, segmentation: tuple[float, float, int, float], gates: np.ndarray, shape: int,
                 trees: tuple | None = None, knots: tuple[np.ndarray, np.ndarray] | None = None,
                 floors: tuple[float, float, float, float, int] = (-np.inf, 0.0, -np.inf, 0.0, -1),
                 decision: tuple[float, float, float] | None = None):
        """segmentation: (jump_m, euclid_m, max_gap_beams, jump cap); trees: TreeEnsemble.kernel_args()
        (roots, feature, child, split, bias, mean_of_trees) and knots its calibration, as score_kernel
        takes them; floors: score_kernel's (raw_floor, floor, raw_floor_near, floor_near, near_col);
        decision: leg_decision_kernel's (threshold, pair_threshold, max_distance_m), None = off."""
        par = np.zeros(N_PARAMS)
        par[P_JUMP], par[P_EUCLID], par[P_MAX_GAP], par[P_CAP] = segmentation
        par[P_GATES:P_GATES + 7] = gates
        par[P_SHAPE] = shape
        if trees is not None:
            assert knots is not None
            roots, feature, child, split, bias, mean_of_trees = trees
            par[P_TREES], par[P_BIAS], par[P_MEAN_OF_TREES] = 1.0, bias, float(mean_of_trees)
            (par[P_RAW_FLOOR_ALONE], par[P_FLOOR_ALONE], par[P_RAW_FLOOR], par[P_FLOOR],
             par[P_NEAR_COL]) = floors
            self.model_i = np.ascontiguousarray(np.concatenate([
                [roots.size, split.size, knots[0].size], roots, feature, child]), np.int32)
            self.model_f = np.ascontiguousarray(np.concatenate([split, knots[0], knots[1]]), np.float64)
        else:
            self.model_i, self.model_f = np.zeros(3, np.int32), np.zeros(0)
        self.decide = decision is not None
        if decision is not None:
            par[P_DECIDE] = 1.0
            par[P_THRESHOLD], par[P_PAIR_THRESHOLD], par[P_PAIR_MAX_M] = decision
        self._par = par
        self._scan_key: tuple = ()
        self._out_f = np.zeros((0, OUT_F_COLS))
        self._out_i = np.zeros((OUT_I_ROWS, 0), np.int64)

    def run(self, r: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray, inc: float, lo: float, hi: float,
            far: float) -> tuple:
        """(first, last, features, centre, gated, kept, score, is_leg or None) of one scan; r, cos_a and
        sin_a C-contiguous float64 of one length."""
        key = (inc, lo, hi, far)
        if key != self._scan_key:
            self._par[P_INC], self._par[P_LO], self._par[P_HI], self._par[P_FAR] = key
            self._scan_key = key
        nb = r.shape[0]
        if self._out_f.shape[0] < nb:
            self._out_f = np.zeros((nb, OUT_F_COLS))
            self._out_i = np.zeros((OUT_I_ROWS, nb), np.int64)
        out_f, out_i = self._out_f, self._out_i
        m, nc, nk = scan_kernel(r, cos_a, sin_a, self._par, self.model_i, self.model_f, out_f, out_i)
        gated = out_i[2, :nc].copy()
        first, last = out_i[0, :m].copy(), out_i[1, :m].copy()
        feats, centre = out_f[:m, :N_FEATURES].copy(), out_f[:m, N_FEATURES:N_FEATURES + 2].copy()
        if self._par[P_TREES] == 0.0 or not nc:  # nothing scored: every gated row is kept with score 1
            return first, last, feats, centre, gated, gated, np.ones(nc), None
        is_leg = out_i[4, :nk].astype(np.bool_) if self.decide else None
        return first, last, feats, centre, gated, out_i[3, :nk].copy(), out_f[:nk, N_FEATURES + 2].copy(), is_leg


COMPILE_S: float | None = None


def compile_kernels() -> float:
    """Compile (or load the compiled module or numba's cache) every kernel once; seconds it took in this process."""
    global COMPILE_S
    if COMPILE_S is not None:
        return 0.0
    t0 = time.perf_counter()
    a = np.linspace(-0.5, 0.5, 16)
    r = np.full(16, 2.0)
    gates = np.array([1.0, 8.0, 1.0, 0.0, 10.0, -10.0, -10.0])
    first, last, feats, centre, rows = segment_features_kernel(r, np.cos(a), np.sin(a), 0.066, 0.0, 10.0, 10.0,
                                                               0.075, 0.0, 0, 1.0, gates, SHAPE_GATED)
    gate_kernel(feats, 1.0, 8.0, 1.0, 0.0, 10.0, -10.0, -10.0)
    z = forest_kernel(feats, rows, np.zeros(1, np.int32), np.zeros(1, np.int32), np.full(1, -1, np.int32),
                      np.zeros(1), 0.0, False, -np.inf)
    calibrate_kernel(z, np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    leg_decision_kernel(centre, rows, np.ones(rows.shape[0]), 0.5, 0.3, 0.5)
    score_kernel(feats, rows, np.zeros(1, np.int32), np.zeros(1, np.int32), np.full(1, -1, np.int32), np.zeros(1), 0.0,
                 False, -np.inf, np.array([0.0, 1.0]), np.array([0.0, 1.0]), 0.5, -np.inf, 0.5, 0)
    trees = (np.zeros(1, np.int32), np.zeros(1, np.int32), np.full(1, -1, np.int32), np.zeros(1), 0.0, False)
    ScanKernel((0.075, 0.0, 0, 1.0), gates, SHAPE_GATED, trees, (np.array([0.0, 1.0]), np.array([0.0, 1.0])),
               decision=(0.5, 0.3, 0.5)).run(r, np.cos(a), np.sin(a), 0.066, 0.0, 10.0, 10.0)
    COMPILE_S = time.perf_counter() - t0
    return COMPILE_S
