"""The identification crop at the true face size (issue 11): a detector's central-face window is
not the true central face (ORL_CENTRAL_BOX scaled to the face) but larger and higher by an amount
that depends on the detector, so an identity crop taken around it holds background and strangers
pass as enrolled people. The detected window is mapped back to the true one with a per-preset
calibration, measured on ORL faces pasted at known size into frames (tests/test_identity_crop.py
re-measures it), before the identification window (eigenface.identity_box) is cut; then the
window's size and height are refined in the identification face space (refined_identity_box).
Pure."""
from __future__ import annotations

import numpy as np

from anchorbot.services.vision.eigenface import FaceSpace, identity_box

#: preset -> (detected window width / true central width, (detected centre - true centre) / true
#: width, x and y, image axes). Measured with the shipped model on ORL faces 48-80 px wide
#: (tests/vision_frames.orl_frame, 14 people x 4 images x 3 sizes, medians): paper 1.34 (p10-p90
#: 1.29-1.37), centre 0.25 widths too high; verified 1.16 (0.63-1.35), 0.06 too high: its window
#: size is bimodal (issue 11's detector work in progress), so a fixed calibration fits it only
#: roughly. Presets without an entry (scan) are cut as detected
DETECTED_PER_TRUE: dict[str, tuple[float, float, float]] = {
    "paper": (1.34, -0.026, -0.253),
    "verified": (1.16, -0.003, -0.061),
}


def true_central_window(cx: float, cy: float, detected_w: float, preset: str | None) -> tuple[float, float, float]:
    """(cx, cy, w) of the true central face for a detected window of `preset` (None or a preset
    without a calibration: the detected window as it is)."""
    ratio, dx, dy = DETECTED_PER_TRUE.get(preset or "", (1.0, 0.0, 0.0))
    w = detected_w / ratio
    return cx - dx * w, cy - dy * w, w


def identity_crop_box(cx: float, cy: float, detected_w: float, preset: str | None) -> tuple[float, float, float, float]:
    """(left, top, w, h) of the identification window of a face detected by `preset`."""
    return identity_box(*true_central_window(cx, cy, detected_w, preset))


#: refinement of the identification window (issue 12): sizes relative to the calibrated true window
#: (0.8 .. 2.1, steps of 15 %) and vertical offsets in window widths. The paper preset's steepest
#: descent often stops at a window of the wrong size: a simulated 1.88 m tall person 0.55-1.0 m from
#: the camera got 26-30 px windows where the true central face is 27-48 px wide, so the crop was the
#: face zoomed in, and 'unknown' or someone else
REFINE_SCALES = tuple(0.8 * 1.15 ** k for k in range(8))
REFINE_SHIFTS = (-0.08, 0.0, 0.08)
#: faces whose calibrated central window is narrower than this are cut as calibrated: the wrong window
#: sizes the refinement corrects were all at close range (26 px and more), and on small faces it
#: picks noise: setup 3 seeds 0-9 (experiment pre-enrolment at 0.7-2.4 m, so both kinds of crop are
#: enrolled), P1's frontal faces identified as P1 / someone else / unknown 347/3/130 with this floor,
#: 244/69/190 refining every face (P1 taken for Ben at 14-24 px). A person enrolled only at one kind
#: (e.g. only closer than ~1.2 m at 189x139) is not recognised at the other: enrol over distances
REFINE_MIN_W_PX = 22.0


def refined_identity_box(grey: np.ndarray, cx: float, cy: float, detected_w: float, preset: str | None,
                         space: FaceSpace) -> tuple[float, float, float, float]:
    """(left, top, w, h) of the identification window of a face detected by `preset`, at the size and
    height (REFINE_SCALES x REFINE_SHIFTS about the calibrated true window) whose crop lies nearest
    the identification face space (least residual, the distance from face space of Turk and Pentland
    that the paper's detection minimises too), among those inside the frame; the calibrated window
    when none is inside or the face is small (REFINE_MIN_W_PX). One batch of candidate crops, a (n x 1591) projection."""
    return refined_identity_choice(grey, cx, cy, detected_w, preset, space)[0]


def refined_identity_choice(grey: np.ndarray, cx: float, cy: float, detected_w: float, preset: str | None,
                            space: FaceSpace, near_w: float | None = None):
    """(`refined_identity_box`'s box, the central width it was cut for, or None when not refined).
    near_w (video: the width chosen for this face in the previous frame): only the refinement sizes
    within one step (x1.15) of it are tried, 9 crops instead of 24."""
    tcx, tcy, w = true_central_window(cx, cy, detected_w, preset)
    if w < REFINE_MIN_W_PX:
        return identity_box(tcx, tcy, w), None
    h_img, w_img = grey.shape[:2]
    boxes, crops, widths = [], [], []
    scales = REFINE_SCALES if near_w is None else \
        [s for s in REFINE_SCALES if abs(np.log(w * s / near_w)) <= 1.5 * np.log(1.15)] or REFINE_SCALES
    for s in scales:
        for dy in REFINE_SHIFTS:
            left, top, bw, bh = box = identity_box(tcx, tcy + dy * w * s, w * s)
            x0, y0, x1, y1 = int(round(left)), int(round(top)), int(round(left + bw)), int(round(top + bh))
            if x0 < 0 or y0 < 0 or x1 > w_img or y1 > h_img or x1 - x0 < 4 or y1 - y0 < 4:
                continue
            boxes.append(box)
            crops.append(grey[y0:y1, x0:x1])
            widths.append(w * s)
    if not boxes:
        return identity_crop_box(cx, cy, detected_w, preset), None
    j = int(np.argmin(space.residual(space.prepare_many(crops))))
    return boxes[j], widths[j]
