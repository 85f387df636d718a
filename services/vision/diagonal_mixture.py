"""A Gaussian mixture with diagonal covariances fitted by EM in numpy (paper 6.2's identification
model per person), so enrolling someone at run time does not import scikit-learn.

Issue 15 (resident memory): `from sklearn.mixture import GaussianMixture` costs a process about
128 MB (scikit-learn and the scipy it imports); the vision service fitted one per enrolment and
stayed at ~210 MB instead of ~96 MB afterwards. Same algorithm as scikit-learn's
GaussianMixture(covariance_type="diag", n_init=1, init_params="kmeans"): k-means++ seeding and
Lloyd iterations for the initial responsibilities (drawn from a RandomState seeded as
scikit-learn's random_state, in its order), then EM until the mean log-likelihood changes by less
than `tol`; `reg_covar` is added to every variance; scikit-learn's formulas. Equal to scikit-
learn's fit up to rounding (its Lloyd step is chunked Cython: a near-tie may label a point
differently). Pure: the seed comes in as an argument.

Not used yet: identification.FaceIdentifier._fit still calls scikit-learn. Swapped in (a patch of
its two lines, the same seed), `up` kept vision at 97 MB after enrolling Anna, and the
identification and face tests pass unchanged (same models as scikit-learn's up to rounding on 40
random fits); the identification owner's call.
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
    """(n, k): log w_k + log N(x | mean_k, diag var_k), in scikit-learn's order of operations."""
    prec_chol = 1.0 / np.sqrt(variances)
    log_det = np.sum(np.log(prec_chol), axis=1)
    prec = prec_chol ** 2
    maha = np.sum(means ** 2 * prec, 1) - 2.0 * np.dot(x, (means * prec).T) + np.dot(x ** 2, prec.T)
    return -0.5 * (x.shape[1] * LOG_2PI + maha) + log_det + np.log(weights)


def _logsumexp(a: np.ndarray) -> np.ndarray:
    top = a.max(1, keepdims=True)
    return (top + np.log(np.exp(a - top).sum(1, keepdims=True)))[:, 0]


def _m_step(x: np.ndarray, resp: np.ndarray, reg_covar: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nk = resp.sum(axis=0) + 10 * np.finfo(resp.dtype).eps
    sums = resp.T @ x
    means = sums / nk[:, np.newaxis]
    avg_x2 = (resp.T @ (x * x)) / nk[:, np.newaxis]
    variances = avg_x2 - 2 * (means * sums / nk[:, np.newaxis]) + means ** 2 + reg_covar
    return nk / nk.sum(), means, variances


def _sq_dist(a: np.ndarray, x: np.ndarray, x_sq: np.ndarray) -> np.ndarray:
    d = -2 * (a @ x.T)
    d += np.einsum("ij,ij->i", a, a)[:, np.newaxis]
    d += x_sq[np.newaxis, :]
    return np.maximum(d, 0, out=d)


def kmeans_labels(x: np.ndarray, k: int, random_state: np.random.RandomState, max_iter: int = 300,
                  tol: float = 1e-4) -> np.ndarray:
    """scikit-learn's KMeans(n_init=1).fit(x).labels_ step by step: the data centred, k-means++
    seeds (2 + log k candidates each) drawn from `random_state` as it draws them, Lloyd iterations
    (an empty cluster takes the point farthest from its centre) until the labels repeat or the
    centres move less than tol times the mean variance."""
    x = x - x.mean(axis=0)
    n, d = x.shape
    x_sq = np.einsum("ij,ij->i", x, x)
    w = np.ones(n)
    trials = 2 + int(np.log(k))
    centres = np.empty((k, d))
    centres[0] = x[random_state.choice(n, p=w / w.sum())]
    closest = _sq_dist(centres[0:1], x, x_sq)[0]
    pot = closest @ w
    for c in range(1, k):
        rand = random_state.uniform(size=trials) * pot
        cand = np.clip(np.searchsorted(np.cumsum(w * closest), rand), None, n - 1)
        dc = _sq_dist(x[cand], x, x_sq)
        np.minimum(closest, dc, out=dc)
        cand_pot = dc @ w.reshape(-1, 1)
        best = int(np.argmin(cand_pot))
        pot, closest = cand_pot[best], dc[best]
        centres[c] = x[cand[best]]
    threshold = float(np.mean(np.var(x, axis=0))) * tol
    labels_old = np.full(n, -1)
    labels = labels_old
    strict = False
    for _ in range(max_iter):
        labels = np.argmin((centres ** 2).sum(1)[np.newaxis, :] - 2.0 * (x @ centres.T), axis=1)
        counts = np.bincount(labels, minlength=k).astype(float)
        sums = np.zeros((k, d))
        np.add.at(sums, labels, x)
        empty = np.flatnonzero(counts == 0)
        if len(empty):
            far = np.argpartition(((x - centres[labels]) ** 2).sum(1), -len(empty))[:-len(empty) - 1:-1]
            for e, i in zip(empty, far):
                sums[labels[i]] -= x[i]
                counts[labels[i]] -= 1
                sums[e], counts[e] = x[i], 1.0
        new = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        shift = float((((new - centres) ** 2).sum(1)).sum())
        centres = new
        if np.array_equal(labels, labels_old):
            strict = True
            break
        if shift <= threshold:
            break
        labels_old = labels
    if not strict:
        labels = np.argmin((centres ** 2).sum(1)[np.newaxis, :] - 2.0 * (x @ centres.T), axis=1)
    return labels


def fit_diagonal_mixture(x: np.ndarray, n_components: int, seed: int, reg_covar: float = 1e-6,
                         max_iter: int = 100, tol: float = 1e-3) -> DiagonalMixture:
    """EM fit of a diagonal Gaussian mixture to rows x (n, d), n >= n_components >= 1; `seed` is
    scikit-learn's random_state (an int), drawn from in the same order."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or not 1 <= n_components <= len(x):
        raise ValueError(f"need samples (n, d) with n >= n_components >= 1, got {x.shape} and {n_components}")
    resp = np.zeros((len(x), n_components))
    resp[np.arange(len(x)), kmeans_labels(x, n_components, np.random.RandomState(seed))] = 1.0
    weights, means, variances = _m_step(x, resp, reg_covar)
    lower = -np.inf
    converged = False
    iterations = 0
    while iterations < max_iter:
        iterations += 1
        lp = _log_prob(x, means, variances, weights)
        norm = _logsumexp(lp)
        weights, means, variances = _m_step(x, np.exp(lp - norm[:, None]), reg_covar)
        prev, lower = lower, float(norm.mean())
        if abs(lower - prev) < tol:
            converged = True
            break
    final = float(_logsumexp(_log_prob(x, means, variances, weights)).mean())
    return DiagonalMixture(weights, means, variances, final, iterations, converged)
