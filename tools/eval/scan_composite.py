"""Compositing real people into real laser scans, per beam, nearest return wins (occlusion is real).

The real-data development suite (tools/eval/dev_suite.py) builds multi-person sequences from recordings
of one person each: the person's own returns are cut out of a labelled scan, moved to where the
suite wants them and drawn into a leg-free background scan. Everything here is pure numpy on arrays
(laser frame: x ahead, y left, metres; bearings counter-clockwise from x, radians); no files.

API (others import it; keep it stable):
  person_points(ranges_m, angles_rad, legs_xy, radius_m=0.25) -> (k, 2)
      the real returns of a labelled person: scan points within radius_m of any labelled leg of
      that scan, in beam order.
  place(points_xy, from_xy, to_xy) -> (k, 2)
      a rigid move of a person's points from where they were recorded (from_xy, e.g. the label) to
      a new position, such that the sensor sees the same side: rotate about the sensor by the bearing
      change, then shift along the new line of sight by the range change. The shape in the person's
      (radial, tangential) frame is unchanged: the legs look as the laser saw them, only from another
      bearing and distance.
  insert(ranges_m, angles_rad, points_xy, range_max_m, connect=None, max_gap_m=0.1) -> ranges
      draws points into a scan: each point goes to the beam its bearing falls in (points outside the
      field of view or beyond range_max_m are dropped) and consecutive points of one contour (closer
      than max_gap_m; or the explicit `connect` mask) are joined by a segment that every beam
      between them hits (ray-segment intersection), so a leg moved closer than it was recorded is
      solid, not striped. Per beam the nearest of background and insert wins. No-return beams
      (NaN, inf, 0, >= range_max_m) in the background are treated as empty and come back as inf.
  cast(angles_rad, points_xy, connect, range_max_m) -> ranges
      the ranges seen along the beams `angles_rad` of the points and segments alone (inf = none).
  scan_points(ranges_m, angles_rad, range_min_m, range_max_m, max_gap_m, gap_per_m=0) -> (pts, connect)
      a scan as a polyline: valid returns in beam order and which neighbours form one surface
      (adjacent beams, both valid, apart less than max_gap_m + gap_per_m * range).
  resample(ranges_m, angles_rad, new_angles_rad, range_min_m, range_max_m, ...) -> ranges
      a scan in another beam layout by casting the new beams against its polyline.
  transform_scan(ranges_m, angles_rad, from_pose, to_pose, range_min_m, range_max_m,
                 new_angles_rad=None, max_gap_m=0.2, gap_per_m=0) -> ranges
      a scan recorded by the laser at from_pose as the laser at to_pose (and new_angles_rad) would
      see the same surfaces: its polyline moved into the new frame and cast (surfaces it did not
      see stay empty; combine several neighbouring scans with np.minimum to fill them).
  to_world(xy, pose) / to_local(xy, pose) / transform_points(xy, from_pose, to_pose)
      2D rigid transforms with poses (x_m, y_m, yaw_rad) of the laser in the world/odometry frame:
      the moving-robot sequences place people in the world frame and convert them into the laser
      frame at each scan's pose; backgrounds from a moving robot are re-rendered at poses between
      recorded scans by transforming neighbouring scans' polylines (see tools/eval/dev_suite.py).

Beam layouts: a background keeps its own layout (negative_2: 768 beams over 270 deg; the stationary
demo: 512 over 180 deg). The Intel log's 1 deg beams are coarse; the dev suite re-renders it at the
robot's layout (361 beams over 180 deg at 0.5 deg) by casting those beams against the polylines of
the recorded scans, so surfaces stay surfaces (no every-other-beam gaps).
"""
from __future__ import annotations

import numpy as np

from anchorbot.common.angle import wrap_angle

Pose = tuple[float, float, float]


# ---------------------------------------------------------------------------------------- frames
def wrap(a):
    """Angles into [-pi, pi)."""
    return wrap_angle(np.asarray(a, dtype=np.float64))


def to_world(xy: np.ndarray, pose: Pose) -> np.ndarray:
    """Points (k, 2) in the frame at `pose` (x, y, yaw in the world frame) into the world frame."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.column_stack([pose[0] + c * xy[:, 0] - s * xy[:, 1], pose[1] + s * xy[:, 0] + c * xy[:, 1]])


def to_local(xy: np.ndarray, pose: Pose) -> np.ndarray:
    """World points (k, 2) into the frame at `pose` (the inverse of to_world)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = xy[:, 0] - pose[0], xy[:, 1] - pose[1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy])


