"""A short history of pan-tilt states, interpolated at an image's acquisition time (paper 6.2: the
face bearing uses the camera angles at the moment the image was taken, not when it was processed).

Pure: stamps come in with the states and the queries.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from anchorbot.common.stamped_series import StampedSeries


@dataclass(frozen=True)
class PanTiltAt:
    """Pan/tilt/field of view at a time; `exact` False when the time lies outside the history
    (the nearest state is used, clamped) or no state was known at all (`known` False: zeros)."""

    pan_rad: float
    tilt_rad: float
    fov_h_rad: float
    known: bool = True
    exact: bool = True


class PanTiltHistory:
    """States sorted by stamp_ns, the oldest dropped beyond `span_ns` behind the newest (a
    StampedSeries: late states inserted in place, queries outside clamped to the nearest end)."""

    def __init__(self, span_ns: int = 2_000_000_000, default_fov_h_rad: float = math.radians(48.0)):
        if span_ns <= 0:
            raise ValueError("span_ns must be > 0")
        self.span_ns = int(span_ns)
        self.default_fov_h_rad = float(default_fov_h_rad)
        self._series: StampedSeries[tuple[float, float, float]] = StampedSeries(
            self.span_ns, late="insert", before="clamp", after="clamp")

    def __len__(self) -> int:
        return len(self._series)

    def add(self, stamp_ns: int, pan_rad: float, tilt_rad: float, fov_h_rad: float | None = None) -> None:
        """Insert a state in stamp order (a late one goes in its place; a duplicate stamp replaces)."""
        fov = self.default_fov_h_rad if fov_h_rad is None else float(fov_h_rad)
        self._series.add(int(stamp_ns), (float(pan_rad), float(tilt_rad), fov))

    def at(self, stamp_ns: int) -> PanTiltAt:
        """Linear interpolation between the two states around stamp_ns (pan along the shorter arc);
        outside the history the nearest state; nothing known: pan = tilt = 0, known False."""
        lk = self._series.lookup(stamp_ns)
        if lk.kind == "empty":
            return PanTiltAt(0.0, 0.0, self.default_fov_h_rad, known=False, exact=False)
        if lk.kind == "exact":
            return PanTiltAt(*lk.older)  # type: ignore[misc]
        if lk.kind != "inside":
            return PanTiltAt(*lk.older, exact=False)  # type: ignore[misc]
        (p0, q0, f0), (p1, q1, f1) = lk.older, lk.newer  # type: ignore[misc]
        a = lk.weight
        dp = math.atan2(math.sin(p1 - p0), math.cos(p1 - p0))
        pan = p0 + a * dp
        pan = math.atan2(math.sin(pan), math.cos(pan))
        return PanTiltAt(pan, q0 + a * (q1 - q0), f0 + a * (f1 - f0))
