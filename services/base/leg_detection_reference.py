"""Plain-Python reference of leg_detection (same algorithm, loops, no numpy in the inner work).

The benchmark's baseline and the cross-check of the vectorised detector in the tests; see
leg_detection's module docstring for the definitions (paper 6.1).
"""
from __future__ import annotations

import math
from collections.abc import Callable

from anchorbot.common.messages import LegPercept
from anchorbot.services.base.leg_detection import JUMP_CAP_M, PAPER_PARAMS, LegParams, _leg_cov, _percept
from anchorbot.services.base.leg_motion import NO_MOTION
from anchorbot.services.base.leg_segments import (
    CLEAR_CAP_M,
    CONTEXT_CAP_M,
    CONTEXT_MAX_WIDTH_M,
    CURVATURE_CAP_PER_M,
    RADIUS_CAP_M,
)


def _kasa_circle(xs: list[float], ys: list[float]) -> tuple[float, float, float] | None:
    """Algebraic circle fit (x^2 + y^2 + a x + b y + c = 0) by Cramer's rule: (cx, cy, r^2) or None."""
    n = float(len(xs))
    sx, sy = sum(xs), sum(ys)
    sxx = sum(x * x for x in xs)
    syy = sum(y * y for y in ys)
    sxy = sum(x * y for x, y in zip(xs, ys))
    zs = [x * x + y * y for x, y in zip(xs, ys)]
    b = (-sum(x * z for x, z in zip(xs, zs)), -sum(y * z for y, z in zip(ys, zs)), -sum(zs))
    A = ((sxx, sxy, sx), (sxy, syy, sy), (sx, sy, n))

    def det3(M):
        return (M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) - M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0])
                + M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0]))

    d = det3(A)
    if abs(d) <= 1e-18:
        return None
    sol = []
    for c in range(3):
        M = [list(row) for row in A]
        for r in range(3):
            M[r][c] = b[r]
        sol.append(det3(M) / d)
    cx, cy = -0.5 * sol[0], -0.5 * sol[1]
    return cx, cy, cx * cx + cy * cy - sol[2]


