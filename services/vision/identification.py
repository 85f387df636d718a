"""Face identification: one diagonal Gaussian mixture per person in face space (paper 6.2).

Fitting uses scikit-learn's GaussianMixture; scoring is plain numpy over all people's components
stacked, so identifying a face costs one (C x d) product. Rejection: an "unknown" hypothesis competes
with the enrolled people, and a face whose best posterior is below `reject_below` is "unknown". The
unknown hypothesis is a universal background model when one is given (a mixture fitted to the face
samples of many people, e.g. the shipped model's training people, plus a log-likelihood offset
calibrated on people held out of it: a likelihood-ratio test, as in speaker verification), else a
broad Gaussian (the distribution of all faces in face space). File I/O lives in `identity_store.py`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from anchorbot.services.vision.diagonal_mixture import fit_diagonal_mixture

UNKNOWN = "unknown"


@dataclass(frozen=True)
class PersonModel:
    """A person's mixture in (scaled) face-space features."""

    name: str
    weights: np.ndarray     # (c,)
    means: np.ndarray       # (c, d)
    variances: np.ndarray   # (c, d)


@dataclass(frozen=True)
class Identity:
    """Identification result: the best name (or "unknown"), its posterior and all posteriors."""

    name: str
    confidence: float
    posteriors: dict[str, float]


@dataclass(frozen=True)
class IdentifierConfig:
    """Parameters; defaults are the paper's (4..6 components, up to 50 samples) plus tuned ones."""

    n_dims: int = 40                 # face-space coefficients used
    min_components: int = 4
    max_components: int = 6
    samples_per_component: int = 8   # components = clip(n_samples // this, min, max)
    max_samples: int = 50
    var_floor: float = 0.1           # variance floor, as a fraction of the face-space variance ...
    floor_power: float = 0.3         # ... shaped eigenvalue**p * mean**(1-p): 1 per-axis, 0 isotropic
    temperature: float = 0.0         # log-likelihood divisor; 0 means sqrt(n_dims)
    unknown_prior: float = 0.2       # prior weight of the "unknown" hypothesis (rest shared by people)
    unknown_scale: float = 1.0       # the unknown hypothesis' spread relative to all faces
    reject_below: float = 0.5        # best posterior below this -> "unknown"
    background_offset: float = 0.0   # added to the background model's tempered log-likelihood


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.squeeze(m, axis) + np.log(np.sum(np.exp(a - m), axis=axis))


