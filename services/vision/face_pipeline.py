"""The per-frame face pipeline (paper 6.2): skin segmentation of the whole frame, eigenface
verification per skin region, skin-model adaptation at verified faces, attributes, identification.

Pure: state (the skin models) lives in the FacePipeline object; time comes in with the frame.
Presets: "paper" verifies each region by the steepest-descent search from its centre of mass;
"scan" (for crowded scenes, where one skin region holds several faces and necks or arms) scans
windows over the skin regions at several sizes and keeps every window under the residual threshold;
"verified" (the default when a FaceVerifier is given) scans each skin region at window sizes plausible
for it: per size the region is rescaled once, its HOG cell grid computed once, and every cell-aligned
window scored by a HOG-only linear gate in one product; the few survivors get the eigenface statistics
(DFFS, DIFS, whitened coefficients) and the full verifier score; accepted windows are merged
(non-maximum suppression) and refined over neighbouring positions and sizes (+-7.5 %).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from anchorbot.common.kernel_library import kernel
from anchorbot.services.vision.eigenface import (
    FACE_H,
    FACE_W,
    FaceHit,
    FaceSpace,
    equalize_rows,
    gather_windows,
    search_face,
    window_vectors,
)
from anchorbot.services.vision.face_attributes import CameraModel, FaceAttributes, face_attributes
from anchorbot.services.vision.face_verifier import (
    CELL,
    N_HOG,
    FaceVerifier,
    dense_hog_scores,
    frame_blocks,
    frame_window_features,
    hog_blocks_and_scores,
    hog_window_px,
    orientation_channels,
    space_features,
    window_cell_px,
    window_hog_from_blocks,
    windows_inside,
)
from anchorbot.services.vision.identification import FaceIdentifier, Identity
from anchorbot.services.vision.identity_crop import refined_identity_choice
from anchorbot.services.vision.skin_model import (
    _BIN_G,
    _BIN_R,
    SkinRegion,
    SkinSegmenter,
    _label_owner_counts,
    _owner_image,
)

WINDOW_MAX_SURVIVORS = 400     # per-window-HOG verifiers: per region and size, the best gated windows kept



def _skin_enough(integ: np.ndarray, lx: np.ndarray, ty: np.ndarray, win_w: float, win_h: float,
                 img_w: int, img_h: int, min_skin: float) -> np.ndarray:
    """Per window (left lx, top ty, size win_w x win_h in image pixels): whether at least min_skin of
    its pixels are skin, from the skin mask's integral image (windows clipped to the image)."""
    wx0 = np.clip(lx.astype(int), 0, img_w)
    wy0 = np.clip(ty.astype(int), 0, img_h)
    wx1 = np.clip((lx + win_w).astype(int), 0, img_w)
    wy1 = np.clip((ty + win_h).astype(int), 0, img_h)
    skin = integ[wy1, wx1] - integ[wy0, wx1] - integ[wy1, wx0] + integ[wy0, wx0]
    return skin >= min_skin * np.maximum((wx1 - wx0) * (wy1 - wy0), 1)

@kernel("f4[:, ::1]", "f4", "i4[:, ::1]", "i8", "i8", "f8", "f8", "f8", "f8", "i8", "i8", "f8", "i8")
def _gated_skin_windows(score, thr, integ, x0, y0, sx, sy, win_w, win_h, img_w, img_h, min_skin, cell):
    """(ys, xs, left, top) of the cell-grid windows scoring >= thr whose box (image pixels, clipped
    to the image) is at least min_skin skin by the mask's integral image; as `_skin_enough`."""
    ny, nx = score.shape
    ys = np.empty(ny * nx, np.int64)
    xs = np.empty(ny * nx, np.int64)
    lxs = np.empty(ny * nx, np.float64)
    tys = np.empty(ny * nx, np.float64)
    n = 0
    for y in range(ny):
        for x in range(nx):
            if score[y, x] < thr:
                continue
            lx = x0 + (x * cell) / sx
            ty = y0 + (y * cell) / sy
            wx0 = min(max(int(lx), 0), img_w)
            wy0 = min(max(int(ty), 0), img_h)
            wx1 = min(max(int(lx + win_w), 0), img_w)
            wy1 = min(max(int(ty + win_h), 0), img_h)
            skin = integ[wy1, wx1] - integ[wy0, wx1] - integ[wy1, wx0] + integ[wy0, wx0]
            if skin >= min_skin * max((wx1 - wx0) * (wy1 - wy0), 1):
                ys[n], xs[n], lxs[n], tys[n] = y, x, lx, ty
                n += 1
    return ys[:n], xs[:n], lxs[:n], tys[:n]


_KERNELS_LOADED = False


