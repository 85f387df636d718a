"""`anchorbot foxglove`: a live Foxglove data source: foxglove-sdk's WebSocket server fed from a Zenoh
subscription of anchorbot/<robot>/** (client mode by default: a remote dashboard joins as a client).

Messages are converted by tools/ops/foxglove_schema.py, the same module the recorder uses, so a live
view and a recording look the same; each topic is one of the SDK's typed channels (protobuf). Zenoh callbacks only queue (bounded: a viewer that falls behind
drops the oldest samples, counted); one thread decodes, converts and logs to the server.
"""
from __future__ import annotations

import argparse
import collections
import sys
import threading
import time
from typing import Any

from anchorbot.common import keys
from anchorbot.common.transport import Transport, TransportError
from anchorbot.tools.ops import bus_message, bus_session
from anchorbot.tools.ops.foxglove_schema import CHANNELS, FoxgloveConverter
from anchorbot.tools.tool_shell import ToolError, run_tool, stop_on_signals


class FoxgloveBridge:
    """Zenoh samples in (`on_sample`), foxglove.* protobuf messages out on a WebSocket server."""

    def __init__(self, robot: str, host: str = "127.0.0.1", port: int = 8765, queue_depth: int = 2000):
        import foxglove
        import foxglove.channels

        self.robot = robot
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=f"anchorbot {robot}", host=host, port=port,
                                            context=self.context)
        self.channels: dict[str, Any] = {
            topic: getattr(foxglove.channels, f"{cls.__name__}Channel")(topic, context=self.context)
            for topic, cls in CHANNELS.items()}
        self.converter = FoxgloveConverter()
        self._items: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._depth = queue_depth
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self.received = 0
        self.dropped = 0
        self.undecodable = 0
        self.logged: dict[str, int] = collections.Counter()
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self.server.port

    def on_sample(self, key: str, payload: bytes) -> None:
        with self._cond:
            self.received += 1
            if len(self._items) >= self._depth:
                self._items.popleft()
                self.dropped += 1
            self._items.append((time.time_ns(), key, bytes(payload)))
            self._cond.notify()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                if not self._items:
                    self._cond.wait(0.1)
                    continue
                t, key, payload = self._items.popleft()
            try:
                self._forward(t, key, payload)
            except Exception as exc:  # never let one message end the bridge
                print(f"anchorbot foxglove: {key}: {type(exc).__name__}: {exc}", file=sys.stderr)

    def _forward(self, log_ns: int, key: str, payload: bytes) -> None:
        _, msg, _ = bus_message.decode_sample(self.robot, key, payload)
        if msg is None:
            self.undecodable += 1
            return
        for fm in self.converter.convert(msg):
            channel = self.channels[fm.topic]
            channel.log(fm.message, log_time=log_ns)
            self.logged[fm.topic] += 1

    def status_line(self) -> str:
        return (f"foxglove bridge :{self.port}: {self.received} received, "
                f"{sum(self.logged.values())} logged, {self.dropped} dropped, {self.undecodable} undecodable")

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(2)
        for ch in self.channels.values():
            ch.close()
        self.server.stop()


def serve(transport: Transport, robot: str, host: str, port: int) -> FoxgloveBridge:
    """Start a bridge and subscribe it to anchorbot/<robot>/** on `transport`."""
    bridge = FoxgloveBridge(robot, host, port)
    transport.subscribe(keys.everything(robot), bridge.on_sample)
    return bridge


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot foxglove",
        description="Serve the robot live to Foxglove (open connection -> Foxglove WebSocket -> "
                    "ws://HOST:PORT): laser scan, camera image with face boxes, persons with covariance "
                    "ellipses, leg and face percepts, transforms, the anchor of interest. Read-only: it "
                    "only subscribes anchorbot/<robot>/**.")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0 for other machines)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765, 0: any free port)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--status-s", type=float, default=10.0, metavar="S", help="status line period (0: none)")
    bus_session.add_arguments(p, default_mode="client")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), bridge_main, argv)


def bridge_main(args: argparse.Namespace) -> int:
    settings, _, _ = bus_session.load(args)
    robot = bus_session.robot_name(args, settings)
    with stop_on_signals() as stop:
        try:
            transport = bus_session.open_transport(args, settings, default_mode="client")
        except TransportError as exc:
            raise ToolError(str(exc), exit_code=1) from exc
        bridge = None
        try:
            bridge = serve(transport, robot, args.host, args.port)
            print(f"anchorbot foxglove: serving {keys.everything(robot)} on ws://{args.host}:{bridge.port} "
                  f"(Foxglove: open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
            t_end = time.monotonic() + args.duration if args.duration else None
            next_status = time.monotonic() + args.status_s if args.status_s > 0 else None
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                if next_status is not None and time.monotonic() >= next_status:
                    print(bridge.status_line(), file=sys.stderr, flush=True)
                    next_status += args.status_s
                stop.wait(0.2)
        finally:
            transport.close()
            if bridge is not None:
                bridge.close()
                print(bridge.status_line(), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
