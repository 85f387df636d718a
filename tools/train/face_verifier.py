"""Training data and fitting for the face verifier (services/vision/face_verifier.py), used by
`anchorbot train-faces`. Every window is described by `frame_window_features` on the (transformed)
picture it lies in, exactly as the pipeline describes the windows it scans (orientation channels at
the picture's own resolution, cells resampled from them; issue 11). Faces: ORL central crops of the
training people, jittered (shift, scale, rotation, resolution, contrast, lighting ramp, mirror).
Non-faces: off-centre and mis-scaled windows of ORL images, random windows of the package sample
photos (real photos, faces cut out) and of synthetic textures (wood grain, skin-like blobs, shelves),
then rounds of hard-negative mining (bootstrapping, Sung & Poggio) on those same non-face pictures.
Nothing comes from the detection evaluation photos. The scores are calibrated (Platt) on people and
windows held out of the fit."""
from __future__ import annotations

import sys

import cv2
import numpy as np

from anchorbot.services.vision.eigenface import FACE_H, FACE_W, ORL_CENTRAL_BOX, FaceSpace
from anchorbot.services.vision.face_verifier import (
    CELL,
    N_HOG,
    FaceVerifier,
    frame_window_features,
    frame_window_raw,
    orientation_channels,
    window_features,
    windows_inside,
)
from anchorbot.tools.train.nonface_images import package_photos, synthetic_textures


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _photometric(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    g = rng.uniform(0.6, 1.6)
    x = 255.0 * (p.astype(np.float32) / 255.0) ** g
    x = x * rng.uniform(0.6, 1.2) + rng.uniform(-20, 20)
    # a lighting gradient across the picture
    ramp = np.linspace(-1, 1, p.shape[1], dtype=np.float32)[None, :] * rng.uniform(-30, 30)
    return np.clip(x + ramp, 0, 255).astype(np.uint8)


def _centre_windows(cxywh: np.ndarray) -> np.ndarray:
    """(cx, cy, w) rows -> (left, top, w) rows."""
    c = np.atleast_2d(np.asarray(cxywh, np.float64))
    return np.column_stack([c[:, 0] - c[:, 2] / 2, c[:, 1] - c[:, 2] * FACE_H / FACE_W / 2, c[:, 2]])


#: how training windows are described: ("frame", CELL) frame-level HOG; ("window", cell px) per-window
#: HOG of the window resized to 37x43 (`window_features`), cells of `cell` px at HOG resolution
KIND: tuple[str, int] = ("frame", CELL)


def picture_features(space: FaceSpace, grey: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Features of windows (cx, cy, w rows) in one picture (windows leaving it are dropped), of the
    kind `KIND` says."""
    w = _centre_windows(centres)
    w = w[windows_inside(w, grey.shape[1], grey.shape[0])]
    if len(w) == 0:
        return np.zeros((0, N_HOG + space.n_components + 2), np.float32)
    if KIND[0] == "window":
        return window_features(space, frame_window_raw(grey, w), "window", KIND[1])
    return frame_window_features(space, grey, w, orientation_channels(grey))


def _transformed(img: np.ndarray, cx: float, cy: float, w: float, rng: np.random.Generator,
                 mirror: bool, rotate: bool = True, photometric: bool = True, min_res: float = 16.0,
                 max_res: float = 60.0):
    """The picture mirrored / rotated about (cx, cy) / photometrically changed / rescaled so the window
    is `res` px wide (a face seen at that size by the camera), and the window's new (cx, cy, w)."""
    src = img
    if mirror:
        src = np.ascontiguousarray(src[:, ::-1])
        cx = src.shape[1] - 1 - cx
    if rotate:
        m = cv2.getRotationMatrix2D((float(cx), float(cy)), float(rng.uniform(-10, 10)), 1.0)
        src = cv2.warpAffine(src, m, src.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if photometric:
        src = _photometric(src, rng)
    res = rng.uniform(min_res, max_res)
    if res < w:
        s = res / w
        src = cv2.resize(src, (max(int(round(src.shape[1] * s)), 8), max(int(round(src.shape[0] * s)), 8)),
                         interpolation=cv2.INTER_AREA)
        cx, cy, w = cx * s, cy * s, w * s
    return src, cx, cy, w


def face_features(space: FaceSpace, people: dict[str, list[np.ndarray]], per_image: int,
                  rng: np.random.Generator, log=None, min_res: float = 16.0) -> np.ndarray:
    """Features of jittered ORL central-face windows, each in its own transformed picture whose
    window is min_res..60 px wide."""
    out = []
    l, t, cw, ch = ORL_CENTRAL_BOX
    n = sum(map(len, people.values()))
    done = 0
    for imgs in people.values():
        for img in imgs:
            sx, sy = img.shape[1] / 92.0, img.shape[0] / 112.0
            cx0, cy0, w0 = (l + cw / 2) * sx, (t + ch / 2) * sy, cw * sx
            for k in range(per_image):
                w = w0 * rng.uniform(0.92, 1.08)
                cx = cx0 + rng.uniform(-0.05, 0.05) * w
                cy = cy0 + rng.uniform(-0.05, 0.05) * w
                src, cx, cy, w = _transformed(img, cx, cy, w, rng, mirror=k % 2 == 1, min_res=min_res)
                out.append(picture_features(space, src, np.array([[cx, cy, w]])))
            done += 1
        if log and done % 100 < len(imgs):
            log(f"    face windows: {done}/{n} images")
    return np.vstack(out)


def orl_nonface_features(space: FaceSpace, people: dict[str, list[np.ndarray]], per_image: int,
                         rng: np.random.Generator) -> np.ndarray:
    """Near misses: windows shifted by half a window or more, or at half / 1.5x the face size."""
    out = []
    l, t, cw, ch = ORL_CENTRAL_BOX
    for imgs in people.values():
        for img in imgs:
            sx, sy = img.shape[1] / 92.0, img.shape[0] / 112.0
            cx0, cy0, w0 = (l + cw / 2) * sx, (t + ch / 2) * sy, cw * sx
            src, cx0, cy0, w0 = _transformed(img, cx0, cy0, w0, rng, mirror=bool(rng.integers(2)),
                                             rotate=False, min_res=30, max_res=80)
            cs = []
            for _ in range(per_image):
                if rng.random() < 0.7:
                    a = rng.uniform(0, 2 * np.pi)
                    s = rng.uniform(0.5, 0.9)
                    w = w0 * rng.uniform(0.6, 1.1)
                    cs.append((cx0 + np.cos(a) * s * w0, cy0 + np.sin(a) * s * w0 * FACE_H / FACE_W, w))
                else:
                    w = w0 * (rng.uniform(0.4, 0.6) if rng.random() < 0.5 else rng.uniform(1.5, 1.65))
                    cs.append((cx0 + rng.uniform(-0.1, 0.1) * w0, cy0 + rng.uniform(-0.1, 0.1) * w0, w))
            out.append(picture_features(space, src, np.array(cs)))
    return np.vstack(out)


def _random_centres(img: np.ndarray, n: int, rng: np.random.Generator, min_w: float = 12.0) -> np.ndarray:
    hmax = min(img.shape[1], img.shape[0] * FACE_W / FACE_H) - 1
    if hmax < min_w:
        return np.zeros((0, 3))
    w = np.exp(rng.uniform(np.log(min_w), np.log(hmax), n))
    h = w * FACE_H / FACE_W
    return np.column_stack([rng.uniform(w / 2, img.shape[1] - w / 2), rng.uniform(h / 2, img.shape[0] - h / 2), w])


def random_features(space: FaceSpace, pictures: list[np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    """About `n` random windows spread over the pictures (each picture also at half resolution)."""
    out = []
    per = max(1, n // (2 * len(pictures)))
    for img in pictures:
        for g in (img, cv2.resize(img, (max(img.shape[1] // 2, 8), max(img.shape[0] // 2, 8)),
                                  interpolation=cv2.INTER_AREA)):
            out.append(picture_features(space, g, _random_centres(g, per, rng)))
    return np.vstack(out)


def dense_picture_features(space: FaceSpace, grey: np.ndarray, wpx: float) -> np.ndarray:
    """Features of every cell-aligned window of width ~wpx in a picture, computed as the pipeline
    scans (one cell grid per size, the windows' HOG gathered from it); for per-window features
    (`KIND` "window") the windows' (cx, cy, w) rows instead, described after they are drawn."""
    from anchorbot.services.vision.eigenface import equalize_rows
    from anchorbot.services.vision.face_verifier import (
        CELL,
        frame_blocks,
        space_features,
        window_cell_px,
        window_hog_from_blocks,
    )

    h, w = grey.shape
    if KIND[0] == "window":   # the pipeline's grid: a stride of one cell, a sixth of the window
        st = wpx / 6.0
        wh = wpx * FACE_H / FACE_W
        xs, ys = np.arange(0.0, w - wpx + 1e-6, st), np.arange(0.0, h - wh + 1e-6, st)
        if len(xs) == 0 or len(ys) == 0:
            return np.zeros((0, 3))
        gy, gx = np.meshgrid(ys, xs, indexing="ij")
        return np.column_stack([gx.ravel() + wpx / 2, gy.ravel() + wh / 2, np.full(gx.size, wpx)])
    ch = orientation_channels(grey)
    blocks, (cxp, cyp) = frame_blocks(ch, 0, 0, w, h, window_cell_px(wpx))
    win_w, win_h = cxp * FACE_W / CELL, cyp * FACE_H / CELL
    ny = min(blocks.shape[0] - 5, int((h - win_h) / cyp + 1e-6) + 1)
    nx = min(blocks.shape[1] - 4, int((w - win_w) / cxp + 1e-6) + 1)
    if ny <= 0 or nx <= 0:
        return np.zeros((0, N_HOG + space.n_components + 2), np.float32)
    ys, xs = (a.ravel() for a in np.mgrid[0:ny, 0:nx])
    s = FACE_W / win_w
    fw, fh = max(FACE_W, int(round(w * s))), max(FACE_H, int(round(h * s)))
    full = cv2.resize(grey, (fw, fh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    fx = np.clip(np.rint(xs * cxp * s).astype(int), 0, fw - FACE_W)
    fy = np.clip(np.rint(ys * cyp * s).astype(int), 0, fh - FACE_H)
    oy, ox = np.mgrid[0:FACE_H, 0:FACE_W]
    out = []
    for i in range(0, len(ys), 4000):
        sl = slice(i, i + 4000)
        raw = full[fy[sl, None, None] + oy[None], fx[sl, None, None] + ox[None]].reshape(-1, FACE_H * FACE_W)
        out.append(np.hstack([window_hog_from_blocks(blocks, ys[sl], xs[sl]), space_features(space, equalize_rows(raw))]))
    return np.vstack(out)


def dense_features(space: FaceSpace, pictures: list[np.ndarray], rng: np.random.Generator,
                   scale: float = 1.25, min_w: float = 14.0, max_per_image: int = 1500, log=None,
                   reduce=None) -> np.ndarray:
    """Up to `max_per_image` windows per picture drawn from every cell-aligned window (stride one
    cell, as the pipeline scans) over every size: the pool hard negatives are mined from, and the
    threshold's pool. `reduce` (features -> rows) keeps only what it returns per picture (memory)."""
    out = []
    for k, img in enumerate(pictures):
        feats = []
        w = min_w
        while w * FACE_H / FACE_W < img.shape[0] - 2 and w < img.shape[1] - 2:
            feats.append(dense_picture_features(space, img, w))
            w *= scale
        if KIND[0] == "window":   # window centres: draw, then describe only those
            c = np.vstack(feats) if feats else np.zeros((0, 3))
            if len(c) > max_per_image:
                c = c[rng.choice(len(c), max_per_image, replace=False)]
            f = picture_features(space, img, c)
        else:
            f = np.vstack(feats) if feats else np.zeros((0, N_HOG + space.n_components + 2), np.float32)
        if len(f) > max_per_image:
            f = f[rng.choice(len(f), max_per_image, replace=False)]
        out.append(f if reduce is None else reduce(f))
        if log and (k + 1) % 20 == 0:
            log(f"    pool: {k + 1}/{len(pictures)} pictures")
    return np.vstack(out)


def fit_logistic(pos: np.ndarray, neg: np.ndarray, c: float = 0.05,
                 gate_miss: float | None = None) -> FaceVerifier:
    """The full logistic (scikit-learn) on standardised features; with `gate_miss`, also the HOG-only
    gate, its threshold letting all but `gate_miss` of the face windows `pos` through."""
    from sklearn.linear_model import LogisticRegression

    f = np.vstack([pos, neg])
    y = np.r_[np.ones(len(pos)), np.zeros(len(neg))]
    mu = f.mean(0)
    sd = f.std(0) + 1e-6
    z = (f - mu) / sd
    lr = LogisticRegression(C=c, class_weight="balanced", max_iter=3000)
    lr.fit(z, y)
    ver = FaceVerifier(lr.coef_[0].astype(np.float32), float(lr.intercept_[0]), mu.astype(np.float32),
                       sd.astype(np.float32), 0.0, features=KIND[0], cell_px=KIND[1])
    if gate_miss is None:
        return ver
    g = LogisticRegression(C=c, class_weight="balanced", max_iter=3000).fit(z[:, :N_HOG], y)
    gw = g.coef_[0].astype(np.float32)
    gs = z[: len(pos), :N_HOG] @ gw + float(g.intercept_[0])
    return FaceVerifier(ver.weights, ver.bias, ver.feature_mean, ver.feature_scale, 0.0, gw,
                        float(g.intercept_[0]), float(np.quantile(gs, gate_miss)), features=KIND[0], cell_px=KIND[1])


def cascade_scores(ver: FaceVerifier, f: np.ndarray) -> np.ndarray:
    """Full log-odds of feature rows, -inf where the HOG gate rejects (what the pipeline sees)."""
    s = ver.decision(f)
    if ver.gate_weights is not None:
        s = np.where(ver.gate(f[:, :N_HOG]) >= ver.gate_threshold, s, -np.inf)
    return s


def platt(pos_scores: np.ndarray, neg_scores: np.ndarray) -> tuple[float, float]:
    """(a, b) with calibrated log-odds = a * score + b: a one-feature logistic regression
    (scikit-learn) on scores of held-out windows, classes weighted equally (Platt 1999)."""
    from sklearn.linear_model import LogisticRegression

    s = np.r_[pos_scores, neg_scores]
    ok = np.isfinite(s)
    y = np.r_[np.ones(len(pos_scores)), np.zeros(len(neg_scores))][ok]
    lr = LogisticRegression(C=1e4, class_weight="balanced", max_iter=1000).fit(s[ok, None], y)
    return float(lr.coef_[0, 0]), float(lr.intercept_[0])


def train_verifier(space: FaceSpace, people: dict[str, list[np.ndarray]], rng: np.random.Generator,
                   faces_per_image: int = 8, orl_nonfaces_per_image: int = 6, random_nonfaces: int = 16000,
                   textures: int = 60, mine_rounds: int = 2, mine_keep: int = 6000, pool_per_image: int = 1000,
                   fresh_per_image: int = 2500,
                   false_accept: float = 1e-5, c: float = 0.05, gate_miss: float = 0.02, log=None,
                   min_face_px: float = 16.0, features: str = "frame", cell_px: int = CELL):
    """Fit the verifier; its threshold lets `false_accept` of a fresh pool of non-face windows (other
    windows of the same non-face pictures, at the pipeline's stride) pass; the scores are then
    Platt-calibrated on held-out people's faces and held-out pool windows. `features` / `cell_px`:
    the kind of features (`KIND`); faces are seen min_face_px..60 px wide. Returns (verifier,
    statistics, including the recall of jittered and of clean central windows of held-out people)."""
    global KIND
    KIND = (features, int(cell_px))
    log = log or _log
    names = list(people)
    order = rng.permutation(len(names))
    held = {names[i] for i in order[: max(1, len(names) // 5)]}
    fit_people = {n: v for n, v in people.items() if n not in held}
    held_people = {n: v for n, v in people.items() if n in held}
    log(f"  verifier: face windows of {len(fit_people)} people ({len(held)} held out)")
    pos = face_features(space, fit_people, faces_per_image, rng, log, min_res=min_face_px)
    pos_held = face_features(space, held_people, faces_per_image, rng, min_res=min_face_px)
    photos = list(package_photos(log).values())
    tex = synthetic_textures(textures, rng)
    pictures = photos + tex
    log(f"  verifier: non-face windows ({len(photos)} package photos, {len(tex)} textures)")
    neg = np.vstack([orl_nonface_features(space, people, orl_nonfaces_per_image, rng),
                     random_features(space, pictures, random_nonfaces, rng)])
    log(f"  verifier: {len(pos)} face windows, {len(neg)} non-face windows; fitting")
    ver = fit_logistic(pos, neg, c)
    log("  verifier: the mining pool")
    pool = dense_features(space, pictures, rng, max_per_image=pool_per_image, log=log)
    for r in range(mine_rounds):
        s = ver.decision(pool)
        hard = pool[np.argsort(-s)[:mine_keep]]
        log(f"  verifier: mining round {r + 1}: {int((s > 0).sum())} of {len(pool)} pool windows "
            f"score as faces; adding the {len(hard)} hardest")
        neg = np.vstack([neg, hard])
        ver = fit_logistic(pos, neg, c)
    ver = fit_logistic(pos, neg, c, gate_miss)
    del pool
    # the threshold's pool: windows at the pipeline's stride (one 6-px cell of 37, 0.16) over sizes
    log("  verifier: the threshold pool (fresh windows at the pipeline's stride)")
    both = dense_features(space, pictures, np.random.default_rng(int(rng.integers(2**31 - 1))),
                          max_per_image=fresh_per_image, log=log,
                          reduce=lambda f: np.column_stack([cascade_scores(ver, f), ver.decision(f)]))
    s_fresh, raw_fresh = both[:, 0], both[:, 1]
    fresh = s_fresh
    gate_pass = float(np.mean(np.isfinite(s_fresh)))
    passed = np.sort(s_fresh[np.isfinite(s_fresh)])[::-1]
    allowed = int(np.floor(false_accept * len(s_fresh)))
    # the threshold passes `allowed` pool windows (all the gate passes if it passes fewer)
    thr = float(passed[allowed]) if allowed < len(passed) else \
        (float(passed[-1]) - 1e-3 if len(passed) else float(np.quantile(raw_fresh, 1 - false_accept)))
    # Platt calibration on held-out people's faces against the fresh pool (full scores, ungated)
    a, b = platt(ver.decision(pos_held), raw_fresh)
    a = max(a, 1e-3)
    ver = FaceVerifier(ver.weights * a, ver.bias * a + b, ver.feature_mean, ver.feature_scale, thr * a + b,
                       ver.gate_weights, ver.gate_bias, ver.gate_threshold, features=KIND[0], cell_px=KIND[1])
    thr = ver.threshold
    sh = cascade_scores(ver, pos_held)
    clean = face_features_clean(space, held_people)
    sc = cascade_scores(ver, clean)
    stats = {"features": ("frame-level HOG (orientation channels at the picture's resolution, cells "
                          "resampled) + eigenface statistics of the equalised window") if KIND[0] == "frame" else
                         (f"per-window HOG ({KIND[1]}-px cells of the 37x43 window at {KIND[1]}/6 of its "
                          "resolution) + eigenface statistics of the equalised window"),
             "feature_kind": KIND[0], "cell_px": KIND[1], "face_window_px": [min_face_px, 60.0],
             "classifier": "scikit-learn LogisticRegression (C, balanced classes), HOG-only gate, "
                           "Platt-calibrated log-odds",
             "face_windows": int(len(pos)), "nonface_windows": int(len(neg)),
             "held_out_people": sorted(held), "threshold_log_odds": thr,
             "threshold_rule": f"{false_accept:g} of {len(fresh)} fresh non-face pool windows accepted",
             "calibration": {"a": a, "b": b, "rule": "log-odds = a * raw + b; Platt on held-out people's "
                             "jittered faces vs fresh pool windows through the gate, classes weighted equally"},
             "held_out_jittered_face_recall": float(np.mean(sh >= thr)),
             "held_out_clean_face_recall": float(np.mean(sc >= thr)),
             "gate_rule": f"HOG-only logistic; threshold passes {1 - gate_miss:g} of the fit face windows",
             "gate_threshold_log_odds": ver.gate_threshold,
             "gate_pass_rate_fresh_nonface": gate_pass,
             "package_photos": len(photos), "textures": len(tex), "mine_rounds": mine_rounds, "C": c}
    log(f"  verifier: threshold {thr:.2f} ({stats['threshold_rule']}) keeps "
        f"{stats['held_out_clean_face_recall']:.1%} of clean held-out central faces, "
        f"{stats['held_out_jittered_face_recall']:.1%} of jittered ones; gate passes {gate_pass:.2%} of the pool")
    return ver, stats


def face_features_clean(space: FaceSpace, people: dict[str, list[np.ndarray]]) -> np.ndarray:
    """Features of the untouched central window of every image (at the ORL resolution)."""
    l, t, cw, ch = ORL_CENTRAL_BOX
    out = []
    for imgs in people.values():
        for img in imgs:
            sx, sy = img.shape[1] / 92.0, img.shape[0] / 112.0
            out.append(picture_features(space, img, np.array([[(l + cw / 2) * sx, (t + ch / 2) * sy, cw * sx]])))
    return np.vstack(out)
