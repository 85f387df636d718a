"""This machine's Zenoh router: the one process the machine's services, dashboards and the other
machine's router connect to.

    anchorbot router --config /etc/anchorbot/zenoh-router.json5

Why a router per machine: with every service a peer connecting to every other one, zenoh 1.10
sometimes kept two half-formed links per pair (both sides connecting at once) and lost liveliness
updates across the robot; a client behind one peer did not always get the other peers' data. With
one router per machine, each service has exactly one link (to its local router, over loopback),
and the robot has exactly one link between its computers (pc2's router connects to pc1's). Access
control and user/password authentication are applied here, at the routers, to every client.

The json5 file is a normal zenoh configuration (deploy/install.sh composes it from
config/zenoh-router-pcN.json5 + the access control of deploy/access_matrix.py + the router's user and
TLS certificate: the two routers know each other by certificate, never by Zenoh id); the mode
is forced to "router". The process speaks systemd's notify protocol (READY=1 once the session is
open, WATCHDOG=1 at half $WATCHDOG_USEC, STOPPING=1), logs every link and transport that comes or
goes and every anchorbot liveliness token, and stops cleanly on SIGTERM or SIGINT.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from anchorbot.common.systemd_notifier import SystemdNotifier

log = logging.getLogger("anchorbot.router")


def router_config(config_file: str | Path | None, listen: list[str] | None = None,
                  connect: list[str] | None = None) -> object:
    """The zenoh.Config of the router: the file, mode forced to router, endpoints overridden if given."""
    import zenoh

    config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    config.insert_json5("mode", '"router"')
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    return config


def _describe_link(link) -> str:
    user = f" user={link.auth_identifier}" if link.auth_identifier else ""
    return f"{link.src} <-> {link.dst} (zid {link.zid}{user})"


class Router:
    """A zenoh session in router mode with event logging; `run()` blocks until `stop()` or a signal."""

    def __init__(self, config, notifier: SystemdNotifier | None = None, watch: str = "anchorbot/**"):
        import zenoh

        self._zenoh = zenoh
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self._stop = threading.Event()
        self.session = zenoh.open(config)
        info = self.session.info
        self.zid = str(info.zid())
        put = zenoh.SampleKind.PUT

        def on_transport(ev) -> None:
            t = ev.transport
            log.info("transport %s: %s %s", "up" if ev.kind == put else "down", t.whatami, t.zid)

        def on_link(ev) -> None:
            log.info("link %s: %s", "up" if ev.kind == put else "down", _describe_link(ev.link))

        def on_token(sample) -> None:
            log.info("liveliness %s: %s", "up" if sample.kind == put else "down", sample.key_expr)

        self._listeners = [info.declare_transport_events_listener(on_transport, history=True),
                           info.declare_link_events_listener(on_link, history=True)]
        self._tokens = self.session.liveliness().declare_subscriber(watch, on_token, history=True) if watch else None

    def stop(self) -> None:
        self._stop.set()

    def run(self, install_signals: bool = True) -> int:
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: self._stop.set())
        log.info("router %s running", self.zid)
        self.notifier.ready(f"router {self.zid} running")
        period = self.notifier.watchdog_interval_s
        while not self._stop.wait(period if period else 0.5):
            if period:
                self.notifier.watchdog()
        self.notifier.stopping("router stopping")
        self.close()
        log.info("router %s stopped", self.zid)
        return 0

    def close(self) -> None:
        for handle in [self._tokens, *self._listeners]:
            if handle is None:
                continue
            try:
                handle.undeclare()
            except Exception as exc:  # the session may be closing already
                log.debug("undeclare failed: %s", exc)
        self._tokens, self._listeners = None, []
        try:
            self.session.close()
        except Exception as exc:
            log.debug("session close failed: %s", exc)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="anchorbot router",
        description="Run this machine's Zenoh router (mode forced to router) from a zenoh json5 file. "
                    "The machine's services connect to it over loopback; pc2's router connects to pc1's; "
                    "dashboards, recorders and operators connect to either as clients. Access control "
                    "and user/password authentication in the file are enforced here.",
        epilog="Deployed as anchorbot-router.service (Type=notify) by deploy/install.sh, with "
               "--config /etc/anchorbot/zenoh-router.json5.")
    p.add_argument("--config", type=Path, help="zenoh json5 (default: config/zenoh-router-pc1.json5 of the project)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="override listen endpoints (repeatable)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="override connect endpoints (repeatable)")
    p.add_argument("--watch", default="anchorbot/**", help="liveliness key expression to log ('' = none)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    config_file = args.config or Path(__file__).resolve().parents[2] / "config" / "zenoh-router-pc1.json5"
    try:
        router = Router(router_config(config_file, args.listen, args.connect), watch=args.watch)
    except Exception as exc:  # zenoh.ZError, OSError: one line, not a traceback
        print(f"anchorbot router: cannot start from {config_file}: {exc}", file=sys.stderr)
        return 1
    return router.run()


if __name__ == "__main__":
    sys.exit(main())