@dataclass
class FaceIdentifier:
    """Enrolled people and their mixtures; `identify` gives posteriors with rejection."""

    eigenvalues: np.ndarray                       # face space variances, for feature scaling
    config: IdentifierConfig = field(default_factory=IdentifierConfig)
    samples: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (n, d) coefficients
    models: dict[str, PersonModel] = field(default_factory=dict)
    background: PersonModel | None = None         # universal background model (the unknown class)

    def __post_init__(self) -> None:
        self._stack = None

    # ---- features
    @property
    def n_dims(self) -> int:
        return int(min(self.config.n_dims, len(self.eigenvalues)))

    def features(self, coeffs: np.ndarray) -> np.ndarray:
        return np.atleast_2d(np.asarray(coeffs, np.float64))[:, : self.n_dims]

    def _global_var(self) -> np.ndarray:
        return np.maximum(np.asarray(self.eigenvalues[: self.n_dims], np.float64), 1e-9)

    def _floor(self) -> np.ndarray:
        ev = self._global_var()
        p = self.config.floor_power
        return self.config.var_floor * ev ** p * ev.mean() ** (1.0 - p)

    # ---- enrolment
    def enrol(self, name: str, coeffs: np.ndarray, rng: np.random.Generator, replace: bool = False) -> None:
        """Add face-space coefficient samples for `name` (keeping the newest max_samples) and refit."""
        if name == UNKNOWN or not name:
            raise ValueError(f"invalid person name {name!r}")
        new = np.atleast_2d(np.asarray(coeffs, np.float64))
        if new.shape[1] < self.n_dims:
            raise ValueError(f"need >= {self.n_dims} coefficients per sample, got {new.shape[1]}")
        new = new[:, : self.n_dims]
        old = self.samples.get(name)
        allx = new if (old is None or replace) else np.vstack([old, new])
        allx = allx[-self.config.max_samples:]
        self.samples[name] = allx
        self.models[name] = self._fit(name, allx, rng)
        self._stack = None

    def forget(self, name: str) -> None:
        self.samples.pop(name, None)
        self.models.pop(name, None)
        self._stack = None

    @property
    def names(self) -> list[str]:
        return sorted(self.models)

    def _fit(self, name: str, coeffs: np.ndarray, rng: np.random.Generator) -> PersonModel:
        cfg = self.config
        x = self.features(coeffs)
        floor = self._floor()
        n = len(x)
        c = int(np.clip(n // cfg.samples_per_component, cfg.min_components, cfg.max_components))
        c = max(1, min(c, n))
        if c == 1 or n < 2:
            var = np.maximum(x.var(0) if n > 1 else floor, floor)
            return PersonModel(name, np.ones(1), x.mean(0, keepdims=True), var[None, :])
        # diagonal GMM on features scaled by the floor so one reg_covar fits all dimensions
        s = np.sqrt(floor)
        gm = fit_diagonal_mixture(x / s, c, int(rng.integers(2**31 - 1)), reg_covar=1e-3,
                                  max_iter=200)  # numpy EM: scikit-learn's import cost ~128 MB (issue 15)
        var = np.maximum(gm.variances * s * s, floor)
        return PersonModel(name, gm.weights.copy(), gm.means * s, var)

    def set_model(self, model: PersonModel, samples: np.ndarray | None = None) -> None:
        self.models[model.name] = model
        if samples is not None:
            self.samples[model.name] = np.asarray(samples, np.float64)
        self._stack = None

    # ---- scoring
    def _stacked(self):
        if self._stack is None:
            names = self.names
            w, mu, var, owner = [], [], [], []
            for i, n in enumerate(names):
                m = self.models[n]
                w.append(m.weights)
                mu.append(m.means)
                var.append(m.variances)
                owner.append(np.full(len(m.weights), i))
            if names:
                mu_a, var_a = np.vstack(mu), np.vstack(var)
                const = np.log(np.concatenate(w)) - 0.5 * np.log(2 * np.pi * var_a).sum(1)
                self._stack = (names, mu_a, 1.0 / var_a, const, np.concatenate(owner))
            else:
                self._stack = (names, None, None, None, None)
        return self._stack

    def log_likelihoods(self, coeffs: np.ndarray) -> tuple[list[str], np.ndarray]:
        """Per-sample, per-person mixture log-likelihoods (n, P) and the unknown one as last column."""
        x = self.features(coeffs)
        names, mu, ivar, const, owner = self._stacked()
        if self.background is not None:
            ll_unknown = mixture_log_likelihood(self.background, x)
        else:
            gvar = self._global_var() * self.config.unknown_scale ** 2
            ll_unknown = -0.5 * ((x * x) / gvar).sum(1) - 0.5 * np.log(2 * np.pi * gvar).sum()
        if not names:
            return names, ll_unknown[:, None]
        # (n, C): -0.5 sum (x-mu)^2 ivar = -0.5 (x^2 ivar - 2 x mu ivar + mu^2 ivar)
        q = (x * x) @ ivar.T - 2.0 * x @ (mu * ivar).T + (mu * mu * ivar).sum(1)
        lc = const - 0.5 * q
        ll = np.full((len(x), len(names)), -np.inf)
        for i in range(len(names)):
            ll[:, i] = _logsumexp(lc[:, owner == i], axis=1)
        return names, np.column_stack([ll, ll_unknown])

    def posteriors(self, coeffs: np.ndarray) -> tuple[list[str], np.ndarray]:
        """(names + ["unknown"], (n, P+1)) posteriors with tempered likelihoods and the unknown prior."""
        names, ll = self.log_likelihoods(coeffs)
        cfg = self.config
        t = cfg.temperature if cfg.temperature > 0 else np.sqrt(self.n_dims)
        p = len(names)
        prior = np.full(p + 1, (1.0 - cfg.unknown_prior) / max(p, 1))
        prior[-1] = cfg.unknown_prior if p else 1.0
        a = ll / t + np.log(np.maximum(prior, 1e-300))
        if self.background is not None:
            a[:, -1] += cfg.background_offset
        a = a - _logsumexp(a, axis=1)[:, None]
        return names + [UNKNOWN], np.exp(a)

    def identify_many(self, coeffs: np.ndarray) -> list[Identity]:
        labels, post = self.posteriors(coeffs)
        out = []
        for row in post:
            j = int(np.argmax(row))
            name, conf = labels[j], float(row[j])
            if conf < self.config.reject_below:
                name = UNKNOWN
            out.append(Identity(name, conf, {lab: float(v) for lab, v in zip(labels, row)}))
        return out

    def identify(self, coeffs: np.ndarray) -> Identity:
        return self.identify_many(np.atleast_2d(coeffs))[0]

    def log_likelihood_ratio(self, coeffs: np.ndarray) -> np.ndarray:
        """Best enrolled person's tempered log-likelihood minus the unknown hypothesis' (n,); the
        calibration statistic for `background_offset`."""
        names, ll = self.log_likelihoods(coeffs)
        t = self.config.temperature if self.config.temperature > 0 else np.sqrt(self.n_dims)
        return (ll[:, :-1].max(1) - ll[:, -1]) / t if names else np.full(len(ll), -np.inf)


def mixture_log_likelihood(model: PersonModel, x: np.ndarray) -> np.ndarray:
    """Log-likelihood (n,) of rows x (n, d) under a diagonal Gaussian mixture."""
    d = min(x.shape[1], model.means.shape[1])
    x = x[:, :d]
    mu, var = model.means[:, :d], model.variances[:, :d]
    ivar = 1.0 / var
    q = (x * x) @ ivar.T - 2.0 * x @ (mu * ivar).T + (mu * mu * ivar).sum(1)
    lc = np.log(model.weights) - 0.5 * np.log(2 * np.pi * var).sum(1) - 0.5 * q
    return _logsumexp(lc, axis=1)


def fit_background(coeffs: np.ndarray, n_dims: int, n_components: int, var_floor: np.ndarray,
                   rng: np.random.Generator) -> PersonModel:
    """Universal background model: a diagonal mixture over the face-space samples of many people
    (fitting only; the shell stores it in the model file)."""
    from sklearn.mixture import GaussianMixture

    x = np.asarray(coeffs, np.float64)[:, :n_dims]
    s = np.sqrt(var_floor[:n_dims])
    gm = GaussianMixture(n_components=n_components, covariance_type="diag", reg_covar=1e-3,
                         random_state=int(rng.integers(2**31 - 1)), max_iter=300).fit(x / s)
    var = np.maximum(gm.covariances_ * s * s, var_floor[:n_dims])
    return PersonModel("background", gm.weights_.copy(), gm.means_ * s, var)
