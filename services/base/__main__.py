"""`anchorbot base` / `python -m services.base`: run the base service (leg percepts from laser scans)."""
from __future__ import annotations

import argparse
import logging
import sys

from common.runtime import configure_logging
from common.settings import CONFIG_ENV, DEFAULT_CONFIG, SettingsError, load_settings
from common.transport import TransportError, ZenohTransport
from services.base.scan_file import ScanFileError
from services.base.service import BaseSettings, build_service, make_replay

log = logging.getLogger("services.base")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot base",
        description="The base service of pc1: reads laser scans (from the bus, or replayed from a "
                    "recorded file) and publishes the leg percepts of each scan (paper 6.1) on "
                    "anchorbot/<robot>/percept/legs, with health on anchorbot/<robot>/health/status/base. "
                    "Stops cleanly on SIGINT/SIGTERM; speaks systemd notify when NOTIFY_SOCKET is set.",
        epilog=f"Settings: --config, else ${CONFIG_ENV}, else {DEFAULT_CONFIG}; every key can be "
               "overridden with ANCHORBOT_<SECTION>__<KEY>, e.g. ANCHORBOT_ROBOT__NAME=sim2.")
    p.add_argument("--config", metavar="PATH", help="settings TOML file")
    p.add_argument("--scans", metavar="PATH",
                   help="replay this scan folder (scans.csv + meta.json) or CARMEN .log, publishing "
                        "each scan on the laser key as a driver would, instead of waiting for a laser")
    p.add_argument("--rate", type=float, metavar="X",
                   help="replay speed factor (1 = recorded rate, 2 = twice as fast); default [base].replay_rate")
    p.add_argument("--loop", action="store_true", default=None, help="replay the scans again and again")
    p.add_argument("--exit-when-done", action="store_true",
                   help="stop the service after the last replayed scan")
    p.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="default [log].level")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.rate is not None and not 0 < args.rate <= 1000:
        print(f"anchorbot base: --rate must be in (0, 1000], got {args.rate}", file=sys.stderr)
        return 2
    try:
        settings = load_settings(BaseSettings, args.config)
    except SettingsError as exc:
        print(f"anchorbot base: {exc}", file=sys.stderr)
        return 2
    configure_logging(args.log_level or settings.log.level)
    try:
        replay = make_replay(settings, args.scans, args.rate, args.loop, args.exit_when_done)
    except ScanFileError as exc:
        print(f"anchorbot base: cannot replay scans: {exc}", file=sys.stderr)
        return 2
    try:
        transport = ZenohTransport.from_settings(settings.zenoh)
    except TransportError as exc:
        print(f"anchorbot base: {exc}", file=sys.stderr)
        return 1
    with transport:
        service = build_service(settings, transport, replay=replay)
        return service.run()


if __name__ == "__main__":
    sys.exit(main())
