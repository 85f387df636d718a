"""`anchorbot bench <topic>`: benchmarks, one module per topic (tools/bench/<topic>.py).

Each prints a table (and --json) with ratios against a baseline measured in the same run.
"""
from __future__ import annotations

import importlib
import sys

TOPICS = {
    "legs": "leg detection us/scan vs a plain-Python reference; codec messages/s",
    "faces": "face pipeline ms/frame vs OpenCV's Haar cascade",
    "vision-service": "vision service per-frame latency (decode, pipeline, message) by frame size",
    "dashboard": "web dashboard CPU and push rates under sensor-rate load",
    "tracker": "leg tracker and occupancy grid us/scan beside the leg detector",
    "supervisor": "supervisor step time vs scipy's linear_sum_assignment; fusion-list late inserts",
    "can": "CANopen drives: heartbeat loss to standstill, fault detection",
    "sim": "simulator: laser ray casting and camera rendering cost",
    "latency": "end-to-end latency laser/image -> person anchors across two machines",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: anchorbot bench <topic> [options]   (anchorbot bench <topic> --help)\n\ntopics:")
        for name, text in TOPICS.items():
            print(f"  {name:<14} {text}")
        return 0
    argv = [argv[0].replace("_", "-"), *argv[1:]]  # vision_service, as it was spelt, still works
    if argv[0] not in TOPICS:
        print(f"anchorbot bench: unknown topic {argv[0]!r} (one of {', '.join(TOPICS)})", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(f"anchorbot.tools.bench.{argv[0].replace('-', '_')}")
    except ModuleNotFoundError as exc:
        print(f"anchorbot bench {argv[0]}: not available in this build ({exc})", file=sys.stderr)
        return 2
    return int(module.main(argv[1:]) or 0)
