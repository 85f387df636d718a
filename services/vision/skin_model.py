"""Adaptive skin-colour segmentation in r-g chromaticity, one Gaussian per tracked skin region
(paper 6.2, after Fritsch et al. [8]); the skin locus filters pixels before a model is updated.

Pure: the locus and the global model come in as values (`skin_locus.json` is read by the shell).
Speed: colours are quantised to 5 bits per channel (32768 bins); the skin decision of a bin comes
from squared Mahalanobis distances in float32 (p >= threshold <=> d^2 <= -2 ln threshold), without
the exponential. The models change in every frame with a verified face, so one numba pass over the
frame decides each bin the frame holds the first time it meets it (`_owner_image`; the whole table,
`_build_lut`, gives the same owners and serves the tests). The face-ellipse statistics that update a
model are one numba pass too (`_ellipse_moments`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from anchorbot.common.kernel_library import kernel

BITS = 5
LEVELS = 1 << BITS
NO_MODEL = 255


@dataclass(frozen=True)
class SkinLocus:
    """The shell-shaped skin locus in r-g (Soriano et al. 2000 form): lower < g < upper (quadratics in
    r), r in [r_min, r_max], and not too close to white (r, g) = (1/3, 1/3)."""

    upper: tuple[float, float, float] = (-1.3767, 1.0743, 0.1452)   # a r^2 + b r + c
    lower: tuple[float, float, float] = (-0.776, 0.5601, 0.1766)
    white_radius: float = 0.02
    r_min: float = 0.2
    r_max: float = 0.65

    def contains(self, r: np.ndarray, g: np.ndarray) -> np.ndarray:
        a, b, c = self.upper
        up = a * r * r + b * r + c
        a, b, c = self.lower
        lo = a * r * r + b * r + c
        white = (r - 1 / 3) ** 2 + (g - 1 / 3) ** 2 < self.white_radius ** 2
        return (g < up) & (g > lo) & ~white & (r >= self.r_min) & (r <= self.r_max)


@dataclass(frozen=True)
class SkinGaussian:
    """A skin colour model: mean and covariance in (r, g)."""

    mean: np.ndarray   # (2,)
    cov: np.ndarray    # (2, 2)

    def probability(self, rg: np.ndarray) -> np.ndarray:
        """Unnormalised Gaussian exp(-d^2/2) (d = Mahalanobis distance): 1 at the mean, so the paper's
        0.2 threshold means d < 1.79 whatever the model's spread (a normalised density would make the
        threshold depend on the covariance's determinant)."""
        (a, b), (_, c) = np.linalg.inv(self.cov)
        dx = rg[..., 0] - self.mean[0]
        dy = rg[..., 1] - self.mean[1]
        return np.exp(-0.5 * (a * dx * dx + 2.0 * b * dx * dy + c * dy * dy))

    def distance2(self, r: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance d^2 (probability = exp(-d^2/2)) of float32 r, g arrays, in float32."""
        (a, b), (_, c) = np.linalg.inv(self.cov).astype(np.float32)
        dx = r - np.float32(self.mean[0])
        dy = g - np.float32(self.mean[1])
        return (a * dx) * dx + (np.float32(2.0) * b * dx) * dy + (c * dy) * dy


def blend(old: SkinGaussian, local: SkinGaussian, gamma: float) -> SkinGaussian:
    """mu_new = gamma mu_local + (1-gamma) mu_old; Sigma likewise (paper 6.2, gamma = 0.6)."""
    return SkinGaussian(gamma * local.mean + (1 - gamma) * old.mean,
                        gamma * local.cov + (1 - gamma) * old.cov)


def chromaticity(bgr: np.ndarray) -> np.ndarray:
    """(..., 2) r = R/(R+G+B), g = G/(R+G+B) of uint8 BGR pixels (black gives (1/3, 1/3))."""
    x = bgr.astype(np.float32)
    s = x.sum(-1)
    black = s == 0
    s[black] = 1.0
    rg = x[..., 1:][..., ::-1] / s[..., None]
    rg[black] = np.float32(1 / 3)
    return rg


def _bin_centres_rg() -> np.ndarray:
    q = (np.arange(LEVELS) + 0.5) * (256 / LEVELS)
    b, g, r = np.meshgrid(q, q, q, indexing="ij")     # index = b<<10 | g<<5 | r
    bgr = np.stack([b, g, r], -1).reshape(-1, 3)
    s = bgr.sum(1)
    return np.stack([bgr[:, 2] / s, bgr[:, 1] / s], -1)


_BIN_RG = _bin_centres_rg()
_BIN_R = np.ascontiguousarray(_BIN_RG[:, 0], np.float32)
_BIN_G = np.ascontiguousarray(_BIN_RG[:, 1], np.float32)


def bin_index(bgr: np.ndarray) -> np.ndarray:
    """Quantised colour index (b<<10 | g<<5 | r) per pixel, uint16."""
    q = bgr.reshape(-1, 3) >> (8 - BITS)
    i = q[:, 0].astype(np.uint16)
    i <<= BITS
    i |= q[:, 1]
    i <<= BITS
    i |= q[:, 2]
    return i.reshape(bgr.shape[:-1])


@dataclass(frozen=True)
class SkinRegion:
    """A connected skin region: bounding box, area, centre of mass and the model that claims it."""

    label: int
    left: int
    top: int
    width: int
    height: int
    area: int
    com_x: float
    com_y: float
    model_id: int          # id of the tracked model, or -1 for the global (initial) model


@dataclass
class TrackedModel:
    model_id: int
    gaussian: SkinGaussian
    last_used_frame: int


@dataclass
class SkinSegmenter:
    """Skin probability = max over the global model and the tracked models; binarised at 0.2;
    connected components give regions. Tracked models are created for new verified faces, updated
    with gamma from the pixels of an ellipse at the face that lie inside the skin locus, and dropped
    after `max_idle_frames` frames without a verified face."""

    locus: SkinLocus
    global_model: SkinGaussian
    threshold: float = 0.2
    gamma: float = 0.6
    max_idle_frames: int = 15
    min_update_pixels: int = 20
    min_region_area: int = 30
    models: list[TrackedModel] = field(default_factory=list)
    frame: int = 0
    _next_id: int = 0
    _lut: np.ndarray | None = None       # uint8 bin -> owner (0 global, k+1 tracked k, 255 none)

    # ---- lookup table
    def _row(self, key, g: SkinGaussian) -> np.ndarray:
        """Squared Mahalanobis distance of every colour bin under one model, cached until that model
        changes."""
        cache = self.__dict__.setdefault("_rows", {})
        hit = cache.get(key)
        if hit is None or hit[0] is not g:
            hit = (g, g.distance2(_BIN_R, _BIN_G))
            cache[key] = hit
        return hit[1]

    def _build_lut(self) -> np.ndarray:
        rows = [self._row("global", self.global_model)] + [self._row(m.model_id, m.gaussian)
                                                            for m in self.models]
        live = {"global"} | {m.model_id for m in self.models}
        for k in [k for k in self.__dict__.get("_rows", {}) if k not in live]:
            del self.__dict__["_rows"][k]
        owner = np.zeros(len(rows[0]), np.uint8)
        best = rows[0].copy()
        for k, d2 in enumerate(rows[1:], 1):      # the nearest model (first on ties, as argmax)
            nearer = d2 < best
            owner[nearer] = k
            np.minimum(best, d2, out=best)
        owner[best > np.float32(-2.0 * np.log(self.threshold))] = NO_MODEL
        return owner

    def _params(self) -> np.ndarray:
        """(1 + tracked models, 5) float32 rows (mean r, mean g, a, 2b, c) of the inverse covariances
        [[a, b], [b, c]]: what `SkinGaussian.distance2` computes with, for `_owner_image`."""
        rows = []
        for g in [self.global_model] + [m.gaussian for m in self.models]:
            (a, b), (_, c) = np.linalg.inv(g.cov).astype(np.float32)
            rows.append((np.float32(g.mean[0]), np.float32(g.mean[1]), a, np.float32(2.0) * b, c))
        return np.array(rows, np.float32)

    def _max_d2(self) -> np.float32:
        return np.float32(-2.0 * np.log(self.threshold))

    def _owners(self) -> np.ndarray:
        if self._lut is None:
            self._lut = self._build_lut()
        return self._lut

    def probability(self, bgr: np.ndarray) -> np.ndarray:
        """Exact (unquantised) skin probability image, max over models (for inspection and tests)."""
        rg = chromaticity(bgr)
        gaussians = [self.global_model] + [m.gaussian for m in self.models]
        return np.max(np.stack([g.probability(rg) for g in gaussians]), 0)

    def segment(self, bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[SkinRegion]]:
        """(binary mask uint8, label image int32, regions) for a whole BGR uint8 frame."""
        self.frame += 1
        owner, mask = _owner_image(np.ascontiguousarray(bgr), self._params(), self._max_d2(), _BIN_R, _BIN_G)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        regions = []
        ids = [-1] + [m.model_id for m in self.models]
        counts = _label_owner_counts(labels, owner, n, len(ids)) if len(ids) > 1 else None
        for lab in np.nonzero(stats[1:, cv2.CC_STAT_AREA] >= self.min_region_area)[0] + 1:
            lab = int(lab)
            x, y, w, h, area = (int(v) for v in stats[lab])
            if counts is not None:
                mid = ids[int(np.argmax(counts[lab]))]
            else:
                mid = -1
            regions.append(SkinRegion(lab, x, y, w, h, area, float(cents[lab][0]),
                                      float(cents[lab][1]), mid))
        return mask, labels, regions

    # ---- adaptation
    def local_gaussian(self, bgr: np.ndarray, centre: tuple[float, float],
                       axes: tuple[float, float]) -> SkinGaussian | None:
        """Mean and covariance of the pixels in the ellipse (centre, half-axes) inside the skin locus."""
        h, w = bgr.shape[:2]
        cx, cy = int(round(centre[0])), int(round(centre[1]))
        ax, ay = max(1, int(round(axes[0]))), max(1, int(round(axes[1])))
        x0, y0, x1, y1 = max(0, cx - ax), max(0, cy - ay), min(w, cx + ax + 1), min(h, cy + ay + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        m = np.zeros((y1 - y0, x1 - x0), np.uint8)       # the ellipse's bounding box only
        cv2.ellipse(m, (cx - x0, cy - y0), (ax, ay), 0, 0, 360, 1, -1)
        lc = self.locus
        n, mr, mg, srr, srg, sgg = _ellipse_moments(
            np.ascontiguousarray(bgr[y0:y1, x0:x1]), m, np.array([*lc.upper, *lc.lower], np.float32),
            np.float32(lc.white_radius ** 2), np.float32(lc.r_min), np.float32(lc.r_max))
        if n < max(self.min_update_pixels, 2):
            return None
        cov = np.array([[srr, srg], [srg, sgg]]) / (n - 1) + np.eye(2) * 1e-6
        return SkinGaussian(np.array([mr, mg]), cov)

    def update_face(self, bgr: np.ndarray, region: SkinRegion | None, centre: tuple[float, float],
                    axes: tuple[float, float]) -> int | None:
        """After a verified face: update the region's tracked model, or start a new one (blended from
        the global model) for a face in a region no tracked model claims. Returns the model id."""
        local = self.local_gaussian(bgr, centre, axes)
        if local is None:
            return None
        target = None
        if region is not None and region.model_id >= 0:
            target = next((m for m in self.models if m.model_id == region.model_id), None)
        if target is None:
            target = TrackedModel(self._next_id, blend(self.global_model, local, self.gamma), self.frame)
            self._next_id += 1
            self.models.append(target)
        else:
            target.gaussian = blend(target.gaussian, local, self.gamma)
            target.last_used_frame = self.frame
        self._lut = None
        return target.model_id

    def end_frame(self) -> None:
        """Drop tracked models that have verified no face for `max_idle_frames` frames."""
        keep = [m for m in self.models if self.frame - m.last_used_frame <= self.max_idle_frames]
        if len(keep) != len(self.models):
            self.models = keep
            self._lut = None
        if len(self.models) > 250:
            self.models = sorted(self.models, key=lambda m: -m.last_used_frame)[:250]
            self._lut = None


@kernel("u1[:, :, ::1]", "f4[:, ::1]", "f4", "f4[::1]", "f4[::1]", fastmath=False)
def _owner_image(bgr, params, max_d2, bin_r, bin_g):
    """(owner, mask) uint8 images of a BGR frame: the owner of a pixel's colour bin (`bin_index`) is
    the model (row of params: mean r, mean g, a, 2b, c) with the least float32 squared Mahalanobis
    distance of the bin centre (the first on ties), NO_MODEL when that exceeds max_d2, as
    `SkinSegmenter._build_lut`; each bin the frame holds is decided once."""
    h, w = bgr.shape[0], bgr.shape[1]
    lut = np.full(1 << (3 * BITS), 254, np.uint8)        # 254: not decided yet
    owner = np.empty((h, w), np.uint8)
    mask = np.empty((h, w), np.uint8)
    shift = 8 - BITS
    for y in range(h):
        for x in range(w):
            i = ((np.int64(bgr[y, x, 0]) >> shift) << (2 * BITS)) | ((np.int64(bgr[y, x, 1]) >> shift) << BITS) \
                | (np.int64(bgr[y, x, 2]) >> shift)
            o = lut[i]
            if o == 254:
                best = np.float32(0.0)
                o = 0
                for k in range(params.shape[0]):
                    dx = bin_r[i] - params[k, 0]
                    dy = bin_g[i] - params[k, 1]
                    d2 = (params[k, 2] * dx) * dx + (params[k, 3] * dx) * dy + (params[k, 4] * dy) * dy
                    if k == 0 or d2 < best:
                        best = d2
                        o = k
                if best > max_d2:
                    o = NO_MODEL
                lut[i] = o
            owner[y, x] = o
            mask[y, x] = 0 if o == NO_MODEL else 1
    return owner, mask


@kernel("u1[:, :, ::1]", "u1[:, ::1]", "f4[::1]", "f4", "f4", "f4", fastmath=False)
def _ellipse_moments(bgr, m, quad, white_r2, r_min, r_max):
    """(n, mean r, mean g, sum (r - mean r)^2, sum (r - mean r)(g - mean g), sum (g - mean g)^2) of the
    chromaticities (float32, as `chromaticity`) of the pixels where m > 0 that lie inside the skin
    locus (quad: its upper then lower quadratic's a, b, c; as `SkinLocus.contains`)."""
    h, w = m.shape
    rs = np.empty(h * w, np.float32)
    gs = np.empty(h * w, np.float32)
    third = np.float32(1.0 / 3.0)
    n = 0
    for y in range(h):
        for x in range(w):
            if m[y, x] == 0:
                continue
            b = np.float32(bgr[y, x, 0])
            g = np.float32(bgr[y, x, 1])
            r = np.float32(bgr[y, x, 2])
            s = b + g + r
            if s == 0:
                cr = third
                cg = third
            else:
                cr = r / s
                cg = g / s
            up = quad[0] * cr * cr + quad[1] * cr + quad[2]
            lo = quad[3] * cr * cr + quad[4] * cr + quad[5]
            white = (cr - third) ** 2 + (cg - third) ** 2 < white_r2
            if cg < up and cg > lo and not white and cr >= r_min and cr <= r_max:
                rs[n] = cr
                gs[n] = cg
                n += 1
    mr = 0.0
    mg = 0.0
    for j in range(n):
        mr += rs[j]
        mg += gs[j]
    if n > 0:
        mr /= n
        mg /= n
    srr = 0.0
    srg = 0.0
    sgg = 0.0
    for j in range(n):
        dr = rs[j] - mr
        dg = gs[j] - mg
        srr += dr * dr
        srg += dr * dg
        sgg += dg * dg
    return n, mr, mg, srr, srg, sgg


@kernel("i4[:, ::1]", "u1[:, ::1]", "i8", "i8")
def _label_owner_counts(labels, owner, n_labels, n_models):
    """(n_labels, n_models) pixel counts of each label's pixels per owning model (owners >= n_models,
    i.e. NO_MODEL, are not counted)."""
    counts = np.zeros((n_labels, n_models), np.int64)
    h, w = labels.shape
    for y in range(h):
        for x in range(w):
            o = owner[y, x]
            if o < n_models:
                counts[labels[y, x], o] += 1
    return counts
