"""One bounded, stamp-sorted time series with explicit policies: the pose and pan-tilt histories of
base, vision and anchoring (a percept is placed with the robot pose / camera angles at its stamp).

Policies, chosen by each user and named, not implied by code:
- `late`: a sample older than the newest one is inserted in its place ("insert": out-of-order
  transport, paper 4's fusion list does the same) or dropped and counted ("drop": a source that
  must be monotonic, e.g. the base's own odometry). A sample with a stored stamp replaces it
  ("insert") or is dropped ("drop").
- `span_ns`: samples older than the newest minus span_ns are forgotten.
- `before` / `after`: a query outside the stored stamps gets the nearest end ("clamp") or nothing
  ("none"); either way the lookup says where it fell, and clamped queries are counted.

Pure: stamps come in as arguments, nothing reads a clock.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

T = TypeVar("T")
Late = Literal["insert", "drop"]
Outside = Literal["clamp", "none"]


@dataclass(frozen=True)
class Lookup(Generic[T]):
    """Where a query fell: `kind` empty | exact | inside | before | after. `older`/`newer` are the
    samples around it (inside: both, `weight` = (t - t_older) / (t_newer - t_older)); exact and
    clamped lookups have the one sample in `older` (and `newer`); empty and refused ("none") ones
    have neither."""

    kind: str
    older: T | None = None
    newer: T | None = None
    weight: float = 0.0
    index: int = -1  # position of `newer` (exact: of the sample itself) in the series

    @property
    def found(self) -> bool:
        return self.older is not None


class StampedSeries(Generic[T]):
    """Samples (stamp_ns, value) sorted by stamp, bounded by span_ns behind the newest."""

    def __init__(self, span_ns: int, late: Late = "insert", before: Outside = "clamp",
                 after: Outside = "clamp") -> None:
        if span_ns <= 0:
            raise ValueError("span_ns must be > 0")
        if late not in ("insert", "drop") or before not in ("clamp", "none") or after not in ("clamp", "none"):
            raise ValueError(f"unknown policy late={late!r} before={before!r} after={after!r}")
        self.span_ns = int(span_ns)
        self.late, self.before, self.after = late, before, after
        self._stamps: list[int] = []
        self._values: list[T] = []
        self.late_dropped = 0   # samples refused by late="drop"
        self.clamped_count = 0  # queries answered with an end sample (before/after = "clamp")
        self.refused_count = 0  # queries outside the span answered with nothing ("none")

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        self._stamps.clear()
        self._values.clear()

    def add(self, stamp_ns: int, value: T) -> bool:
        """Store a sample under the late policy; False if it was dropped."""
        stamp_ns = int(stamp_ns)
        if self.late == "drop" and self._stamps and stamp_ns <= self._stamps[-1]:
            self.late_dropped += 1
            return False
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            self._values[i] = value
        else:
            self._stamps.insert(i, stamp_ns)
            self._values.insert(i, value)
        cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self.span_ns)
        if cut:
            del self._stamps[:cut], self._values[:cut]
        return True

    def latest(self) -> tuple[int, T] | None:
        return (self._stamps[-1], self._values[-1]) if self._stamps else None

    def oldest_stamp_ns(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def lookup(self, stamp_ns: int) -> Lookup[T]:
        """The samples around stamp_ns under the outside policies."""
        if not self._stamps:
            return Lookup("empty")
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            v = self._values[i]
            return Lookup("exact", v, v, 0.0, i)
        if i == 0 or i == len(self._stamps):
            kind, policy = ("before", self.before) if i == 0 else ("after", self.after)
            if policy == "none":
                self.refused_count += 1
                return Lookup(kind)
            self.clamped_count += 1
            j = 0 if i == 0 else len(self._stamps) - 1
            v = self._values[j]
            return Lookup(kind, v, v, 0.0, j)
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        return Lookup("inside", self._values[i - 1], self._values[i], (stamp_ns - t0) / (t1 - t0), i)

    def value_before(self, index: int) -> T:
        """The sample stored just before position `index` (the first one for 0): for a user that
        interpolates up to an exact hit (the base's PoseHistory keeps its bits that way)."""
        return self._values[max(index - 1, 0)]
