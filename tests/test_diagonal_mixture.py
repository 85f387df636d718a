"""services/vision/diagonal_mixture.py: the numpy EM fit of a diagonal Gaussian mixture is
scikit-learn's (the model it would replace in identification) to rounding with the same seed,
finds well-separated clusters, and imports neither scikit-learn nor scipy (issue 15: ~128 MB per
process)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.vision.diagonal_mixture import _log_prob, _logsumexp, fit_diagonal_mixture

ROOT = Path(__file__).resolve().parents[1]


def _blobs(rng, n, d, k, sep):
    centres = rng.normal(0.0, sep, (k, d))
    return np.vstack([c + rng.normal(0.0, 1.0, (n // k, d)) * rng.uniform(0.5, 2.0, d) for c in centres])


def test_well_separated_clusters_are_found():
    rng = np.random.default_rng(0)
    a = rng.normal(0.0, 1.0, (60, 5)) + 20.0
    b = rng.normal(0.0, 0.5, (30, 5)) - 20.0
    mix = fit_diagonal_mixture(np.vstack([a, b]), 2, 3, reg_covar=1e-3)
    order = np.argsort(mix.means[:, 0])
    np.testing.assert_allclose(mix.weights[order], [1 / 3, 2 / 3], atol=1e-6)
    np.testing.assert_allclose(mix.means[order], [b.mean(0), a.mean(0)], atol=1e-6)
    np.testing.assert_allclose(mix.variances[order], [b.var(0) + 1e-3, a.var(0) + 1e-3], rtol=1e-6)
    assert mix.converged


def test_one_component_is_the_sample_mean_and_variance():
    x = np.random.default_rng(1).normal(2.0, 3.0, (40, 7))
    mix = fit_diagonal_mixture(x, 1, 0, reg_covar=1e-3)
    np.testing.assert_allclose(mix.means[0], x.mean(0))
    np.testing.assert_allclose(mix.variances[0], x.var(0) + 1e-3)


@pytest.mark.parametrize("n, d, k, sep", [(200, 20, 3, 4.0), (60, 30, 2, 1.0), (400, 12, 8, 0.5), (88, 25, 4, 2.0)])
def test_the_fit_reaches_scikit_learns_likelihood(n, d, k, sep):
    mixture = pytest.importorskip("sklearn.mixture")
    x = _blobs(np.random.default_rng(n + k), n, d, k, sep)
    mine, theirs = [], []
    for seed in range(3):
        mine.append(fit_diagonal_mixture(x, k, seed, reg_covar=1e-3, max_iter=200)
                    .mean_log_likelihood)
        gm = mixture.GaussianMixture(n_components=k, covariance_type="diag", reg_covar=1e-3, random_state=seed,
                                     max_iter=200, n_init=1).fit(x)
        theirs.append(gm.score(x))
        lp = _logsumexp(_log_prob(x, gm.means_, gm.covariances_, gm.weights_)).mean()
        assert lp == pytest.approx(gm.score(x), abs=1e-9)          # the same density as scikit-learn's
    assert np.mean(mine) >= np.mean(theirs) - 0.05                  # nats per sample


def test_the_same_model_as_scikit_learns_fit_with_the_same_seed():
    """Its k-means++ draws from a RandomState in scikit-learn's order, so a fit of identification's
    kind is scikit-learn's to rounding: 40 random cases of 1-7 components."""
    mixture = pytest.importorskip("sklearn.mixture")
    rng = np.random.default_rng(1)
    for _ in range(40):
        n, d, k = int(rng.integers(20, 300)), int(rng.integers(3, 30)), int(rng.integers(1, 8))
        x = _blobs(rng, n, d, k, float(rng.uniform(0.0, 4.0)))
        seed = int(rng.integers(2**31 - 1))
        mine = fit_diagonal_mixture(x, k, seed, reg_covar=1e-3, max_iter=200)
        gm = mixture.GaussianMixture(n_components=k, covariance_type="diag", reg_covar=1e-3, random_state=seed,
                                     max_iter=200, n_init=1).fit(x)
        np.testing.assert_allclose(mine.weights, gm.weights_, atol=1e-9)
        np.testing.assert_allclose(mine.means, gm.means_, atol=1e-9)
        np.testing.assert_allclose(mine.variances, gm.covariances_, atol=1e-9)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="n_components"):
        fit_diagonal_mixture(np.zeros((3, 2)), 4, 0)
    with pytest.raises(ValueError, match="n_components"):
        fit_diagonal_mixture(np.zeros(5), 1, 0)


def test_fitting_imports_neither_scikit_learn_nor_scipy():
    code = ("import json, sys, numpy as np; from anchorbot.services.vision.diagonal_mixture import fit_diagonal_mixture; "
            "fit_diagonal_mixture(np.random.default_rng(0).random((50, 10)), 3, 0); "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'scipy'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
