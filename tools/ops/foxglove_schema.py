"""anchorbot messages as Foxglove messages, for the recorder and the live bridge.

The messages are foxglove-sdk's typed schema classes (`foxglove.messages.LaserScan`, ...), encoded as
protobuf with the SDK's own descriptors, as Foxglove records them: no schema of ours to keep in step
with Foxglove's, and camera frames are the JPEG bytes themselves (not base64 text).
`FoxgloveConverter` is stateful only where Foxglove needs it: it remembers which persons it drew,
to delete the ones that went.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import foxglove.messages as fm
import numpy as np

from anchorbot.common import messages as m
from anchorbot.common.robot_geometry import PAPER_ROBOT

# ---------------------------------------------------------------- conversion helpers

# Mounting of the sensors on the robot (metres, base_link): the paper's robot (common/robot_geometry.py).
LASER_XYZ_M = (PAPER_ROBOT.laser.x_m, PAPER_ROBOT.laser.y_m, PAPER_ROBOT.laser_height_m)
CAMERA_XYZ_M = (PAPER_ROBOT.camera_x_m, 0.0, PAPER_ROBOT.camera_height_m)

TOPIC_LASER = "/laser/scan"
TOPIC_IMAGE = "/camera/image"
TOPIC_FACE_BOXES = "/camera/faces"
TOPIC_PERSONS = "/anchors/persons"
TOPIC_INTEREST = "/anchors/interest"
TOPIC_LEGS = "/percepts/legs"
TOPIC_FACES = "/percepts/faces"
TOPIC_TF = "/tf"
TOPIC_TRUTH = "/sim/truth"

_NO_LIFETIME = fm.Duration(0, 0)


def time_of(stamp_ns: int) -> fm.Timestamp:
    return fm.Timestamp(int(stamp_ns) // 1_000_000_000, int(stamp_ns) % 1_000_000_000)


def vec3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> fm.Vector3:
    return fm.Vector3(x=float(x), y=float(y), z=float(z))


def quaternion_xyzw(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> tuple[float, float, float, float]:
    """Rotation Z(yaw) * Y(pitch) * X(roll) as a unit quaternion (x, y, z, w)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> fm.Quaternion:
    x, y, z, w = quaternion_xyzw(yaw, pitch, roll)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0, pitch: float = 0.0) -> fm.Pose:
    return fm.Pose(position=vec3(x, y, z), orientation=quaternion(yaw, pitch))


def color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=float(r), g=float(g), b=float(b), a=float(a))


def covariance_ellipse(cov: m.Covariance2, sigmas: float = 2.0, n: int = 24) -> list[tuple[float, float]]:
    """Points (relative to the mean) of the `sigmas`-sigma ellipse of a 2x2 covariance."""
    values, vectors = np.linalg.eigh(cov.as_array())
    radii = sigmas * np.sqrt(np.clip(values, 0.0, None))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    circle = np.stack([np.cos(t) * radii[0], np.sin(t) * radii[1]])
    pts = vectors @ circle
    return [(float(a), float(b)) for a, b in pts.T]


def _finite_ranges(msg: m.LaserScan) -> list[float]:
    """No-return beams (NaN, inf, 0, out of range) become 0.0, which Foxglove shows at the sensor
    itself (as the JSON channels did, which could carry no NaN)."""
    r = np.asarray(msg.ranges_m, dtype=np.float64)
    ok = np.isfinite(r) & (r >= msg.range_min_m) & (r <= msg.range_max_m)
    return np.where(ok, r, 0.0).tolist()


def _entity(stamp_ns: int, frame_id: str, entity_id: str, metadata: list[fm.KeyValuePair] | None = None,
            **primitives: Any) -> fm.SceneEntity:
    return fm.SceneEntity(timestamp=time_of(stamp_ns), frame_id=frame_id, id=entity_id, lifetime=_NO_LIFETIME,
                          frame_locked=False, metadata=metadata or [], **primitives)


