"""Observer for tests/test_two_machines.py: prints one JSON line per event on stdout.

{"t": monotonic s, "alive": service, "up": bool} for liveliness changes; {"t", "persons": n,
"legs": bool, "face": bool, "both": bool (one person with both), "face_minus_legs_ms": float|null}
per PersonAnchors; {"t", "health":
service, "detail": str} per Health; {"t", "data": "legs"|"faces"[, "n": faces]} per leg or face percepts message
(pc1's and pc2's data, to show that a client of either router gets both). CLOCK_MONOTONIC is shared by all network namespaces, so the
test compares these times with its own.
"""
from __future__ import annotations

import json
import sys
import time

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import decode
from anchorbot.common.settings import RobotSettings, load_settings
from anchorbot.common.transport import ZenohTransport


def emit(**fields) -> None:
    print(json.dumps({"t": time.monotonic(), **fields}), flush=True)


def main() -> int:
    s = load_settings(RobotSettings)
    robot = s.robot.name
    with ZenohTransport.from_settings(s.zenoh) as t:
        t.subscribe_liveliness(keys.liveliness_all(robot),
                               lambda k, up: emit(alive=k.rsplit("/", 1)[1], up=up))

        def on_persons(key: str, payload: bytes) -> None:
            msg = decode(payload, m.PersonAnchors, key=key)
            both = [a for a in msg.anchors if a.legs_last_stamp_ns and a.face_last_stamp_ns]
            gap = (both[0].face_last_stamp_ns - both[0].legs_last_stamp_ns) / 1e6 if both else None
            emit(persons=len(msg.anchors), legs=any(a.legs_grounded for a in msg.anchors),
                 face=any(a.face_grounded for a in msg.anchors), face_minus_legs_ms=gap,
                 both=any(a.legs_grounded and a.face_grounded for a in msg.anchors))

        def on_health(key: str, payload: bytes) -> None:
            h = decode(payload, m.Health, key=key)
            emit(health=h.service, detail=h.detail)

        t.subscribe(keys.PERSON_ANCHORS.key(robot), on_persons)
        t.subscribe(keys.LEG_PERCEPTS.key(robot), lambda k, p: emit(data="legs"))
        t.subscribe(keys.FACE_PERCEPTS.key(robot),
                    lambda k, p: emit(data="faces", n=len(decode(p, m.FacePercepts, key=k).percepts)))
        t.subscribe(f"{keys.robot_prefix(robot)}/health/status/*", on_health)
        emit(monitor="ready")
        try:
            while True:
                time.sleep(0.2)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    sys.exit(main())
