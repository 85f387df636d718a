"""anchorbot messages as Foxglove messages (JSON with jsonschema), for the recorder and the live bridge.

The JSON schemas are not hand-written: they are derived from the protobuf descriptors that the
installed foxglove-sdk ships (`foxglove.messages.<Type>.get_schema()`), so the field names are the
official ones, mapped the way Foxglove reads JSON (time as {sec, nsec}, bytes as base64 strings,
enums as integers). `FoxgloveConverter` is stateful only where Foxglove needs it: it remembers
which persons it drew, to delete the ones that went.
"""
from __future__ import annotations

import base64
import functools
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from common import messages as m

# ---------------------------------------------------------------- protobuf descriptors -> JSON schema

_PB_DOUBLE, _PB_FLOAT, _PB_INT64, _PB_UINT64, _PB_INT32, _PB_FIXED64, _PB_FIXED32, _PB_BOOL = range(1, 9)
_PB_STRING, _PB_GROUP, _PB_MESSAGE, _PB_BYTES, _PB_UINT32, _PB_ENUM = range(9, 15)
_PB_UNSIGNED = {_PB_UINT64, _PB_FIXED64, _PB_FIXED32, _PB_UINT32}
_PB_NUMBER = {_PB_DOUBLE, _PB_FLOAT}
_LABEL_REPEATED = 3


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def _fields(buf: bytes) -> list[tuple[int, Any]]:
    """Decode one protobuf message into (field number, int or bytes) pairs (wire types 0, 1, 2, 5)."""
    out: list[tuple[int, Any]] = []
    i = 0
    while i < len(buf):
        tag, i = _varint(buf, i)
        number, wire = tag >> 3, tag & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        out.append((number, value))
    return out


@dataclass(frozen=True)
class _Field:
    name: str
    type: int
    repeated: bool
    type_name: str


def _descriptors(file_descriptor_set: bytes) -> tuple[dict[str, list[_Field]], dict[str, list[tuple[str, int]]]]:
    """Messages and enums of a FileDescriptorSet, by fully qualified name ('.foxglove.Pose')."""
    messages: dict[str, list[_Field]] = {}
    enums: dict[str, list[tuple[str, int]]] = {}

    def enum(prefix: str, raw: bytes) -> None:
        f = _fields(raw)
        name = next(v for k, v in f if k == 1).decode()
        values = []
        for k, v in f:
            if k == 2:
                ev = dict(_fields(v))
                values.append((ev[1].decode(), ev.get(2, 0)))
        enums[f"{prefix}.{name}"] = values

    def message(prefix: str, raw: bytes) -> None:
        f = _fields(raw)
        name = next(v for k, v in f if k == 1).decode()
        full = f"{prefix}.{name}"
        fields = []
        for k, v in f:
            if k == 2:
                fd = dict(_fields(v))
                fields.append(_Field(fd[1].decode(), fd.get(5, 0), fd.get(4, 1) == _LABEL_REPEATED,
                                     fd.get(6, b"").decode()))
            elif k == 3:
                message(full, v)
            elif k == 4:
                enum(full, v)
        messages[full] = fields

    for k, file_raw in _fields(file_descriptor_set):
        if k != 1:
            continue
        ff = _fields(file_raw)
        package = next((v.decode() for n, v in ff if n == 2), "")
        prefix = f".{package}" if package else ""
        for n, v in ff:
            if n == 4:
                message(prefix, v)
            elif n == 5:
                enum(prefix, v)
    return messages, enums


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _field_schema(f: _Field, messages, enums, strict: bool) -> dict[str, Any]:
    if f.type == _PB_MESSAGE:
        if f.type_name == ".google.protobuf.Timestamp":
            s: dict[str, Any] = dict(_TIME)
        elif f.type_name == ".google.protobuf.Duration":
            s = dict(_DURATION)
        else:
            s = _message_schema(f.type_name, messages, enums, strict)
    elif f.type == _PB_ENUM:
        s = {"title": f.type_name.lstrip("."),
             "oneOf": [{"title": n, "const": v} for n, v in enums[f.type_name]]}
    elif f.type == _PB_BYTES:
        s = {"type": "string", "contentEncoding": "base64"}
    elif f.type == _PB_STRING:
        s = {"type": "string"}
    elif f.type == _PB_BOOL:
        s = {"type": "boolean"}
    elif f.type in _PB_NUMBER:
        s = {"type": "number"}
    else:
        s = {"type": "integer"}
        if f.type in _PB_UNSIGNED:
            s["minimum"] = 0
    if f.repeated and f.type != _PB_BYTES:
        return {"type": "array", "items": s}
    return s


