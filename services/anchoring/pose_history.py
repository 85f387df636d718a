"""Bounded histories of robot pose and pan-tilt state, interpolated at a percept's acquisition time.

Out-of-order, duplicate and backwards-in-time samples are accepted (kept sorted; a duplicate stamp
replaces the older sample); queries outside the stored span clamp to the nearest end."""
from __future__ import annotations

import bisect
from dataclasses import replace
from typing import Generic, TypeVar

from common.angle import wrap_angle
from services.anchoring.percept import PanTilt, Pose2D

T = TypeVar("T")


def _lerp_angle(a: float, b: float, w: float) -> float:
    return wrap_angle(a + w * wrap_angle(b - a))


class _History(Generic[T]):
    def __init__(self, span_ns: int) -> None:
        self.span_ns = int(span_ns)
        self._stamps: list[int] = []
        self._values: list[T] = []
        self.clamped_count = 0

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, value: T) -> None:
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            self._values[i] = value
        else:
            self._stamps.insert(i, stamp_ns)
            self._values.insert(i, value)
        cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self.span_ns)
        if cut:
            del self._stamps[:cut], self._values[:cut]

    def clear(self) -> None:
        self._stamps.clear()
        self._values.clear()

    def latest(self) -> T | None:
        return self._values[-1] if self._values else None

    def _interp(self, a: T, b: T, w: float) -> T:
        raise NotImplementedError

    def at(self, stamp_ns: int) -> T | None:
        """The value at stamp_ns: interpolated inside the span, the nearest end outside it."""
        if not self._stamps:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            return self._values[i]
        if i == 0 or i == len(self._stamps):
            self.clamped_count += 1
            return self._values[0 if i == 0 else -1]
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        return self._interp(self._values[i - 1], self._values[i], (stamp_ns - t0) / (t1 - t0))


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