def _load_kernels(pipe: "FacePipeline") -> None:
    """Run every numba kernel of the pipeline once on tiny inputs of the types the frames give, once
    per process: loading (or, after a source change, compiling) them takes 0.5-1.5 s, which is due at
    start-up, not in the first frames."""
    global _KERNELS_LOADED
    if _KERNELS_LOADED:
        return
    raw = np.zeros((1, FACE_H * FACE_W), np.uint8)
    pipe.segmenter.local_gaussian(np.zeros((4, 4, 3), np.uint8), (2.0, 2.0), (1.0, 1.0))
    _owner_image(np.zeros((1, 1, 3), np.uint8), pipe.segmenter._params(), pipe.segmenter._max_d2(), _BIN_R, _BIN_G)
    _label_owner_counts(np.zeros((1, 1), np.int32), np.zeros((1, 1), np.uint8), 1, 2)
    pipe.detect_space.coefficients(equalize_rows(gather_windows(np.zeros((FACE_H, FACE_W), np.uint8), [0], [0])))
    if pipe.verifier is not None:
        gw, gb, _ = pipe._gate()
        hw, hh = hog_window_px(pipe.verifier.cell_px)
        blocks, score = hog_blocks_and_scores(np.zeros((hh, hw), np.uint8), gw, gb, pipe.verifier.cell_px)
        _gated_skin_windows(np.ascontiguousarray(score), np.float32(0.0), np.zeros((2, 2), np.int32), 0, 0,
                            1.0, 1.0, 1.0, 1.0, 1, 1, 0.5, pipe.verifier.cell_px)
        window_hog_from_blocks(blocks, np.zeros(1, np.int64), np.zeros(1, np.int64))
        pipe.verifier.score(pipe.detect_space, raw)
    _KERNELS_LOADED = True


