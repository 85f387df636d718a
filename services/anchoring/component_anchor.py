"""Component anchoring of legs and faces (paper, section 6.3): find, track and reacquire, each
component scoring percepts for the supervisor instead of selecting (paper, section 5)."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.anchor import Anchor, Functionality
from anchorbot.services.anchoring.composition_model import CompositionModel
from anchorbot.services.anchoring.fusion_list import LEGS, PersonState
from anchorbot.services.anchoring.gating import gated_pairs_kernel
from anchorbot.services.anchoring.motion_model import NS_PER_S
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt
from anchorbot.services.anchoring.symbol import Attributes, GroundingRelation, Symbol, match, part_of


def grounding_relation(params: AnchoringParameters) -> GroundingRelation:
    """g for the component predicates (paper, section 6.3)."""
    def in_front(a: Attributes) -> bool:
        return abs(float(a["bearing_rad"])) <= params.find_half_angle_rad

    def near(a: Attributes) -> bool:
        return float(a["range_m"]) < params.find_max_range_m

    return {"is-pair": lambda a: bool(a.get("is_pair", False)), "in-front": in_front, "near": near}


LEGS_FIND_DESCRIPTION = frozenset({"is-pair", "in-front", "near"})
FACE_FIND_DESCRIPTION = frozenset({"in-front", "near"})


@dataclass(frozen=True)
class Prediction:
    """Where a component's next percept is expected (odometry frame) and by which functionality."""

    functionality: Functionality
    mean: np.ndarray
    cov: np.ndarray


class ComponentAnchor:
    """The anchoring process of one component (legs or face) of one person."""

    def __init__(self, component: str, person_symbol: Symbol) -> None:
        self.component = component
        base = LEGS_FIND_DESCRIPTION if component == LEGS else FACE_FIND_DESCRIPTION
        self.symbol = Symbol(f"{component}-of-{person_symbol.name}", base | {part_of(person_symbol.name)})
        self.functionality = Functionality.FIND
        self.anchor: Anchor = Anchor(self.symbol, 0, None, None)
        self.last_mean: np.ndarray | None = None
        self.last_cov: np.ndarray | None = None
        self.last_stamp_ns: int | None = None
        self.last_flat: tuple[float, float, float, float, float, float] | None = None

    @property
    def grounded(self) -> bool:
        return self.anchor.grounded

    def one_step_predict(self, stamp_ns: int, model_q_m2_per_s: float) -> Prediction:
        """Track (paper, 6.3): the percept is expected near the component's last known position,
        its uncertainty grown by the motion model for the elapsed time."""
        assert self.last_mean is not None and self.last_cov is not None and self.last_stamp_ns is not None
        dt_s = abs(stamp_ns - self.last_stamp_ns) / NS_PER_S
        return Prediction(Functionality.TRACK, self.last_mean, self.last_cov + model_q_m2_per_s * dt_s * np.eye(2))

    def predict(self, person: PersonState, composition: CompositionModel) -> Prediction:
        """Reacquire (paper, 6.3): the prediction comes from the person anchor's position through
        the composition model. Used by find too, once the person exists (part-of-S)."""
        mean, cov = composition.component_prediction(self.component, person.mean, person.cov)
        return Prediction(self.functionality if self.functionality != Functionality.TRACK
                          else Functionality.REACQUIRE, mean, cov)

    def prediction(self, stamp_ns: int, person: PersonState | None, composition: CompositionModel,
                   q_m2_per_s: float) -> Prediction | None:
        if self.functionality == Functionality.TRACK and self.last_mean is not None:
            return self.one_step_predict(stamp_ns, q_m2_per_s)
        if person is None:
            return None
        return self.predict(person, composition)

    def prediction_flat(self, stamp_ns: int, person: PersonState | None, offset_var_m2: float,
                        q_m2_per_s: float) -> tuple[Functionality, tuple[float, ...]] | None:
        """`prediction` on plain floats: (functionality, (x, y, cov xx, xy, yx, yy)); the same
        arithmetic as one_step_predict and predict with the composition model's isotropic offset
        variance `offset_var_m2` (the supervisor's per-person step, without 2x2 numpy calls)."""
        if self.functionality == Functionality.TRACK and self.last_flat is not None:
            q = q_m2_per_s * (abs(stamp_ns - self.last_stamp_ns) / NS_PER_S)  # type: ignore[operator]  # set with last_flat
            x, y, a, b, c, d = self.last_flat
            return Functionality.TRACK, (x, y, a + q, b + 0.0, c + 0.0, d + q)
        if person is None:
            return None
        x, y, a, b, c, d = person.position_flat()
        o = offset_var_m2
        return (self.functionality if self.functionality != Functionality.TRACK else Functionality.REACQUIRE,
                (x, y, a + o, b + 0.0, c + 0.0, d + o))

    def update(self, stamp_ns: int, percept: object, mean: np.ndarray, cov: np.ndarray,
               flat: tuple[float, float, float, float, float, float] | None = None) -> Anchor:
        """Update (paper, 3): the anchor becomes grounded with the selected percept; find and
        reacquire switch to track. `flat`: mean and cov as floats, if the caller has them."""
        if flat is None:
            (x, y), ((a, b), (c, d)) = np.asarray(mean, dtype=float).tolist(), np.asarray(cov, dtype=float).tolist()
            flat = (x, y, a, b, c, d)
        self.last_mean, self.last_cov, self.last_stamp_ns, self.last_flat = mean, cov, stamp_ns, flat
        self.anchor = Anchor(self.symbol, stamp_ns, percept, ((flat[0], flat[1]), ((flat[2], flat[3]), (flat[4], flat[5]))))
        self.functionality = Functionality.TRACK
        return self.anchor

    def miss(self, stamp_ns: int) -> Anchor:
        """No percept selected at this time: ungrounded; track switches to reacquire."""
        self.anchor = Anchor(self.symbol, stamp_ns, None, self.anchor.signature)
        if self.functionality == Functionality.TRACK:
            self.functionality = Functionality.REACQUIRE
        return self.anchor


