"""Clocks: the only way time gets into algorithm cores (the service runtime reads the real one).

`SystemClock` is the wall clock shared by both computers (NTP/chrony) for stamp_ns, and a monotonic
clock for durations; `ManualClock` is set by tests, replays and the simulator.
"""
from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int:
        """Time on the robot's shared clock (ns since the Unix epoch), as in stamp_ns."""

    def monotonic_ns(self) -> int:
        """A clock that never jumps, for durations (processing_ns, rates)."""


class SystemClock:
    """The real clocks of this computer."""

    def now_ns(self) -> int:
        return time.time_ns()

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()


class ManualClock:
    """A clock that moves only when told (thread-safe); both readings are the same number."""

    def __init__(self, start_ns: int = 0):
        if start_ns < 0:
            raise ValueError("start_ns must be >= 0")
        self._t = int(start_ns)
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        with self._lock:
            return self._t

    def monotonic_ns(self) -> int:
        return self.now_ns()

    def set_ns(self, t_ns: int) -> None:
        with self._lock:
            if t_ns < self._t:
                raise ValueError(f"a ManualClock does not go back ({t_ns} < {self._t})")
            self._t = int(t_ns)

    def advance_ns(self, dt_ns: int) -> None:
        if dt_ns < 0:
            raise ValueError("dt_ns must be >= 0")
        with self._lock:
            self._t += int(dt_ns)


class BusClock:
    """The simulator's clock as heard on the bus (keys.SIM_CLOCK ticks): now_ns is the newest tick.

    For services started with [runtime].clock = "sim": their stamps follow the simulated time
    (in lockstep it runs faster or slower than the wall), while monotonic_ns stays the real
    monotonic clock, so timers, rates and heartbeat safety keep working on wall time. now_ns is 0
    until the first tick; a tick older than the newest is ignored (ticks never go back).
    """

    def __init__(self) -> None:
        self._t = 0
        self._ticks = 0
        self._cond = threading.Condition()

    def now_ns(self) -> int:
        with self._cond:
            return self._t

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def set_ns(self, t_ns: int) -> None:
        """A tick arrived (transport thread)."""
        with self._cond:
            if t_ns > self._t or self._ticks == 0:
                self._t = int(t_ns)
            self._ticks += 1
            self._cond.notify_all()

    @property
    def ticks(self) -> int:
        with self._cond:
            return self._ticks

    def wait_for_tick(self, timeout_s: float) -> bool:
        """Block until the first tick (or timeout); True if one has arrived."""
        with self._cond:
            return self._cond.wait_for(lambda: self._ticks > 0, timeout_s)