def _survivor_windows(grey: np.ndarray, lx: np.ndarray, ty: np.ndarray, win_w: float, win_h: float,
                      s: float) -> np.ndarray:
    """Raw 37x43 windows (n, 1591) of same-size windows (left lx, top ty, win_w x win_h image pixels):
    their bounding box resized once by s (37 / window width)."""
    img_h, img_w = grey.shape
    sx0, sy0 = max(int(lx.min()), 0), max(int(ty.min()), 0)
    sx1 = min(img_w, int(np.ceil(lx.max() + win_w)) + 1)
    sy1 = min(img_h, int(np.ceil(ty.max() + win_h)) + 1)
    fw, fh = max(FACE_W, int(round((sx1 - sx0) * s))), max(FACE_H, int(round((sy1 - sy0) * s)))
    full = cv2.resize(grey[sy0:sy1, sx0:sx1], (fw, fh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    fx = np.clip(np.rint((lx - sx0) * fw / (sx1 - sx0)).astype(int), 0, fw - FACE_W)
    fy = np.clip(np.rint((ty - sy0) * fh / (sy1 - sy0)).astype(int), 0, fh - FACE_H)
    return gather_windows(full, fy, fx)


class BadFrame(ValueError):
    """The frame cannot be processed (wrong type, shape or size)."""


@dataclass(frozen=True)
class FaceDetection:
    """One verified face: full-face box (left, top, w, h in pixels), the central window, attributes."""

    box: tuple[float, float, float, float]
    centre_px: tuple[float, float]
    window_w_px: float
    residual: float
    attributes: FaceAttributes
    identity: Identity | None
    skin_model_id: int | None
    stamp_ns: int
    verifier_log_odds: float | None = None   # "verified" preset: the second-stage score


@dataclass(frozen=True)
class PipelineConfig:
    preset: str = "auto"               # "paper", "scan", "verified"; "auto": verified if a verifier is given
    verify_min_window_px: int = 16     # "verified": smallest central-face window
    verify_scale_step: float = 1.25    # "verified": window sizes differ by this factor
    verify_min_skin: float = 0.4       # "verified": skin fraction a window needs
    verify_min_region_ratio: float = 0.3   # window width >= this * min(region w, region h / 1.1)
    verify_max_region_ratio: float = 1.15   # window width <= this * min(region w, region h / 1.1)
    verify_margin: float = 0.0         # added to the verifier's threshold (log-odds)
    verify_pad: float = 0.15           # "verified": region box grown by this * window on each side
    verify_max_survivors: int = 60     # "verified": per region and size, the best gated windows kept
    verify_refine: bool = True         # "verified": hill-climb accepted windows (+-1 step, +-7.5 %)
    verify_track_steps: int = 1        # "verified", video: a region holding the centres of faces verified in
                                       # the previous frame is not scanned at sizes more than this many scale
                                       # steps below the smallest of them (-1: always every plausible size)
    verify_full_every: int = 5         # ... and every this many frames at every plausible size (new faces)
    nms_overlap: float = 0.3           # detections overlapping more (intersection / smaller) merge
    min_window_px: int = 12            # smallest central-face window considered
    window_per_region: float = 0.8     # initial window width / min(region w, region h / 1.1)
    scan_scale_step: float = 1.25      # "scan": window sizes differ by this factor
    scan_stride: float = 0.25          # "scan": stride as a fraction of the window
    scan_min_skin: float = 0.35        # "scan": skin fraction a window needs
    scan_max_windows: int = 4000
    identify: bool = True
    min_mean_grey: float = 4.0         # darker/brighter frames are skipped (no faces, no adaptation)
    max_mean_grey: float = 251.0


@dataclass
class FacePipeline:
    detect_space: FaceSpace
    segmenter: SkinSegmenter
    camera: CameraModel = field(default_factory=CameraModel)
    identify_space: FaceSpace | None = None
    identifier: FaceIdentifier | None = None
    config: PipelineConfig = field(default_factory=PipelineConfig)
    verifier: FaceVerifier | None = None

    def __post_init__(self) -> None:
        _load_kernels(self)
        self._frames = 0
        self._recent: list[tuple[float, float, float]] = []   # last frame's faces: centre x, y, window px
        self._recent_ident: list[tuple[float, float, float]] = []   # ... and their identity crops' widths
        self._ident_now: list[tuple[float, float, float]] = []
        # the identification space's universal background model is the identifier's unknown class
        # (stranger rejection), unless the caller gave the identifier one of its own
        ident, space = self.identifier, self.identify_space
        if ident is not None and space is not None and ident.background is None:
            bg = space.meta.get("background")
            if bg is not None:
                ident.background = bg
                ident.config = replace(ident.config,
                                       background_offset=float(space.meta.get("background_offset", 0.0)))
                ident._stack = None

    @property
    def preset(self) -> str:
        p = self.config.preset
        if p == "auto":
            return "verified" if self.verifier is not None else "paper"
        if p == "verified" and self.verifier is None:
            raise ValueError("preset 'verified' needs a FaceVerifier (face_model_file.load_face_verifier)")
        return p

    def process(self, bgr: np.ndarray, pan_rad: float, tilt_rad: float, stamp_ns: int) -> list[FaceDetection]:
        """Faces in one BGR uint8 frame taken at stamp_ns with the given pan/tilt."""
        if not isinstance(bgr, np.ndarray) or bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] != 3:
            raise BadFrame(f"need an HxWx3 uint8 BGR frame, got {getattr(bgr, 'dtype', type(bgr))} "
                           f"{getattr(bgr, 'shape', '')}")
        h, w = bgr.shape[:2]
        if min(h, w) < 2 * self.config.min_window_px:
            raise BadFrame(f"frame {w}x{h} too small")
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        m = float(grey.mean())
        if m < self.config.min_mean_grey or m > self.config.max_mean_grey:
            self.segmenter.frame += 1
            self.segmenter.end_frame()
            return []
        mask, labels, regions = self.segmenter.segment(bgr)
        hits: list[tuple[FaceHit, SkinRegion]] = []
        preset = self.preset
        if preset == "verified":
            hits = (self._verified(grey, mask, regions) if self.verifier.features == "frame"
                    else self._verified_window(grey, mask, regions))
        for reg in regions if preset != "verified" else []:
            if preset == "scan":
                hits += [(hh, reg) for hh in self._scan_region(grey, mask, reg)]
            else:
                hh = self._search_region(grey, reg)
                if hh is not None and hh.is_face:
                    hits.append((hh, reg))
        hits = _nms(hits, self.config.nms_overlap) if preset == "verified" else _suppress(hits)
        out = []
        idents = self._identify_all(grey, [hit for hit, _ in hits])
        for (hit, reg), ident in zip(hits, idents):
            box = hit.face_box()
            mid = self.segmenter.update_face(bgr, reg, (hit.cx, hit.cy),
                                             (hit.width_px * 0.5, hit.height_px * 0.55))
            attrs = face_attributes(self.camera, hit.cx, hit.cy, hit.width_px, w, h, pan_rad, tilt_rad)
            residual, score = hit.residual, None
            if preset == "verified":        # hit.residual carries the negated verifier score
                score = -hit.residual
                v = equalize_rows(self._windows(grey, [(int(hit.cx), int(hit.cy))], hit.width_px))
                residual = float(self.detect_space.residual(v)[0])
            out.append(FaceDetection(box, (hit.cx, hit.cy), hit.width_px, residual, attrs, ident,
                                     mid, stamp_ns, score))
        self.segmenter.end_frame()
        self._frames += 1
        self._recent = [(d.centre_px[0], d.centre_px[1], d.window_w_px) for d in out]
        self._recent_ident, self._ident_now = self._ident_now, []
        return out

    def _region_window(self, reg: SkinRegion) -> float:
        return self.config.window_per_region * min(reg.width, reg.height / 1.1)

    def _search_region(self, grey: np.ndarray, reg: SkinRegion) -> FaceHit | None:
        wpx = self._region_window(reg)
        if wpx < self.config.min_window_px:
            return None
        return search_face(self.detect_space, grey, (reg.com_x, reg.com_y), wpx)

    def _scan_region(self, grey: np.ndarray, mask: np.ndarray, reg: SkinRegion) -> list[FaceHit]:
        cfg = self.config
        space = self.detect_space
        out = []
        wmax = min(reg.width, reg.height / 1.1) * 1.1
        wpx = float(cfg.min_window_px)
        integ = cv2.integral(mask)
        n_windows = 0
        while wpx <= wmax:
            hpx = wpx * FACE_H / FACE_W
            stride = max(1, int(wpx * cfg.scan_stride))
            xs = np.arange(reg.left + wpx / 2, reg.left + reg.width - wpx / 2 + 1, stride)
            ys = np.arange(reg.top + hpx / 2, reg.top + reg.height - hpx / 2 + 1, stride)
            cands = []
            for y in ys:
                for x in xs:
                    x0, y0 = int(x - wpx / 2), int(y - hpx / 2)
                    x1, y1 = int(x0 + wpx), int(y0 + hpx)
                    if x0 < 0 or y0 < 0 or x1 > mask.shape[1] or y1 > mask.shape[0]:
                        continue
                    skin = integ[y1, x1] - integ[y0, x1] - integ[y1, x0] + integ[y0, x0]
                    if skin >= cfg.scan_min_skin * (x1 - x0) * (y1 - y0):
                        cands.append((int(x), int(y)))
            n_windows += len(cands)
            if n_windows > cfg.scan_max_windows:
                break
            if cands:
                vecs, valid = window_vectors(grey, cands, wpx, space.preprocessing)
                res = np.full(len(cands), np.inf, np.float32)
                if valid.any():
                    res[valid] = space.residual(vecs[valid])
                for (x, y), r in zip(cands, res):
                    if r < space.residual_threshold:
                        out.append(FaceHit(float(x), float(y), float(wpx), float(r), True, 0))
            wpx *= cfg.scan_scale_step
        return out

    # ---- "verified" preset
    def _verified(self, grey: np.ndarray, mask: np.ndarray,
                  regions: list[SkinRegion]) -> list[tuple[FaceHit, SkinRegion]]:
        """Scan the skin regions at window sizes plausible for each, from one ladder of sizes for the
        whole frame. The gradient orientation channels are computed once per frame (over the
        regions' bounding box); per size one cell grid (an area resampling of the channels) covers
        every region scanned at that size, and every cell-aligned window in it (stride one cell, 1/6
        of the window) is scored by the HOG gate in one product; the survivors of all sizes then get
        the face-space statistics and the full verifier score (calibrated log-odds) in one batch."""
        cfg = self.config
        ver = self.verifier
        thr = ver.threshold + cfg.verify_margin
        img_h, img_w = grey.shape
        # the size ladder and, per size, the regions scanned at it (with their padded boxes)
        by_size: dict[int, list[tuple[SkinRegion, tuple[int, int, int, int]]]] = {}
        step = np.log(cfg.verify_scale_step)
        for reg in regions:
            wmax = min(reg.width, reg.height / 1.1) * cfg.verify_max_region_ratio
            wmin = max(float(cfg.verify_min_window_px), cfg.verify_min_region_ratio * wmax / cfg.verify_max_region_ratio)
            if wmax < cfg.verify_min_window_px:
                continue
            k0 = int(np.ceil(np.log(wmin / cfg.verify_min_window_px) / step - 1e-9))
            k1 = int(np.floor(np.log(wmax / cfg.verify_min_window_px) / step + 1e-9))
            for k in range(k0, max(k1, k0) + 1):
                wpx = cfg.verify_min_window_px * cfg.verify_scale_step ** k
                pad = cfg.verify_pad * wpx
                box = (max(0, int(reg.left - pad)), max(0, int(reg.top - pad)),
                       min(img_w, int(np.ceil(reg.left + reg.width + pad))),
                       min(img_h, int(np.ceil(reg.top + reg.height + pad))))
                if box[2] - box[0] >= wpx and box[3] - box[1] >= wpx * FACE_H / FACE_W:
                    by_size.setdefault(k, []).append((reg, box))
        self._tiles = []
        if not by_size:
            return []
        # orientation channels once per frame, over tiles: the union of each group of overlapping
        # regions' boxes at their largest padding (every per-size box lies inside one tile)
        widest: dict[int, tuple[SkinRegion, tuple[int, int, int, int]]] = {}
        for members in by_size.values():
            for reg, b in members:
                o = widest.get(reg.label)
                if o is None:
                    widest[reg.label] = (reg, b)
                else:
                    widest[reg.label] = (reg, (min(o[1][0], b[0]), min(o[1][1], b[1]),
                                               max(o[1][2], b[2]), max(o[1][3], b[3])))
        for group in _overlapping_groups(list(widest.values())):
            tx0, ty0 = min(b[0] for _, b in group), min(b[1] for _, b in group)
            tx1, ty1 = max(b[2] for _, b in group), max(b[3] for _, b in group)
            self._tiles.append((orientation_channels(grey[ty0:ty1, tx0:tx1]), tx0, ty0, tx1, ty1))
        integ = cv2.integral(mask)
        gate = self._gate()
        hogs, wins, owners, raws = [], [], [], []
        for k, members in sorted(by_size.items()):
            wpx = cfg.verify_min_window_px * cfg.verify_scale_step ** k
            for group in _overlapping_groups(members):
                h, w, o, r = self._dense_scale(grey, integ, group, wpx, gate)
                hogs.append(h)
                wins.append(w)
                owners += o
                raws.append(r)
        hog = np.vstack(hogs)
        win = np.vstack(wins)
        out = []
        if len(win):
            feats = np.hstack([hog, space_features(self.detect_space, equalize_rows(np.vstack(raws)))])
            lo = ver.decision(feats)
            for j in np.nonzero(lo >= thr)[0]:
                lx, ty, ww = win[j]
                out.append((FaceHit(float(lx + ww / 2), float(ty + ww * FACE_H / FACE_W / 2), float(ww),
                                    -float(lo[j]), True, 0), owners[j]))
        out = _nms(out, cfg.nms_overlap)
        if cfg.verify_refine and out:
            out = _nms(list(zip(self._refine_all(grey, [h for h, _ in out]), [r for _, r in out])), cfg.nms_overlap)
        return out

    # ---- "verified" with a verifier trained on per-window HOG (face model files before issue 11)
    def _verified_window(self, grey: np.ndarray, mask: np.ndarray,
                  regions: list[SkinRegion]) -> list[tuple[FaceHit, SkinRegion]]:
        """Models whose verifier was trained on per-window HOG (before issue 11): scan each skin region
        at window sizes plausible for it: per size the region is rescaled once so that windows are
        37x43, its HOG cell grid is computed once and every cell-aligned window (stride one 6-px cell,
        1/6 of the window) is scored by the HOG gate in one product; the survivors of every region and
        size then get the face-space statistics and the full verifier score in one batch, and the
        accepted windows are refined in one batch per hill-climbing step."""
        cfg = self.config
        ver = self.verifier
        thr = ver.threshold + cfg.verify_margin
        gate = self._gate()
        integ = cv2.integral(mask)
        parts = []
        full = cfg.verify_track_steps < 0 or self._frames % max(cfg.verify_full_every, 1) == 0
        for reg in regions:
            wmax = min(reg.width, reg.height / 1.1) * cfg.verify_max_region_ratio
            wpx = max(float(cfg.verify_min_window_px),
                      cfg.verify_min_region_ratio * wmax / cfg.verify_max_region_ratio)
            sizes = []
            while wpx <= wmax:
                sizes.append(wpx)
                wpx *= cfg.verify_scale_step
            recent = [] if full else [w for x, y, w in self._recent if reg.left <= x < reg.left + reg.width
                                      and reg.top <= y < reg.top + reg.height]
            if recent:   # not much smaller than every face verified here last frame (small sizes cost most)
                span = cfg.verify_scale_step ** (cfg.verify_track_steps + 0.5)
                sizes = [w for w in sizes if w >= min(recent) / span] or sizes
            for wpx in sizes:
                part = self._dense_scale_window(grey, integ, reg, wpx, gate)
                if part is not None:
                    parts.append(part)
        out = []
        if parts:
            hog = np.vstack([pt[0] for pt in parts])
            raw = np.vstack([pt[1] for pt in parts])
            cen = np.vstack([pt[2] for pt in parts])          # (n, 3): centre x, centre y, width
            owners = [pt[3] for pt in parts for _ in range(len(pt[0]))]
            lo = ver.decision(np.hstack([hog, space_features(self.detect_space, equalize_rows(raw))]))
            for j in np.nonzero(lo >= thr)[0]:
                out.append((FaceHit(float(cen[j, 0]), float(cen[j, 1]), float(cen[j, 2]), -float(lo[j]), True, 0),
                            owners[j]))
        out = _nms(out, cfg.nms_overlap)
        if cfg.verify_refine and out:
            out = _nms(list(zip(self._refine_windows(grey, [h for h, _ in out]), [r for _, r in out])),
                       cfg.nms_overlap)
        return out

    def _dense_scale_window(self, grey: np.ndarray, integ: np.ndarray, reg: SkinRegion, wpx: float, gate):
        """The windows of width ~wpx over a region that pass the gate and the skin-fraction test: (HOG
        rows (n, N_HOG), raw 37x43 windows (n, 1591), (n, 3) centre x, centre y, width, region), or
        None."""
        cfg = self.config
        gw, gb, gthr = gate
        img_h, img_w = grey.shape
        hpx = wpx * FACE_H / FACE_W
        pad = cfg.verify_pad * wpx
        x0, y0 = max(0, int(reg.left - pad)), max(0, int(reg.top - pad))
        x1 = min(img_w, int(np.ceil(reg.left + reg.width + pad)))
        y1 = min(img_h, int(np.ceil(reg.top + reg.height + pad)))
        if x1 - x0 < wpx or y1 - y0 < hpx:
            return None
        cell = self.verifier.cell_px
        hog_w, hog_h = hog_window_px(cell)
        hog_per_window = hog_w / FACE_W
        s = FACE_W / wpx                      # the 37x43-window scale
        sh = s * hog_per_window                # the HOG image scale
        hw, hh = max(hog_w, int(round((x1 - x0) * sh))), max(hog_h, int(round((y1 - y0) * sh)))
        patch = grey[y0:y1, x0:x1]
        himg = cv2.resize(patch, (hw, hh), interpolation=cv2.INTER_AREA if sh < 1 else cv2.INTER_LINEAR)
        blocks, score = hog_blocks_and_scores(himg, gw, gb, cell)
        ny = min(score.shape[0], (hh - hog_h) // cell + 1)
        nx = min(score.shape[1], (hw - hog_w) // cell + 1)
        if ny <= 0 or nx <= 0:
            return None
        score = score[:ny, :nx]
        sx, sy = hw / (x1 - x0), hh / (y1 - y0)          # HOG px per image px
        win_w, win_h = FACE_W / (sx / hog_per_window), FACE_H / (sy / hog_per_window)
        # gate, then the skin fraction of each window (original pixels)
        ys, xs, lx, ty = _gated_skin_windows(np.ascontiguousarray(score), np.float32(gthr), integ, x0, y0,
                                             float(sx), float(sy), float(win_w), float(win_h), img_w, img_h,
                                             float(cfg.verify_min_skin), cell)
        if len(ys) > WINDOW_MAX_SURVIVORS:
            best = np.argsort(-score[ys, xs])[: WINDOW_MAX_SURVIVORS]
            ys, xs, lx, ty = ys[best], xs[best], lx[best], ty[best]
        if len(ys) == 0:
            return None
        # the survivors' 37x43 windows from the region at the window scale (one resize: of the whole
        # region when that is the HOG image, else of the survivors' bounding box only)
        fw, fh = max(FACE_W, int(round((x1 - x0) * s))), max(FACE_H, int(round((y1 - y0) * s)))
        if (fw, fh) == (hw, hh):
            fx = np.clip(np.rint((lx - x0) * fw / (x1 - x0)).astype(int), 0, fw - FACE_W)
            fy = np.clip(np.rint((ty - y0) * fh / (y1 - y0)).astype(int), 0, fh - FACE_H)
            raw = gather_windows(himg, fy, fx)
        else:
            raw = _survivor_windows(grey, lx, ty, win_w, win_h, s)
        cen = np.column_stack([lx + win_w / 2, ty + win_h / 2, np.full(len(ys), float(win_w))])
        return window_hog_from_blocks(blocks, ys, xs), raw, cen, reg

    def _refine_windows(self, grey: np.ndarray, hits: list[FaceHit], iterations: int = 3) -> list[FaceHit]:
        """Hill-climb the verifier score of each hit over +-1 step positions and +-7.5 % sizes (paper
        6.2 search, on the verifier's log-odds instead of the residual), the candidates of every hit
        still climbing scored in one batch per step. `residual` of a result carries the negated score
        so that lower is better everywhere."""
        space, ver = self.detect_space, self.verifier
        h_img, w_img = grey.shape
        cur = [[h.cx, h.cy, h.width_px, -h.residual] for h in hits]
        active = list(range(len(hits)))
        for _ in range(iterations):
            cands, owner = [], []
            for i in active:
                cx, cy, w, _ = cur[i]
                step = max(1.0, w / FACE_W * 2)
                for c in ((cx + step, cy, w), (cx - step, cy, w), (cx, cy + step, w), (cx, cy - step, w),
                          (cx, cy, w * 1.075), (cx, cy, w / 1.075)):
                    if (c[0] - c[2] / 2 >= 0 and c[1] - c[2] * FACE_H / FACE_W / 2 >= 0
                            and c[0] + c[2] / 2 <= w_img and c[1] + c[2] * FACE_H / FACE_W / 2 <= h_img):
                        cands.append(c)
                        owner.append(i)
            if not cands:
                break
            raw = np.vstack([self._windows(grey, [(int(x), int(y))], ww) for x, y, ww in cands])
            sc = ver.score(space, raw)
            owner_a = np.asarray(owner)
            nxt = []
            for i in active:
                js = np.nonzero(owner_a == i)[0]
                if len(js) == 0:
                    continue
                j = js[int(np.argmax(sc[js]))]
                if sc[j] > cur[i][3]:
                    cur[i] = [*cands[j], float(sc[j])]
                    nxt.append(i)
            active = nxt
            if not active:
                break
        return [FaceHit(float(cx), float(cy), float(w), -sc_, True, 0) for cx, cy, w, sc_ in cur]


    def _tile(self, x0: float, y0: float, x1: float, y1: float):
        """The frame's orientation-channel tile (channels, x0, y0, x1, y1) holding a box."""
        for t in self._tiles:
            if t[1] <= x0 and t[2] <= y0 and x1 <= t[3] and y1 <= t[4]:
                return t
        raise AssertionError(f"no orientation tile holds ({x0}, {y0}, {x1}, {y1})")

    def _gate(self):
        ver = self.verifier
        cached = self.__dict__.get("_gate_cache")
        if cached is None or cached[0] is not ver:
            if ver.gate_weights is not None:
                w, b = ver.gate_linear()
                cached = (ver, w, b, ver.gate_threshold)
            else:   # no gate: the HOG part of the full verifier, nothing rejected by it
                w = (ver.weights[:N_HOG] / ver.feature_scale[:N_HOG]).astype(np.float32)
                cached = (ver, w, 0.0, -np.inf)
            self.__dict__["_gate_cache"] = cached
        return cached[1:]

    def _dense_scale(self, grey: np.ndarray, integ: np.ndarray, members, wpx: float, gate):
        """The windows of width ~wpx over the regions `members` [(region, padded box)] that pass the
        HOG gate and the skin-fraction test: (HOG rows (n, N_HOG), windows (n, 3: left, top, width),
        owner regions, raw 37x43 windows (n, 1591)), at most `verify_max_survivors` per region, best
        gate scores first."""
        cfg = self.config
        gw, gb, gthr = gate
        img_h, img_w = grey.shape
        empty = (np.zeros((0, N_HOG), np.float32), np.zeros((0, 3)), [], np.zeros((0, FACE_H * FACE_W), np.uint8))
        x0, y0 = min(b[0] for _, b in members), min(b[1] for _, b in members)
        x1, y1 = max(b[2] for _, b in members), max(b[3] for _, b in members)
        channels, bx0, by0, bx1, by1 = self._tile(x0, y0, x1, y1)
        blocks, (cxp, cyp) = frame_blocks(channels, x0 - bx0, y0 - by0, x1 - bx0, y1 - by0, window_cell_px(wpx))
        score = dense_hog_scores(blocks, gw, gb)
        win_w, win_h = cxp * FACE_W / CELL, cyp * FACE_H / CELL
        ny = min(score.shape[0], int((y1 - y0 - win_h) / cyp + 1e-6) + 1)
        nx = min(score.shape[1], int((x1 - x0 - win_w) / cxp + 1e-6) + 1)
        if ny <= 0 or nx <= 0:
            return empty
        score = score[:ny, :nx]
        ys, xs = np.nonzero(score >= gthr)
        if len(ys) == 0:
            return empty
        lx, ty = x0 + xs * cxp, y0 + ys * cyp
        # skin fraction of each window (original pixels)
        ok = _skin_enough(integ, lx, ty, win_w, win_h, img_w, img_h, cfg.verify_min_skin)
        ccx, ccy = lx + win_w / 2, ty + win_h / 2
        sel, owners = [], []
        for reg, (rx0, ry0, rx1, ry1) in members:
            inside = np.nonzero(ok & (ccx >= rx0) & (ccx < rx1) & (ccy >= ry0) & (ccy < ry1))[0]
            if len(inside) > cfg.verify_max_survivors:
                inside = inside[np.argsort(-score[ys[inside], xs[inside]])[: cfg.verify_max_survivors]]
            ok[inside] = False                               # a window belongs to one region
            sel.append(inside)
            owners += [reg] * len(inside)
        idx = np.concatenate(sel)
        if len(idx) == 0:
            return empty
        lx, ty = lx[idx], ty[idx]
        # the survivors' raw 37x43 windows: their bounding box resized once to the window scale
        sx0, sy0 = int(lx.min()), int(ty.min())
        sx1 = min(img_w, int(np.ceil(lx.max() + win_w)) + 1)
        sy1 = min(img_h, int(np.ceil(ty.max() + win_h)) + 1)
        sc = FACE_W / win_w
        fw, fh = max(FACE_W, int(round((sx1 - sx0) * sc))), max(FACE_H, int(round((sy1 - sy0) * sc)))
        full = cv2.resize(grey[sy0:sy1, sx0:sx1], (fw, fh),
                          interpolation=cv2.INTER_AREA if sc < 1 else cv2.INTER_LINEAR)
        fx = np.clip(np.rint((lx - sx0) * sc).astype(int), 0, fw - FACE_W)
        fy = np.clip(np.rint((ty - sy0) * sc).astype(int), 0, fh - FACE_H)
        oy, ox = np.mgrid[0:FACE_H, 0:FACE_W]
        raw = full[fy[:, None, None] + oy[None], fx[:, None, None] + ox[None]].reshape(len(idx), -1)
        return (window_hog_from_blocks(blocks, ys[idx], xs[idx]),
                np.column_stack([lx, ty, np.full(len(idx), win_w)]), owners, raw)

    @staticmethod
    def _windows(grey: np.ndarray, centres: list[tuple[int, int]], wpx: float) -> np.ndarray:
        """Raw (resized, not equalised) uint8 37x43 vectors of same-size windows at the centres
        (windows leaving the image are shifted inside)."""
        ww = max(int(round(wpx)), 4)
        wh = max(int(round(wpx * FACE_H / FACE_W)), 4)
        raw = np.empty((len(centres), FACE_H * FACE_W), np.uint8)
        for i, (cx, cy) in enumerate(centres):
            x0, y0 = int(cx) - ww // 2, int(cy) - wh // 2
            x0 = min(max(x0, 0), grey.shape[1] - ww)
            y0 = min(max(y0, 0), grey.shape[0] - wh)
            raw[i] = cv2.resize(grey[y0:y0 + wh, x0:x0 + ww], (FACE_W, FACE_H),
                                interpolation=cv2.INTER_AREA).reshape(-1)
        return raw

    def _refine_all(self, grey: np.ndarray, hits: list[FaceHit], iterations: int = 1) -> list[FaceHit]:
        """Hill-climb the verifier score of every accepted window over +-1 step positions and +-7.5 %
        sizes (paper 6.2's search, on the verifier's log-odds instead of the residual), all windows of
        an iteration scored in one batch from the frame's orientation channels. `residual` of a
        result carries the negated score so that lower is better everywhere."""
        space, ver = self.detect_space, self.verifier
        cur = [(h.cx, h.cy, h.width_px, -h.residual) for h in hits]
        for _ in range(iterations):
            rows, owner = [], []
            for i, (cx, cy, w, _) in enumerate(cur):
                step = max(1.0, w / FACE_W * 2)
                for c in ((cx + step, cy, w), (cx - step, cy, w), (cx, cy + step, w), (cx, cy - step, w),
                          (cx, cy, w * 1.075), (cx, cy, w / 1.075)):
                    rows.append(c)
                    owner.append(i)
            cand = np.array(rows)
            win = np.column_stack([cand[:, 0] - cand[:, 2] / 2, cand[:, 1] - cand[:, 2] * FACE_H / FACE_W / 2,
                                   cand[:, 2]])
            score = np.full(len(cand), -np.inf)
            for tile in self._tiles:
                channels, bx0, by0, bx1, by1 = tile
                local = win - (bx0, by0, 0)
                ok = windows_inside(local, bx1 - bx0, by1 - by0) & ~np.isfinite(score)
                if ok.any():
                    score[ok] = ver.decision(frame_window_features(space, grey[by0:by1, bx0:bx1], local[ok],
                                                                   channels))
            improved = False
            for j in np.argsort(-score):
                i = owner[j]
                if np.isfinite(score[j]) and score[j] > cur[i][3]:
                    cur[i] = (*cand[j], float(score[j]))
                    improved = True
            if not improved:
                break
        return [FaceHit(float(cx), float(cy), float(w), -sc, True, 0) for cx, cy, w, sc in cur]

    def _identify_all(self, grey: np.ndarray, hits: list[FaceHit]) -> list[Identity | None]:
        """The identities of a frame's faces (None without an identifier or enrolled people, or for a
        face whose crop is too small), their crops identified in one batch."""
        if not (self.config.identify and self.identifier is not None and self.identify_space is not None
                and self.identifier.names) or not hits:
            return [None] * len(hits)
        vecs = [self._identity_vector(grey, h) for h in hits]
        rows = [i for i, v in enumerate(vecs) if v is not None]
        out: list[Identity | None] = [None] * len(hits)
        if rows:
            ids = self.identifier.identify_many(self.identify_space.project(np.stack([vecs[i] for i in rows])))
            for i, ident in zip(rows, ids):
                out[i] = ident
        return out

    def _identity_vector(self, grey: np.ndarray, hit: FaceHit) -> np.ndarray | None:
        """The identification space's vector of a face's identity crop (None when it is too small)."""
        cfg = self.config
        near = None   # verified preset in video: the identity crop's size tracked like the window sizes
        if (self.preset == "verified" and cfg.verify_track_steps >= 0
                and self._frames % max(cfg.verify_full_every, 1) != 0):
            near = next((iw for x, y, iw in self._recent_ident
                         if abs(x - hit.cx) < 0.5 * hit.width_px and abs(y - hit.cy) < 0.5 * hit.width_px), None)
        (l, t, bw, bh), chosen = refined_identity_choice(grey, hit.cx, hit.cy, hit.width_px, self.preset,
                                                         self.identify_space, near)
        if chosen is not None:
            self._ident_now.append((hit.cx, hit.cy, chosen))
        h, w = grey.shape
        x0, y0, x1, y1 = int(max(0, l)), int(max(0, t)), int(min(w, l + bw)), int(min(h, t + bh))
        if x1 - x0 < 4 or y1 - y0 < 4:
            return None
        return self.identify_space.prepare(np.ascontiguousarray(grey[y0:y1, x0:x1]))


def _overlapping_groups(members: list) -> list[list]:
    """[(region, box)] grouped so that boxes (x0, y0, x1, y1) that overlap share one group (one cell
    grid covers their union; regions far apart get grids of their own, not one over the gap)."""
    groups = [([m], m[1]) for m in members]
    merged = True
    while merged and len(groups) > 1:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                a, b = groups[i][1], groups[j][1]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    groups[i] = (groups[i][0] + groups[j][0],
                                 (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])))
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return [g for g, _ in groups]


def _nms(hits: list[tuple[FaceHit, SkinRegion]], overlap: float) -> list[tuple[FaceHit, SkinRegion]]:
    """Non-maximum suppression: best first (lowest `residual`, here the negated verifier score); a hit
    whose window overlaps a kept one by more than `overlap` of the smaller window, or whose centre
    lies inside a kept window, is merged into it."""
    kept: list[tuple[FaceHit, SkinRegion]] = []

    def box(h: FaceHit):
        return h.cx - h.width_px / 2, h.cy - h.height_px / 2, h.cx + h.width_px / 2, h.cy + h.height_px / 2

    for hit, reg in sorted(hits, key=lambda t: t[0].residual):
        a = box(hit)
        merged = False
        for k, _ in kept:
            b = box(k)
            iw = min(a[2], b[2]) - max(a[0], b[0])
            ih = min(a[3], b[3]) - max(a[1], b[1])
            inter = max(iw, 0) * max(ih, 0)
            small = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
            if inter > overlap * small or (b[0] <= hit.cx <= b[2] and b[1] <= hit.cy <= b[3]):
                merged = True
                break
        if not merged:
            kept.append((hit, reg))
    return kept


def _suppress(hits: list[tuple[FaceHit, SkinRegion]]) -> list[tuple[FaceHit, SkinRegion]]:
    """Keep the lowest-residual hit among hits whose centres fall inside each other's windows."""
    kept: list[tuple[FaceHit, SkinRegion]] = []
    for hit, reg in sorted(hits, key=lambda t: t[0].residual):
        if all(abs(hit.cx - k.cx) > 0.5 * max(hit.width_px, k.width_px) or
               abs(hit.cy - k.cy) > 0.5 * max(hit.height_px, k.height_px) for k, _ in kept):
            kept.append((hit, reg))
    return kept
