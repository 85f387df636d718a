"""Clocks that stand in for another computer's in tests (never in production)."""
from __future__ import annotations

from anchorbot.common.clock import Clock


class OffsetClock:
    """A clock `offset_ns` ahead of another (a skewed computer)."""

    def __init__(self, clock: Clock, offset_ns: int):
        self.clock, self.offset_ns = clock, int(offset_ns)

    def now_ns(self) -> int:
        return self.clock.now_ns() + self.offset_ns

    def monotonic_ns(self) -> int:
        return self.clock.monotonic_ns()
