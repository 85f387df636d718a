"""`anchorbot dashboard`: a read-only web dashboard of one robot, fed from a Zenoh subscription.

One port serves the page (GET /), the current snapshot (GET /state.json) and the push (WebSocket
/ws: JSON snapshots as text frames, the latest camera JPEG as binary frames). Zenoh callbacks only
decode and store the newest message of each kind (tools/ops/dashboard_state.py); the asyncio loop
builds a snapshot at --rate-hz and each browser gets the newest one when its previous send has
drained, so a slow browser skips frames instead of backing up Zenoh. The dashboard never publishes.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
import threading
import time
from http import HTTPStatus
from pathlib import Path
from typing import Any, Callable

from anchorbot.common import keys
from anchorbot.common.codec import CodecError, decode
from anchorbot.common.settings import DEFAULT_CONFIG, RobotSettings, SettingsError, load_settings
from anchorbot.common.transport import Transport, TransportError, ZenohTransport
from anchorbot.services.base.laser_mount import LaserMount
from anchorbot.tools.ops.dashboard_state import DashboardView, build_snapshot, message_type, suffix_of
from anchorbot.tools.tool_shell import ToolError, run_tool

log = logging.getLogger("anchorbot.dashboard")

STATIC_DIR = Path(__file__).resolve().parent / "dashboard_static"
PAGE = STATIC_DIR / "index.html"


class BusFeed:
    """Zenoh side: decodes samples into a DashboardView under a lock (callbacks never block long)."""

    def __init__(self, robot: str, clock_ns: Callable[[], int] = time.time_ns):
        self.view = DashboardView(robot)
        self.lock = threading.Lock()
        self.clock_ns = clock_ns
        self.image_version = 0

    def on_sample(self, key: str, payload: bytes) -> None:
        suffix = suffix_of(self.view.robot, key)
        if suffix is None:
            return
        cls = message_type(suffix)
        if cls is None:
            return
        now = self.clock_ns()
        try:
            msg = decode(payload, cls, key)
        except CodecError:
            with self.lock:
                self.view.reject(suffix)
            return
        with self.lock:
            self.view.ingest(suffix, msg, now)
            if cls is keys.CAMERA_IMAGE.message:
                self.image_version += 1

    def on_alive(self, key: str, alive: bool) -> None:
        with self.lock:
            self.view.set_alive(key.rsplit("/", 1)[-1], alive)

    def snapshot(self) -> dict[str, Any]:
        now = self.clock_ns()
        with self.lock:
            return build_snapshot(self.view, now)

    def latest_image(self) -> tuple[int, bytes | None]:
        with self.lock:
            return self.image_version, (self.view.image.jpeg if self.view.image is not None else None)


class DashboardServer:
    """The asyncio side: HTTP page, /state.json and the WebSocket push, throttled per client."""

    def __init__(self, feed: BusFeed, host: str = "127.0.0.1", port: int = 8080,
                 rate_hz: float = 10.0, image_rate_hz: float = 5.0):
        self.feed = feed
        self.host, self.port = host, port
        self.rate_hz, self.image_rate_hz = rate_hz, image_rate_hz
        self.page = PAGE.read_bytes()
        self.snapshot_text = ""
        self.snapshot_version = 0
        self.clients = 0
        self.stats = {"snapshots_built": 0, "snapshots_sent": 0, "images_sent": 0, "bytes_sent": 0,
                      "build_s": 0.0}
        self._changed: asyncio.Condition | None = None
        self.bound_port: int | None = None

    # ---- HTTP

    def _respond(self, status: int, body: bytes, content_type: str):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(body))),
                           ("Cache-Control", "no-store"), ("Connection", "close")])
        return Response(status, HTTPStatus(status).phrase, headers, body)

    def process_request(self, connection: Any, request: Any):
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            return None  # go on with the WebSocket handshake
        if path in ("/", "/index.html"):
            return self._respond(200, self.page, "text/html; charset=utf-8")
        if path == "/state.json":
            return self._respond(200, json.dumps(self.feed.snapshot()).encode(), "application/json")
        if path == "/stats.json":
            return self._respond(200, json.dumps({**self.stats, "clients": self.clients}).encode(),
                                 "application/json")
        return self._respond(404, b"not found\n", "text/plain")

    # ---- push

    async def _builder(self) -> None:
        assert self._changed is not None
        period = 1.0 / self.rate_hz
        while True:
            t0 = time.perf_counter()
            text = json.dumps(self.feed.snapshot(), separators=(",", ":"))
            self.stats["build_s"] += time.perf_counter() - t0
            self.stats["snapshots_built"] += 1
            async with self._changed:
                self.snapshot_text, self.snapshot_version = text, self.snapshot_version + 1
                self._changed.notify_all()
            await asyncio.sleep(max(0.0, period - (time.perf_counter() - t0)))

    async def _handler(self, ws: Any) -> None:
        assert self._changed is not None
        self.clients += 1
        sent_version, sent_image, last_image_t = 0, 0, 0.0
        image_period = 1.0 / self.image_rate_hz if self.image_rate_hz > 0 else None
        try:
            while True:
                async with self._changed:
                    await self._changed.wait_for(lambda: self.snapshot_version != sent_version)
                    text, sent_version = self.snapshot_text, self.snapshot_version
                await ws.send(text)  # awaits the drain: a slow browser just gets fewer snapshots
                self.stats["snapshots_sent"] += 1
                self.stats["bytes_sent"] += len(text)
                now = time.monotonic()
                if image_period is not None and now - last_image_t >= image_period:
                    version, jpeg = self.feed.latest_image()
                    if jpeg is not None and version != sent_image:
                        await ws.send(jpeg)
                        sent_image, last_image_t = version, now
                        self.stats["images_sent"] += 1
                        self.stats["bytes_sent"] += len(jpeg)
        except Exception as exc:  # ConnectionClosed and friends: the browser went away
            log.debug("client gone: %s", exc)
        finally:
            self.clients -= 1

    async def run(self, stop: asyncio.Event, ready: Callable[[int], None] | None = None) -> None:
        from websockets.asyncio.server import serve

        self._changed = asyncio.Condition()
        builder = asyncio.create_task(self._builder())
        try:
            server = await serve(self._handler, self.host, self.port, process_request=self.process_request,
                                 compression=None, max_size=2 ** 16, write_limit=2 ** 18, close_timeout=1.0)
            try:
                self.bound_port = server.sockets[0].getsockname()[1] if server.sockets else self.port
                if ready is not None:
                    ready(self.bound_port)
                await stop.wait()
            finally:
                server.close()
                try:  # a browser's idle keep-alive connection must not hold the shutdown
                    await asyncio.wait_for(server.wait_closed(), 1.5)
                except asyncio.TimeoutError:
                    for connection in list(server.connections):
                        connection.transport.abort()
                    log.debug("aborted %d lingering connection(s) at shutdown", len(server.connections))
        finally:
            builder.cancel()


class RunningDashboard:
    """A dashboard server on a thread of its own (for tests and `anchorbot up --dashboard`)."""

    def __init__(self, server: DashboardServer):
        self.server = server
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="dashboard", daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)

        async def go() -> None:
            self._stop = asyncio.Event()
            await self.server.run(self._stop, lambda _port: self._ready.set())

        try:
            self._loop.run_until_complete(go())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()

    def start(self, timeout_s: float = 10.0) -> int:
        self._thread.start()
        if not self._ready.wait(timeout_s) or self._error is not None:
            raise RuntimeError(f"dashboard did not start: {self._error}")
        assert self.server.bound_port is not None
        return self.server.bound_port

    def stop(self) -> None:
        if self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(5.0)


def attach(transport: Transport, feed: BusFeed) -> None:
    """Subscribe the robot's keys and the services' liveliness tokens (subscriptions only)."""
    robot = feed.view.robot
    transport.subscribe(keys.everything(robot), feed.on_sample)
    transport.subscribe_liveliness(keys.liveliness_all(robot), feed.on_alive, history=True)


def open_session(mode: str, listen: list[str], connect: list[str], wait_s: float,
                 sleep: Callable[[float], None] = time.sleep) -> ZenohTransport | None:
    """Open the Zenoh session, retrying every second for up to wait_s while the robot is not reachable
    (a remote dashboard may start before the robot does). None: gave up (reason on stderr)."""
    deadline = time.monotonic() + wait_s
    said = False
    while True:
        try:
            return ZenohTransport(mode=mode, listen=listen, connect=connect, multicast_scouting=False,
                                  listen_exit_on_failure=False)
        except TransportError as exc:
            if time.monotonic() >= deadline:
                print(f"anchorbot dashboard: {exc}", file=sys.stderr)
                return None
            if not said:
                print(f"anchorbot dashboard: nothing reachable at {connect} yet; retrying every second for "
                      f"up to {wait_s:.0f} s (--wait-s)", file=sys.stderr, flush=True)
                said = True
            sleep(1.0)


def laser_mount(config: str | None):
    """The laser's pose on the base from the settings' [robot.geometry.laser] (laser points are drawn
    from it); the default mount when the file's [base] section does not load (the dashboard still runs).
    Only the deprecated [base.laser] and [base.follow].laser_x_m are read of [base]: the base's own
    settings class imports the leg detector and numba, ~100 MB resident (issue 15)."""
    from pydantic import BaseModel, ConfigDict

    from anchorbot.common.settings import service_settings

    class Follow(BaseModel):
        model_config = ConfigDict(extra="ignore")
        laser_x_m: float | None = None

    class Base(BaseModel):
        model_config = ConfigDict(extra="ignore")
        laser: LaserMount = LaserMount()
        follow: Follow = Follow()

    try:
        settings = load_settings(service_settings("base", Base), config)
        b = settings.base  # type: ignore[attr-defined]
        update = {k: getattr(b.laser, k) for k in b.laser.model_fields_set}  # as BaseSection.laser_mount_on
        if b.follow.laser_x_m is not None and "x_m" not in b.laser.model_fields_set:
            update["x_m"] = b.follow.laser_x_m
        return settings.robot.geometry.laser.model_copy(update=update)
    except SettingsError as exc:
        print(f"anchorbot dashboard: laser pose from [base.laser] unavailable ({exc}); drawing the scan "
              f"from the default mount", file=sys.stderr)
        return LaserMount()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot dashboard",
        description="Read-only web dashboard of one robot: a top-down view in the odometry frame (robot, "
                    "laser points, persons with 2-sigma covariance ellipses, ids and names, the anchor of "
                    "interest, leg and face percepts, ground truth in simulation), the camera image with "
                    "face boxes, a 60 s grounded-state timeline per person and the services' liveliness and "
                    "health. Open http://HOST:PORT/ in a browser. It subscribes anchorbot/<robot>/** and "
                    "never publishes.")
    p.add_argument("--config", metavar="PATH", default=None, help=f"settings TOML for the robot name "
                   f"and, in peer mode, the endpoints (default {DEFAULT_CONFIG})")
    p.add_argument("--robot", default=None, help="robot name (default: the config's [robot] name)")
    p.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh mode: client (default; a remote dashboard) or peer (local use)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", default=None,
                   help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable; default: the "
                        "config's connect list, else tcp/127.0.0.1:7447)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", default=None,
                   help="peer mode only: Zenoh endpoint to listen on (default none)")
    p.add_argument("--host", default="127.0.0.1", help="HTTP address to bind (0.0.0.0 for other machines)")
    p.add_argument("--port", type=int, default=8080, help="HTTP/WebSocket port (default 8080; 0 = any free)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="snapshot push rate (default 10)")
    p.add_argument("--image-rate-hz", type=float, default=5.0, help="camera image push rate cap (default 5)")
    p.add_argument("--wait-s", type=float, default=300.0, metavar="S",
                   help="keep retrying the Zenoh connection this long when the robot is not up yet (default 300)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), run_dashboard, argv)


def run_dashboard(args: argparse.Namespace) -> int:
    if not 0 < args.rate_hz <= 60 or not 0 <= args.image_rate_hz <= 30:
        raise ToolError("--rate-hz must be in (0, 60] and --image-rate-hz in [0, 30]")
    settings = load_settings(RobotSettings, args.config)
    robot = args.robot or settings.robot.name
    try:
        keys.robot_prefix(robot)
    except ValueError as exc:
        raise ToolError(str(exc)) from exc
    connect = args.connect or list(settings.zenoh.connect) or ["tcp/127.0.0.1:7447"]
    listen = (args.listen or []) if args.mode == "peer" else []
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    transport = open_session(args.mode, listen, connect, args.wait_s)
    if transport is None:
        return 1
    feed = BusFeed(robot)
    feed.view.laser_mount = laser_mount(args.config)
    server = DashboardServer(feed, args.host, args.port, args.rate_hz, args.image_rate_hz)
    try:
        attach(transport, feed)

        async def go() -> None:
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            if args.duration is not None:
                loop.call_later(args.duration, stop.set)

            def ready(port: int) -> None:
                print(f"anchorbot dashboard: robot {robot!r} via zenoh {args.mode} {connect}; "
                      f"open http://{args.host}:{port}/", file=sys.stderr, flush=True)

            await server.run(stop, ready)

        asyncio.run(go())
    except OSError as exc:
        print(f"anchorbot dashboard: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    finally:
        transport.close()
    s = server.stats
    print(f"anchorbot dashboard: stopped; {s['snapshots_built']} snapshots built, {s['snapshots_sent']} sent, "
          f"{s['images_sent']} images, {s['bytes_sent'] / 1e6:.1f} MB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
