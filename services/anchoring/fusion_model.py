"""Fusion model of the person anchor: products of Gaussians and of name distributions (paper, 6.4)."""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

UNKNOWN = "unknown"


def fuse_scalar(mu_old: float, var_old: float, mu_p: float, var_p: float) -> tuple[float, float]:
    """Paper, section 6.4, the two update formulas (sigma there is a variance):
    mu = (mu_old * var_p + mu_p * var_old) / (var_old + var_p),
    var = var_old * var_p / (var_old + var_p)."""
    s = var_old + var_p
    if s <= 0.0:  # two certain values: keep the average, variance 0
        return 0.5 * (mu_old + mu_p), 0.0
    return (mu_old * var_p + mu_p * var_old) / s, var_old * var_p / s


def fuse_gaussian(mean: np.ndarray, cov: np.ndarray, z: np.ndarray, r: np.ndarray,
                  h: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Product of the state Gaussian with a measurement Gaussian z ~ N(H x, R).

    With H = I this is the matrix form of the paper's formulas (for diagonal covariances it is
    exactly fuse_scalar per axis); with a general H it is the Kalman update."""
    if h is None or (h.shape[0] == h.shape[1] and np.array_equal(h, np.eye(h.shape[0]))):
        s = cov + r
        k = np.linalg.solve(s.T, cov.T).T  # cov @ inv(s)
        new_mean = mean + k @ (z - mean)
        new_cov = cov - k @ cov
    else:
        s = h @ cov @ h.T + r
        k = np.linalg.solve(s.T, (cov @ h.T).T).T
        new_mean = mean + k @ (z - h @ mean)
        new_cov = cov - k @ h @ cov
    new_cov = 0.5 * (new_cov + new_cov.T)
    return new_mean, new_cov


Flat2 = tuple[float, float, float, float, float, float]  # (x, y, cov_xx, cov_xy, cov_yx, cov_yy)


def fuse_gaussian_2d(p: Flat2, z: Flat2) -> Flat2 | None:
    """fuse_gaussian for a 2-D state and H = I in closed form on plain floats (the paper's product of
    Gaussians, section 6.4): S = P + R, K = P S^-1 with the 2x2 inverse [[d, -b], [-c, a]] / det,
    mean + K (z - mean), P - K P, symmetrised. None if S is singular (the caller falls back to
    fuse_gaussian, which reports it). Equal to fuse_gaussian up to rounding in the last bits."""
    mx, my, p00, p01, p10, p11 = p
    zx, zy, r00, r01, r10, r11 = z
    s00, s01, s10, s11 = p00 + r00, p01 + r01, p10 + r10, p11 + r11
    det = s00 * s11 - s01 * s10
    if not det > 0.0 or det == float("inf"):
        return None
    k00 = (p00 * s11 - p01 * s10) / det
    k01 = (p01 * s00 - p00 * s01) / det
    k10 = (p10 * s11 - p11 * s10) / det
    k11 = (p11 * s00 - p10 * s01) / det
    dx, dy = zx - mx, zy - my
    n00 = p00 - (k00 * p00 + k01 * p10)
    n01 = p01 - (k00 * p01 + k01 * p11)
    n10 = p10 - (k10 * p00 + k11 * p10)
    n11 = p11 - (k10 * p01 + k11 * p11)
    off = 0.5 * (n01 + n10)
    return (mx + (k00 * dx + k01 * dy), my + (k10 * dx + k11 * dy), n00, off, off, n11)


def fuse_names(prior: Mapping[str, float] | None, observed: Mapping[str, float],
               floor: float = 0.05) -> dict[str, float]:
    """Fuse a face identification (distribution over enrolled people plus "unknown") into the
    person's name distribution: normalised product, each observation floored so that one wrong
    identification cannot zero out the right name for ever."""
    keys = sorted(set(observed) | set(prior or {}) | {UNKNOWN})
    obs_total = sum(max(0.0, v) for v in observed.values()) or 1.0
    out: dict[str, float] = {}
    for k in keys:
        p_obs = floor + (1.0 - floor) * max(0.0, observed.get(k, 0.0)) / obs_total
        p_prior = 1.0 if prior is None else prior.get(k, floor / len(keys))
        out[k] = p_prior * p_obs
    total = sum(out.values())
    if total <= 0.0:
        return {k: 1.0 / len(keys) for k in keys}
    return {k: v / total for k, v in out.items()}


def most_likely_name(names: Mapping[str, float] | None) -> tuple[str, float]:
    """The name with the highest probability (ties broken by name), and that probability."""
    if not names:
        return UNKNOWN, 0.0
    best = max(sorted(names), key=lambda k: names[k])
    return best, names[best]
