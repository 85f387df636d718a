"""Following the anchor of interest: a bearing/distance controller with laser obstacle avoidance.

Pure (no clock, no IO): the target, the laser points, the previous command and the elapsed time come
in as arguments. Each step chooses among candidate arcs (a small dynamic-window choice): every
candidate angular velocity is scored by the heading to the target after a short horizon, by the
free path along its arc (the swept circle of the robot footprint against the laser points, the
followed person's own legs excluded) and by its closeness to the plain controller's wish. The
speed along the chosen arc is scaled down within `slow_distance_m` of free path and is zero when
the free path is shorter than `stop_distance_m`; the robot never reverses (the laser looks forward).
Speed and acceleration limits are applied last, scaling the command along the chosen arc.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from anchorbot.common.stamped_series import StampedSeries
from anchorbot.services.base.laser_mount import DEFAULT_LASER_X_M, LaserMount


class FollowParams(BaseModel):
    """[base.follow]: follow distance, gains, limits and the obstacle-avoidance geometry."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    follow_distance_m: float = Field(1.0, gt=0.0, le=5.0, description="distance kept to the person")
    distance_deadband_m: float = Field(0.05, ge=0.0, description="no forward motion closer than this to the goal")
    distance_gain_per_s: float = Field(0.8, gt=0.0, description="linear speed per metre of distance error")
    bearing_gain_per_s: float = Field(1.5, gt=0.0, description="angular speed per radian of bearing")
    bearing_deadband_rad: float = Field(0.03, ge=0.0)
    turn_in_place_bearing_rad: float = Field(
        1.0, gt=0.0, le=math.pi, description="linear speed falls linearly to zero at this bearing (turn first)")
    max_linear_mps: float = Field(0.5, gt=0.0, le=2.0)
    max_angular_radps: float = Field(1.2, gt=0.0, le=4.0)
    max_linear_accel_mps2: float = Field(0.6, gt=0.0)
    max_linear_decel_mps2: float = Field(
        1.2, gt=0.0, description="braking assumed when capping the speed to stop within the free path")
    max_angular_accel_radps2: float = Field(3.0, gt=0.0)
    robot_radius_m: float = Field(0.26, gt=0.0, description="footprint circle (simulated robot: 0.26 m)")
    clearance_margin_m: float = Field(0.05, ge=0.0, description="added to the footprint for the swept corridor")
    stop_distance_m: float = Field(0.25, ge=0.0, description="free path shorter than this: no forward motion")
    slow_distance_m: float = Field(1.0, gt=0.0, description="free path shorter than this: slow down linearly")
    lookahead_m: float = Field(2.5, gt=0.0, description="free path is evaluated up to this arc length")
    horizon_s: float = Field(1.0, gt=0.0, description="time ahead at which the heading to the target is scored")
    n_arcs: int = Field(21, ge=3, le=201, description="candidate angular velocities in [-max, +max]")
    person_exclusion_radius_m: float = Field(
        0.45, ge=0.0, description="laser points this close to the target are its legs, not obstacles")
    laser_x_m: float = Field(DEFAULT_LASER_X_M, description=(
        "deprecated alias of [base.laser].x_m (the laser's full pose on the base lives there)"))
    heading_weight: float = Field(1.0, ge=0.0)
    clearance_weight: float = Field(0.6, ge=0.0)
    smooth_weight: float = Field(0.3, ge=0.0)
    trail: bool = Field(True, description="steer along the person's own trail (around what they walked "
                                          "around) instead of straight at them")
    trail_lookahead_m: float = Field(0.6, gt=0.0, description="steer at the trail point this far ahead")
    trail_spacing_m: float = Field(0.05, gt=0.0, description="distance between two trail points")
    trail_jump_m: float = Field(1.0, gt=0.0, description="a target this far from the trail's end restarts it")
    stale_legs_slowdown: bool = Field(False, description=(
        "slow down, then stop, when the followed person's legs were last seen long ago (the anchor's "
        "position is then a prediction, not a measurement)"))
    legs_slow_after_s: float = Field(0.5, ge=0.0, le=10.0, description=(
        "legs unseen longer than this: the speed falls linearly from full ..."))
    legs_stop_after_s: float = Field(1.5, gt=0.0, le=30.0, description="... to zero at this age: stopped")

    @model_validator(mode="after")
    def _zones(self) -> "FollowParams":
        if self.stop_distance_m >= self.slow_distance_m:
            raise ValueError("stop_distance_m must be below slow_distance_m")
        if self.legs_slow_after_s >= self.legs_stop_after_s:
            raise ValueError("legs_slow_after_s must be below legs_stop_after_s")
        return self

    @property
    def corridor_radius_m(self) -> float:
        return self.robot_radius_m + self.clearance_margin_m


