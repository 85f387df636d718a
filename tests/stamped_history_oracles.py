"""The three stamped histories as they were before common/stamped_series.py (db05582), verbatim but
renamed: oracles for tests/test_stamped_series.py, not used by the services."""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import replace
from typing import Generic, TypeVar

from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.percept import PanTilt, Pose2D
from anchorbot.services.vision.pan_tilt_history import PanTiltAt

T = TypeVar("T")


# ------------------------------------------------------------------ services/base/follow.py
class BasePoseHistory:
    """Recent odometry poses (stamp_ns, x, y, yaw), to move a target seen at its stamp to now."""

    def __init__(self, horizon_ns: int = 3_000_000_000):
        self.horizon_ns = horizon_ns
        self._poses: deque[tuple[int, float, float, float]] = deque()

    def add(self, stamp_ns: int, x_m: float, y_m: float, yaw_rad: float) -> None:
        if self._poses and stamp_ns <= self._poses[-1][0]:
            return
        self._poses.append((stamp_ns, x_m, y_m, yaw_rad))
        while self._poses and self._poses[0][0] < stamp_ns - self.horizon_ns:
            self._poses.popleft()

    def latest(self) -> tuple[int, float, float, float] | None:
        return self._poses[-1] if self._poses else None

    def at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """Pose at stamp_ns (linear interpolation; the ends are held); None if empty or too old."""
        if not self._poses or stamp_ns < self._poses[0][0]:
            return None
        if stamp_ns >= self._poses[-1][0]:
            return self._poses[-1][1:]
        prev = self._poses[0]
        for cur in self._poses:
            if cur[0] >= stamp_ns:
                f = (stamp_ns - prev[0]) / max(cur[0] - prev[0], 1)
                dyaw = math.atan2(math.sin(cur[3] - prev[3]), math.cos(cur[3] - prev[3]))
                return (prev[1] + f * (cur[1] - prev[1]), prev[2] + f * (cur[2] - prev[2]), prev[3] + f * dyaw)
            prev = cur
        return self._poses[-1][1:]


# ------------------------------------------------------------------ services/vision/pan_tilt_history.py
class VisionPanTiltHistory:
    """States sorted by stamp_ns, the oldest dropped beyond `span_ns` behind the newest."""

    def __init__(self, span_ns: int = 2_000_000_000, default_fov_h_rad: float = math.radians(48.0)):
        if span_ns <= 0:
            raise ValueError("span_ns must be > 0")
        self.span_ns = int(span_ns)
        self.default_fov_h_rad = float(default_fov_h_rad)
        self._stamps: list[int] = []
        self._states: list[tuple[float, float, float]] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, pan_rad: float, tilt_rad: float, fov_h_rad: float | None = None) -> None:
        """Insert a state in stamp order (a late one goes in its place; a duplicate stamp replaces)."""
        fov = self.default_fov_h_rad if fov_h_rad is None else float(fov_h_rad)
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            self._states[i] = (float(pan_rad), float(tilt_rad), fov)
        else:
            self._stamps.insert(i, int(stamp_ns))
            self._states.insert(i, (float(pan_rad), float(tilt_rad), fov))
        cut = bisect.bisect_left(self._stamps, self._stamps[-1] - self.span_ns)
        if cut > 0:
            del self._stamps[:cut]
            del self._states[:cut]

    def at(self, stamp_ns: int) -> PanTiltAt:
        """Linear interpolation between the two states around stamp_ns (pan along the shorter arc);
        outside the history the nearest state; nothing known: pan = tilt = 0, known False."""
        if not self._stamps:
            return PanTiltAt(0.0, 0.0, self.default_fov_h_rad, known=False, exact=False)
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            return PanTiltAt(*self._states[i])
        if i == 0:
            return PanTiltAt(*self._states[0], exact=False)
        if i == len(self._stamps):
            return PanTiltAt(*self._states[-1], exact=False)
        t0, t1 = self._stamps[i - 1], self._stamps[i]
        (p0, q0, f0), (p1, q1, f1) = self._states[i - 1], self._states[i]
        a = (stamp_ns - t0) / (t1 - t0)
        dp = math.atan2(math.sin(p1 - p0), math.cos(p1 - p0))
        pan = p0 + a * dp
        pan = math.atan2(math.sin(pan), math.cos(pan))
        return PanTiltAt(pan, q0 + a * (q1 - q0), f0 + a * (f1 - f0))


# ------------------------------------------------------------------ services/anchoring/pose_history.py
def _lerp_angle(a: float, b: float, w: float) -> float:
    return wrap_angle(a + w * wrap_angle(b - a))


class _AnchoringHistory(Generic[T]):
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


class AnchoringPoseHistory(_AnchoringHistory[Pose2D]):
    """Robot poses in the odometry frame (linear position, shortest-arc yaw interpolation)."""

    def _interp(self, a: Pose2D, b: Pose2D, w: float) -> Pose2D:
        return Pose2D(a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m),
                      _lerp_angle(a.yaw_rad, b.yaw_rad, w))


class AnchoringPanTiltHistory(_AnchoringHistory[PanTilt]):
    """Pan-tilt states; the field of view is taken from the later sample."""

    def _interp(self, a: PanTilt, b: PanTilt, w: float) -> PanTilt:
        return replace(b, pan_rad=_lerp_angle(a.pan_rad, b.pan_rad, w),
                       tilt_rad=a.tilt_rad + w * (b.tilt_rad - a.tilt_rad))