def transform_points(xy: np.ndarray, from_pose: Pose, to_pose: Pose) -> np.ndarray:
    """Points seen from the laser at from_pose as the laser at to_pose sees them."""
    return to_local(to_world(xy, from_pose), to_pose)


# ---------------------------------------------------------------------------------------- people
def valid_returns(ranges_m: np.ndarray, range_min_m: float = 0.0, range_max_m: float = np.inf) -> np.ndarray:
    """Mask of beams with a return: finite, > 0, >= range_min_m and < range_max_m."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r > 0) & (r >= range_min_m) & (r < range_max_m)


def person_points(ranges_m: np.ndarray, angles_rad: np.ndarray, legs_xy: np.ndarray,
                  radius_m: float = 0.25) -> np.ndarray:
    """The returns (k, 2, laser frame, beam order) within radius_m of any labelled leg centre."""
    r = np.asarray(ranges_m, dtype=np.float64)
    legs = np.asarray(legs_xy, dtype=np.float64).reshape(-1, 2)
    ok = valid_returns(r)
    if not ok.any() or len(legs) == 0:
        return np.zeros((0, 2))
    a = np.asarray(angles_rad, dtype=np.float64)[ok]
    p = np.column_stack([r[ok] * np.cos(a), r[ok] * np.sin(a)])
    d2 = ((p[:, None, :] - legs[None, :, :]) ** 2).sum(axis=2)
    return p[d2.min(axis=1) <= radius_m * radius_m]


def place(points_xy: np.ndarray, from_xy, to_xy) -> np.ndarray:
    """Move points rigidly from from_xy to to_xy keeping the side the sensor sees (see module doc)."""
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    fx, fy = float(from_xy[0]), float(from_xy[1])
    tx, ty = float(to_xy[0]), float(to_xy[1])
    rf, rt = np.hypot(fx, fy), np.hypot(tx, ty)
    if rf <= 0 or rt <= 0:
        return p + np.array([tx - fx, ty - fy])
    db = np.arctan2(ty, tx) - np.arctan2(fy, fx)
    c, s = np.cos(db), np.sin(db)
    rot = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    # the rotated from_xy lies on the line of sight to to_xy; shift along it by the range change
    return rot + (rt - rf) * np.array([tx, ty]) / rt


# ---------------------------------------------------------------------------------------- casting
def _layout(angles_rad: np.ndarray) -> tuple[float, float, int]:
    a = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    if len(a) < 2:
        raise ValueError(f"a beam layout needs >= 2 beams, got {len(a)}")
    inc = (a[-1] - a[0]) / (len(a) - 1)
    if not inc > 0:
        raise ValueError("beam angles must increase")
    return float(a[0]), float(inc), len(a)


def contour_links(points_xy: np.ndarray, max_gap_m: float = 0.1) -> np.ndarray:
    """(k-1,) which consecutive points are one contour: closer than max_gap_m."""
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros(0, dtype=bool)
    return np.hypot(*(p[1:] - p[:-1]).T) < max_gap_m


def cast(angles_rad: np.ndarray, points_xy: np.ndarray, connect: np.ndarray | None,
         range_max_m: float) -> np.ndarray:
    """Ranges along the beams of points (binned to the beam their bearing falls in) and of the
    segments between consecutive points where connect is true; inf where nothing; beyond
    range_max_m is nothing."""
    a0, inc, n = _layout(angles_rad)
    out = np.full(n, np.inf)
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return out
    fin = np.isfinite(p).all(axis=1)
    r = np.hypot(p[:, 0], p[:, 1])
    b = np.arctan2(p[:, 1], p[:, 0])
    # bearings relative to the first beam, unwrapped into [a0 - pi, a0 + pi) so a 270 deg FOV works
    rel = wrap(b - a0 - np.pi) + np.pi  # [0, 2 pi)
    idx = np.floor(rel / inc + 0.5).astype(np.int64)
    ok = fin & (r > 0) & (r < range_max_m) & (idx >= 0) & (idx < n)
    np.minimum.at(out, idx[ok], r[ok])
    if connect is not None and len(p) >= 2:
        con = np.asarray(connect, dtype=bool).reshape(-1)
        if len(con) != len(p) - 1:
            raise ValueError(f"connect has {len(con)} entries for {len(p)} points (expected k-1)")
        j = np.flatnonzero(con & fin[:-1] & fin[1:] & (r[:-1] > 0) & (r[1:] > 0))
        if len(j):
            ra, rb = rel[j], rel[j + 1]
            span = wrap(rb - ra)  # signed, shorter way round
            keep = np.abs(span) < np.pi / 2
            j, ra, span = j[keep], ra[keep], span[keep]
            lo = np.minimum(ra, ra + span)
            hi = np.maximum(ra, ra + span)
            i0 = np.maximum(np.ceil(lo / inc).astype(np.int64), 0)
            i1 = np.minimum(np.floor(hi / inc).astype(np.int64), n - 1)
            cnt = np.maximum(i1 - i0 + 1, 0)
            if cnt.sum():
                seg = np.repeat(np.arange(len(j)), cnt)
                beam = i0[seg] + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
                pa, pb = p[j[seg]], p[j[seg] + 1]
                d = pb - pa
                ang = a0 + inc * beam
                ux, uy = np.cos(ang), np.sin(ang)
                den = ux * d[:, 1] - uy * d[:, 0]
                num = pa[:, 0] * d[:, 1] - pa[:, 1] * d[:, 0]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = num / den
                good = np.isfinite(t) & (t > 0) & (t < range_max_m)
                np.minimum.at(out, beam[good], t[good])
    return out


def insert(ranges_m: np.ndarray, angles_rad: np.ndarray, points_xy: np.ndarray, range_max_m: float,
           connect: np.ndarray | None = None, max_gap_m: float = 0.1) -> np.ndarray:
    """The background scan with the points drawn in, nearest return per beam (see module doc)."""
    bg = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    if len(bg) != len(np.asarray(angles_rad).reshape(-1)):
        raise ValueError(f"{len(bg)} ranges for {len(np.asarray(angles_rad).reshape(-1))} beam angles")
    clean = np.where(valid_returns(bg, 0.0, range_max_m), bg, np.inf)
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if connect is None:
        connect = contour_links(p, max_gap_m)
    return np.minimum(clean, cast(angles_rad, p, connect, range_max_m))


# ---------------------------------------------------------------------------------------- scans
def scan_points(ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float,
                max_gap_m: float = 0.2, gap_per_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A scan as a polyline: returns (k, 2) in beam order and (k-1,) links between neighbours that
    are adjacent beams, both valid and apart less than max_gap_m + gap_per_m * range."""
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    a = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    ok = valid_returns(r, range_min_m, range_max_m)
    i = np.flatnonzero(ok)
    p = np.column_stack([r[i] * np.cos(a[i]), r[i] * np.sin(a[i])])
    if len(i) < 2:
        return p, np.zeros(max(len(i) - 1, 0), dtype=bool)
    gap = np.hypot(*(p[1:] - p[:-1]).T)
    lim = max_gap_m + gap_per_m * np.minimum(r[i[1:]], r[i[:-1]])
    return p, (np.diff(i) == 1) & (gap < lim)


def resample(ranges_m: np.ndarray, angles_rad: np.ndarray, new_angles_rad: np.ndarray, range_min_m: float,
             range_max_m: float, max_gap_m: float = 0.2, gap_per_m: float = 0.0) -> np.ndarray:
    """The scan seen along other beams (its polyline cast along new_angles_rad); inf = no return."""
    p, con = scan_points(ranges_m, angles_rad, range_min_m, range_max_m, max_gap_m, gap_per_m)
    return cast(new_angles_rad, p, con, range_max_m)


def transform_scan(ranges_m: np.ndarray, angles_rad: np.ndarray, from_pose: Pose, to_pose: Pose,
                   range_min_m: float, range_max_m: float, new_angles_rad: np.ndarray | None = None,
                   max_gap_m: float = 0.2, gap_per_m: float = 0.0) -> np.ndarray:
    """The scan taken at from_pose re-rendered at to_pose (world-frame laser poses); inf = none."""
    p, con = scan_points(ranges_m, angles_rad, range_min_m, range_max_m, max_gap_m, gap_per_m)
    beams = angles_rad if new_angles_rad is None else new_angles_rad
    return cast(beams, transform_points(p, from_pose, to_pose), con, range_max_m)