@dataclass(frozen=True)
class Target:
    """The followed person relative to the robot now (REP 103: bearing CCW, 0 straight ahead)."""

    bearing_rad: float
    distance_m: float

    @property
    def xy(self) -> tuple[float, float]:
        return self.distance_m * math.cos(self.bearing_rad), self.distance_m * math.sin(self.bearing_rad)


@dataclass(frozen=True)
class FollowCommand:
    """One controller output, with why (for the record and Health)."""

    linear_mps: float
    angular_radps: float
    reason: str  # "follow", "slow", "blocked", "at-distance", "no-target", "turn", "stale"
    free_path_m: float = math.inf


STOP = FollowCommand(0.0, 0.0, "no-target")


def scan_points(ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float,
                laser_x_m: float = 0.0, mount: LaserMount | None = None) -> np.ndarray:
    """(N, 2) obstacle points in the robot frame from one scan; no-return beams dropped. The laser
    sits at `mount` on the base (its full pose); without one, `laser_x_m` straight ahead."""
    r = np.asarray(ranges_m, dtype=np.float64)
    a = np.asarray(angles_rad, dtype=np.float64)
    ok = np.isfinite(r) & (r > max(range_min_m, 1e-3)) & (r < range_max_m)
    r, a = r[ok], a[ok]
    if mount is None:
        mount = LaserMount(x_m=laser_x_m)
    x, y = mount.points_to_base(r * np.cos(a), r * np.sin(a))
    return np.stack([x, y], axis=1)


def exclude_target(points: np.ndarray, target: Target | None, radius_m: float) -> np.ndarray:
    """The points that are not the followed person's own legs."""
    if target is None or radius_m <= 0 or len(points) == 0:
        return points
    tx, ty = target.xy
    return points[np.hypot(points[:, 0] - tx, points[:, 1] - ty) > radius_m]


def free_paths(points: np.ndarray, curvatures: np.ndarray, radius_m: float, horizon_m: float,
               contact_radius_m: float | None = None) -> np.ndarray:
    """Arc length each forward arc (curvature 1/m, + left) can travel before the corridor circle of
    radius_m touches a point, capped at horizon_m. A point within contact_radius_m (the bare
    footprint; default radius_m) blocks every arc; a point already within the corridor margin
    blocks the arcs that bring the robot closer to it and not those leading away."""
    k = np.atleast_1d(np.asarray(curvatures, dtype=np.float64))
    out = np.full(k.shape, float(horizon_m))
    if len(points) == 0:
        return out
    contact = radius_m if contact_radius_m is None else min(contact_radius_m, radius_m)
    x, y = points[:, 0], points[:, 1]
    dist = np.hypot(x, y)
    if np.any(dist <= contact):
        return np.zeros(k.shape)
    band = dist <= radius_m
    if np.any(band):
        bx, by, bd = x[band], y[band], dist[band]
        step_m = 0.02
        for i, kappa in enumerate(k):
            if abs(kappa) < 1e-9:
                px, py = step_m, 0.0
            else:
                px, py = math.sin(kappa * step_m) / kappa, (1 - math.cos(kappa * step_m)) / kappa
            if np.any(np.hypot(bx - px, by - py) < bd):
                out[i] = 0.0
        x, y = x[~band], y[~band]
    r2 = radius_m * radius_m
    for i, kappa in enumerate(k):
        if out[i] == 0.0:
            continue
        if abs(kappa) < 1e-3:  # straight
            hit = (np.abs(y) < radius_m) & (x > 0)
            if np.any(hit):
                s = x[hit] - np.sqrt(r2 - y[hit] ** 2)
                out[i] = min(out[i], float(np.min(s)))
            continue
        big_r = 1.0 / kappa
        a = abs(big_r)
        rho = np.hypot(x, y - big_r)
        hit = np.abs(rho - a) < radius_m
        if not np.any(hit):
            continue
        phi = np.arctan2(y[hit] - big_r, x[hit])
        if big_r > 0:  # left turn: counter-clockwise about the centre, start at -pi/2
            travelled = np.mod(phi + math.pi / 2, 2 * math.pi)
        else:
            travelled = np.mod(math.pi / 2 - phi, 2 * math.pi)
        rh = rho[hit]
        cos_d = np.clip((a * a + rh * rh - r2) / (2 * a * np.maximum(rh, 1e-9)), -1.0, 1.0)
        s = (travelled - np.arccos(cos_d)) * a
        s = s[s >= 0]
        if len(s):
            out[i] = min(out[i], float(np.min(s)))
    return np.clip(out, 0.0, horizon_m)