def _message_schema(full: str, messages, enums, strict: bool) -> dict[str, Any]:
    schema: dict[str, Any] = {"title": full.lstrip("."), "type": "object",
                              "properties": {f.name: _field_schema(f, messages, enums, strict)
                                             for f in messages[full]}}
    if strict:
        schema["additionalProperties"] = False
    return schema


@functools.lru_cache(maxsize=None)
def _json_schema_cached(name: str, strict: bool) -> dict[str, Any]:
    import foxglove.messages as fm

    cls = getattr(fm, name.removeprefix("foxglove."))
    pb = cls.get_schema()
    if pb.encoding != "protobuf":
        raise ValueError(f"{name}: expected a protobuf schema from foxglove-sdk, got {pb.encoding}")
    messages, enums = _descriptors(bytes(pb.data))
    schema = _message_schema(f".{pb.name}", messages, enums, strict)
    schema["$comment"] = "derived from the protobuf descriptor shipped in foxglove-sdk"
    return schema


def json_schema(name: str, strict: bool = False) -> dict[str, Any]:
    """The JSON schema of foxglove.<Type> ('foxglove.LaserScan'); strict=True forbids unknown
    fields at every level (for tests: a misspelt field must fail, Foxglove would ignore it)."""
    import copy
    return copy.deepcopy(_json_schema_cached(name, strict))


# ---------------------------------------------------------------- conversion helpers

# Mounting of the sensors on the robot (metres, base_link); the simulator's robot model uses these.
LASER_XYZ_M = (0.10, 0.0, 0.30)
CAMERA_XYZ_M = (0.0, 0.0, 1.40)

# foxglove enum values (checked against the SDK's descriptors in the tests)
LINE_LOOP = 1           # foxglove.LinePrimitive.Type
POINTS_LINE_LOOP = 2    # foxglove.PointsAnnotationType
DELETE_MATCHING_ID = 0  # foxglove.SceneEntityDeletion.Type

TOPIC_LASER = "/laser/scan"
TOPIC_IMAGE = "/camera/image"
TOPIC_FACE_BOXES = "/camera/faces"
TOPIC_PERSONS = "/anchors/persons"
TOPIC_INTEREST = "/anchors/interest"
TOPIC_LEGS = "/percepts/legs"
TOPIC_FACES = "/percepts/faces"
TOPIC_TF = "/tf"
TOPIC_TRUTH = "/sim/truth"


