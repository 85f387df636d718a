"""Eigenface face space: 37x43 histogram-equalised central-face samples, PCA, residual test (paper 6.2).

Pure: arrays in, arrays out. Loading the shipped model file lives in `face_model_file.py`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from anchorbot.common.kernel_library import kernel

FACE_W = 37
FACE_H = 43
FACE_PIXELS = FACE_W * FACE_H
# ORL images are 92x112 with the face filling the frame; the central face (eyebrows to below the
# mouth, cheek to cheek, no hair, ears or background) is this box, aspect 37:43 (56/65 = 0.86).
ORL_CENTRAL_BOX = (18, 36, 56, 65)   # left, top, width, height in 92x112 pixels
# A full-face box (the dlib/Haar convention: eyebrows to chin, ear to ear) is about this much wider
# than the central-face window; used to report detections as face boxes.
FULL_FACE_PER_CENTRAL_W = 1.25
# The identification window is the whole ORL frame around the central window: 92/56 wider, 112/65
# taller, its centre 12.5/65 central heights above the central window's centre. On ORL the central
# crop alone keeps too little identity (nearest neighbour 0.64-0.74 vs 0.93 for the frame).
IDENTITY_PER_CENTRAL_W = 92.0 / 56.0
IDENTITY_PER_CENTRAL_H = 112.0 / 65.0
IDENTITY_CENTRE_UP = 12.5 / 65.0


def identity_box(cx: float, cy: float, central_w: float) -> tuple[float, float, float, float]:
    """(left, top, w, h) of the identification window for a central-face window centred at (cx, cy)."""
    ch = central_w * FACE_H / FACE_W
    w = central_w * IDENTITY_PER_CENTRAL_W
    h = ch * IDENTITY_PER_CENTRAL_H
    icy = cy - IDENTITY_CENTRE_UP * ch
    return (cx - w / 2, icy - h / 2, w, h)


EQUALIZE = "equalize"
STANDARDIZE = "standardize"


def equalize_rows(windows: np.ndarray) -> np.ndarray:
    """Histogram equalisation of each row of uint8 windows (n, pixels) at once, as cv2.equalizeHist
    does per image (within one grey level of rounding); float32 (n, pixels)."""
    win = np.ascontiguousarray(windows)
    n, npx = win.shape
    if n == 0:
        return np.zeros((0, npx), np.float32)
    if win.dtype != np.uint8:
        win = win.astype(np.uint8)
    return _equalize_kernel(win)


@kernel("u1[:, ::1]", fastmath=False)
def _equalize_kernel(win):
    """Per row: grey level -> rint((cdf - h0) * 255 / (pixels - h0)) clipped to 0..255, h0 the count
    of the row's lowest level; a constant row stays as it is (as OpenCV does)."""
    n, npx = win.shape
    out = np.empty((n, npx), np.float32)
    hist = np.empty(256, np.int64)
    lut = np.empty(256, np.float32)
    for i in range(n):
        hist[:] = 0
        lo = 255
        for j in range(npx):
            v = win[i, j]
            hist[v] += 1
            if v < lo:
                lo = v
        h0 = hist[lo]
        if h0 >= npx:
            for j in range(npx):
                out[i, j] = win[i, j]
            continue
        k = 255.0 / max(npx - h0, 1)
        c = 0
        for g in range(256):
            c += hist[g]
            lut[g] = min(max(np.rint((c - h0) * k), 0.0), 255.0)
        for j in range(npx):
            out[i, j] = lut[win[i, j]]
    return out


def gather_windows(img: np.ndarray, top: np.ndarray, left: np.ndarray) -> np.ndarray:
    """The 37x43 windows of a uint8 image with top-left corners (top, left), as rows (n, 1591)."""
    return _gather_kernel(np.ascontiguousarray(img, np.uint8), np.asarray(top, np.int64),
                          np.asarray(left, np.int64), FACE_H, FACE_W)


@kernel("u1[:, ::1]", "i8[::1]", "i8[::1]", "i8", "i8")
def _gather_kernel(img, top, left, h, w):
    out = np.empty((len(top), h * w), np.uint8)
    for i in range(len(top)):
        for y in range(h):
            for x in range(w):
                out[i, y * w + x] = img[top[i] + y, left[i] + x]
    return out