def _arc_pose(v: float, w: float, t: float) -> tuple[float, float, float]:
    if abs(w) < 1e-9:
        return v * t, 0.0, 0.0
    th = w * t
    return v / w * math.sin(th), v / w * (1 - math.cos(th)), th


def _bearing_from(pose: tuple[float, float, float], tx: float, ty: float) -> float:
    x, y, th = pose
    b = math.atan2(ty - y, tx - x) - th
    return math.atan2(math.sin(b), math.cos(b))


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def desired_twist(target: Target, p: FollowParams, steer: Target | None = None) -> tuple[float, float]:
    """The plain controller: proportional on distance error (to the target) and bearing (to the
    steering point, default the target), turning first when far off."""
    b = (steer or target).bearing_rad
    err = target.distance_m - p.follow_distance_m
    v = p.distance_gain_per_s * err if err > p.distance_deadband_m else 0.0
    v *= _clip(1.0 - abs(b) / p.turn_in_place_bearing_rad, 0.0, 1.0)
    w = p.bearing_gain_per_s * b if abs(b) > p.bearing_deadband_rad else 0.0
    return _clip(v, 0.0, p.max_linear_mps), _clip(w, -p.max_angular_radps, p.max_angular_radps)


def choose_arc(target: Target, points: np.ndarray, p: FollowParams, steer: Target | None = None) -> FollowCommand:
    """The best candidate arc toward the target (heading scored at the steering point, default the
    target) among the obstacles (before acceleration limits)."""
    v_des, w_des = desired_twist(target, p, steer)
    obstacles = exclude_target(points, target, p.person_exclusion_radius_m)
    radius = p.corridor_radius_m
    if v_des <= 0.0:
        free = float(free_paths(obstacles, np.array([0.0]), radius, p.lookahead_m, p.robot_radius_m)[0])
        return FollowCommand(0.0, w_des, "at-distance" if w_des == 0.0 else "turn", free)
    ws = np.unique(np.append(np.linspace(-p.max_angular_radps, p.max_angular_radps, p.n_arcs), w_des))
    free = free_paths(obstacles, ws / v_des, radius, p.lookahead_m, p.robot_radius_m)
    tx, ty = (steer or target).xy
    best: tuple[float, FollowCommand] | None = None
    span = p.slow_distance_m - p.stop_distance_m
    for w, f in zip(ws, free):
        scale = _clip((f - p.stop_distance_m) / span, 0.0, 1.0)
        # also never faster than what stops within the free path beyond the stop distance
        v = min(v_des * scale, math.sqrt(2 * p.max_linear_decel_mps2 * max(f - p.stop_distance_m, 0.0)))
        t = p.horizon_s if v <= 0 else min(p.horizon_s, f / max(v, 1e-9))
        heading = 1.0 - abs(_bearing_from(_arc_pose(v, float(w), t), tx, ty)) / math.pi
        clearance = min(f, p.lookahead_m) / p.lookahead_m
        smooth = 1.0 - abs(float(w) - w_des) / (2 * p.max_angular_radps)
        progress = v / p.max_linear_mps  # prefer arcs that let us move
        score = (p.heading_weight * heading + p.clearance_weight * clearance + p.smooth_weight * smooth
                 + 0.5 * progress)
        reason = "follow" if scale >= 1.0 else "slow" if v > 0 else "blocked"
        cmd = FollowCommand(v, float(w), reason, float(f))
        if best is None or score > best[0] + 1e-12:
            best = (score, cmd)
    assert best is not None
    return best[1]