def find_matches(percepts: Sequence[LegPercept] | Sequence[FacePercept], component: str,
                 g: GroundingRelation) -> np.ndarray:
    """match of each percept against the component's find description (without part-of-S)."""
    description = LEGS_FIND_DESCRIPTION if component == LEGS else FACE_FIND_DESCRIPTION
    return np.array([match(description, p.attributes(), g) for p in percepts], dtype=bool)


def find_matches_fast(component: str, bearing_rad: Sequence[float], range_m: Sequence[float],
                      is_pair: Sequence[bool] | None, params: AnchoringParameters) -> list[bool]:
    """find_matches under grounding_relation(params) without building attribute dicts: in-front,
    near and (legs) is-pair tested directly on the percepts' bearings, ranges and pair flags."""
    half, far = params.find_half_angle_rad, params.find_max_range_m
    if component == LEGS:
        assert is_pair is not None
        return [bool(p) and abs(b) <= half and r < far for b, r, p in zip(bearing_rad, range_m, is_pair)]
    return [abs(b) <= half and r < far for b, r in zip(bearing_rad, range_m)]


def in_view(bearing_rad: np.ndarray, pan_tilt: PanTilt | None) -> np.ndarray:
    """Does the camera's horizontal field of view cover these bearings (relative to the robot)?"""
    if pan_tilt is None:
        return np.zeros(np.shape(bearing_rad), dtype=bool)
    d = wrap_angle(np.asarray(bearing_rad) - pan_tilt.pan_rad)
    return np.abs(d) <= pan_tilt.fov_h_rad / 2


def mahalanobis2(pred_mean: np.ndarray, pred_cov: np.ndarray, z: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances (n, m) between predictions (n,2),(n,2,2) and percepts (m,2),(m,2,2):
    the closed-form 2x2 inverse of S = P + R for every pair in one array operation."""
    pc = np.asarray(pred_cov, dtype=float).reshape(-1, 4)
    rc = np.asarray(r, dtype=float).reshape(-1, 4)
    a = pc[:, 0, None] + rc[None, :, 0]
    b = pc[:, 1, None] + rc[None, :, 1]
    c = pc[:, 2, None] + rc[None, :, 2]
    d = pc[:, 3, None] + rc[None, :, 3]
    det = a * d - b * c
    det = np.where(det > 1e-12, det, 1e-12)
    dx = z[None, :, 0] - pred_mean[:, None, 0]
    dy = z[None, :, 1] - pred_mean[:, None, 1]
    return (d * dx * dx - (b + c) * dx * dy + a * dy * dy) / det


def score_percepts(preds: Sequence[Prediction | None], z: np.ndarray, r: np.ndarray,
                   consistent: np.ndarray, findable: np.ndarray, gate_chi2: float,
                   identity_bonus: np.ndarray | None = None) -> np.ndarray:
    """Score matrix (anchors x percepts) for the supervisor (paper, section 5): gate - d^2 inside the
    gate and the composition model's tolerances, -inf elsewhere; a component still in find may
    only take percepts that match its find description."""
    rows = [i for i, p in enumerate(preds) if p is not None]
    if not rows or len(z) == 0:
        return np.full((len(preds), len(z)), -np.inf)
    known = [p for p in preds if p is not None]  # the predictions of `rows`, in order
    mean = np.stack([p.mean for p in known])
    cov = np.stack([p.cov for p in known])
    finding = np.array([p.functionality == Functionality.FIND for p in known])
    return score_matrix(len(preds), rows, np.hstack([mean, cov.reshape(-1, 4)]), finding, z, r, consistent,
                        findable, gate_chi2, identity_bonus)


def score_matrix(n: int, rows: Sequence[int], pred: np.ndarray, finding: np.ndarray, z: np.ndarray,
                 r: np.ndarray, consistent: np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray],
                 findable: np.ndarray, gate_chi2: float, identity_bonus: np.ndarray | None = None
                 ) -> np.ndarray:
    """score_percepts on stacked predictions: `rows` are the anchors with a prediction, `pred`
    their (x, y, cov xx, xy, yx, yy) (k, 6), `finding` whether each is in find. The Mahalanobis
    distances of all anchors x percepts and the gate are one loop (gating.py, the same
    arithmetic as mahalanobis2). `consistent` is the (n, m) part-of-S matrix, or a function of
    (anchor indices, percept indices) evaluated only on the pairs inside the gate (the
    composition test costs more than the distance; outside the gate it cannot matter)."""
    m = len(z)
    scores = np.full((n, m), -np.inf)
    if len(rows) == 0 or m == 0:
        return scores
    rows_a = np.asarray(rows, dtype=np.intp)
    pi, pj, d2 = gated_pairs_kernel(np.ascontiguousarray(pred, dtype=float), np.asarray(finding, dtype=np.bool_),
                                    np.ascontiguousarray(z, dtype=float),
                                    np.ascontiguousarray(np.reshape(r, (-1, 4)), dtype=float),
                                    np.asarray(findable, dtype=np.bool_), float(gate_chi2))
    if len(pi) == 0:
        return scores
    ai = rows_a[pi]
    keep = np.asarray(consistent(ai, pj) if callable(consistent) else consistent[ai, pj], dtype=bool)
    ai, pj, d2 = ai[keep], pj[keep], d2[keep]
    s = gate_chi2 - d2
    if identity_bonus is not None:
        s = s + identity_bonus[ai, pj]
    scores[ai, pj] = np.maximum(s, 1e-6)
    return scores
