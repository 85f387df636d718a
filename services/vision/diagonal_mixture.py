"""A Gaussian mixture with diagonal covariances fitted by EM in numpy (paper 6.2's identification
model per person), so enrolling someone at run time does not import scikit-learn.

Issue 15 (resident memory): `from sklearn.mixture import GaussianMixture` costs a process about
128 MB (scikit-learn and the scipy it imports); the vision service fitted one per enrolment and
stayed at ~210 MB instead of ~96 MB afterwards. Same algorithm as scikit-learn's
GaussianMixture(covariance_type="diag", n_init=1, init_params="kmeans"): k-means++ seeding and
Lloyd iterations for the initial responsibilities, then EM until the mean log-likelihood changes
by less than `tol`; `reg_covar` is added to every variance. Not bit-identical to scikit-learn
(its k-means differs in details): a fit reaches the same likelihood within noise. Pure: the
random generator comes in as an argument.

Not used yet: identification.FaceIdentifier._fit still calls scikit-learn. Swapped in (a patch of
its two lines), `up` kept vision at 97 MB after enrolling Anna, and tests/test_faces_realdata's
ORL regression gave 0.950 on the 40-people split (scikit-learn's fit: 0.960; LBPH 0.955, which the
test wants it to match): the identification owner's call.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class DiagonalMixture:
    """weights (k,), means (k, d), variances (k, d); the mean log-likelihood reached and EM iterations."""

    weights: np.ndarray
    means: np.ndarray
    variances: np.ndarray
    mean_log_likelihood: float
    iterations: int
    converged: bool


def _log_prob(x: np.ndarray, means: np.ndarray, variances: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n, k): log w_k + log N(x | mean_k, diag var_k)."""
    prec = 1.0 / variances
    maha = (x * x) @ prec.T - 2.0 * x @ (means * prec).T + ((means * means) * prec).sum(1)
    return -0.5 * (x.shape[1] * LOG_2PI + np.log(variances).sum(1) + maha) + np.log(weights)


def _logsumexp(a: np.ndarray) -> np.ndarray:
    top = a.max(1, keepdims=True)
    return (top + np.log(np.exp(a - top).sum(1, keepdims=True)))[:, 0]


def _m_step(x: np.ndarray, resp: np.ndarray, reg_covar: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nk = resp.sum(0) + 10.0 * np.finfo(resp.dtype).eps
    means = resp.T @ x / nk[:, None]
    variances = np.maximum(resp.T @ (x * x) / nk[:, None] - means * means, 0.0) + reg_covar
    return nk / len(x), means, variances


def kmeans_labels(x: np.ndarray, k: int, rng: np.random.Generator, max_iter: int = 300,
                  tol: float = 1e-4) -> np.ndarray:
    """Lloyd's k-means from k-means++ seeds (2 + log k candidates per seed, as scikit-learn);
    stops when the centres move less than tol times the data's mean variance."""
    n = len(x)
    sq = (x * x).sum(1)
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    closest = np.maximum(sq - 2.0 * x @ centres[0] + centres[0] @ centres[0], 0.0)
    trials = 2 + int(np.log(k))
    for c in range(1, k):
        total = closest.sum()
        if total <= 0.0:
            centres[c:] = x[rng.integers(n, size=k - c)]
            break
        cand = np.searchsorted(np.cumsum(closest), rng.random(trials) * total).clip(0, n - 1)
        d = np.maximum(sq[None, :] - 2.0 * x[cand] @ x.T + sq[cand][:, None], 0.0)
        pot = np.minimum(closest[None, :], d)
        best = int(np.argmin(pot.sum(1)))
        centres[c], closest = x[cand[best]], pot[best]
    threshold = tol * float(x.var(0).mean())
    labels = np.zeros(n, np.int64)
    for _ in range(max_iter):
        d = sq[:, None] - 2.0 * x @ centres.T + (centres * centres).sum(1)[None, :]
        labels = np.argmin(d, 1)
        new = centres.copy()
        for c in range(k):
            members = labels == c
            if members.any():
                new[c] = x[members].mean(0)
        shift = float(((new - centres) ** 2).sum())
        centres = new
        if shift <= threshold:
            break
    d = sq[:, None] - 2.0 * x @ centres.T + (centres * centres).sum(1)[None, :]
    return np.argmin(d, 1)


def fit_diagonal_mixture(x: np.ndarray, n_components: int, rng: np.random.Generator, reg_covar: float = 1e-6,
                         max_iter: int = 100, tol: float = 1e-3) -> DiagonalMixture:
    """EM fit of a diagonal Gaussian mixture to rows x (n, d), n >= n_components >= 1."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or not 1 <= n_components <= len(x):
        raise ValueError(f"need samples (n, d) with n >= n_components >= 1, got {x.shape} and {n_components}")
    resp = np.zeros((len(x), n_components))
    resp[np.arange(len(x)), kmeans_labels(x, n_components, rng)] = 1.0
    weights, means, variances = _m_step(x, resp, reg_covar)
    lower = -np.inf
    converged = False
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        lp = _log_prob(x, means, variances, weights)
        norm = _logsumexp(lp)
        resp = np.exp(lp - norm[:, None])
        weights, means, variances = _m_step(x, resp, reg_covar)
        prev, lower = lower, float(norm.mean())
        if abs(lower - prev) < tol:
            converged = True
            break
    final = float(_logsumexp(_log_prob(x, means, variances, weights)).mean())
    return DiagonalMixture(weights, means, variances, final, iterations, converged)
