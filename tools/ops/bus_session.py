"""How a tool (recorder, replayer, live bridge) joins the Zenoh network: the deployment's settings,
or a remote machine given with --connect (client mode by default, as a remote dashboard does)."""
from __future__ import annotations

import argparse
from pathlib import Path

from anchorbot.common.settings import RobotSettings, config_path, load_settings
from anchorbot.common.transport import ZenohTransport


def add_arguments(p: argparse.ArgumentParser, default_mode: str | None = None) -> None:
    g = p.add_argument_group("network (Zenoh)")
    g.add_argument("--config", metavar="PATH", help="settings TOML (default: $ANCHORBOT_CONFIG, else config/sim.toml)")
    g.add_argument("--robot", metavar="NAME", help="robot name in the keys (default: [robot].name)")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="connect to this Zenoh endpoint instead of the settings' endpoints, e.g. "
                        "tcp/10.0.0.1:7447 (repeatable); implies --mode client unless given")
    g.add_argument("--mode", choices=["peer", "client"],
                   help=f"Zenoh mode (default: {default_mode or 'the settings'} "
                        f"{'' if default_mode else ''}, client with --connect)")


def load(args: argparse.Namespace) -> tuple[RobotSettings, Path, str]:
    """Settings, the file they came from, and its text (for the recording's metadata)."""
    settings = load_settings(RobotSettings, args.config)
    path = config_path(args.config)
    try:
        text = path.read_text()
    except OSError:
        text = ""
    return settings, path, text


def robot_name(args: argparse.Namespace, settings: RobotSettings) -> str:
    return args.robot or settings.robot.name


def open_transport(args: argparse.Namespace, settings: RobotSettings, default_mode: str | None = None) -> ZenohTransport:
    """--connect: a session to those endpoints (client unless --mode peer); else the settings' session
    (with --mode or default_mode overriding its mode)."""
    z = settings.zenoh
    if args.connect:
        return ZenohTransport(mode=args.mode or "client", connect=tuple(args.connect),
                              multicast_scouting=False)
    mode = args.mode or default_mode or z.mode
    listen = tuple(z.listen) if mode == "peer" else ()
    return ZenohTransport(mode=mode, listen=listen, connect=tuple(z.connect),
                          multicast_scouting=z.multicast_scouting, config_file=z.config_file or None,
                          listen_exit_on_failure=z.listen_exit_on_failure)
