"""`anchorbot sim` / `python -m anchorbot.services.sim`: the simulated office, people, robot and its hardware."""
from __future__ import annotations

import argparse
import sys

from anchorbot.common.service_main import run_service, service_parser
from anchorbot.services.sim.service import SimSettings, build


def setup_name(text: str) -> str:
    """--setup 1 (as everywhere else in the CLI) or the settings' own spelling setup1 -> "setup1"."""
    name = text if text.startswith("setup") else f"setup{text}"
    if name not in ("setup1", "setup2", "setup3"):
        raise argparse.ArgumentTypeError(f"invalid setup {text!r} (choose 1, 2 or 3)")
    return name


def parser():
    p = service_parser(
        "anchorbot sim",
        "The simulated world (paper 7): the office, P1..P5, the robot. Serves the robot's hardware on "
        "the real wires: two CiA 402 wheel drives on the CAN bus ([sim].can_*; the robot moves from the "
        "drives' wheel velocities), the pan-tilt camera over VISCA over IP ([sim].visca_host/port), and "
        "publishes anchorbot/<robot>/sensor/laser/scan (4.6 Hz), sensor/camera/image (JPEG), sim/truth "
        "and sim/clock. realtime: paced by the wall clock, stamps are wall time. lockstep: fixed steps "
        "as fast as the services keep up (run them with [runtime].clock = \"sim\"), the same result "
        "every run; see services/sim/service.py for what it waits for.")
    p.add_argument("--setup", type=setup_name, metavar="1|2|3",
                   help="the paper's setup: 1 = P1 and P2, 2 = P1..P5; 3 = P1 leaves and comes back among "
                        "P2..P4 who cross (default [sim].setup)")
    p.add_argument("--seed", type=int, help="default [sim].seed")
    p.add_argument("--mode", choices=("realtime", "lockstep"), help="default [sim].mode")
    p.add_argument("--duration", dest="duration_s", type=float, metavar="S",
                   help="stop after S simulated seconds (default [sim].duration_s, 0 = never)")
    p.add_argument("--stop-when-done", action="store_true", default=None,
                   help="stop once P1 has left through the door")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_service(parser(), SimSettings, build, argv)


if __name__ == "__main__":
    sys.exit(main())
