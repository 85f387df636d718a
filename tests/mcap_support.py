"""Shared pieces of the MCAP and Foxglove tests: a Zenoh hub on a free port, a collecting
subscriber, the scenario stream as (arrival, key, payload)."""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Iterator

from anchorbot.common.codec import encode
from anchorbot.common.transport import ZenohTransport
from tests import anchoring_scenario as scenario
from tests.net_support import free_port


@contextmanager
def zenoh_hub() -> Iterator[tuple[ZenohTransport, str]]:
    """A peer listening on a free local port: (transport, endpoint) for others to connect to."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = ZenohTransport(mode="peer", listen=(endpoint,))
    try:
        yield hub, endpoint
    finally:
        hub.close()


def peer(endpoint: str) -> ZenohTransport:
    return ZenohTransport(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(endpoint,))


class Collector:
    """Collects (receive time, key, payload) from a subscription, waits for a count."""

    def __init__(self) -> None:
        self.items: list[tuple[int, str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, key: str, payload: bytes) -> None:
        with self.cond:
            self.items.append((time.monotonic_ns(), key, bytes(payload)))
            self.cond.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: len(self.items) >= n, timeout)

    def count(self, pred=lambda key: True) -> int:
        with self.cond:
            return sum(1 for _, k, _ in self.items if pred(k))


def scenario_payloads(duration_s: float = 14.0, robot: str = "sim") -> list[tuple[int, str, bytes]]:
    return [(arrival, topic.key(robot), encode(msg)) for arrival, topic, msg in scenario.inputs(duration_s)]
