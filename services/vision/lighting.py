"""Lighting normalisation of a grey face patch before the identification face space (issue 11):
Tan & Triggs' chain ("Enhanced local texture feature sets for face recognition under difficult
lighting conditions", IEEE TIP 2010): gamma correction, difference-of-Gaussians filtering, two-stage
contrast equalisation and tanh compression. It removes smooth shading (side or top light) and
keeps the local structure that carries identity. Pure: arrays in, arrays out."""
from __future__ import annotations

import cv2
import numpy as np

#: the name of this preprocessing in a FaceSpace (eigenface.preprocess dispatches on it)
TAN_TRIGGS = "tan_triggs"
#: the chain's working size: ORL's frame at half resolution; the DoG scales are in these pixels
WORK_W, WORK_H = 46, 56
#: the face-space sample size (eigenface.FACE_W x FACE_H, repeated here to keep this module a leaf)
OUT_W, OUT_H = 37, 43
#: DoG scales at WORK_W x WORK_H. The paper's 1 and 2 are for 100-pixel faces with local-texture
#: features; for a whole-frame face space the coarser band kept more identity (ORL, 40 people,
#: 5 training images, development seeds 100..102 under strong light: 0.82 with 1/2, 0.94 with 1.5/5)
SIGMA0, SIGMA1 = 1.5, 5.0


def tan_triggs(patch: np.ndarray, gamma: float = 0.2, sigma0: float = SIGMA0, sigma1: float = SIGMA1,
               alpha: float = 0.1, tau: float = 10.0) -> np.ndarray:
    """Tan-Triggs normalised float32 image (WORK_H x WORK_W, values in about -tau..tau) of a grey
    uint8 patch; the paper's gamma 0.2, alpha 0.1, tau 10, and DoG scales SIGMA0, SIGMA1."""
    if patch.dtype != np.uint8 or patch.ndim != 2 or min(patch.shape) < 2:
        raise ValueError(f"tan_triggs wants a 2-D uint8 patch, got {patch.dtype} {patch.shape}")
    x = cv2.resize(patch, (WORK_W, WORK_H), interpolation=cv2.INTER_AREA).astype(np.float32)
    x = np.power(x + 1.0, gamma)
    x = cv2.GaussianBlur(x, (0, 0), sigma0) - cv2.GaussianBlur(x, (0, 0), sigma1)
    x = x / (np.mean(np.abs(x) ** alpha) ** (1.0 / alpha) + 1e-6)
    x = x / (np.mean(np.minimum(np.abs(x), tau) ** alpha) ** (1.0 / alpha) + 1e-6)
    return (tau * np.tanh(x / tau)).astype(np.float32)


def tan_triggs_vector(patch: np.ndarray) -> np.ndarray:
    """A grey uint8 patch as a lighting-normalised face-space sample: the Tan-Triggs image at
    OUT_W x OUT_H, standardised like the paper identifier's samples (128 +- 48); float32 (1591,)."""
    t = cv2.resize(tan_triggs(patch), (OUT_W, OUT_H), interpolation=cv2.INTER_AREA).reshape(-1)
    return ((t - t.mean()) * (48.0 / (float(t.std()) + 1e-6)) + 128.0).astype(np.float32)