def segment_features(ranges: list[float], angles: list[float], p: LegParams, range_min_m: float = 0.0,
                     range_max_m: float = math.inf) -> list[tuple[int, int, list[float], tuple[float, float]]]:
    """[(first beam, last beam, features, centroid)] for every segment, by loops."""
    lo = range_min_m if range_min_m > 0 else 0.0
    far = range_max_m if math.isfinite(range_max_m) else 1e3
    valid = [(r == r) and lo < r <= range_max_m and r < math.inf for r in ranges]
    segs: list[list[int]] = []
    cur: list[int] = []
    prev = None
    for i, r in enumerate(ranges):
        if not valid[i]:
            continue
        if prev is not None:
            brk = i - prev - 1 > p.max_gap_beams or abs(r - ranges[prev]) > p.jump_m
            if not brk and p.euclid_m > 0:
                dx = r * math.cos(angles[i]) - ranges[prev] * math.cos(angles[prev])
                dy = r * math.sin(angles[i]) - ranges[prev] * math.sin(angles[prev])
                brk = math.hypot(dx, dy) > p.euclid_m
            if brk:
                segs.append(cur)
                cur = []
        cur.append(i)
        prev = i
    if cur:
        segs.append(cur)
    inc = abs(math.sin(angles[1] - angles[0])) if len(angles) > 1 else 1.0
    out = []
    for seg in segs:
        n = len(seg)
        rs = [ranges[i] for i in seg]
        xs = [ranges[i] * math.cos(angles[i]) for i in seg]
        ys = [ranges[i] * math.sin(angles[i]) for i in seg]
        mean = sum(rs) / n
        std = math.sqrt(max(sum(r * r for r in rs) / n - mean * mean, 0.0))
        cx, cy = sum(xs) / n, sum(ys) / n
        # second moments about the first point, as the compiled version (same rounding regime)
        rx = [x - xs[0] for x in xs]
        ry = [y - ys[0] for y in ys]
        mx_, my_ = cx - xs[0], cy - ys[0]
        sxx = max(sum(x * x for x in rx) / n - mx_ * mx_, 0.0)
        syy = max(sum(y * y for y in ry) / n - my_ * my_, 0.0)
        sxy = sum(x * y for x, y in zip(rx, ry)) / n - mx_ * my_
        cn = math.hypot(cx, cy) or 1.0
        ux, uy = cx / cn, cy / cn
        ex, ey = xs[-1] - xs[0], ys[-1] - ys[0]
        width = abs(ex * uy - ey * ux)
        first, last = seg[0], seg[-1]
        rb = ranges[first - 1] if first > 0 and valid[first - 1] else far
        ra = ranges[last + 1] if last + 1 < len(ranges) and valid[last + 1] else far
        d1 = min(rb - rs[0], JUMP_CAP_M)
        d2 = min(ra - rs[-1], JUMP_CAP_M)
        steps = [math.hypot(xs[k] - xs[k - 1], ys[k] - ys[k - 1]) for k in range(1, n)]
        boundary = sum(steps)
        half_tr = 0.5 * (sxx + syy)
        disc = math.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy)
        line_rms = math.sqrt(max(half_tr - disc, 0.0))
        mx, my = 0.5 * (xs[0] + xs[-1]), 0.5 * (ys[0] + ys[-1])
        bulge = (mx - cx) * ux + (my - cy) * uy
        expected = width / (max(mean, 1e-6) * max(inc, 1e-9)) + 1.0
        radius, crms = RADIUS_CAP_M, line_rms
        fit = _kasa_circle(rx, ry) if n >= 3 else None
        if fit is not None and 0.0 < fit[2] < RADIUS_CAP_M ** 2:
            radius = math.sqrt(fit[2])
            crms = math.sqrt(sum((math.hypot(x - fit[0], y - fit[1]) - radius) ** 2 for x, y in zip(rx, ry)) / n)
        step_std = 0.0
        if n > 1:
            ms = boundary / (n - 1)
            step_std = math.sqrt(max(sum(t * t for t in steps) / (n - 1) - ms * ms, 0.0))
        iav_mean, iav_std = math.pi, 0.0
        if n >= 3:
            ang = []
            for k in range(1, n - 1):
                ax_, ay_ = xs[0] - xs[k], ys[0] - ys[k]
                bx_, by_ = xs[-1] - xs[k], ys[-1] - ys[k]
                ang.append(abs(math.atan2(ax_ * by_ - ay_ * bx_, ax_ * bx_ + ay_ * by_)))
            iav_mean = sum(ang) / len(ang)
            iav_std = math.sqrt(max(sum(t * t for t in ang) / len(ang) - iav_mean ** 2, 0.0))
        curv, turn = 0.0, 0.0
        for k in range(2, n):
            ax_, ay_ = xs[k - 1] - xs[k - 2], ys[k - 1] - ys[k - 2]
            bx_, by_ = xs[k] - xs[k - 1], ys[k] - ys[k - 1]
            cr = ax_ * by_ - ay_ * bx_
            den = steps[k - 2] * steps[k - 1] * math.hypot(xs[k] - xs[k - 2], ys[k] - ys[k - 2])
            curv += min(2.0 * abs(cr) / den, CURVATURE_CAP_PER_M) if den > 1e-12 else CURVATURE_CAP_PER_M
            turn += math.atan2(cr, ax_ * bx_ + ay_ * by_)
        if n >= 3:
            curv, turn = curv / (n - 2), turn / (n - 2)
        feats = [float(n), mean, std, width, max(d1, d2), min(d1, d2), math.hypot(ex, ey), boundary,
                 line_rms, math.sqrt(half_tr + disc), bulge, mean - min(rs), n / expected,
                 n * mean * inc, radius, crms, step_std, iav_mean, iav_std, CONTEXT_CAP_M,
                 curv, turn, 1.0 if d1 < 0 else 0.0, 1.0 if d2 < 0 else 0.0, math.hypot(cx, cy),
                 0.0, 0.0, 0.0, CLEAR_CAP_M, 0.0]
        ends = ((xs[0], ys[0]), (xs[-1], ys[-1]))
        out.append((first, last, feats, (cx, cy), ends))
    for k, (_, _, f, c, _) in enumerate(out):
        for j, (_, _, g, d, e) in enumerate(out):
            if j == k:
                continue
            dist = math.hypot(c[0] - d[0], c[1] - d[1])
            if g[3] < CONTEXT_MAX_WIDTH_M and g[0] >= 3:
                if dist < f[19]:
                    f[19], f[27] = dist, g[3]
                f[25] += dist < 0.5 * CONTEXT_CAP_M
                f[26] += dist < CONTEXT_CAP_M
                f[29] += dist < 2.0 * CONTEXT_CAP_M
            else:
                for q in (d, *e):
                    f[28] = min(f[28], math.hypot(c[0] - q[0], c[1] - q[1]))
    return [(first, last, f, c) for first, last, f, c, _ in out]


