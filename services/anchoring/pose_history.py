"""Bounded histories of robot pose and pan-tilt state, interpolated at a percept's acquisition time.

Out-of-order, duplicate and backwards-in-time samples are accepted (kept sorted; a duplicate stamp
replaces the older sample); queries outside the stored span clamp to the nearest end (the policies
of common/stamped_series.py: late="insert", before = after = "clamp")."""
from __future__ import annotations

from dataclasses import replace
from typing import Generic, TypeVar

from anchorbot.common.angle import wrap_angle
from anchorbot.common.stamped_series import StampedSeries
from anchorbot.services.anchoring.percept import PanTilt, Pose2D

T = TypeVar("T")


def _lerp_angle(a: float, b: float, w: float) -> float:
    return wrap_angle(a + w * wrap_angle(b - a))


class _History(Generic[T]):
    """A StampedSeries that inserts late samples and clamps queries outside its span to the ends."""

    def __init__(self, span_ns: int) -> None:
        self.span_ns = int(span_ns)
        self._series: StampedSeries[T] = StampedSeries(self.span_ns, late="insert", before="clamp", after="clamp")

    def __len__(self) -> int:
        return len(self._series)

    @property
    def clamped_count(self) -> int:
        return self._series.clamped_count

    def add(self, stamp_ns: int, value: T) -> None:
        self._series.add(stamp_ns, value)

    def clear(self) -> None:
        self._series.clear()

    def latest(self) -> T | None:
        last = self._series.latest()
        return None if last is None else last[1]

    def _interp(self, a: T, b: T, w: float) -> T:
        raise NotImplementedError

    def at(self, stamp_ns: int) -> T | None:
        """The value at stamp_ns: interpolated inside the span, the nearest end outside it."""
        lk = self._series.lookup(stamp_ns)
        if lk.kind != "inside":
            return lk.older
        return self._interp(lk.older, lk.newer, lk.weight)  # type: ignore[arg-type]


class PoseHistory(_History[Pose2D]):
    """Robot poses in the odometry frame (linear position, shortest-arc yaw interpolation)."""

    def _interp(self, a: Pose2D, b: Pose2D, w: float) -> Pose2D:
        return Pose2D(a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m),
                      _lerp_angle(a.yaw_rad, b.yaw_rad, w))


class PanTiltHistory(_History[PanTilt]):
    """Pan-tilt states; the field of view is taken from the later sample."""

    def _interp(self, a: PanTilt, b: PanTilt, w: float) -> PanTilt:
        return replace(b, pan_rad=_lerp_angle(a.pan_rad, b.pan_rad, w),
                       tilt_rad=a.tilt_rad + w * (b.tilt_rad - a.tilt_rad))