def _text(x: float, y: float, z: float, text: str, size: float = 0.12,
          rgba: tuple[float, float, float, float] = (1, 1, 1, 1)) -> fm.TextPrimitive:
    return fm.TextPrimitive(pose=pose(x, y, z), billboard=True, font_size=size, scale_invariant=False,
                            color=color(*rgba), text=text)


def _deletion(stamp_ns: int, entity_id: str) -> fm.SceneEntityDeletion:
    return fm.SceneEntityDeletion(timestamp=time_of(stamp_ns), type=fm.SceneEntityDeletionType.MatchingId,
                                  id=entity_id)


def _best_name(scores: tuple[m.IdentityScore, ...]) -> str:
    if not scores:
        return ""
    best = max(scores, key=lambda s: s.probability)
    return f"{best.name} {best.probability:.2f}"


def _grounded_colour(a: m.PersonAnchor) -> tuple[float, float, float]:
    if a.legs_grounded and a.face_grounded:
        return (0.1, 0.8, 0.2)
    if a.legs_grounded:
        return (0.95, 0.75, 0.1)
    if a.face_grounded:
        return (0.2, 0.5, 1.0)
    return (0.5, 0.5, 0.5)


# ---------------------------------------------------------------- the converter


@dataclass(frozen=True)
class FoxgloveMessage:
    """One message for a Foxglove channel: topic and the SDK's typed message (`encode()`: protobuf)."""

    topic: str
    message: Any  # a foxglove.messages class instance

    @property
    def schema_name(self) -> str:
        return f"foxglove.{type(self.message).__name__}"


