"""`anchorbot base` / `python -m anchorbot.services.base`: run the base service of pc1."""
from __future__ import annotations

import argparse
import sys

from anchorbot.common.service_main import StartupError, run_service, service_parser
from anchorbot.services.base.leg_detection import PRESET_NAMES
from anchorbot.services.base.leg_model_file import LegModelError
from anchorbot.services.base.scan_file import ScanFileError
from anchorbot.services.base.service import BaseSettings, build_service, make_replay


def parser() -> argparse.ArgumentParser:
    p = service_parser(
        "anchorbot base",
        "The base service of pc1, beside the motors and sensors. "
        "(1) Legs: reads laser scans on anchorbot/<robot>/sensor/laser/scan (or replays a recorded "
        "file, --scans) and publishes the leg percepts of each scan (paper 6.1) on percept/legs. "
        "(2) Wheels: CANopen master of the two CiA 402 wheel drives over python-can ([base.can]: "
        "udp_multicast for the simulator, socketcan can0 on the robot); odometry from the encoders "
        "on sensor/odom, stamped with the SYNC the drives sampled at. "
        "(3) Pan-tilt: VISCA client of the camera ([base.ptz]: VISCA over IP, or serial); follows "
        "cmd/ptz and publishes sensor/ptz/state at [base.ptz].poll_hz, stamped at the midpoint of "
        "inquiry and reply. "
        "(4) Following: drives toward the anchor of interest (anchor/interest) to keep "
        "[base.follow].follow_distance_m, steering around laser obstacles (slow down, stop, choose "
        "among arcs), within speed and acceleration limits; the commands go to the drives and onto "
        "cmd/velocity. Watchdog: no anchor of interest for [base].interest_timeout_s (0.5 s), no scan "
        "for scan_timeout_s, or a lost drive heartbeat, and the robot stops (quick stop on a drive "
        "fault). Health (health/status/base) reports drives, camera and follow state; 'degraded' "
        "while the drives or the camera do not answer (both are retried).")
    p.add_argument("--scans", metavar="PATH",
                   help="replay this scan folder (scans.csv + meta.json) or CARMEN .log, publishing "
                        "each scan on the laser key as a driver would, instead of waiting for a laser")
    p.add_argument("--rate", type=float, metavar="X",
                   help="replay speed factor (1 = recorded rate, 2 = twice as fast); default [base].replay_rate")
    p.add_argument("--loop", action="store_true", default=None, help="replay the scans again and again")
    p.add_argument("--exit-when-done", action="store_true",
                   help="stop the service after the last replayed scan")
    p.add_argument("--leg-preset", choices=PRESET_NAMES, help="leg detector preset; default [base].leg_preset")
    p.add_argument("--no-drives", action="store_true",
                   help="run without wheel drives ([base.can].enabled = false): no odometry, no motion")
    p.add_argument("--no-ptz", action="store_true",
                   help="run without the pan-tilt camera ([base.ptz].enabled = false)")
    return p


def _with_overrides(settings, args: argparse.Namespace):
    b = settings.base
    update = {}
    if args.leg_preset:
        update["leg_preset"] = args.leg_preset
    if args.no_drives:
        update["can"] = b.can.model_copy(update={"enabled": False})
    if args.no_ptz:
        update["ptz"] = b.ptz.model_copy(update={"enabled": False})
    return settings.model_copy(update={"base": b.model_copy(update=update)}) if update else settings


def build(settings, transport, args: argparse.Namespace):
    if args.rate is not None and not 0 < args.rate <= 1000:
        raise StartupError(f"--rate must be in (0, 1000], got {args.rate}")
    settings = _with_overrides(settings, args)
    try:
        replay = make_replay(settings, args.scans, args.rate, args.loop, args.exit_when_done)
    except ScanFileError as exc:
        raise StartupError(f"cannot replay scans: {exc}") from None
    try:
        return build_service(settings, transport, replay=replay)
    except LegModelError as exc:
        raise StartupError(f"leg detector: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    return run_service(parser(), BaseSettings, build, argv)


if __name__ == "__main__":
    sys.exit(main())
