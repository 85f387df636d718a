"""Second-stage face verification of candidate 37x43 windows: a linear (logistic) classifier on
gradient-orientation histograms (HOG) of the window plus its eigenface statistics: the whitened
face-space coefficients, the distance from face space (DFFS, the paper's residual) and the distance
in face space (DIFS, Moghaddam & Pentland's Mahalanobis term). The residual alone separates faces
from skin-coloured clutter poorly (paper 6.2 verification, improved).

Pure: arrays in, arrays out; the weights are fitted by `anchorbot train-faces` and shipped in the
face model file.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.vision.eigenface import FACE_H, FACE_PIXELS, FACE_W, FaceSpace

CELL = 6
BINS = 9
_CH, _CW = (FACE_H // CELL), (FACE_W // CELL)          # 7 x 6 cells on the 42x36 core of the window
N_HOG = (_CH - 1) * (_CW - 1) * 4 * BINS              # 2x2-cell blocks, L2-Hys normalised


def hog_features(vectors: np.ndarray) -> np.ndarray:
    """HOG of preprocessed windows (n, 1591) -> (n, N_HOG): unsigned orientations in 9 bins, 6x6-px
    cells, 2x2-cell blocks with L2-Hys normalisation (Dalal & Triggs), on the window's 42x36 core."""
    x = np.asarray(vectors, np.float32).reshape(-1, FACE_H, FACE_W)
    gx = np.zeros_like(x)
    gy = np.zeros_like(x)
    gx[:, :, 1:-1] = x[:, :, 2:] - x[:, :, :-2]
    gy[:, 1:-1, :] = x[:, 2:, :] - x[:, :-2, :]
    mag = np.sqrt(gx * gx + gy * gy)
    ang = np.mod(np.arctan2(gy, gx), np.pi) * (BINS / np.pi)       # [0, BINS)
    b0 = np.floor(ang).astype(np.int32) % BINS
    frac = ang - np.floor(ang)
    b1 = (b0 + 1) % BINS
    n = len(x)
    hh, ww = _CH * CELL, _CW * CELL
    oy, ox = (FACE_H - hh) // 2, (FACE_W - ww) // 2
    sl = (slice(None), slice(oy, oy + hh), slice(ox, ox + ww))
    mag, b0, b1, frac = mag[sl], b0[sl], b1[sl], frac[sl]
    ncell = _CH * _CW
    cell = ((np.arange(hh)[:, None] // CELL) * _CW + np.arange(ww)[None, :] // CELL)
    base = (np.arange(n)[:, None, None] * ncell + cell[None]) * BINS
    size = n * ncell * BINS
    hist = (np.bincount((base + b0).ravel(), (mag * (1 - frac)).ravel(), size)
            + np.bincount((base + b1).ravel(), (mag * frac).ravel(), size))
    cells = hist.reshape(n, _CH, _CW, BINS).astype(np.float32)
    blocks = np.concatenate([cells[:, :-1, :-1], cells[:, 1:, :-1], cells[:, :-1, 1:], cells[:, 1:, 1:]],
                            -1).reshape(n, -1, 4 * BINS)
    blocks = blocks / np.sqrt((blocks ** 2).sum(-1, keepdims=True) + 1e-3)
    blocks = np.minimum(blocks, 0.2)
    blocks = blocks / np.sqrt((blocks ** 2).sum(-1, keepdims=True) + 1e-3)
    return blocks.reshape(n, -1)


def space_features(space: FaceSpace, vectors: np.ndarray) -> np.ndarray:
    """(n, k + 2): whitened coefficients, DFFS (RMS residual per pixel) and log DIFS."""
    d = np.asarray(vectors, np.float32) - space.mean
    c = d @ space.basis.T
    r2 = np.maximum((d * d).sum(-1) - (c * c).sum(-1), 0.0)
    dffs = np.sqrt(r2 / FACE_PIXELS)
    w = c / np.sqrt(np.maximum(space.eigenvalues, 1e-6))
    difs = np.log1p((w * w).sum(-1))
    return np.column_stack([w, dffs, difs]).astype(np.float32)


def window_features(space: FaceSpace, vectors: np.ndarray) -> np.ndarray:
    """Verifier input for preprocessed windows (n, 1591): HOG then face-space statistics."""
    v = np.atleast_2d(np.asarray(vectors, np.float32))
    return np.hstack([hog_features(v), space_features(space, v)])


@dataclass(frozen=True)
class FaceVerifier:
    """Logistic face/non-face classifier on standardised `window_features`; `threshold` on the
    log-odds (0 = posterior 0.5) chosen at training time."""

    weights: np.ndarray      # (f,)
    bias: float
    feature_mean: np.ndarray  # (f,)
    feature_scale: np.ndarray  # (f,)
    threshold: float = 0.0

    def decision(self, features: np.ndarray) -> np.ndarray:
        """Log-odds of face for feature rows (n, f)."""
        z = (np.asarray(features, np.float32) - self.feature_mean) / self.feature_scale
        return z @ self.weights + self.bias

    def score(self, space: FaceSpace, vectors: np.ndarray) -> np.ndarray:
        """Log-odds of face for preprocessed windows (n, 1591)."""
        return self.decision(window_features(space, vectors))
