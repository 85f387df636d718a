"""Learned leg / non-leg decision over segment features: a tree ensemble flattened to arrays.

Trained with scikit-learn (tools/train/legs.py: HistGradientBoostingClassifier or a random forest),
shipped as plain arrays (every node's feature, threshold, children, leaf value) and evaluated by a
numba loop (leg_segments.forest_kernel): no scikit-learn at run time, a few hundred bytes per tree.
The raw score (log-odds of boosting, or the forest's vote) goes through a monotone piecewise-linear
calibration fitted on held-out folds, so the score is a probability a tracker can use.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from anchorbot.services.base.leg_segments import calibrate_kernel, forest_kernel


@dataclass(frozen=True)
class TreeEnsemble:
    """Flattened binary trees: node q goes left if x[feature[q]] <= threshold[q]; leaves have left -1;
    siblings are adjacent (right = left + 1, so the kernel needs one child index per node).

    raw(x) = bias + sum of the leaves reached (boosting) or their mean (forest, mean_of_trees);
    probability = calibration(raw), linear between the knots (knots_x increasing), clamped outside.
    """

    roots: np.ndarray       # (T,) int64, node index of each tree's root
    feature: np.ndarray     # (nodes,) int64, feature column of a split (unused at leaves)
    threshold: np.ndarray   # (nodes,) float64
    left: np.ndarray        # (nodes,) int64, -1 at a leaf
    right: np.ndarray       # (nodes,) int64
    value: np.ndarray       # (nodes,) float64, leaf contribution
    bias: float = 0.0
    mean_of_trees: bool = False
    knots_x: np.ndarray = field(default_factory=lambda: np.array([-1e9, 1e9]))
    knots_y: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))
    feature_names: tuple[str, ...] = ()
    motion_lag_s: float = 0.0  # > 0: columns past the detector's features are leg_motion's, against a scan this old

    def __post_init__(self) -> None:
        n = self.feature.shape[0]
        shapes = {a.shape for a in (self.threshold, self.left, self.right, self.value)}
        if shapes != {(n,)} or self.roots.ndim != 1 or self.roots.size == 0:
            raise ValueError("inconsistent tree arrays")
        if ((self.roots < 0) | (self.roots >= n)).any():
            raise ValueError("tree root outside the node arrays")
        inner = self.left >= 0
        for child in (self.left[inner], self.right[inner]):
            if child.size and ((child <= np.flatnonzero(inner)) | (child >= n)).any():
                raise ValueError("tree child must come after its parent and inside the node arrays")
        if (self.right[inner] != self.left[inner] + 1).any():
            raise ValueError("tree siblings must be adjacent (right child = left child + 1)")
        if self.knots_x.shape != self.knots_y.shape or self.knots_x.size < 2 or (np.diff(self.knots_x) <= 0).any():
            raise ValueError("calibration knots must be increasing and match in length")
        for name in ("roots", "feature", "left", "right"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), np.int64))
        for name in ("threshold", "value", "knots_x", "knots_y"):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), np.float64))
        object.__setattr__(self, "_packed", None)

    @property
    def n_trees(self) -> int:
        return int(self.roots.size)

    @property
    def n_nodes(self) -> int:
        return int(self.feature.size)

    def kernel_args(self) -> tuple:
        """Arguments of leg_segments.forest_kernel after (features, rows): roots, feature, child (the
        left child, -1 at leaves), split (threshold, or the value at leaves), bias, mean_of_trees."""
        if self._packed is None:  # type: ignore[attr-defined]  # set in __post_init__
            split = np.where(self.left >= 0, self.threshold, self.value)
            object.__setattr__(self, "_packed", (self.roots.astype(np.int32), self.feature.astype(np.int32),
                                                 self.left.astype(np.int32), np.ascontiguousarray(split),
                                                 float(self.bias), bool(self.mean_of_trees)))
        return self._packed  # type: ignore[attr-defined]

    def raw_floor(self, probability: float) -> float:
        """The smallest raw score whose calibrated probability can be >= `probability` (minus a margin):
        rows below it are dropped anyway, so a forest may stop scoring them early."""
        kx, ky = self.knots_x, self.knots_y
        i = int(np.searchsorted(ky, probability, side="left"))
        if i == 0:
            return -np.inf
        if i >= len(ky):
            return float(kx[-1]) + 1.0
        lo = kx[i - 1] + (probability - ky[i - 1]) / max(ky[i] - ky[i - 1], 1e-300) * (kx[i] - kx[i - 1])
        return float(lo) - 1e-9

    def raw(self, features: np.ndarray) -> np.ndarray:
        """Uncalibrated scores for rows of features (m x n_features)."""
        x = np.ascontiguousarray(features, np.float64)
        return forest_kernel(x, np.arange(x.shape[0], dtype=np.int64), *self.kernel_args())

    def calibrate(self, raw: np.ndarray) -> np.ndarray:
        return calibrate_kernel(np.ascontiguousarray(raw, np.float64), self.knots_x, self.knots_y)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Calibrated leg probability per row."""
        return self.calibrate(self.raw(features))
