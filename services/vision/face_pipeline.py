"""The per-frame face pipeline (paper 6.2): skin segmentation of the whole frame, eigenface
verification per skin region, skin-model adaptation at verified faces, attributes, identification.

Pure: state (the skin models) lives in the FacePipeline object; time comes in with the frame.
Presets: "paper" verifies each region by the steepest-descent search from its centre of mass;
"scan" (an improvement for crowded scenes, where one skin region holds several faces and necks or
arms) scans windows over the skin regions at several sizes and keeps the local residual minima.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from services.vision.eigenface import (FACE_H, FACE_W, FaceHit, FaceSpace, identity_box, search_face,
                                       window_vectors)
from services.vision.face_attributes import CameraModel, FaceAttributes, face_attributes
from services.vision.identification import FaceIdentifier, Identity
from services.vision.skin_model import SkinRegion, SkinSegmenter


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


@dataclass(frozen=True)
class PipelineConfig:
    preset: str = "paper"              # "paper" or "scan"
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
        for reg in regions:
            if self.config.preset == "scan":
                hits += [(hh, reg) for hh in self._scan_region(grey, mask, reg)]
            else:
                hh = self._search_region(grey, reg)
                if hh is not None and hh.is_face:
                    hits.append((hh, reg))
        hits = _suppress(hits)
        out = []
        for hit, reg in hits:
            box = hit.face_box()
            mid = self.segmenter.update_face(bgr, reg, (hit.cx, hit.cy),
                                             (hit.width_px * 0.5, hit.height_px * 0.55))
            attrs = face_attributes(self.camera, hit.cx, hit.cy, hit.width_px, w, h, pan_rad, tilt_rad)
            ident = self._identify(grey, hit)
            out.append(FaceDetection(box, (hit.cx, hit.cy), hit.width_px, hit.residual, attrs, ident,
                                     mid, stamp_ns))
        self.segmenter.end_frame()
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

    def _identify(self, grey: np.ndarray, hit: FaceHit) -> Identity | None:
        if not (self.config.identify and self.identifier is not None and self.identify_space is not None
                and self.identifier.names):
            return None
        l, t, bw, bh = identity_box(hit.cx, hit.cy, hit.width_px)
        h, w = grey.shape
        x0, y0, x1, y1 = int(max(0, l)), int(max(0, t)), int(min(w, l + bw)), int(min(h, t + bh))
        if x1 - x0 < 4 or y1 - y0 < 4:
            return None
        v = self.identify_space.prepare(np.ascontiguousarray(grey[y0:y1, x0:x1]))
        return self.identifier.identify(self.identify_space.project(v))


def _suppress(hits: list[tuple[FaceHit, SkinRegion]]) -> list[tuple[FaceHit, SkinRegion]]:
    """Keep the lowest-residual hit among hits whose centres fall inside each other's windows."""
    kept: list[tuple[FaceHit, SkinRegion]] = []
    for hit, reg in sorted(hits, key=lambda t: t[0].residual):
        if all(abs(hit.cx - k.cx) > 0.5 * max(hit.width_px, k.width_px) or
               abs(hit.cy - k.cy) > 0.5 * max(hit.height_px, k.height_px) for k, _ in kept):
            kept.append((hit, reg))
    return kept
