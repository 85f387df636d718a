"""The composite person anchor (paper, sections 4 and 6.4): a legs and a face component anchor,
the signature list with the fusion model, grounded while at least one component is grounded."""
from __future__ import annotations

from dataclasses import dataclass

from anchorbot.services.anchoring.anchor import Functionality
from anchorbot.services.anchoring.component_anchor import ComponentAnchor
from anchorbot.services.anchoring.frame import odom_to_polar
from anchorbot.services.anchoring.fusion_list import FACE, LEGS, FusionList, PersonState
from anchorbot.services.anchoring.fusion_model import UNKNOWN, most_likely_name
from anchorbot.services.anchoring.identity_evidence import IdentityEvidence
from anchorbot.services.anchoring.motion_model import MotionModel
from anchorbot.services.anchoring.percept import Pose2D
from anchorbot.services.anchoring.symbol import Symbol


class PersonAnchorProcess:
    """One person: its symbol, its components and its fused signature."""

    def __init__(self, anchor_id: int, model: MotionModel, horizon_ns: int, name_floor: float) -> None:
        self.anchor_id = anchor_id
        self.symbol = Symbol(f"person-{anchor_id}", frozenset({"person"}))
        self.legs = ComponentAnchor(LEGS, self.symbol)
        self.face = ComponentAnchor(FACE, self.symbol)
        self.fusion = FusionList(model, horizon_ns, name_floor)
        self.last_update_ns = 0
        self.created_ns = 0
        self.confidence = 1.0  # the score of the newest leg percept anchored (1.0: the paper's detector)
        self.legs_track_id: int | None = None  # the leg tracker's track of the newest leg percept anchored
        self.evidence = IdentityEvidence()  # what this anchor's faces say about who it is (issue 12)

    @property
    def grounded(self) -> bool:
        """Paper, section 4: the composite is grounded if at least one component is."""
        return self.legs.grounded or self.face.grounded

    def component(self, name: str) -> ComponentAnchor:
        return self.legs if name == LEGS else self.face


@dataclass(frozen=True)
class PersonView:
    """A person anchor's attributes at one time, relative to the robot and in the odometry frame."""

    anchor_id: int
    stamp_ns: int
    x_m: float
    y_m: float
    cov_m2: tuple[tuple[float, float], tuple[float, float]]
    bearing_rad: float
    distance_m: float
    height_m: float | None
    names: tuple[tuple[str, float], ...]
    grounded: bool
    legs_grounded: bool
    face_grounded: bool
    legs_last_stamp_ns: int | None
    face_last_stamp_ns: int | None
    legs_state: Functionality
    face_state: Functionality
    confidence: float = 1.0
    # identity evidence (issue 12): mean identification of the faces since identity_since_ns
    identity: tuple[tuple[str, float], ...] = ()
    identity_faces: int = 0
    identity_last_face_ns: int | None = None
    identity_since_ns: int = 0
    identity_counts: tuple[tuple[str, float], ...] = ()  # decaying counts of confident identifications

    def identity_p(self, name: str | None) -> float:
        return dict(self.identity).get(name, 0.0) if name else 0.0

    def attributes(self) -> dict[str, object]:
        """The perceptual signature used by the grounding relation of user descriptions."""
        name, p = most_likely_name(dict(self.names)) if self.names else (UNKNOWN, 0.0)
        return {"distance_m": self.distance_m, "bearing_rad": self.bearing_rad, "height_m": self.height_m,
                "names": dict(self.names), "name": name, "name_p": p, "grounded": self.grounded}


def person_view(person: PersonAnchorProcess, state: PersonState, pose: Pose2D) -> PersonView:
    mean, cov = state.position()
    bearing, distance = odom_to_polar(mean, pose)
    return PersonView(
        person.anchor_id, state.stamp_ns, float(mean[0]), float(mean[1]),
        ((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
        bearing, distance, state.height_m, tuple(sorted((state.names or {}).items())),
        person.grounded, person.legs.grounded, person.face.grounded,
        person.legs.last_stamp_ns, person.face.last_stamp_ns,
        person.legs.functionality, person.face.functionality, person.confidence,
        person.evidence.as_tuple(), person.evidence.faces, person.evidence.last_face_ns, person.evidence.since_ns,
        person.evidence.counts_tuple())

