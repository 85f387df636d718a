"""A deterministic input stream for the anchoring service: one person approaching a static robot
and walking away, one standing; legs at 4.6 Hz, faces at 3.1 Hz arriving 150 ms late."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common import keys
from anchorbot.common import messages as m

T0 = 1_000_000_000_000


def walker(t_s: float) -> tuple[float, float]:
    """P1: from (2.6, 0.6) to (0.8, 0.0) in 6 s, pause 2 s, back out to (2.6, -0.4)."""
    if t_s < 6.0:
        a = t_s / 6.0
        return 2.6 - 1.8 * a, 0.6 - 0.6 * a
    if t_s < 8.0:
        return 0.8, 0.0
    a = min((t_s - 8.0) / 6.0, 1.0)
    return 0.8 + 1.8 * a, -0.4 * a


STANDER = (2.0, -1.2)


def _leg(x: float, y: float, pair: bool) -> m.LegPercept:
    return m.LegPercept(bearing_rad=math.atan2(y, x), range_m=math.hypot(x, y), is_pair=pair, x_m=x, y_m=y,
                        covariance=m.Covariance2(xx_m2=0.0025, yy_m2=0.0025))


def _face(x: float, y: float, height: float, name: str) -> m.FacePercept:
    return m.FacePercept(bearing_rad=math.atan2(y, x), distance_m=math.hypot(x, y), height_m=height,
                         box_px=(80, 40, 24, 28),
                         identity=(m.IdentityScore(name=name, probability=0.8),
                                   m.IdentityScore(name="unknown", probability=0.2)))


def inputs(duration_s: float = 14.0, seed: int = 7) -> list[tuple[int, keys.Topic, m.Message]]:
    """(arrival time ns, topic, message) sorted by arrival; faces arrive after later leg scans."""
    rng = np.random.default_rng(seed)
    out: list[tuple[int, keys.Topic, m.Message]] = []
    for k in range(int(duration_s * 20)):
        t = T0 + int(k * 0.05e9)
        out.append((t, keys.ODOMETRY, m.Odometry(stamp_ns=t, x_m=0.0, y_m=0.0, yaw_rad=0.0)))
        out.append((t, keys.PAN_TILT_STATE, m.PanTiltState(stamp_ns=t, pan_rad=0.0, tilt_rad=0.0)))
    for k in range(int(duration_s * 4.6)):
        ts = k / 4.6
        t = T0 + int(ts * 1e9)
        x, y = walker(ts)
        n = rng.normal(0, 0.02, 4)
        legs = [_leg(x + n[0], y + n[1], True), _leg(STANDER[0] + n[2], STANDER[1] + n[3], True)]
        out.append((t + 2_000_000, keys.LEG_PERCEPTS, m.LegPercepts(stamp_ns=t, scan_seq=k, percepts=tuple(legs))))
    for k in range(int(duration_s * 3.1)):
        ts = k / 3.1
        t = T0 + int(ts * 1e9)
        x, y = walker(ts)
        faces = (_face(x + rng.normal(0, 0.05), y, 1.72, "alice"),) if abs(math.atan2(y, x)) < 0.4 else ()
        out.append((t + 150_000_000, keys.FACE_PERCEPTS,
                    m.FacePercepts(stamp_ns=t, image_seq=k, percepts=faces)))
    out.sort(key=lambda e: (e[0], e[1].suffix))
    return out
