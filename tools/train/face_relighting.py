"""Strong, varied lighting applied to face photos, for the identification evaluation (issue 11):
ORL is lit evenly, so `anchorbot eval faces --identify DIR --lighting strong` relights the held-out
test images as a side or top lamp would (a multiplicative shading gradient across the face, a
soft shadow falling off from one side, a gamma change, then the camera's auto exposure and the
sensor's clipping and 8-bit quantisation), seeded."""
from __future__ import annotations

import numpy as np

#: lighting levels: shading contrast (bright-side / dark-side gain), gamma range
LEVELS = {
    "none": None,
    "moderate": {"contrast": (1.5, 2.5), "gamma": (0.8, 1.25), "shadow": 0.0},
    "strong": {"contrast": (3.0, 6.0), "gamma": (0.7, 1.4), "shadow": 0.3},
    "extreme": {"contrast": (4.0, 10.0), "gamma": (0.6, 1.7), "shadow": 0.5},
}


def relight(img: np.ndarray, rng: np.random.Generator, level: str = "strong") -> np.ndarray:
    """A grey uint8 face photo under a random strong lamp from the left, right or top."""
    p = LEVELS[level]
    if p is None:
        return img
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    u, v = (xx / (w - 1)) * 2 - 1, (yy / (h - 1)) * 2 - 1       # -1..1 across the face
    side = rng.choice(["left", "right", "top", "top-left", "top-right"])
    d = {"left": (-1, 0), "right": (1, 0), "top": (0, -1), "top-left": (-0.7, -0.7),
         "top-right": (0.7, -0.7)}[side]
    s = (u * d[0] + v * d[1]) / max(abs(d[0]) + abs(d[1]), 1e-6) * 1.2  # about -1..1 towards the lamp
    c = rng.uniform(*p["contrast"])
    gain = np.exp(np.log(c) * 0.5 * np.clip(s, -1.2, 1.2))           # bright side sqrt(c), dark 1/sqrt(c)
    if p["shadow"] > 0:                                              # soft cast shadow on the far side
        gain *= 1 - p["shadow"] * (1 / (1 + np.exp(8 * (s + rng.uniform(-0.1, 0.3)))))
    g = rng.uniform(*p["gamma"])
    x = (img.astype(np.float32) / 255.0) ** g * gain
    x *= 250.0 / max(float(np.percentile(x, 99)), 1e-6)            # the camera's auto exposure
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
