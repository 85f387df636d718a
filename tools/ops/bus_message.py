"""Which anchorbot message a key under anchorbot/<robot>/ carries, and its decoding, for tools that
see every key (recorder, replayer, live bridge): Topics from anchorbot.common.keys plus the health keys."""
from __future__ import annotations

import json
from typing import Any

from pydantic.json_schema import GenerateJsonSchema

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode


def message_type(robot: str, key: str) -> type[m.Message] | None:
    """The message class on `key`, or None for a key anchorbot does not define."""
    topic = keys.topic_for_key(robot, key)
    if topic is not None:
        return topic.message
    if key.startswith(keys.robot_prefix(robot) + "/health/status/"):
        return m.Health
    return None


def robot_of(key: str) -> str | None:
    """'sim' for 'anchorbot/sim/...'."""
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == keys.PREFIX else None


def decode_sample(robot: str, key: str, payload: bytes) -> tuple[type[m.Message] | None, m.Message | None, str]:
    """(class or None, message or None, error text or '')."""
    cls = message_type(robot, key)
    if cls is None:
        return None, None, "unknown key"
    try:
        return cls, decode(payload, cls, key=key), ""
    except CodecError as exc:
        return cls, None, exc.reason


def stamp_of(msg: m.Message | None) -> int | None:
    stamp = getattr(msg, "stamp_ns", None)
    return int(stamp) if isinstance(stamp, int) else None


class _ArraysAsBytes(GenerateJsonSchema):
    """float32 arrays travel as little-endian bytes (anchorbot.common.codec)."""

    def is_instance_schema(self, schema: Any) -> dict[str, Any]:
        return {"type": "string", "contentEncoding": "binary",
                "description": "little-endian float32 array as raw bytes"}


def wire_schema(cls: type[m.Message]) -> dict[str, Any]:
    """JSON schema of the msgpack map {v, t, d} that anchorbot.common.codec writes for `cls`."""
    return {
        "title": f"anchorbot.{cls.kind}", "type": "object",
        "description": f"msgpack map written by anchorbot.common.codec: v = schema version, t = kind, d = fields "
                       f"of {cls.__name__}",
        "properties": {"v": {"const": m.SCHEMA_VERSION}, "t": {"const": cls.kind},
                       "d": cls.model_json_schema(schema_generator=_ArraysAsBytes)},
        "required": ["v", "t", "d"],
    }


def wire_schema_bytes(cls: type[m.Message]) -> bytes:
    return json.dumps(wire_schema(cls), sort_keys=True).encode()


def schema_name(cls: type[m.Message]) -> str:
    """'anchorbot.laser_scan.v1': the message kind and the codec's schema version."""
    return f"anchorbot.{cls.kind}.v{m.SCHEMA_VERSION}"