def preprocess(patch: np.ndarray, mode: str = EQUALIZE) -> np.ndarray:
    """Rescale a grey uint8 patch to 37x43 and normalise it; float32 vector of 1591.

    "equalize": histogram equalisation (paper 6.2, used for detection). "standardize": zero mean and a
    fixed spread (128 +- 48 grey levels), used for identification where it kept about 1 point more
    accuracy on ORL than equalisation (equalisation flattens the shading that carries identity).
    """
    if patch.dtype != np.uint8 or patch.ndim != 2 or min(patch.shape) < 2:
        raise ValueError(f"preprocess wants a 2-D uint8 patch, got {patch.dtype} {patch.shape}")
    small = cv2.resize(patch, (FACE_W, FACE_H), interpolation=cv2.INTER_AREA)
    if mode == EQUALIZE:
        return cv2.equalizeHist(small).reshape(-1).astype(np.float32)
    if mode == STANDARDIZE:
        m, sd = cv2.meanStdDev(small)         # one pass (numpy's mean and std: two, and slower)
        v = small.reshape(-1).astype(np.float32)
        return (v - np.float32(m[0, 0])) * np.float32(48.0 / (float(sd[0, 0]) + 1.0)) + np.float32(128.0)
    if mode == "tan_triggs":   # lighting-normalised identification (issue 11): services/vision/lighting.py
        from anchorbot.services.vision.lighting import tan_triggs_vector
        return tan_triggs_vector(patch)
    if mode == "tan_triggs_hog":   # and HOG of it (a longer vector: services/vision/lighting.py)
        from anchorbot.services.vision.lighting import tan_triggs_hog_vector
        return tan_triggs_hog_vector(patch)
    raise ValueError(f"unknown preprocessing {mode!r}")


def preprocess_many(patches: list[np.ndarray], mode: str = EQUALIZE) -> np.ndarray:
    """`preprocess` of several grey uint8 patches (views into a frame are fine): (n, 1591) float32.
    Standardised patches are normalised in one batch (the identity-crop refinement prepares 24 per
    face; one call each cost about 30 us, mostly Python)."""
    if mode != STANDARDIZE or not patches:
        return np.stack([preprocess(np.ascontiguousarray(p), mode) for p in patches]) if patches else np.zeros((0, FACE_PIXELS), np.float32)
    small = np.empty((len(patches), FACE_PIXELS), np.uint8)
    for i, p in enumerate(patches):
        if p.dtype != np.uint8 or p.ndim != 2 or min(p.shape) < 2:
            raise ValueError(f"preprocess wants a 2-D uint8 patch, got {p.dtype} {p.shape}")
        small[i] = cv2.resize(p, (FACE_W, FACE_H), interpolation=cv2.INTER_AREA).reshape(-1)
    m = small.mean(1)
    sd = small.std(1)
    v = small.astype(np.float32)
    return ((v - m.astype(np.float32)[:, None]) * (48.0 / (sd + 1.0)).astype(np.float32)[:, None]
            + np.float32(128.0))


def crop_orl_central(img: np.ndarray) -> np.ndarray:
    """The central-face crop of an ORL-like image (face filling the frame), scaled to its 92x112 frame."""
    h, w = img.shape[:2]
    left, top, cw, ch = ORL_CENTRAL_BOX
    sx, sy = w / 92.0, h / 112.0
    x0, y0 = int(round(left * sx)), int(round(top * sy))
    x1, y1 = int(round((left + cw) * sx)), int(round((top + ch) * sy))
    return img[y0:y1, x0:x1]


