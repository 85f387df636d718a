"""The one codec: messages to msgpack bytes and back, validating on the way in.

Payload: a msgpack map {"v": schema version, "t": message kind, "d": fields}; float arrays travel
as little-endian float32 bytes. Anything that does not decode or validate raises CodecError,
which names the key and the reason. A payload longer than its kind's maximum (MAX_PAYLOAD_BYTES,
from the bounds in anchorbot.common.messages) is refused before msgpack sees it: no allocation or loop grows
with what a sender puts on the bus.
"""
from __future__ import annotations

from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from anchorbot.common import messages as m
from anchorbot.common.messages import SCHEMA_VERSION, Message

M = TypeVar("M", bound=Message)


KIB = 1024
#: The longest payload of each message kind: its largest valid message (every array and string at
#: its bound in anchorbot.common.messages) with room to spare; tests/test_bounds.py encodes those messages.
MAX_PAYLOAD_BYTES: dict[str, int] = {
    m.LaserScan.kind: 64 * KIB,           # MAX_BEAMS float32 ranges = 16 KiB
    m.Odometry.kind: 4 * KIB,
    m.PanTiltState.kind: 4 * KIB,
    m.CameraImage.kind: m.MAX_JPEG_BYTES + 4 * KIB,  # the JPEG bytes dominate
    m.VelocityCommand.kind: 4 * KIB,
    m.PanTiltCommand.kind: 4 * KIB,
    m.InterestCommand.kind: 4 * KIB,
    m.EnrolCommand.kind: 4 * KIB,
    m.LegPercepts.kind: 256 * KIB,        # MAX_LEG_PERCEPTS percepts of ~250 bytes
    m.FacePercepts.kind: 2048 * KIB,      # MAX_FACES faces with MAX_NAMES names of MAX_NAME chars
    m.PersonAnchors.kind: 2048 * KIB,     # MAX_ANCHORS anchors with MAX_NAMES names
    m.AnchorOfInterest.kind: 4 * KIB,
    m.Health.kind: 512 * KIB,             # 4 maps of MAX_HEALTH_KEYS keys of MAX_TEXT chars
    m.GroundTruth.kind: 128 * KIB,        # MAX_PEOPLE people
    m.ClockTick.kind: 1 * KIB,
    m.StepDone.kind: 256 * KIB,           # 2 maps of MAX_HEALTH_KEYS keys of MAX_TEXT chars
}
DEFAULT_MAX_PAYLOAD_BYTES = 1024 * KIB  # a kind not listed above


def max_payload_bytes(cls: type[Message]) -> int:
    """The longest payload a `cls` message may have on the wire."""
    return MAX_PAYLOAD_BYTES.get(cls.kind, DEFAULT_MAX_PAYLOAD_BYTES)


class CodecError(ValueError):
    """A payload on `key` that could not be decoded or validated, and why."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


_PLAIN = frozenset({int, float, str, bool, bytes, type(None)})   # msgpack packs these as they are
_FIELDS: dict[type, tuple[str, ...]] = {}   # model class -> its field names, in declaration order


def _to_wire(value: Any) -> Any:
    """Models as maps of their fields (declaration order), float arrays as little-endian float32
    bytes, sequences as lists. Dispatch on the exact type first: the laser path encodes a few
    dozen values per message, and an isinstance chain per value was most of encode's time."""
    t = type(value)
    if t in _PLAIN:
        return value
    names = _FIELDS.get(t)
    if names is not None:
        d = value.__dict__
        return {n: d[n] if type(d[n]) in _PLAIN else _to_wire(d[n]) for n in names}
    if t is list or t is tuple:
        return [v if type(v) in _PLAIN else _to_wire(v) for v in value]
    if isinstance(value, BaseModel):
        if not value.__pydantic_extra__ and set(type(value).model_fields) <= value.__dict__.keys():
            _FIELDS[t] = tuple(type(value).model_fields)
            return _to_wire(value)
        return {name: _to_wire(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, np.ndarray):
        return value.astype("<f4", copy=False).tobytes()
    if isinstance(value, (tuple, list)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    return value


def encode(msg: Message) -> bytes:
    """Serialise a message (already valid: models validate on construction)."""
    return msgpack.packb({"v": SCHEMA_VERSION, "t": msg.kind, "d": _to_wire(msg)}, use_bin_type=True)


def decode(payload: bytes | bytearray | memoryview, cls: type[M], key: str = "?") -> M:
    """Parse and validate a payload expected to hold a `cls`; raise CodecError otherwise."""
    limit = max_payload_bytes(cls)
    if len(payload) > limit:
        raise CodecError(key, f"payload of {len(payload)} bytes, a {cls.kind} has at most {limit}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise CodecError(key, f"not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise CodecError(key, f"payload is a {type(obj).__name__}, not a map")
    version = obj.get("v")
    if version != SCHEMA_VERSION:
        raise CodecError(key, f"schema version {version!r}, expected {SCHEMA_VERSION}")
    if obj.get("t") != cls.kind:
        raise CodecError(key, f"message kind {obj.get('t')!r}, expected {cls.kind!r}")
    data = obj.get("d")
    if not isinstance(data, dict):
        raise CodecError(key, "no field map 'd'")
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise CodecError(key, f"invalid {cls.kind}: {where}: {first.get('msg')} "
                              f"({exc.error_count()} error(s))") from None
    except Exception as exc:  # a validator that raised something else: still a bad payload
        raise CodecError(key, f"invalid {cls.kind}: {type(exc).__name__}: {exc}") from None
