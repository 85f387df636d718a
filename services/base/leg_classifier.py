"""Learned leg / non-leg decision over segment features: boosted oblivious trees as numpy arrays.

An oblivious tree asks the same question at every node of a level, so a depth-D tree is D
(feature, threshold) pairs and 2**D leaf values; all trees for all segments evaluate in a handful
of numpy calls (no per-node Python), which keeps inference inside the per-scan budget.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObliviousBoost:
    """sigmoid(bias + sum_t leaf_t[bits_t(x)]), bit d of tree t = x[feature[t, d]] > threshold[t, d]."""

    feature: np.ndarray     # (T, D) int
    threshold: np.ndarray   # (T, D) float
    leaf: np.ndarray        # (T, 2**D) float, log-odds contributions
    bias: float = 0.0
    feature_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        t, d = self.feature.shape
        if self.threshold.shape != (t, d) or self.leaf.shape != (t, 1 << d):
            raise ValueError(f"inconsistent model arrays: feature {self.feature.shape}, "
                             f"threshold {self.threshold.shape}, leaf {self.leaf.shape}")
        object.__setattr__(self, "_weights", (1 << np.arange(d - 1, -1, -1)).astype(np.intp))
        object.__setattr__(self, "_offset", (np.arange(t) << d).astype(np.intp))
        object.__setattr__(self, "_leaf_flat", np.ascontiguousarray(self.leaf).ravel())

    @property
    def n_trees(self) -> int:
        return int(self.feature.shape[0])

    def decision(self, features: np.ndarray) -> np.ndarray:
        """Log-odds for rows of features (m x n_features)."""
        bits = features[:, self.feature] > self.threshold          # (m, T, D)
        idx = bits @ self._weights + self._offset                   # (m, T)
        return self._leaf_flat[idx].sum(axis=1) + self.bias

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-self.decision(features)))
