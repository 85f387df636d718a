"""The composition root every service shares: arguments, settings, transport, build, run, close.

A service's __main__ names its settings class, a build(settings, transport, args) -> Service and
any extra arguments; this module does the rest the same way for all of them.

With `[runtime].clock = "sim"` the service stamps with the simulator's clock: build gives every
part the clock of `anchorbot.common.runtime.make_clock(RuntimeOptions.from_settings(settings))` (a BusClock)
at build time. A service built on another clock does not start (exit 2): replacing the clock
after build missed the parts that took it at build time (vision's camera reader stamped frames with
the wall clock).
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from anchorbot.common import system_graph
from anchorbot.common.clock import BusClock
from anchorbot.common.runtime import Service, configure_logging
from anchorbot.common.settings import CONFIG_ENV, DEFAULT_CONFIG, SettingsError, load_settings
from anchorbot.common.transport import TransportError, ZenohTransport


class StartupError(RuntimeError):
    """A problem found before the service runs (bad file, bad argument): printed, exit code 2."""


def service_parser(prog: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog, description=description,
        epilog=f"Settings: --config, else ${CONFIG_ENV}, else {DEFAULT_CONFIG}; every key can be "
               "overridden with ANCHORBOT_<SECTION>__<KEY>, e.g. ANCHORBOT_ROBOT__NAME=sim2. "
               "Stops cleanly on SIGINT/SIGTERM; speaks systemd notify when NOTIFY_SOCKET is set.")
    p.add_argument("--config", metavar="PATH", help="settings TOML file")
    p.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="default [log].level")
    return p


def run_service(parser: argparse.ArgumentParser, settings_cls: type,
                build: Callable[[object, ZenohTransport, argparse.Namespace], Service],
                argv: list[str] | None = None) -> int:
    """Parse, load and validate settings, open Zenoh, build the service, check its spec against the
    system graph, run it, always close."""
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        settings: Any = load_settings(settings_cls, args.config)
    except SettingsError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2
    configure_logging(args.log_level or settings.log.level)
    try:
        transport = ZenohTransport.from_settings(settings.zenoh)
    except TransportError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 1
    with transport:
        try:
            service = build(settings, transport, args)
            # publishing or subscribing outside the system graph (common/system.toml) is an error
            system_graph.load().check_spec(service.spec.name, service.spec.inputs, service.spec.outputs)
        except (StartupError, system_graph.SystemGraphError) as exc:
            print(f"{parser.prog}: {exc}", file=sys.stderr)
            return 2
        if getattr(settings.runtime, "clock", "system") == "sim" and not isinstance(service.clock, BusClock):
            print(f"{parser.prog}: [runtime].clock = \"sim\" but service '{service.spec.name}' was built on "
                  f"{type(service.clock).__name__}; its build must take the clock of anchorbot.common.runtime.make_clock "
                  f"(a bug of the service, not of the settings)", file=sys.stderr)
            return 2
        return service.run()
