"""Stand-in for pc2's vision service in tests/test_two_machines.py: one face per leg-percepts message.

A runtime Service named "vision" (so it holds the vision liveliness token and answers clock pings):
for every LegPercepts from pc1 it publishes FacePercepts with a face at the nearest leg pair,
stamped with the same acquisition instant *on this process's clock*, which runs
$ANCHORBOT_TEST_CLOCK_OFFSET_NS ahead of the real one (pc2's clock skew; namespaces share the kernel
clock, so the skew is simulated here). Settings as any service (ANCHORBOT_CONFIG, ANCHORBOT_*).
"""
from __future__ import annotations

import math
import os
import sys

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.clock import SystemClock
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec, configure_logging
from anchorbot.common.settings import RobotSettings, load_settings
from anchorbot.common.transport import ZenohTransport
from tests.clock_doubles import OffsetClock


def main() -> int:
    settings = load_settings(RobotSettings)
    configure_logging(settings.log.level)
    offset = int(os.environ.get("ANCHORBOT_TEST_CLOCK_OFFSET_NS", "0"))
    clock = OffsetClock(SystemClock(), offset)

    def on_legs(service: Service, legs: m.LegPercepts) -> None:
        pairs = [p for p in legs.percepts if p.is_pair] or list(legs.percepts)
        if not pairs:
            return
        p = min(pairs, key=lambda q: q.range_m)
        face = m.FacePercept(bearing_rad=math.atan2(p.y_m, p.x_m), distance_m=math.hypot(p.x_m, p.y_m),
                             height_m=1.72, box_px=(80, 40, 24, 28),
                             identity=(m.IdentityScore(name="alice", probability=0.9),))
        service.publish(keys.FACE_PERCEPTS, m.FacePercepts(stamp_ns=legs.stamp_ns + offset,
                                                           image_seq=legs.scan_seq, percepts=(face,)))

    with ZenohTransport.from_settings(settings.zenoh) as transport:
        spec = ServiceSpec("vision", inputs={keys.LEG_PERCEPTS: on_legs}, outputs=[keys.FACE_PERCEPTS])
        service = Service(spec, transport, settings.robot.name, clock=clock,
                          options=RuntimeOptions.from_settings(settings))
        return service.run()


if __name__ == "__main__":
    sys.exit(main())
