"""Frames for the vision service tests: a textured background with real ORL faces tinted to skin
colour pasted in, or (without data) the shipped model's mean face; and a service harness."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ORL = ROOT / ".." / "shared" / "data" / "faces" / "orl"
SKIN_BGR = np.array([0.55, 0.72, 1.0], np.float32) * 235


def orl_image(person: str, k: int) -> np.ndarray:
    img = cv2.imread(str(ORL / person / f"{k}.pgm"), cv2.IMREAD_GRAYSCALE)
    assert img is not None, f"cannot read ORL {person}/{k}"
    return img


def background(w: int, h: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (150, 160, 165)
    return cv2.add(img, rng.integers(0, 25, (h, w, 3), dtype=np.uint8))


def paste_face(img: np.ndarray, grey_face: np.ndarray, centre_x: int, top: int, width: int) -> np.ndarray:
    """Paste a grey face (ORL-like frame) tinted to skin colour, `width` pixels wide."""
    h = int(round(width * grey_face.shape[0] / grey_face.shape[1]))
    g = cv2.resize(grey_face, (width, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    x0 = centre_x - width // 2
    img[top:top + h, x0:x0 + width] = np.clip(g[..., None] * SKIN_BGR, 0, 255).astype(np.uint8)
    return img


def orl_frame(person: str, k: int, w: int = 320, h: int = 240, centre_x: int | None = None,
              face_w: int = 64, seed: int = 0) -> np.ndarray:
    return paste_face(background(w, h, seed), orl_image(person, k), w // 2 if centre_x is None else centre_x,
                      int(h * 0.15), face_w)


def synthetic_face() -> np.ndarray:
    """An ORL-like 92x112 grey 'face' without data: the shipped identification space's mean face."""
    from anchorbot.services.vision.eigenface import FACE_H, FACE_W
    from anchorbot.services.vision.face_model_file import load_face_model

    space = load_face_model()["detect"]
    mean = np.clip(space.mean.reshape(FACE_H, FACE_W), 0, 255).astype(np.uint8)
    frame = np.full((112, 92), 45, np.uint8)                     # dark hair and background, as in ORL
    cv2.ellipse(frame, (46, 66), (34, 46), 0, 0, 360, int(np.median(mean)), -1)
    frame[36:101, 18:74] = cv2.resize(mean, (56, 65), interpolation=cv2.INTER_LINEAR)
    return frame


def synthetic_frame(w: int = 320, h: int = 240, centre_x: int | None = None, face_w: int = 64) -> np.ndarray:
    return paste_face(background(w, h), synthetic_face(), w // 2 if centre_x is None else centre_x,
                      int(h * 0.15), face_w)


