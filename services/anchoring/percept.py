"""Percepts as the anchoring core sees them (robot frame at acquisition time), and robot states.

Internal dataclasses, independent of the wire messages (message_mapping.py converts)."""
from __future__ import annotations

import math
from dataclasses import dataclass

Cov2 = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class Pose2D:
    """Robot pose in the odometry frame."""

    x_m: float
    y_m: float
    yaw_rad: float


@dataclass(frozen=True)
class PanTilt:
    """Pan-tilt camera state (pan positive left, tilt positive up) and its field of view."""

    pan_rad: float
    tilt_rad: float = 0.0
    fov_h_rad: float = math.radians(48.0)
    fov_v_rad: float = math.radians(37.0)


@dataclass(frozen=True)
class LegPercept:
    """Legs found in one scan (paper 6.1): position and covariance in the robot frame."""

    x_m: float
    y_m: float
    cov_m2: Cov2 = ((0.01, 0.0), (0.0, 0.01))
    is_pair: bool = True
    score: float = 1.0  # how sure the detector / leg tracker is that this is a person, in [0, 1]
    track_id: int | None = None  # the leg tracker's person track, None from the detector

    @property
    def bearing_rad(self) -> float:
        return math.atan2(self.y_m, self.x_m)

    @property
    def range_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)

    def attributes(self) -> dict[str, object]:
        return {"bearing_rad": self.bearing_rad, "range_m": self.range_m, "is_pair": self.is_pair}


@dataclass(frozen=True)
class FacePercept:
    """A face found in one image (paper 6.2): bearing relative to the robot (pan included),
    distance, height above the floor, and the identification as (name, probability) pairs."""

    bearing_rad: float
    distance_m: float
    height_m: float
    bearing_var_rad2: float = 0.0025
    distance_var_m2: float = 0.09
    height_var_m2: float = 0.01
    identity: tuple[tuple[str, float], ...] = ()

    @property
    def range_m(self) -> float:
        return self.distance_m

    def xy_m(self) -> tuple[float, float]:
        return (self.distance_m * math.cos(self.bearing_rad), self.distance_m * math.sin(self.bearing_rad))

    def cov_m2(self) -> Cov2:
        """Polar variances mapped to the robot's x, y through the Jacobian."""
        c, s, d = math.cos(self.bearing_rad), math.sin(self.bearing_rad), self.distance_m
        vb, vd = self.bearing_var_rad2, self.distance_var_m2
        xx = c * c * vd + d * d * s * s * vb
        yy = s * s * vd + d * d * c * c * vb
        xy = c * s * vd - d * d * s * c * vb
        return ((xx, xy), (xy, yy))

    def attributes(self) -> dict[str, object]:
        return {"bearing_rad": self.bearing_rad, "range_m": self.distance_m, "height_m": self.height_m,
                "identity": dict(self.identity)}