def limit(cmd: FollowCommand, prev_linear: float, prev_angular: float, dt_s: float,
          p: FollowParams) -> FollowCommand:
    """Speed and acceleration limits against the previous command, keeping the chosen arc.

    The command is scaled along its own curvature (v and w together) until the linear and angular
    acceleration limits hold, so the robot drives the arc whose free path was checked; if no
    forward speed fits (the previous turn was the other way), it turns in place (always collision
    free for a circular footprint). Slowing down is never limited: the drives ramp it themselves.
    """
    dt = _clip(dt_s, 0.0, 0.5)
    v = _clip(cmd.linear_mps, 0.0, p.max_linear_mps)
    w = _clip(cmd.angular_radps, -p.max_angular_radps, p.max_angular_radps)
    dw = p.max_angular_accel_radps2 * dt
    if v > 0.0:
        hi = 1.0
        v_cap = max(prev_linear, 0.0) + p.max_linear_accel_mps2 * dt
        if v > v_cap:
            hi = v_cap / v
        lo = 0.0
        if w != 0.0:
            a, b = (prev_angular - dw) / w, (prev_angular + dw) / w
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        elif abs(prev_angular) > dw:
            hi = 0.0  # cannot stop turning in one step: do not drive straight yet
        if hi > 0.0 and lo <= hi:
            return FollowCommand(v * hi, w * hi, cmd.reason, cmd.free_path_m)
        v = 0.0
    return FollowCommand(0.0, _clip(w, prev_angular - dw, prev_angular + dw),
                         cmd.reason if v > 0 or cmd.linear_mps == 0.0 else "turn", cmd.free_path_m)


def freshness_scale(legs_age_s: float | None, p: FollowParams) -> float:
    """Speed factor for a target whose legs were last seen legs_age_s ago: 1 up to legs_slow_after_s,
    falling linearly to 0 at legs_stop_after_s. 1 when the slowdown is off or the age is unknown
    (None: the anchor carries no legs stamp)."""
    if not p.stale_legs_slowdown or legs_age_s is None or legs_age_s <= p.legs_slow_after_s:
        return 1.0
    return _clip((p.legs_stop_after_s - legs_age_s) / (p.legs_stop_after_s - p.legs_slow_after_s), 0.0, 1.0)


def follow_step(target: Target | None, points: np.ndarray, prev_linear: float, prev_angular: float,
                dt_s: float, p: FollowParams, steer: Target | None = None,
                legs_age_s: float | None = None) -> FollowCommand:
    """One control step: no target -> stop; else the best arc (steering at `steer` if given), limited.
    A target whose legs were last seen legs_age_s ago is approached slower along the same arc (v and
    w scaled together), and not at all once stale (freshness_scale); reason "stale"."""
    if target is None:
        return limit(STOP, prev_linear, prev_angular, dt_s, p)
    scale = freshness_scale(legs_age_s, p)
    if scale <= 0.0:
        return limit(FollowCommand(0.0, 0.0, "stale"), prev_linear, prev_angular, dt_s, p)
    cmd = choose_arc(target, points, p, steer)
    if scale < 1.0:
        cmd = FollowCommand(cmd.linear_mps * scale, cmd.angular_radps * scale, "stale", cmd.free_path_m)
    return limit(cmd, prev_linear, prev_angular, dt_s, p)


