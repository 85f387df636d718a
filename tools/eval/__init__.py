"""`anchorbot eval <topic>`: evaluations on real data, one module per topic (tools/eval/<topic>.py)."""
from __future__ import annotations

import importlib
import sys

TOPICS = {
    "legs": ("anchorbot.tools.eval.legs", "leg detection recall / false positives on labelled laser scans"),
    "faces": ("anchorbot.tools.eval.faces", "face identification and detection on face image sets"),
    "track": ("anchorbot.tools.eval.track", "tracking metrics on labelled laser sequences"),
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: anchorbot eval <topic> [options]   (anchorbot eval <topic> --help)\n\ntopics:")
        for name, (_, text) in TOPICS.items():
            print(f"  {name:<8} {text}")
        return 0
    if argv[0] not in TOPICS:
        print(f"anchorbot eval: unknown topic {argv[0]!r} (one of {', '.join(TOPICS)})", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(TOPICS[argv[0]][0])
    except ModuleNotFoundError as exc:
        print(f"anchorbot eval {argv[0]}: not available in this build ({exc})", file=sys.stderr)
        return 2
    return int(module.main(argv[1:]) or 0)