class FoxgloveConverter:
    """anchorbot message -> Foxglove messages. `convert(topic, msg)` returns zero or more."""

    def __init__(self) -> None:
        self._persons_drawn: set[str] = set()
        self._interest_drawn = False
        self._handlers: dict[type, Callable[[Any], list[FoxgloveMessage]]] = {
            m.LaserScan: self.laser_scan, m.CameraImage: self.camera_image,
            m.FacePercepts: self.face_percepts, m.LegPercepts: self.leg_percepts,
            m.PersonAnchors: self.person_anchors, m.AnchorOfInterest: self.anchor_of_interest,
            m.Odometry: self.odometry, m.PanTiltState: self.pan_tilt_state,
            m.GroundTruth: self.ground_truth,
        }

    def convert(self, msg: m.Message) -> list[FoxgloveMessage]:
        handler = self._handlers.get(type(msg))
        return handler(msg) if handler else []

    # -- sensors

    def laser_scan(self, msg: m.LaserScan) -> list[FoxgloveMessage]:
        n = len(msg.ranges_m)
        scan = fm.LaserScan(timestamp=time_of(msg.stamp_ns), frame_id=msg.frame_id or "laser", pose=pose(),
                            start_angle=float(msg.angle_min_rad),
                            end_angle=float(msg.angle_min_rad + msg.angle_increment_rad * max(n - 1, 0)),
                            ranges=_finite_ranges(msg), intensities=[])
        tf = self._transform(msg.stamp_ns, "base_link", msg.frame_id or "laser", *LASER_XYZ_M)
        return [FoxgloveMessage(TOPIC_LASER, scan), tf]

    def camera_image(self, msg: m.CameraImage) -> list[FoxgloveMessage]:
        return [FoxgloveMessage(TOPIC_IMAGE, fm.CompressedImage(
            timestamp=time_of(msg.stamp_ns), frame_id="camera", data=bytes(msg.jpeg), format="jpeg"))]

    def odometry(self, msg: m.Odometry) -> list[FoxgloveMessage]:
        return [self._transform(msg.stamp_ns, "odom", "base_link", msg.x_m, msg.y_m, 0.0, yaw=msg.yaw_rad)]

    def pan_tilt_state(self, msg: m.PanTiltState) -> list[FoxgloveMessage]:
        # tilt positive up is a negative pitch about y in REP 103
        return [self._transform(msg.stamp_ns, "base_link", "camera", *CAMERA_XYZ_M,
                                yaw=msg.pan_rad, pitch=-msg.tilt_rad)]

    @staticmethod
    def _transform(stamp_ns: int, parent: str, child: str, x: float, y: float, z: float,
                   yaw: float = 0.0, pitch: float = 0.0) -> FoxgloveMessage:
        return FoxgloveMessage(TOPIC_TF, fm.FrameTransform(
            timestamp=time_of(stamp_ns), parent_frame_id=parent, child_frame_id=child,
            translation=vec3(x, y, z), rotation=quaternion(yaw, pitch)))

    # -- percepts

    def face_percepts(self, msg: m.FacePercepts) -> list[FoxgloveMessage]:
        t = time_of(msg.stamp_ns)
        green = color(0.1, 1.0, 0.2)
        boxes, labels, spheres, texts = [], [], [], []
        for f in msg.percepts:
            left, top, w, h = f.box_px
            corners = [(left, top), (left + w, top), (left + w, top + h), (left, top + h)]
            boxes.append(fm.PointsAnnotation(
                timestamp=t, type=fm.PointsAnnotationType.LineLoop,
                points=[fm.Point2(x=float(x), y=float(y)) for x, y in corners],
                outline_color=green, outline_colors=[], fill_color=color(0, 0, 0, 0), thickness=2.0))
            name = _best_name(f.identity)
            labels.append(fm.TextAnnotation(
                timestamp=t, position=fm.Point2(x=float(left), y=float(max(top - 2, 0))),
                text=name or f"face {f.residual:.2f}", font_size=12.0, text_color=green,
                background_color=color(0, 0, 0, 0.5)))
            # the bearing is relative to the robot (pan included), so the marker lives in base_link
            x = f.distance_m * math.cos(f.bearing_rad)
            y = f.distance_m * math.sin(f.bearing_rad)
            spheres.append(fm.SpherePrimitive(pose=pose(x, y, f.height_m), size=vec3(0.15, 0.15, 0.15),
                                              color=color(0.2, 0.5, 1.0, 0.8)))
            if name:
                texts.append(_text(x, y, f.height_m + 0.15, name, rgba=(0.6, 0.8, 1.0, 1.0)))
        annotations = fm.ImageAnnotations(timestamp=t, circles=[], points=boxes, texts=labels)
        scene = fm.SceneUpdate(deletions=[], entities=[
            _entity(msg.stamp_ns, "base_link", "faces", spheres=spheres, texts=texts)])
        return [FoxgloveMessage(TOPIC_FACE_BOXES, annotations), FoxgloveMessage(TOPIC_FACES, scene)]

    def leg_percepts(self, msg: m.LegPercepts) -> list[FoxgloveMessage]:
        spheres = [fm.SpherePrimitive(pose=pose(p.x_m, p.y_m, 0.1),
                                      size=vec3(0.12 if p.is_pair else 0.08, 0.12 if p.is_pair else 0.08, 0.08),
                                      color=color(1.0, 0.5, 0.0, 0.9) if p.is_pair else color(1.0, 0.9, 0.0, 0.9))
                   for p in msg.percepts]
        scene = fm.SceneUpdate(deletions=[], entities=[_entity(msg.stamp_ns, "base_link", "legs", spheres=spheres)])
        return [FoxgloveMessage(TOPIC_LEGS, scene)]

    # -- anchors

    def person_anchors(self, msg: m.PersonAnchors) -> list[FoxgloveMessage]:
        entities, ids = [], set()
        for a in msg.anchors:
            eid = f"person/{a.anchor_id}"
            ids.add(eid)
            rgb = _grounded_colour(a)
            height = a.height_m if a.height_m is not None else 1.7
            ellipse = [fm.Point3(x=a.x_m + dx, y=a.y_m + dy, z=0.02) for dx, dy in covariance_ellipse(a.covariance)]
            state = "+".join(s for s, g in (("legs", a.legs_grounded), ("face", a.face_grounded)) if g) or "lost"
            label = f"P{a.anchor_id} {_best_name(a.name)} [{state}]".replace("  ", " ")
            entities.append(_entity(
                msg.stamp_ns, "odom", eid,
                metadata=[fm.KeyValuePair(key="legs_state", value=a.legs_state),
                          fm.KeyValuePair(key="face_state", value=a.face_state),
                          fm.KeyValuePair(key="grounded", value=str(a.grounded).lower())],
                cylinders=[fm.CylinderPrimitive(pose=pose(a.x_m, a.y_m, height / 2), size=vec3(0.3, 0.3, height),
                                                bottom_scale=1.0, top_scale=1.0,
                                                color=color(*rgb, 0.6 if a.grounded else 0.25))],
                lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=pose(), thickness=0.02,
                                        scale_invariant=False, points=ellipse, color=color(*rgb, 1.0), colors=[],
                                        indices=[])],
                texts=[_text(a.x_m, a.y_m, height + 0.2, label)]))
        gone = sorted(self._persons_drawn - ids)
        self._persons_drawn = ids
        deletions = [_deletion(msg.stamp_ns, g) for g in gone]
        return [FoxgloveMessage(TOPIC_PERSONS, fm.SceneUpdate(deletions=deletions, entities=entities))]

    def anchor_of_interest(self, msg: m.AnchorOfInterest) -> list[FoxgloveMessage]:
        if msg.anchor_id is None:
            deletions = [_deletion(msg.stamp_ns, "interest")] if self._interest_drawn else []
            self._interest_drawn = False
            return [FoxgloveMessage(TOPIC_INTEREST, fm.SceneUpdate(deletions=deletions, entities=[]))]
        self._interest_drawn = True
        label = f"following P{msg.anchor_id}" + (f" ({msg.target_name})" if msg.target_name else "")
        if msg.reason:
            label += f": {msg.reason}"
        # an arrow pointing down (pitch +90 deg turns +x into -z) above the person
        entity = _entity(msg.stamp_ns, "odom", "interest",
                         arrows=[fm.ArrowPrimitive(pose=pose(msg.x_m, msg.y_m, 2.4, pitch=math.pi / 2),
                                                   shaft_length=0.3, shaft_diameter=0.05, head_length=0.15,
                                                   head_diameter=0.12, color=color(1.0, 0.2, 0.8))],
                         texts=[_text(msg.x_m, msg.y_m, 2.55, label, rgba=(1.0, 0.4, 0.9, 1.0))])
        return [FoxgloveMessage(TOPIC_INTEREST, fm.SceneUpdate(deletions=[], entities=[entity]))]

    def ground_truth(self, msg: m.GroundTruth) -> list[FoxgloveMessage]:
        cylinders, texts = [], []
        for p in msg.people:
            cylinders.append(fm.CylinderPrimitive(pose=pose(p.x_m, p.y_m, p.height_m / 2),
                                                  size=vec3(0.4, 0.4, p.height_m), bottom_scale=1.0, top_scale=1.0,
                                                  color=color(1, 1, 1, 0.15)))
            texts.append(_text(p.x_m, p.y_m, p.height_m + 0.45, f"truth {p.name or p.person_id}",
                               size=0.1, rgba=(0.8, 0.8, 0.8, 1)))
        entity = _entity(msg.stamp_ns, "odom", "truth", cylinders=cylinders, texts=texts)
        return [FoxgloveMessage(TOPIC_TRUTH, fm.SceneUpdate(deletions=[], entities=[entity]))]


CHANNELS: dict[str, type] = {  # every topic the converter writes -> its foxglove-sdk message class
    TOPIC_LASER: fm.LaserScan, TOPIC_IMAGE: fm.CompressedImage,
    TOPIC_FACE_BOXES: fm.ImageAnnotations, TOPIC_PERSONS: fm.SceneUpdate,
    TOPIC_INTEREST: fm.SceneUpdate, TOPIC_LEGS: fm.SceneUpdate,
    TOPIC_FACES: fm.SceneUpdate, TOPIC_TF: fm.FrameTransform,
    TOPIC_TRUTH: fm.SceneUpdate,
}


def schema_of(cls: Any) -> Any:
    """The SDK's schema of a message class: name 'foxglove.LaserScan', encoding 'protobuf', and the
    FileDescriptorSet as data (what an MCAP schema record or a WebSocket advertisement carries)."""
    return cls.get_schema()