class Trail:
    """The followed person's recent positions (odometry frame), so the robot drives where the
    person walked (around P2, through the door) instead of cutting the corner straight at them."""

    def __init__(self, spacing_m: float = 0.05, jump_m: float = 1.0, max_points: int = 400):
        self.spacing_m, self.jump_m, self.max_points = spacing_m, jump_m, max_points
        self.points: list[tuple[float, float]] = []

    def add(self, x_m: float, y_m: float) -> None:
        if self.points:
            lx, ly = self.points[-1]
            d = math.hypot(x_m - lx, y_m - ly)
            if d > self.jump_m:
                self.points = []
            elif d < self.spacing_m:
                return
        self.points.append((x_m, y_m))
        del self.points[:-self.max_points]

    def clear(self) -> None:
        self.points = []

    def steer_point(self, robot_x_m: float, robot_y_m: float, lookahead_m: float) -> tuple[float, float] | None:
        """The first trail point at least lookahead_m from the robot after the nearest one (points
        before the nearest are dropped: the robot has passed them); None when the trail is empty."""
        if not self.points:
            return None
        pts = np.asarray(self.points)
        d = np.hypot(pts[:, 0] - robot_x_m, pts[:, 1] - robot_y_m)
        nearest = int(np.argmin(d))
        if nearest > 0:
            del self.points[:nearest]
            d = d[nearest:]
            pts = pts[nearest:]
        ahead = np.nonzero(d >= lookahead_m)[0]
        return tuple(pts[ahead[0]]) if len(ahead) else tuple(pts[-1])


# ---------------------------------------------------------------- robot motion since the stamp


class PoseHistory:
    """Recent odometry poses (stamp_ns, x, y, yaw), to move a target seen at its stamp to now: a
    StampedSeries that drops late poses (odometry is monotonic; a late or repeated one is counted)
    and answers nothing for a stamp older than it holds, the newest pose for one after it."""

    def __init__(self, horizon_ns: int = 3_000_000_000):
        self.horizon_ns = horizon_ns
        self._series: StampedSeries[tuple[float, float, float]] = StampedSeries(
            horizon_ns, late="drop", before="none", after="clamp")

    def __len__(self) -> int:
        return len(self._series)

    def add(self, stamp_ns: int, x_m: float, y_m: float, yaw_rad: float) -> None:
        self._series.add(stamp_ns, (x_m, y_m, yaw_rad))

    def latest(self) -> tuple[int, float, float, float] | None:
        last = self._series.latest()
        return None if last is None else (last[0], *last[1])

    def at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """Pose at stamp_ns (linear interpolation; the newest pose after it); None if empty or too old.
        At a stored stamp other than the newest it interpolates with weight 1 from the pose before
        (0 at the oldest), as this class always did: the same bits as before the StampedSeries."""
        s = self._series
        lk = s.lookup(stamp_ns)
        if lk.older is None:
            return None
        if lk.kind == "after" or (lk.kind == "exact" and lk.index == len(s) - 1):
            return lk.older
        if lk.kind == "exact":
            prev, cur = s.value_before(lk.index), lk.newer
            f = 1.0 if lk.index > 0 else 0.0
        else:
            prev, cur, f = lk.older, lk.newer, lk.weight
        assert cur is not None
        dyaw = math.atan2(math.sin(cur[2] - prev[2]), math.cos(cur[2] - prev[2]))
        return (prev[0] + f * (cur[0] - prev[0]), prev[1] + f * (cur[1] - prev[1]), prev[2] + f * dyaw)


def target_now(bearing_rad: float, distance_m: float, pose_then: tuple[float, float, float] | None,
               pose_now: tuple[float, float, float] | None) -> Target:
    """The target seen at pose_then (robot frame), expressed relative to the robot at pose_now."""
    if pose_then is None or pose_now is None:
        return Target(bearing_rad, distance_m)
    x0, y0, th0 = pose_then
    x1, y1, th1 = pose_now
    lx, ly = distance_m * math.cos(bearing_rad), distance_m * math.sin(bearing_rad)
    ox, oy = x0 + lx * math.cos(th0) - ly * math.sin(th0), y0 + lx * math.sin(th0) + ly * math.cos(th0)
    dx, dy = ox - x1, oy - y1
    rx, ry = dx * math.cos(th1) + dy * math.sin(th1), -dx * math.sin(th1) + dy * math.cos(th1)
    return Target(math.atan2(ry, rx), math.hypot(rx, ry))