def time_of(stamp_ns: int) -> dict[str, int]:
    return {"sec": int(stamp_ns) // 1_000_000_000, "nsec": int(stamp_ns) % 1_000_000_000}


def vec3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def quaternion(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> dict[str, float]:
    """Rotation Z(yaw) * Y(pitch) * X(roll) as a unit quaternion (x, y, z, w)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return {"x": sr * cp * cy - cr * sp * sy, "y": cr * sp * cy + sr * cp * sy,
            "z": cr * cp * sy - sr * sp * cy, "w": cr * cp * cy + sr * sp * sy}


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0, pitch: float = 0.0) -> dict:
    return {"position": vec3(x, y, z), "orientation": quaternion(yaw, pitch)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def covariance_ellipse(cov: m.Covariance2, sigmas: float = 2.0, n: int = 24) -> list[tuple[float, float]]:
    """Points (relative to the mean) of the `sigmas`-sigma ellipse of a 2x2 covariance."""
    values, vectors = np.linalg.eigh(cov.as_array())
    radii = sigmas * np.sqrt(np.clip(values, 0.0, None))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    circle = np.stack([np.cos(t) * radii[0], np.sin(t) * radii[1]])
    pts = vectors @ circle
    return [(float(a), float(b)) for a, b in pts.T]


def _finite_ranges(msg: m.LaserScan) -> list[float]:
    """No-return beams (NaN, inf, 0, out of range) become 0.0: JSON has no NaN, and Foxglove shows
    a range of 0 at the sensor itself."""
    r = np.asarray(msg.ranges_m, dtype=np.float64)
    ok = np.isfinite(r) & (r >= msg.range_min_m) & (r <= msg.range_max_m)
    return np.where(ok, r, 0.0).round(4).tolist()


def _entity(stamp_ns: int, frame_id: str, entity_id: str, **primitives: Any) -> dict[str, Any]:
    entity: dict[str, Any] = {"timestamp": time_of(stamp_ns), "frame_id": frame_id, "id": entity_id,
                              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    entity.update(primitives)
    return entity


def _text(x: float, y: float, z: float, text: str, size: float = 0.12,
          rgba: tuple[float, float, float, float] = (1, 1, 1, 1)) -> dict[str, Any]:
    return {"pose": pose(x, y, z), "billboard": True, "font_size": size, "scale_invariant": False,
            "color": color(*rgba), "text": text}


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
    """One message for a Foxglove channel: topic, schema name ('foxglove.LaserScan'), JSON payload."""

    topic: str
    schema: str
    payload: dict[str, Any]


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
        scan = {"timestamp": time_of(msg.stamp_ns), "frame_id": msg.frame_id or "laser", "pose": pose(),
                "start_angle": float(msg.angle_min_rad),
                "end_angle": float(msg.angle_min_rad + msg.angle_increment_rad * max(n - 1, 0)),
                "ranges": _finite_ranges(msg), "intensities": []}
        tf = self._transform(msg.stamp_ns, "base_link", msg.frame_id or "laser", *LASER_XYZ_M)
        return [FoxgloveMessage(TOPIC_LASER, "foxglove.LaserScan", scan), tf]

    def camera_image(self, msg: m.CameraImage) -> list[FoxgloveMessage]:
        return [FoxgloveMessage(TOPIC_IMAGE, "foxglove.CompressedImage", {
            "timestamp": time_of(msg.stamp_ns), "frame_id": "camera",
            "data": base64.b64encode(msg.jpeg).decode("ascii"), "format": "jpeg"})]

    def odometry(self, msg: m.Odometry) -> list[FoxgloveMessage]:
        return [self._transform(msg.stamp_ns, "odom", "base_link", msg.x_m, msg.y_m, 0.0, yaw=msg.yaw_rad)]

    def pan_tilt_state(self, msg: m.PanTiltState) -> list[FoxgloveMessage]:
        # tilt positive up is a negative pitch about y in REP 103
        return [self._transform(msg.stamp_ns, "base_link", "camera", *CAMERA_XYZ_M,
                                yaw=msg.pan_rad, pitch=-msg.tilt_rad)]

    @staticmethod
    def _transform(stamp_ns: int, parent: str, child: str, x: float, y: float, z: float,
                   yaw: float = 0.0, pitch: float = 0.0) -> FoxgloveMessage:
        return FoxgloveMessage(TOPIC_TF, "foxglove.FrameTransform", {
            "timestamp": time_of(stamp_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vec3(x, y, z), "rotation": quaternion(yaw, pitch)})

    # -- percepts

    def face_percepts(self, msg: m.FacePercepts) -> list[FoxgloveMessage]:
        t = time_of(msg.stamp_ns)
        green = color(0.1, 1.0, 0.2)
        boxes, labels, spheres, texts = [], [], [], []
        for f in msg.percepts:
            left, top, w, h = f.box_px
            boxes.append({"timestamp": t, "type": POINTS_LINE_LOOP,
                          "points": [{"x": float(left), "y": float(top)}, {"x": float(left + w), "y": float(top)},
                                     {"x": float(left + w), "y": float(top + h)},
                                     {"x": float(left), "y": float(top + h)}],
                          "outline_color": green, "outline_colors": [], "fill_color": color(0, 0, 0, 0),
                          "thickness": 2.0})
            name = _best_name(f.identity)
            labels.append({"timestamp": t, "position": {"x": float(left), "y": float(max(top - 2, 0))},
                           "text": name or f"face {f.residual:.2f}", "font_size": 12.0,
                           "text_color": green, "background_color": color(0, 0, 0, 0.5)})
            # the bearing is relative to the robot (pan included), so the marker lives in base_link
            x = f.distance_m * math.cos(f.bearing_rad)
            y = f.distance_m * math.sin(f.bearing_rad)
            spheres.append({"pose": pose(x, y, f.height_m), "size": vec3(0.15, 0.15, 0.15),
                            "color": color(0.2, 0.5, 1.0, 0.8)})
            if name:
                texts.append(_text(x, y, f.height_m + 0.15, name, rgba=(0.6, 0.8, 1.0, 1.0)))
        # "texts", as in the SDK's current schema (older JSON schemas of Foxglove called it "labels")
        annotations = {"timestamp": t, "circles": [], "points": boxes, "texts": labels}
        scene = {"deletions": [], "entities": [
            _entity(msg.stamp_ns, "base_link", "faces", spheres=spheres, texts=texts)]}
        return [FoxgloveMessage(TOPIC_FACE_BOXES, "foxglove.ImageAnnotations", annotations),
                FoxgloveMessage(TOPIC_FACES, "foxglove.SceneUpdate", scene)]

    def leg_percepts(self, msg: m.LegPercepts) -> list[FoxgloveMessage]:
        spheres = [{"pose": pose(p.x_m, p.y_m, 0.1), "size": vec3(0.12 if p.is_pair else 0.08,
                                                                  0.12 if p.is_pair else 0.08, 0.08),
                    "color": color(1.0, 0.5, 0.0, 0.9) if p.is_pair else color(1.0, 0.9, 0.0, 0.9)}
                   for p in msg.percepts]
        scene = {"deletions": [], "entities": [_entity(msg.stamp_ns, "base_link", "legs", spheres=spheres)]}
        return [FoxgloveMessage(TOPIC_LEGS, "foxglove.SceneUpdate", scene)]

    # -- anchors

    def person_anchors(self, msg: m.PersonAnchors) -> list[FoxgloveMessage]:
        entities, ids = [], set()
        for a in msg.anchors:
            eid = f"person/{a.anchor_id}"
            ids.add(eid)
            rgb = _grounded_colour(a)
            height = a.height_m if a.height_m is not None else 1.7
            ellipse = [vec3(a.x_m + dx, a.y_m + dy, 0.02) for dx, dy in covariance_ellipse(a.covariance)]
            state = "+".join(s for s, g in (("legs", a.legs_grounded), ("face", a.face_grounded)) if g) or "lost"
            label = f"P{a.anchor_id} {_best_name(a.name)} [{state}]".replace("  ", " ")
            entity = _entity(
                msg.stamp_ns, "odom", eid,
                cylinders=[{"pose": pose(a.x_m, a.y_m, height / 2), "size": vec3(0.3, 0.3, height),
                            "bottom_scale": 1.0, "top_scale": 1.0,
                            "color": color(*rgb, 0.6 if a.grounded else 0.25)}],
                lines=[{"type": LINE_LOOP, "pose": pose(), "thickness": 0.02, "scale_invariant": False,
                        "points": ellipse, "color": color(*rgb, 1.0), "colors": [], "indices": []}],
                texts=[_text(a.x_m, a.y_m, height + 0.2, label)])
            entity["metadata"] = [{"key": "legs_state", "value": a.legs_state},
                                  {"key": "face_state", "value": a.face_state},
                                  {"key": "grounded", "value": str(a.grounded).lower()}]
            entities.append(entity)
        gone = sorted(self._persons_drawn - ids)
        self._persons_drawn = ids
        deletions = [{"timestamp": time_of(msg.stamp_ns), "type": DELETE_MATCHING_ID, "id": g} for g in gone]
        return [FoxgloveMessage(TOPIC_PERSONS, "foxglove.SceneUpdate",
                                {"deletions": deletions, "entities": entities})]

    def anchor_of_interest(self, msg: m.AnchorOfInterest) -> list[FoxgloveMessage]:
        t = time_of(msg.stamp_ns)
        if msg.anchor_id is None:
            deletions = [{"timestamp": t, "type": DELETE_MATCHING_ID, "id": "interest"}] if self._interest_drawn else []
            self._interest_drawn = False
            return [FoxgloveMessage(TOPIC_INTEREST, "foxglove.SceneUpdate", {"deletions": deletions, "entities": []})]
        self._interest_drawn = True
        label = f"following P{msg.anchor_id}" + (f" ({msg.target_name})" if msg.target_name else "")
        if msg.reason:
            label += f": {msg.reason}"
        # an arrow pointing down (pitch +90 deg turns +x into -z) above the person
        entity = _entity(msg.stamp_ns, "odom", "interest",
                         arrows=[{"pose": pose(msg.x_m, msg.y_m, 2.4, pitch=math.pi / 2), "shaft_length": 0.3,
                                  "shaft_diameter": 0.05, "head_length": 0.15, "head_diameter": 0.12,
                                  "color": color(1.0, 0.2, 0.8)}],
                         texts=[_text(msg.x_m, msg.y_m, 2.55, label, rgba=(1.0, 0.4, 0.9, 1.0))])
        return [FoxgloveMessage(TOPIC_INTEREST, "foxglove.SceneUpdate", {"deletions": [], "entities": [entity]})]

    def ground_truth(self, msg: m.GroundTruth) -> list[FoxgloveMessage]:
        cylinders, texts = [], []
        for p in msg.people:
            cylinders.append({"pose": pose(p.x_m, p.y_m, p.height_m / 2), "size": vec3(0.4, 0.4, p.height_m),
                              "bottom_scale": 1.0, "top_scale": 1.0, "color": color(1, 1, 1, 0.15)})
            texts.append(_text(p.x_m, p.y_m, p.height_m + 0.45, f"truth {p.name or p.person_id}",
                               size=0.1, rgba=(0.8, 0.8, 0.8, 1)))
        entity = _entity(msg.stamp_ns, "odom", "truth", cylinders=cylinders, texts=texts)
        return [FoxgloveMessage(TOPIC_TRUTH, "foxglove.SceneUpdate", {"deletions": [], "entities": [entity]})]


CHANNELS: dict[str, str] = {  # every topic the converter writes -> its schema
    TOPIC_LASER: "foxglove.LaserScan", TOPIC_IMAGE: "foxglove.CompressedImage",
    TOPIC_FACE_BOXES: "foxglove.ImageAnnotations", TOPIC_PERSONS: "foxglove.SceneUpdate",
    TOPIC_INTEREST: "foxglove.SceneUpdate", TOPIC_LEGS: "foxglove.SceneUpdate",
    TOPIC_FACES: "foxglove.SceneUpdate", TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_TRUTH: "foxglove.SceneUpdate",
}
