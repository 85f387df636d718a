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
