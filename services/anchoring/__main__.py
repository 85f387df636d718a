"""`anchorbot anchoring` / `python -m anchorbot.services.anchoring`: person anchors and the supervisor."""
from __future__ import annotations

import sys

from anchorbot.common.service_main import run_service, service_parser
from anchorbot.common.settings import service_settings
from anchorbot.services.anchoring.service import NAME, AnchoringSection, build

AnchoringSettings = service_settings(NAME, AnchoringSection)


def parser():
    return service_parser(
        "anchorbot anchoring",
        "The anchoring service (pc1 by default): anchors leg and face percepts to the symbols legs "
        "and face, fuses them into person anchors through the out-of-order fusion list, and runs the "
        "supervisor (A* percept selection, anchor of interest, camera scheduling; paper 3-6). "
        "Publishes anchorbot/<robot>/anchor/persons, anchor/interest and cmd/ptz.")


def main(argv: list[str] | None = None) -> int:
    return run_service(parser(), AnchoringSettings, lambda s, t, a: build(s, t), argv)


if __name__ == "__main__":
    sys.exit(main())
