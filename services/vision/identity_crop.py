"""The identification crop at the true face size (issue 11): a detector's central-face window is
not the true central face (ORL_CENTRAL_BOX scaled to the face) but larger and higher by an amount
that depends on the detector, so an identity crop taken around it holds background and strangers
pass as enrolled people. The detected window is mapped back to the true one with a per-preset
calibration, measured on ORL faces pasted at known size into frames (tests/test_identity_crop.py
re-measures it), before the identification window (eigenface.identity_box) is cut. Pure."""
from __future__ import annotations

from services.vision.eigenface import identity_box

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
