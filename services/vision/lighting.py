"""Lighting normalisation of a grey face patch before the identification face space (issue 11):
Tan & Triggs' chain ("Enhanced local texture feature sets for face recognition under difficult
lighting conditions", IEEE TIP 2010): gamma correction, difference-of-Gaussians filtering, two-stage
contrast equalisation and tanh compression. It removes smooth shading (side or top light) and
keeps the local structure that carries identity. `tan_triggs_hog_vector` adds gradient-orientation
histograms of the normalised image (Dalal & Triggs' HOG) to its pixels: the identifier of
`[vision] identification = "lighting_normalised"`. Pure: arrays in, arrays out."""
from __future__ import annotations

import cv2
import numpy as np

#: the name of this preprocessing in a FaceSpace (eigenface.preprocess dispatches on it)
TAN_TRIGGS = "tan_triggs"
#: Tan-Triggs pixels and HOG of the Tan-Triggs image, concatenated (eigenface.preprocess dispatches on it)
TAN_TRIGGS_HOG = "tan_triggs_hog"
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
    return _pixels(tan_triggs(patch))


def _pixels(t: np.ndarray) -> np.ndarray:
    t = cv2.resize(t, (OUT_W, OUT_H), interpolation=cv2.INTER_AREA).reshape(-1)
    return ((t - t.mean()) * (48.0 / (float(t.std()) + 1e-6)) + 128.0).astype(np.float32)


#: HOG of the normalised image: Dalal & Triggs' layout (8-px cells, blocks of 2x2 cells every 8 px,
#: L2-Hys) on a 48x56 window, with signed orientations in 18 bins: in a Tan-Triggs image the polarity
#: (dark eyes, brows and mouth on lighter skin) survives the lighting, and it separated people better
#: (ORL s1..s20, 5 training images, strong light: 0.980 signed / 0.966 unsigned 9 bins; confirmed on
#: s21..s40: 0.952 / 0.954, all 40 people: 0.965 / 0.955, HOG alone, before adding the pixels)
HOG_W, HOG_H = 48, 56
_HOG = cv2.HOGDescriptor((HOG_W, HOG_H), (16, 16), (8, 8), (8, 8), 18, 1, -1.0, 0, 0.2, False, 64, True)
HOG_VALUES = 5 * 6 * 4 * 18
TAN_TRIGGS_HOG_VALUES = OUT_W * OUT_H + HOG_VALUES


def tan_triggs_hog_vector(patch: np.ndarray) -> np.ndarray:
    """A grey uint8 patch as the Tan-Triggs pixels (tan_triggs_vector's) followed by the HOG of the
    Tan-Triggs image, the two parts of equal norm (each standardised to a spread of 48 grey levels
    per pixel of the first part) so neither dominates the face space; float32 (TAN_TRIGGS_HOG_VALUES,).
    Pixels keep the face's layout, HOG the local edge directions that pose and shadows disturb less
    (ORL, 40 people, strong light: 0.971 against 0.938 for the pixels alone, 5 splits)."""
    t = tan_triggs(patch)
    px = _pixels(t)
    u = np.clip((t + 10.0) * 12.75, 0, 255).astype(np.uint8)     # -tau..tau -> 0..255
    h = _HOG.compute(cv2.resize(u, (HOG_W, HOG_H), interpolation=cv2.INTER_AREA)).reshape(-1)
    h = (h - h.mean()) * (48.0 * np.sqrt(px.size / h.size) / (float(h.std()) + 1e-6))
    return np.concatenate([px - 128.0, h]).astype(np.float32)
