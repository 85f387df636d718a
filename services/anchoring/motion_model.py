"""Motion models of a person: predict the position state forward in time (paper, section 6.4).

The paper's model keeps the mean and lets the variance grow linearly with time (no velocity
assumed). A constant-velocity model is offered beside it for comparison; it is selected
explicitly, never substituted.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class RandomWalkModel:
    """Paper, section 6.4: mean unchanged, variance += q * |dt| (dt may be 0 or negative)."""

    q_m2_per_s: float = 0.5
    name: str = "random_walk"
    dim: int = 2

    def initial(self, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.array(z, dtype=float), np.array(r, dtype=float)

    def predict(self, mean: np.ndarray, cov: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Paper, section 6.4: the variance increases linearly with time, the mean stays."""
        return mean, cov + (self.q_m2_per_s * abs(dt_s)) * np.eye(2)

    def observation_matrix(self) -> np.ndarray:
        return np.eye(2)


@dataclass(frozen=True)
class ConstantVelocityModel:
    """State (x, y, vx, vy) with white-noise acceleration; an alternative to the paper's model."""

    accel_m2_per_s3: float = 1.0
    initial_speed_var_m2_per_s2: float = 1.0
    name: str = "constant_velocity"
    dim: int = 4

    def initial(self, z: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean = np.zeros(4)
        mean[:2] = z
        cov = np.zeros((4, 4))
        cov[:2, :2] = r
        cov[2, 2] = cov[3, 3] = self.initial_speed_var_m2_per_s2
        return mean, cov

    def predict(self, mean: np.ndarray, cov: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt_s
        a = abs(dt_s)
        q1 = np.array([[a**3 / 3.0, a**2 / 2.0], [a**2 / 2.0, a]]) * self.accel_m2_per_s3
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        return f @ mean, f @ cov @ f.T + q

    def observation_matrix(self) -> np.ndarray:
        return np.hstack([np.eye(2), np.zeros((2, 2))])


MotionModel = RandomWalkModel | ConstantVelocityModel


def motion_model_named(name: str, **kwargs: Any) -> MotionModel:
    """Build a motion model from its configured name ("random_walk" or "constant_velocity")."""
    if name == "random_walk":
        return RandomWalkModel(**kwargs)
    if name == "constant_velocity":
        return ConstantVelocityModel(**kwargs)
    raise ValueError(f"unknown motion model {name!r} (random_walk | constant_velocity)")
