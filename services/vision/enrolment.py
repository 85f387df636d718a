"""Run-time enrolment of a person's face (paper 6.2, identification): collect identification samples
of one face over the next n frames, then fit that person's mixture.

Pure: detections, grey frames, times and the random generator come in as arguments.
"""
from __future__ import annotations

import math
import re
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from anchorbot.services.vision.eigenface import FaceSpace, jittered_samples
from anchorbot.services.vision.identity_crop import refined_identity_box

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _.\-]{0,63}$")  # a letter or digit first; no blank names


def enrol_name_refusal(name: str, reserved: Collection[str] = ()) -> str | None:
    """Why `name` cannot be enrolled (None: it can): bounded, allowed characters, not reserved."""
    if not NAME.match(name) or name != name.strip():
        return (f"name {name!r}: 1-64 letters, digits, space, _ . - starting with a letter or digit, "
                f"no leading or trailing space")
    if name.lower() in {r.lower() for r in reserved}:
        return f"{name!r} is reserved (the rejection class's name)"
    return None


def anchor_id_refusal(anchor_id: int | None, anchor_ids: Collection[int] | None, check_exists: bool = True) -> str | None:
    """Why an enrol command's anchor id is refused: negative, or (check_exists) not among the
    person anchors last received (`anchor_ids`; None: none received yet)."""
    if anchor_id is None:
        return None
    if anchor_id < 0:
        return f"anchor id {anchor_id}: ids are whole numbers >= 0"
    if not check_exists:
        return None
    if anchor_ids is None:
        return f"anchor {anchor_id} does not exist (no person anchors received yet)"
    if anchor_id not in anchor_ids:
        now = ", ".join(map(str, sorted(anchor_ids))) or "none"
        return f"anchor {anchor_id} does not exist (anchors now: {now})"
    return None


def enrol_refusal(name: str, anchor_id: int | None, anchor_ids: Collection[int] | None,
                  reserved: Collection[str] = ()) -> str | None:
    """Why an enrol command is refused (None: it is acted on). Issue 14: validated for meaning, not
    only type: a bounded name of allowed characters, not a reserved one (the rejection class), and
    an anchor id that exists among the person anchors last received (`anchor_ids`; None: none yet)."""
    return enrol_name_refusal(name, reserved) or anchor_id_refusal(anchor_id, anchor_ids)


def choose_face(bearings_rad: Sequence[float], sizes_px: Sequence[float], target_bearing_rad: float | None,
                max_offset_rad: float) -> int | None:
    """Index of the face to enrol: the one closest in bearing to the target (the anchor of interest
    or the named anchor), if within max_offset_rad; with no target, the largest (nearest) face."""
    if not bearings_rad:
        return None
    if target_bearing_rad is None:
        return int(np.argmax(sizes_px))
    off = [abs(math.atan2(math.sin(b - target_bearing_rad), math.cos(b - target_bearing_rad)))
           for b in bearings_rad]
    i = int(np.argmin(off))
    return i if off[i] <= max_offset_rad else None


def identity_samples(grey: np.ndarray, centre_px: tuple[float, float], window_w_px: float, space: FaceSpace,
                     n: int, rng: np.random.Generator, preset: str | None = None) -> np.ndarray:
    """(n, k) face-space coefficients of the identification window of a face detected by `preset`
    (at the true face size, identity_crop.py; None: the window as detected): the window itself and
    n-1 jittered/mirrored copies (more samples from few frames, up to 50 per person)."""
    box = refined_identity_box(grey, centre_px[0], centre_px[1], window_w_px, preset, space)
    vecs = jittered_samples(grey, box, max(1, n), rng, mode=space.preprocessing)
    return np.atleast_2d(space.project(vecs))


@dataclass
class EnrolmentSession:
    """One pending enrolment: name, whom to look at, how many frames, when it gives up."""

    name: str
    anchor_id: int | None
    n_frames: int
    started_ns: int
    timeout_ns: int
    samples: list[np.ndarray] = field(default_factory=list)
    frames_seen: int = 0
    frames_used: int = 0

    @property
    def done(self) -> bool:
        return self.frames_used >= self.n_frames

    def expired(self, now_ns: int) -> bool:
        return not self.done and now_ns - self.started_ns > self.timeout_ns

    def add(self, coeffs: np.ndarray) -> None:
        self.samples.append(np.atleast_2d(coeffs))
        self.frames_used += 1

    def coefficients(self) -> np.ndarray:
        return np.vstack(self.samples) if self.samples else np.zeros((0, 0))


def samples_per_frame(n_frames: int, max_samples: int = 50) -> int:
    """Jittered samples per frame so n_frames frames give about max_samples samples."""
    return max(1, math.ceil(max_samples / max(n_frames, 1)))
