"""Training data and fitting for the face verifier (services/vision/face_verifier.py), used by
`anchorbot train-faces`. Faces: ORL central crops, jittered (shift, scale, rotation, resolution,
contrast, mirror). Non-faces: off-centre and mis-scaled windows of ORL images, random windows of
the package sample photos and synthetic textures, then a round of hard-negative mining (bootstrapping,
Sung & Poggio) on those same non-face pictures. Nothing comes from the detection evaluation photos."""
from __future__ import annotations

import sys

import cv2
import numpy as np

from services.vision.eigenface import FACE_H, FACE_W, ORL_CENTRAL_BOX, FaceSpace, crop_orl_central
from services.vision.face_verifier import N_HOG, FaceVerifier, window_features
from tools.nonface_images import package_photos, synthetic_textures


def warp_patch(grey: np.ndarray, cx: float, cy: float, w: float, angle_deg: float = 0.0,
               res_w: float | None = None) -> np.ndarray | None:
    """The window of central-face width `w` centred at (cx, cy), rotated by angle_deg, as a uint8
    patch (None if it leaves the image); `res_w` first resamples it to that width (low resolution)."""
    h = w * FACE_H / FACE_W
    if angle_deg:
        m = cv2.getRotationMatrix2D((float(cx), float(cy)), float(angle_deg), 1.0)
        grey = cv2.warpAffine(grey, m, grey.shape[::-1], flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REFLECT)
    x0, y0 = int(round(cx - w / 2)), int(round(cy - h / 2))
    x1, y1 = x0 + max(int(round(w)), 4), y0 + max(int(round(h)), 4)
    if x0 < 0 or y0 < 0 or x1 > grey.shape[1] or y1 > grey.shape[0]:
        return None
    p = grey[y0:y1, x0:x1]
    if res_w is not None and res_w < p.shape[1]:
        rw = max(int(round(res_w)), 8)
        p = cv2.resize(p, (rw, max(int(round(rw * FACE_H / FACE_W)), 8)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(p)


def raw_window(p: np.ndarray) -> np.ndarray:
    """A patch resized to 37x43 (not equalised; the verifier equalises for its face-space part)."""
    return cv2.resize(p, (FACE_W, FACE_H), interpolation=cv2.INTER_AREA).reshape(-1)


def _photometric(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    g = rng.uniform(0.6, 1.6)
    x = 255.0 * (p.astype(np.float32) / 255.0) ** g
    x = x * rng.uniform(0.6, 1.2) + rng.uniform(-20, 20)
    # a lighting gradient across the face
    ramp = np.linspace(-1, 1, p.shape[1], dtype=np.float32)[None, :] * rng.uniform(-30, 30)
    return np.clip(x + ramp, 0, 255).astype(np.uint8)


def face_windows(people: dict[str, list[np.ndarray]], per_image: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(vectors, person index) of jittered ORL central-face windows."""
    out, owner = [], []
    l, t, cw, ch = ORL_CENTRAL_BOX
    for pi, imgs in enumerate(people.values()):
        for img in imgs:
            sx, sy = img.shape[1] / 92.0, img.shape[0] / 112.0
            cx0, cy0, w0 = (l + cw / 2) * sx, (t + ch / 2) * sy, cw * sx
            for k in range(per_image):
                src = img if k % 2 == 0 else np.ascontiguousarray(img[:, ::-1])
                cx = cx0 if k % 2 == 0 else img.shape[1] - 1 - cx0
                w = w0 * rng.uniform(0.92, 1.08)
                p = warp_patch(src, cx + rng.uniform(-0.05, 0.05) * w, cy0 + rng.uniform(-0.05, 0.05) * w,
                               w, rng.uniform(-10, 10), res_w=rng.uniform(18, 60))
                if p is None:
                    continue
                out.append(raw_window(_photometric(p, rng)))
                owner.append(pi)
    return np.stack(out), np.array(owner)


def orl_nonface_windows(people: dict[str, list[np.ndarray]], per_image: int,
                        rng: np.random.Generator) -> np.ndarray:
    """Near misses: windows shifted by half a window or more, or at half / double the face size."""
    out = []
    l, t, cw, ch = ORL_CENTRAL_BOX
    for imgs in people.values():
        for img in imgs:
            sx, sy = img.shape[1] / 92.0, img.shape[0] / 112.0
            cx0, cy0, w0 = (l + cw / 2) * sx, (t + ch / 2) * sy, cw * sx
            for _ in range(per_image):
                if rng.random() < 0.7:
                    a = rng.uniform(0, 2 * np.pi)
                    s = rng.uniform(0.5, 0.9)
                    w = w0 * rng.uniform(0.6, 1.1)
                    cx, cy = cx0 + np.cos(a) * s * w0, cy0 + np.sin(a) * s * w0 * FACE_H / FACE_W
                else:
                    w = w0 * (rng.uniform(0.4, 0.6) if rng.random() < 0.5 else rng.uniform(1.5, 1.65))
                    cx, cy = cx0 + rng.uniform(-0.1, 0.1) * w0, cy0 + rng.uniform(-0.1, 0.1) * w0
                p = warp_patch(img, cx, cy, w, rng.uniform(-10, 10))
                if p is not None:
                    out.append(raw_window(p))
    return np.stack(out)


def random_windows(images: list[np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    out = []
    while len(out) < n:
        img = images[int(rng.integers(len(images)))]
        hmax = min(img.shape[1], img.shape[0] * FACE_W / FACE_H)
        if hmax < 12:
            continue
        w = float(np.exp(rng.uniform(np.log(12), np.log(hmax))))
        h = w * FACE_H / FACE_W
        cx = rng.uniform(w / 2, img.shape[1] - w / 2)
        cy = rng.uniform(h / 2, img.shape[0] - h / 2)
        p = warp_patch(img, cx, cy, w, res_w=rng.uniform(18, 60) if rng.random() < 0.5 else None)
        if p is not None:
            out.append(raw_window(p))
    return np.stack(out)


def dense_windows(images: list[np.ndarray], rng: np.random.Generator, step_frac: float = 0.25,
                  scale: float = 1.3, min_w: float = 14.0, max_per_image: int = 1500) -> np.ndarray:
    """Up to `max_per_image` windows per picture drawn from the grid of every window (stride
    step_frac of the width) over every size: the pool hard negatives are mined from."""
    out = []
    for img in images:
        grid = []
        w = min_w
        while w * FACE_H / FACE_W <= img.shape[0] and w <= img.shape[1]:
            h = w * FACE_H / FACE_W
            st = max(2.0, w * step_frac)
            grid += [(cx, cy, w) for cy in np.arange(h / 2, img.shape[0] - h / 2, st)
                     for cx in np.arange(w / 2, img.shape[1] - w / 2, st)]
            w *= scale
        if len(grid) > max_per_image:
            grid = [grid[i] for i in rng.choice(len(grid), max_per_image, replace=False)]
        for cx, cy, w in grid:
            p = warp_patch(img, cx, cy, w)
            if p is not None:
                out.append(raw_window(p))
    return np.stack(out)


def scores(ver: FaceVerifier, space: FaceSpace, x: np.ndarray, chunk: int = 2000) -> np.ndarray:
    return np.concatenate([ver.score(space, x[i:i + chunk]) for i in range(0, len(x), chunk)])


def features(space: FaceSpace, x: np.ndarray, chunk: int = 2000) -> np.ndarray:
    return np.vstack([window_features(space, x[i:i + chunk]) for i in range(0, len(x), chunk)])


def fit_logistic(space: FaceSpace, pos: np.ndarray, neg: np.ndarray, c: float = 0.05,
                 gate_miss: float | None = None) -> FaceVerifier:
    """The full logistic on `window_features`; with `gate_miss`, also the HOG-only gate, its
    threshold letting all but `gate_miss` of the face windows `pos` through."""
    from sklearn.linear_model import LogisticRegression

    f = np.vstack([features(space, pos), features(space, neg)])
    y = np.r_[np.ones(len(pos)), np.zeros(len(neg))]
    mu = f.mean(0)
    sd = f.std(0) + 1e-6
    z = (f - mu) / sd
    lr = LogisticRegression(C=c, class_weight="balanced", max_iter=2000)
    lr.fit(z, y)
    ver = FaceVerifier(lr.coef_[0].astype(np.float32), float(lr.intercept_[0]), mu.astype(np.float32),
                       sd.astype(np.float32), 0.0)
    if gate_miss is None:
        return ver
    g = LogisticRegression(C=c, class_weight="balanced", max_iter=2000).fit(z[:, :N_HOG], y)
    gw = g.coef_[0].astype(np.float32)
    gs = z[: len(pos), :N_HOG] @ gw + float(g.intercept_[0])
    return FaceVerifier(ver.weights, ver.bias, ver.feature_mean, ver.feature_scale, 0.0, gw,
                        float(g.intercept_[0]), float(np.quantile(gs, gate_miss)))


def cascade_scores(ver: FaceVerifier, space: FaceSpace, x: np.ndarray, chunk: int = 2000) -> np.ndarray:
    """Full log-odds, -inf where the HOG gate rejects (what the pipeline sees)."""
    out = []
    for i in range(0, len(x), chunk):
        f = window_features(space, x[i:i + chunk])
        s = ver.decision(f)
        if ver.gate_weights is not None:
            s = np.where(ver.gate(f[:, :N_HOG]) >= ver.gate_threshold, s, -np.inf)
        out.append(s)
    return np.concatenate(out)


def train_verifier(space: FaceSpace, people: dict[str, list[np.ndarray]], rng: np.random.Generator,
                   faces_per_image: int = 6, orl_nonfaces_per_image: int = 6, random_nonfaces: int = 12000,
                   textures: int = 60, mine_rounds: int = 2, mine_keep: int = 6000,
                   false_accept: float = 1e-5, c: float = 0.05, gate_miss: float = 0.01, log=None):
    """Fit the verifier; its threshold lets `false_accept` of a fresh pool of non-face windows (other
    windows of the same non-face pictures) pass. Returns (verifier, statistics, including the recall
    of jittered and of clean central windows of people held out of the fit)."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    names = list(people)
    order = rng.permutation(len(names))
    held = {names[i] for i in order[: max(1, len(names) // 5)]}
    fit_people = {n: v for n, v in people.items() if n not in held}
    held_people = {n: v for n, v in people.items() if n in held}
    pos, _ = face_windows(fit_people, faces_per_image, rng)
    pos_held, _ = face_windows(held_people, faces_per_image, rng)
    photos = list(package_photos(log).values())
    tex = synthetic_textures(textures, rng)
    pictures = photos + tex
    neg = np.vstack([orl_nonface_windows(people, orl_nonfaces_per_image, rng),
                     random_windows(pictures, random_nonfaces, rng)])
    log(f"  verifier: {len(pos)} face windows, {len(neg)} non-face windows; "
        f"{len(photos)} package photos, {len(tex)} textures")
    ver = fit_logistic(space, pos, neg, c)
    pool = dense_windows(pictures, rng)
    for r in range(mine_rounds):
        s = scores(ver, space, pool)
        hard = pool[np.argsort(-s)[:mine_keep]]
        log(f"  verifier: mining round {r + 1}: {int((s > 0).sum())} of {len(pool)} pool windows "
            f"score as faces; adding the {len(hard)} hardest")
        neg = np.vstack([neg, hard])
        ver = fit_logistic(space, pos, neg, c)
    ver = fit_logistic(space, pos, neg, c, gate_miss)
    # the threshold's pool: windows at the pipeline's stride (one 6-px cell of 37, 0.16) over sizes
    fresh = dense_windows(pictures, np.random.default_rng(int(rng.integers(2**31 - 1))), step_frac=0.16,
                          max_per_image=6000)
    s_fresh = cascade_scores(ver, space, fresh)
    thr = float(np.quantile(s_fresh, 1 - false_accept))
    gate_pass = float(np.mean(np.isfinite(s_fresh)))
    ver = FaceVerifier(ver.weights, ver.bias, ver.feature_mean, ver.feature_scale, thr, ver.gate_weights,
                       ver.gate_bias, ver.gate_threshold)
    sh = cascade_scores(ver, space, pos_held)
    clean = np.stack([raw_window(crop_orl_central(im)) for v in held_people.values() for im in v])
    sc = cascade_scores(ver, space, clean)
    stats = {"face_windows": int(len(pos)), "nonface_windows": int(len(neg)),
             "held_out_people": sorted(held), "threshold_log_odds": thr,
             "threshold_rule": f"{false_accept:g} of {len(fresh)} fresh non-face pool windows accepted",
             "held_out_jittered_face_recall": float(np.mean(sh >= thr)),
             "held_out_clean_face_recall": float(np.mean(sc >= thr)),
             "gate_rule": f"HOG-only logistic; threshold passes {1 - gate_miss:g} of the fit face windows",
             "gate_threshold_log_odds": ver.gate_threshold,
             "gate_pass_rate_fresh_nonface": gate_pass,
             "package_photos": len(photos), "textures": len(tex), "mine_rounds": mine_rounds, "C": c}
    face_recall = stats["held_out_clean_face_recall"]
    log(f"  verifier: threshold {thr:.2f} ({stats['threshold_rule']}) keeps {face_recall:.1%} of "
        f"clean held-out central faces, {stats['held_out_jittered_face_recall']:.1%} of jittered ones")
    return ver, stats