def is_leg_by_rule(f: list[float], p: LegParams) -> bool:
    """The paper's rule (6.1) on one feature row."""
    return (f[0] >= p.min_points and f[1] < p.max_mean_range_m and f[2] < p.max_std_m
            and p.min_width_m < f[3] < p.max_width_m and f[4] > p.min_jump_max_m and f[5] > p.min_jump_min_m)


def detect_legs_reference(ranges: list[float], angles: list[float], p: LegParams = PAPER_PARAMS,
                          classifier=None, range_min_m: float = 0.0,
                          range_max_m: float = math.inf) -> tuple[list, list, tuple[LegPercept, ...]]:
    """(leg centroids, pairs, percepts); `classifier` scores one feature row at a time."""
    scored = []
    for _first, _last, f, c in segment_features(ranges, angles, p, range_min_m, range_max_m):
        if not is_leg_by_rule(f, p):
            continue
        scored.append((c, f, 1.0 if classifier is None else classifier(f)))
    weak = min(p.score_threshold, p.pair_score_threshold)
    legs = []
    for i, (c, f, score) in enumerate(scored):
        if score < p.score_threshold:   # the pair rule: a weak leg with a weak partner within reach
            if score < weak or not any(k != i and s2 >= weak and math.hypot(c[0] - c2[0], c[1] - c2[1])
                                       < p.pair_max_distance_m for k, (c2, _, s2) in enumerate(scored)):
                continue
        legs.append((c, f, score))
    cand = []
    for i in range(len(legs)):
        for j in range(i + 1, len(legs)):
            d = math.hypot(legs[i][0][0] - legs[j][0][0], legs[i][0][1] - legs[j][0][1])
            if d < p.pair_max_distance_m:
                cand.append((d, i, j))
    cand.sort(key=lambda t: t[0])
    used: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i not in used and j not in used:
            used.update((i, j))
            pairs.append((i, j))
    percepts = []
    covs = [_leg_cov(c[0], c[1], f[2], f[3], p) for c, f, _ in legs]
    for i, j in pairs:
        (xi, yi), (xj, yj) = legs[i][0], legs[j][0]
        cov = tuple(0.25 * (a + b) for a, b in zip(covs[i], covs[j]))
        percepts.append(_percept(0.5 * (xi + xj), 0.5 * (yi + yj), cov, True,  # type: ignore[arg-type]
                                 math.hypot(xi - xj, yi - yj), min(legs[i][2], legs[j][2])))
    for i, (c, f, s) in enumerate(legs):
        if i not in used:
            percepts.append(_percept(c[0], c[1], covs[i], False, f[3], s))
    return [c for c, _, _ in legs], pairs, tuple(percepts)


def tree_score(model) -> Callable[..., float]:
    """A per-row scorer with loops over the nodes of a TreeEnsemble (the reference's classifier). The
    reference has no scan memory: a model's motion columns (leg_motion) read as NO_MOTION."""
    roots = model.roots.tolist()
    width = int(model.feature.max()) + 1 if model.feature.size else 0
    feat, thr = model.feature.tolist(), model.threshold.tolist()
    left, right, value = model.left.tolist(), model.right.tolist(), model.value.tolist()
    kx, ky = model.knots_x.tolist(), model.knots_y.tolist()
    bias, mean_of_trees = float(model.bias), bool(model.mean_of_trees)

    def score(f: list[float]) -> float:
        if len(f) < width:
            f = list(f) + [NO_MOTION] * (width - len(f))
        z = 0.0
        for node in roots:
            while left[node] >= 0:
                node = left[node] if f[feat[node]] <= thr[node] else right[node]
            z += value[node]
        z = z / len(roots) if mean_of_trees else z + bias
        if z <= kx[0]:
            return ky[0]
        if z >= kx[-1]:
            return ky[-1]
        i = next(i for i in range(1, len(kx)) if kx[i] > z) - 1
        return ky[i] + (z - kx[i]) / (kx[i + 1] - kx[i]) * (ky[i + 1] - ky[i])

    return score
