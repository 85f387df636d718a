"""What a service did with an operator's command: accepted, or refused with the reason (issue 14).

Published on anchorbot/<robot>/health/command/<service> (each service may put only its own health
keys, deploy/access_matrix.py), so `anchorbot follow|enrol` can print why a command was refused.
A plain msgpack map, like the clock pings of common/clock_offset.py: a reply, not a data stream.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import msgpack

from common import keys


def outcome_key(robot: str, service: str) -> str:
    return f"{keys.robot_prefix(robot)}/health/command/{service}"


def outcome_key_all(robot: str) -> str:
    return f"{keys.robot_prefix(robot)}/health/command/*"


@dataclass(frozen=True)
class CommandOutcome:
    """The answer to the command on `command_key` stamped `stamp_ns` by `operator`."""

    service: str
    command_key: str
    stamp_ns: int
    operator: str
    accepted: bool
    reason: str = ""

    def encode(self) -> bytes:
        return msgpack.packb(asdict(self), use_bin_type=True)

    @classmethod
    def decode(cls, payload: bytes) -> "CommandOutcome | None":
        """The outcome, or None for anything that is not one (never raises)."""
        try:
            d = msgpack.unpackb(payload, raw=False)
            return cls(service=str(d["service"])[:64], command_key=str(d["command_key"])[:256],
                       stamp_ns=int(d["stamp_ns"]), operator=str(d["operator"])[:64],
                       accepted=bool(d["accepted"]), reason=str(d.get("reason", ""))[:512])
        except Exception:
            return None


def report(service: Any, command_key: str, stamp_ns: int, operator: str, refusal: str | None) -> None:
    """On a runtime Service: a refusal is counted and logged (Health.rejected, rate-limited log);
    either way the outcome is published for the operator."""
    if refusal is not None:
        service.reject(command_key, f"refused: {refusal}")
    outcome = CommandOutcome(service.name, command_key, stamp_ns, operator, refusal is None, refusal or "")
    service.transport.publish(outcome_key(service.robot, service.name), outcome.encode())
