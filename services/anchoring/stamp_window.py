"""The stamp window: which acquisition times the anchoring core accepts, given the receiving clock.

A stamp older than the fusion horizon (paper, section 4: the fusion list keeps no older entry) or
ahead of the receiving clock by more than the clock-sync tolerance is not a percept of now: one
such stamp must not move the core's idea of "now" (issue 15: one stamp of +60 s left 0 anchors for
53 s, 2^64-1 until restart). Pure: the receiving time comes in as an argument.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class StampWindow:
    """Accept stamp_ns in [now - past_s, now + future_s] of the receiving clock."""

    past_s: float = 2.0          # one fusion horizon ([anchoring].fusion_horizon_s)
    future_s: float = 0.5        # clock sync (chrony) and the clock-offset estimate's error
    degraded_for_s: float = 5.0  # Health stays degraded this long after the last rejected stamp

    def reason(self, stamp_ns: int, now_ns: int) -> str | None:
        """None inside the window, else why not ('60.000 s ahead of the receiving clock')."""
        dt = stamp_ns - now_ns
        if dt > self.future_s * NS_PER_S:
            return f"stamp {dt / NS_PER_S:.3f} s ahead of the receiving clock (tolerance {self.future_s:g} s)"
        if -dt > self.past_s * NS_PER_S:
            return f"stamp {-dt / NS_PER_S:.3f} s behind the receiving clock (horizon {self.past_s:g} s)"
        return None

    @property
    def future_ns(self) -> float:
        """The tolerance in ns (inf for a window that is off)."""
        return self.future_s * NS_PER_S if math.isinf(self.future_s) else int(self.future_s * NS_PER_S)