@dataclass(frozen=True)
class FaceSpace:
    """Mean face, orthonormal eigenfaces (rows) and their variances, plus the residual threshold.

    The residual is the RMS reconstruction error per pixel (grey levels, 0..255) of a preprocessed
    patch; a patch is a face when its residual is below `residual_threshold`.
    """

    mean: np.ndarray          # (1591,) float32
    basis: np.ndarray         # (k, 1591) float32, orthonormal rows
    eigenvalues: np.ndarray   # (k,) float32, variance of the coefficients on the training set
    residual_threshold: float = np.inf
    preprocessing: str = EQUALIZE
    meta: dict = field(default_factory=dict)

    def prepare(self, patch: np.ndarray) -> np.ndarray:
        """A grey uint8 patch as this space's preprocessed vector."""
        return preprocess(patch, self.preprocessing)

    def prepare_many(self, patches: list[np.ndarray]) -> np.ndarray:
        """Grey uint8 patches as this space's preprocessed vectors (n, d), in one batch where it can."""
        return preprocess_many(patches, self.preprocessing)

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[0])

    def project(self, x: np.ndarray) -> np.ndarray:
        """Face-space coefficients of preprocessed vectors (n, 1591) or (1591,)."""
        return self.coefficients(x)[0]

    def coefficients(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(coefficients (n, k), squared norm |x - mean|^2 (n,)) of vectors (n, 1591), or ((k,), ())
        for one vector (1591,): one numba pass (the BLAS product was 5x slower on the robot's batches)."""
        x = np.asarray(x, np.float32)
        one = x.ndim == 1
        x2 = np.ascontiguousarray(x.reshape(1, -1) if one else x)
        if x2.shape[1] != self.mean.shape[0]:
            raise ValueError(f"vectors of {x2.shape[1]} values, the face space has {self.mean.shape[0]}")
        c, ss = _centred_products(x2, np.ascontiguousarray(self.mean, np.float32),
                                  np.ascontiguousarray(self.basis, np.float32))
        return (c[0], ss[0]) if one else (c, ss)

    def reconstruct(self, coeffs: np.ndarray) -> np.ndarray:
        return self.mean + np.asarray(coeffs, np.float32) @ self.basis

    def residual(self, x: np.ndarray) -> np.ndarray:
        """RMS distance from face space per pixel, for vectors (n, 1591) -> (n,) or (1591,) -> ()."""
        c, dd = self.coefficients(x)
        # |d - c B|^2 = |d|^2 - |c|^2 for orthonormal B
        r2 = np.maximum(dd - (c * c).sum(-1), 0.0)
        return np.sqrt(r2 / FACE_PIXELS)

    def truncated(self, k: int) -> "FaceSpace":
        return FaceSpace(self.mean, self.basis[:k], self.eigenvalues[:k], self.residual_threshold,
                         self.preprocessing, dict(self.meta))

    def with_threshold(self, threshold: float) -> "FaceSpace":
        return FaceSpace(self.mean, self.basis, self.eigenvalues, float(threshold), self.preprocessing,
                         dict(self.meta))


@kernel("f4[:, ::1]", "f4[::1]", "f4[:, ::1]", fastmath=True)
def _centred_products(x, mean, basis):
    """d = x - mean per row: (d @ basis.T (n, k), |d|^2 (n,)), float32."""
    n, p = x.shape
    k = basis.shape[0]
    c = np.empty((n, k), np.float32)
    ss = np.empty(n, np.float32)
    d = np.empty(p, np.float32)
    for i in range(n):
        acc = np.float32(0.0)
        for j in range(p):
            v = x[i, j] - mean[j]
            d[j] = v
            acc += v * v
        ss[i] = acc
        for kk in range(k):
            acc = np.float32(0.0)
            for j in range(p):
                acc += d[j] * basis[kk, j]
            c[i, kk] = acc
    return c, ss


def fit_face_space(samples: np.ndarray, n_components: int, preprocessing: str = EQUALIZE) -> FaceSpace:
    """PCA (Kirby & Sirovich; Turk & Pentland) on preprocessed vectors (n, 1591) (paper 6.2)."""
    x = np.asarray(samples, np.float64)
    width = x.shape[-1] if preprocessing == "tan_triggs_hog" and x.ndim else FACE_PIXELS   # longer vectors
    if x.ndim != 2 or x.shape[1] != width or len(x) < 2:
        raise ValueError(f"need (n>=2, {width}) samples, got {x.shape}")
    mean = x.mean(0)
    d = x - mean
    # economy SVD: rows of vt are the eigenfaces
    _, s, vt = np.linalg.svd(d, full_matrices=False)
    k = int(min(n_components, len(s), len(x) - 1))
    ev = (s[:k] ** 2) / max(len(x) - 1, 1)
    return FaceSpace(mean.astype(np.float32), vt[:k].astype(np.float32), ev.astype(np.float32),
                     preprocessing=preprocessing)


def fit_identity_space(samples: np.ndarray, labels: np.ndarray, n_components: int,
                       preprocessing: str = STANDARDIZE, min_lda_people: int = 20) -> FaceSpace:
    """The space the identification mixtures live in: PCA to `n_components`, then, with at least
    `min_lda_people` people, Fisher's linear discriminant (people - 1 dimensions) on top, which
    spreads people apart relative to each person's own variation (Belhumeur et al.; on ORL, 40
    people, 5 images each: 0.964 vs 0.932 in PCA space). With few people LDA has too few dimensions
    (8 for 9 people) and PCA stays. The result is a FaceSpace whose `basis` rows are not orthonormal
    (project() is exact; residual() is meaningless); `eigenvalues` are the training variances."""
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis  # fitting only

    pca = fit_face_space(samples, n_components, preprocessing)
    labels = np.asarray(labels)
    people = len(np.unique(labels))
    if people < min_lda_people:
        return FaceSpace(pca.mean, pca.basis, pca.eigenvalues, np.inf, preprocessing,
                         {"projection": "pca"})
    c = pca.project(samples).astype(np.float64)
    lda = LinearDiscriminantAnalysis(solver="svd").fit(c, labels)
    k = min(people - 1, c.shape[1])
    sc = lda.scalings_[:, :k]                                  # (pca k, lda k)
    mean = pca.mean.astype(np.float64) + lda.xbar_ @ pca.basis.astype(np.float64)
    basis = (sc.T @ pca.basis.astype(np.float64)).astype(np.float32)
    proj = (np.asarray(samples, np.float64) - mean) @ basis.T.astype(np.float64)
    return FaceSpace(mean.astype(np.float32), basis, proj.var(0).astype(np.float32), np.inf,
                     preprocessing, {"projection": "pca+lda", "pca_components": int(pca.n_components)})


def coefficients_to_image(space: FaceSpace, coeffs: np.ndarray) -> np.ndarray:
    """A 43x37 (rows x cols) uint8 face image rendered from face-space coefficients (for the simulator).

    Coefficients beyond the model's components are ignored; fewer are zero-padded.
    """
    c = np.zeros(space.n_components, np.float32)
    given = np.asarray(coeffs, np.float32).reshape(-1)[: space.n_components]
    c[: len(given)] = given
    img = space.reconstruct(c).reshape(FACE_H, FACE_W)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class FaceHit:
    """Result of a face search: window centre and central-face width in image pixels."""

    cx: float
    cy: float
    width_px: float
    residual: float
    is_face: bool
    evaluations: int

    @property
    def height_px(self) -> float:
        return self.width_px * FACE_H / FACE_W

    def face_box(self) -> tuple[float, float, float, float]:
        """Full-face box (left, top, width, height) around the central window (for display/matching)."""
        w = self.width_px * FULL_FACE_PER_CENTRAL_W
        h = w
        return (self.cx - w / 2, self.cy - h / 2 + 0.05 * h, w, h)


def window_vectors(grey: np.ndarray, centres: list[tuple[int, int]], width_px: float,
                   mode: str = EQUALIZE) -> tuple[np.ndarray, np.ndarray]:
    """Preprocessed vectors of windows of central-face width `width_px` at the given centres.

    Returns (vectors (n,1591), valid mask (n,)); windows leaving the image are invalid.
    """
    h_img, w_img = grey.shape
    ww = max(int(round(width_px)), 4)
    wh = max(int(round(width_px * FACE_H / FACE_W)), 4)
    out = np.zeros((len(centres), FACE_PIXELS), np.float32)
    valid = np.zeros(len(centres), bool)
    for i, (cx, cy) in enumerate(centres):
        x0 = int(cx) - ww // 2
        y0 = int(cy) - wh // 2
        if x0 < 0 or y0 < 0 or x0 + ww > w_img or y0 + wh > h_img:
            continue
        out[i] = preprocess(grey[y0:y0 + wh, x0:x0 + ww], mode)
        valid[i] = True
    return out, valid


def search_face(space: FaceSpace, grey: np.ndarray, start_xy: tuple[float, float], width_px: float,
                scales: tuple[float, ...] = (1.0, 0.925, 1.075, 0.85, 1.15),
                max_steps: int = 60) -> FaceHit:
    """Steepest-descent face search from a skin region's centre of mass (paper 6.2).

    At the current window position the residuals at the neighbouring positions (+-1 step in x and y,
    a step being one 37-px sample pixel scaled to the window) are computed and the search moves to the
    lowest one; it stops at a face (residual below threshold) or a local minimum. From the minimum the
    search is repeated at window sizes -+7.5 % and then -+15 %. Returns the face found, or else the best
    window seen (is_face False).
    """
    best: FaceHit | None = None
    pos = (int(round(start_xy[0])), int(round(start_xy[1])))
    n_eval = 0
    for scale in scales:
        w = width_px * scale
        step = max(1, int(round(w / FACE_W)))
        cache: dict[tuple[int, int], float] = {}

        def residuals(points):
            nonlocal n_eval
            todo = [p for p in points if p not in cache]
            if todo:
                vecs, valid = window_vectors(grey, todo, w, space.preprocessing)
                res = np.full(len(todo), np.inf, np.float32)
                if valid.any():
                    res[valid] = space.residual(vecs[valid])
                    n_eval += int(valid.sum())
                for p, r in zip(todo, res):
                    cache[p] = float(r)
            return [cache[p] for p in points]

        cur = pos
        (r_cur,) = residuals([cur])
        for _ in range(max_steps):
            if r_cur < space.residual_threshold:
                break
            nbrs = [(cur[0] + step, cur[1]), (cur[0] - step, cur[1]),
                    (cur[0], cur[1] + step), (cur[0], cur[1] - step)]
            rs = residuals(nbrs)
            j = int(np.argmin(rs))
            if rs[j] >= r_cur:
                break   # local minimum
            cur, r_cur = nbrs[j], rs[j]
        hit = FaceHit(float(cur[0]), float(cur[1]), float(w), float(r_cur),
                      bool(r_cur < space.residual_threshold), 0)
        if best is None or hit.residual < best.residual:
            best = hit
            pos = cur
        if best.is_face:
            break
    assert best is not None
    return FaceHit(best.cx, best.cy, best.width_px, best.residual, best.is_face, n_eval)


def jittered_samples(grey: np.ndarray, box: tuple[float, float, float, float], n: int,
                     rng: np.random.Generator, shift_frac: float = 0.04, scale_frac: float = 0.05,
                     mirror: bool = True, mode: str = EQUALIZE) -> np.ndarray:
    """`n` preprocessed vectors of a face box (left, top, w, h): the box itself, then random small
    shifts, scalings and mirror images; enrolment gets more samples from a few frames (up to 50)."""
    h_img, w_img = grey.shape
    left, top, bw, bh = box
    out = []
    for i in range(n):
        if i == 0:
            dx = dy = 0.0
            s = 1.0
            flip = False
        else:
            dx, dy = rng.uniform(-shift_frac, shift_frac, 2) * (bw, bh)
            s = 1.0 + rng.uniform(-scale_frac, scale_frac)
            flip = mirror and bool(rng.integers(2))
        cw, ch = bw * s, bh * s
        cx, cy = left + bw / 2 + dx, top + bh / 2 + dy
        x0 = int(round(max(0, cx - cw / 2)))
        y0 = int(round(max(0, cy - ch / 2)))
        x1 = int(round(min(w_img, cx + cw / 2)))
        y1 = int(round(min(h_img, cy + ch / 2)))
        patch = grey[y0:y1, x0:x1]
        if flip:
            patch = np.ascontiguousarray(patch[:, ::-1])
        out.append(preprocess(patch, mode))
    return np.stack(out)
