"""Composition model of a person (paper, section 6.4, Fig. 7): the legs are on the floor at the
person's position; the face is at head height above it, its bearing and distance relative to the
robot consistent with the person's within stated tolerances."""
from __future__ import annotations

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.fusion_list import FACE, LEGS
from anchorbot.services.anchoring.parameters import AnchoringParameters


class CompositionModel:
    """Spatial relations between the person and its components, as Gaussians and hard tolerances."""

    def __init__(self, params: AnchoringParameters) -> None:
        self.p = params

    def offset_cov(self, component: str) -> np.ndarray:
        """Spread of a component's floor position around the person's position."""
        std = self.p.legs_offset_std_m if component == LEGS else self.p.face_offset_std_m
        return np.eye(2) * std * std

    def component_prediction(self, component: str, person_mean: np.ndarray, person_cov: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Where the component is expected, from the person's position (paper, section 4)."""
        return person_mean[:2], person_cov[:2, :2] + self.offset_cov(component)

    def consistent(self, component: str, person_bearing_rad: np.ndarray, person_distance_m: np.ndarray,
                   person_height_m: np.ndarray, percept_bearing_rad: np.ndarray,
                   percept_range_m: np.ndarray, percept_height_m: np.ndarray | None = None) -> np.ndarray:
        """The part-of-S test (paper, section 4) for every person x percept pair (n, m), relative
        to the robot at the percepts' acquisition time. Person height NaN: not known yet."""
        return self.consistent_pairs(
            component, np.asarray(person_bearing_rad)[:, None], np.asarray(person_distance_m)[:, None],
            np.asarray(person_height_m)[:, None], np.asarray(percept_bearing_rad)[None, :],
            np.asarray(percept_range_m)[None, :],
            None if percept_height_m is None else np.asarray(percept_height_m)[None, :])

    def consistent_pairs(self, component: str, person_bearing_rad: np.ndarray, person_distance_m: np.ndarray,
                         person_height_m: np.ndarray, percept_bearing_rad: np.ndarray,
                         percept_range_m: np.ndarray, percept_height_m: np.ndarray | None = None) -> np.ndarray:
        """consistent for broadcastable arrays of persons and percepts (elementwise: the supervisor
        passes only the pairs inside the gate)."""
        db = wrap_angle(percept_bearing_rad - person_bearing_rad)
        dd = np.abs(percept_range_m - person_distance_m)
        if component == LEGS:
            lateral = np.abs(np.sin(db)) * person_distance_m
            return (dd <= self.p.legs_distance_tol_m) & (lateral <= self.p.legs_lateral_tol_m) & (np.cos(db) > 0)
        ok = (np.abs(db) <= self.p.face_bearing_tol_rad) & (dd <= self.p.face_distance_tol_m)
        if percept_height_m is not None:
            h = percept_height_m
            ok &= (h >= self.p.face_height_min_m) & (h <= self.p.face_height_max_m)
            known = ~np.isnan(person_height_m)
            ok &= ~known | (np.abs(h - np.nan_to_num(person_height_m)) <= self.p.face_height_tol_m)
        return ok

    def plausible_face_height(self, height_m: float) -> bool:
        return self.p.face_height_min_m <= height_m <= self.p.face_height_max_m


__all__ = ["CompositionModel", "LEGS", "FACE"]
