"""Clock offset between the robot's computers, measured NTP-style over the bus.

stamp_ns is the acquisition time on the clock of the computer that acquired the data; chrony keeps
pc1 and pc2 together, and this module checks that it does. A probe (the anchoring service)
publishes a ping with its send time t0 on anchorbot/<robot>/health/clock/ping; every service
running a responder answers on health/clock/pong/<service> with its receive and send times t1, t2
on its own clock; the probe notes the arrival t3. offset = ((t1 - t0) + (t2 - t3)) / 2 is the
remote clock minus the local one, good to half the round-trip asymmetry; of the last few samples
the one with the smallest round trip wins (NTP's clock filter). The estimate is pure (`OffsetFilter`);
`ClockResponder` and `ClockProbe` are the thin shells on a runtime Service.
"""
from __future__ import annotations

import collections
import itertools
import logging
import threading
from dataclasses import dataclass
from typing import Any

import msgpack

from anchorbot.common import keys
from anchorbot.common.clock import Clock

log = logging.getLogger(__name__)


ping_key, pong_key, pong_key_all = keys.clock_ping, keys.clock_pong, keys.clock_pong_all


def ntp_offset(t0_ns: int, t1_ns: int, t2_ns: int, t3_ns: int) -> tuple[float, int]:
    """(offset of the remote clock minus the local one, round-trip delay), both in ns.

    t0: request sent (local), t1: request received (remote), t2: reply sent (remote), t3: reply
    received (local). Exact when the two legs of the round trip take the same time.
    """
    return ((t1_ns - t0_ns) + (t2_ns - t3_ns)) / 2.0, (t3_ns - t0_ns) - (t2_ns - t1_ns)


@dataclass(frozen=True)
class OffsetEstimate:
    offset_ns: float
    delay_ns: int
    samples: int


STEP_MARGIN_NS = 10_000_000  # drift allowance before two samples' error bounds count as a step


class OffsetFilter:
    """The offset of the sample with the smallest round trip among the last `window` ones; a
    sample whose offset lies outside the best one's error bound (half the round trips, plus a
    margin) means a clock stepped, and the older samples are dropped (issue 15: recover at once)."""

    def __init__(self, window: int = 8):
        if window < 1:
            raise ValueError("window must be >= 1")
        self._samples: collections.deque[tuple[int, float]] = collections.deque(maxlen=window)
        self.total = 0
        self.steps = 0  # clock steps seen (a sample outside every older one's error bound)

    def add(self, t0_ns: int, t1_ns: int, t2_ns: int, t3_ns: int) -> OffsetEstimate | None:
        offset, delay = ntp_offset(t0_ns, t1_ns, t2_ns, t3_ns)
        if delay < 0:  # the local clock stepped back during the exchange: useless sample
            return self.estimate()
        best = self.estimate()
        if best is not None and abs(offset - best.offset_ns) > (delay + best.delay_ns) / 2 + STEP_MARGIN_NS:
            self._samples.clear()  # the two can't both hold: a clock stepped; older samples are void
            self.steps += 1
        self._samples.append((delay, offset))
        self.total += 1
        return self.estimate()

    def estimate(self) -> OffsetEstimate | None:
        if not self._samples:
            return None
        delay, offset = min(self._samples)
        return OffsetEstimate(offset, delay, self.total)


class ClockResponder:
    """Answers clock pings with this service's clock (runs on the transport thread: no queueing)."""

    def __init__(self, transport: Any, robot: str, service: str, clock: Clock):
        self.transport, self.clock, self.service = transport, clock, service
        self._pong = pong_key(robot, service)
        self.answered = 0
        self._sub = transport.subscribe(ping_key(robot), self._on_ping)

    @classmethod
    def attach(cls, service: Any) -> "ClockResponder":
        """On a runtime Service: its transport, robot, name and clock."""
        return cls(service.transport, service.robot, service.name, service.clock)

    def _on_ping(self, key: str, payload: bytes) -> None:
        t1 = self.clock.now_ns()
        try:
            ping = msgpack.unpackb(payload)
            reply = {"id": int(ping["id"]), "probe": str(ping["probe"]), "t0": int(ping["t0"]), "t1": t1}
        except Exception:
            return  # a malformed ping is ignored
        reply["t2"] = self.clock.now_ns()
        try:
            self.transport.publish(self._pong, msgpack.packb(reply))
            self.answered += 1
        except Exception as exc:
            log.debug("clock pong failed: %s", exc)

    def close(self) -> None:
        self._sub.close()


class ClockProbe:
    """Pings every `period_s` and keeps an OffsetFilter per answering service."""

    def __init__(self, transport: Any, robot: str, name: str, clock: Clock, window: int = 8):
        self.transport, self.clock, self.name = transport, clock, name
        self._ping = ping_key(robot)
        self._prefix = pong_key(robot, name).rsplit("/", 1)[0] + "/"
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._filters: dict[str, OffsetFilter] = {}
        self._window = window
        self._sub = transport.subscribe(pong_key_all(robot), self._on_pong)

    @classmethod
    def attach(cls, service: Any, period_s: float = 1.0, window: int = 8) -> "ClockProbe":
        probe = cls(service.transport, service.robot, service.name, service.clock, window)
        service.every(period_s, lambda s: probe.ping(), name="clock-probe", first_in_s=0.0)
        return probe

    def ping(self) -> None:
        payload = msgpack.packb({"id": next(self._ids), "probe": self.name, "t0": self.clock.now_ns()})
        try:
            self.transport.publish(self._ping, payload)
        except Exception as exc:
            log.debug("clock ping failed: %s", exc)

    def _on_pong(self, key: str, payload: bytes) -> None:
        t3 = self.clock.now_ns()
        try:
            pong = msgpack.unpackb(payload)
            if pong["probe"] != self.name:
                return  # an answer to another probe
            t0, t1, t2 = int(pong["t0"]), int(pong["t1"]), int(pong["t2"])
        except Exception:
            return
        remote = key[len(self._prefix):]
        with self._lock:
            self._filters.setdefault(remote, OffsetFilter(self._window)).add(t0, t1, t2, t3)

    def estimates(self) -> dict[str, OffsetEstimate]:
        with self._lock:
            return {k: e for k, f in self._filters.items() if (e := f.estimate()) is not None}

    def offset_ns(self, service: str) -> float:
        """The remote service's clock minus ours (0 until it has answered)."""
        e = self.estimates().get(service)
        return e.offset_ns if e is not None else 0.0

    def summary(self) -> str:
        """For Health.detail: 'clock vision=+150.1ms/rtt0.4ms'."""
        parts = [f"{k}={e.offset_ns / 1e6:+.1f}ms/rtt{e.delay_ns / 1e6:.1f}ms"
                 for k, e in sorted(self.estimates().items()) if k != self.name]
        return ("clock " + " ".join(parts)) if parts else ""

    def close(self) -> None:
        self._sub.close()
