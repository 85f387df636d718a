"""Simulated people: two swinging legs at laser height, a torso, a head with a face, an identity
and a gaze direction; the guide P1's script of the experiment and standing bystanders (paper 7).

Pure: randomness is drawn from the Generator given at construction; step() takes the time step and
the robot position and uses no randomness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anchorbot.common.angle import wrap_angle

LEG_RADIUS_M = 0.06
BODY_RADIUS_M = 0.20  # torso footprint, for collisions
HEAD_HALF_WIDTH_M = 0.08
HEAD_HALF_HEIGHT_M = 0.115


@dataclass
class Person:
    """Kinematic state of one person in the world frame."""

    person_id: str
    name: str
    x_m: float
    y_m: float
    yaw_rad: float  # body heading
    height_m: float = 1.75
    gaze_rad: float = 0.0  # head direction in the world frame
    speed_mps: float = 0.0
    move_dir_rad: float = 0.0  # direction of the last motion (the legs swing along it)
    phase_rad: float = 0.0  # gait phase
    leg_half_sep_m: float = 0.085  # half the distance between the leg centres
    sway_m: tuple[float, float] = (0.0, 0.0)  # momentary offset of a standing person
    looking_at_robot: bool = False
    torso_rgb: tuple[int, int, int] = (60, 70, 140)
    skin_rgb: tuple[int, int, int] = (205, 150, 122)
    hair_rgb: tuple[int, int, int] = (50, 38, 30)

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x_m + self.sway_m[0], self.y_m + self.sway_m[1]])

    def legs_xy(self) -> np.ndarray:
        """Centres of the two leg circles at 0.30 m height, shape (2, 2).

        The legs stand leg_half_sep_m either side of the body axis; while walking they swing in
        antiphase along the direction of motion with a stride that grows with the speed."""
        cx, cy = self.xy
        lat = np.array([-math.sin(self.yaw_rad), math.cos(self.yaw_rad)])
        fwd = np.array([math.cos(self.move_dir_rad), math.sin(self.move_dir_rad)])
        swing = stride_amplitude_m(self.speed_mps) * math.sin(self.phase_rad)
        left = np.array([cx, cy]) + self.leg_half_sep_m * lat + swing * fwd
        right = np.array([cx, cy]) - self.leg_half_sep_m * lat - swing * fwd
        return np.stack([left, right])

    def head_xyz(self) -> np.ndarray:
        """Centre of the head (the face centre is at this height)."""
        x, y = self.xy
        return np.array([x, y, self.height_m - 0.13])


def cadence_hz(speed_mps: float) -> float:
    """Gait cycles per second: slow walkers take short, slow steps (about 0.7 Hz at 0.1 m/s,
    1 Hz at 1 m/s for a full left-right cycle)."""
    return 0.55 + 0.45 * min(max(speed_mps, 0.0), 1.5) ** 0.5


def stride_amplitude_m(speed_mps: float) -> float:
    """Forward excursion of a leg at 0.30 m height from the body axis (half a stride there)."""
    if speed_mps <= 1e-3:
        return 0.0
    stride = speed_mps / cadence_hz(speed_mps) / 2  # one step = half a gait cycle
    return min(0.5 * stride * 0.67 + 0.04 * min(1.0, speed_mps / 0.05), 0.25)  # 0.30 m is two thirds of the way down from the hip


def _advance_gait(p: Person, dt_s: float) -> None:
    if p.speed_mps > 1e-3:
        p.phase_rad = (p.phase_rad + 2 * math.pi * cadence_hz(p.speed_mps) * dt_s) % (2 * math.pi)
    else:
        # legs come together at rest: let the phase decay towards 0 or pi (side by side)
        target = 0.0 if math.cos(p.phase_rad) >= 0 else math.pi
        p.phase_rad += (target - p.phase_rad) * min(1.0, 3.0 * dt_s)


def gaze_schedule(rng: np.random.Generator, look_fraction: float, duration_s: float = 900.0,
                  mean_cycle_s: float = 6.0) -> np.ndarray:
    """Alternating intervals (start_s, end_s) in which a person looks at the robot; on average
    look_fraction of the time, cycles of exponential length around mean_cycle_s."""
    out = []
    t = 0.0
    look_mean = max(0.5, look_fraction * mean_cycle_s)
    away_mean = max(0.5, (1 - look_fraction) * mean_cycle_s)
    looking = True
    while t < duration_s:
        d = float(rng.exponential(look_mean if looking else away_mean)) + 0.4
        if looking:
            out.append((t, t + d))
        t += d
        looking = not looking
    return np.array(out, dtype=np.float64).reshape(-1, 2)


def in_schedule(schedule: np.ndarray, t_s: float) -> bool:
    i = int(np.searchsorted(schedule[:, 0], t_s, side="right")) - 1
    return i >= 0 and t_s < schedule[i, 1]


def bearing(from_xy, to_xy) -> float:
    return math.atan2(to_xy[1] - from_xy[1], to_xy[0] - from_xy[0])


def update_looking(p: Person, robot_xy) -> None:
    p.looking_at_robot = abs(wrap_angle(p.gaze_rad - bearing(p.xy, robot_xy))) < math.radians(20.0)


@dataclass
class GuideParams:
    """P1's behaviour: cruise speed, when to wait for the robot, how often to look at it."""

    cruise_mps: float = 0.18
    accel_mps2: float = 0.4
    turn_radps: float = 1.8
    approach_stop_m: float = 0.80
    pause_s: float = 2.5
    wait_far_m: float = 1.8
    resume_near_m: float = 1.35
    waypoint_tol_m: float = 0.15
    look_fraction: float = 0.6
    speed_wobble: float = 0.12  # relative slow speed modulation
    wobble_period_s: float = 7.0
    wobble_phase: float = 0.0


@dataclass
class Guide:
    """P1 (paper 7): walks to the robot until closer than approach_stop_m, pauses there looking at
    the camera to become the person of interest, then guides it along the route around P2 and out
    of the door; stops and waits (facing the robot) when the robot falls behind wait_far_m."""

    person: Person
    route_xy_m: np.ndarray
    params: GuideParams
    schedule: np.ndarray
    state: str = "approach"  # approach, pause, (leave, away, return,) guide, wait, done
    waypoint: int = 0
    state_since_s: float = 0.0
    t_s: float = 0.0
    walked_m: float = 0.0
    guided_m: float = 0.0
    waits: int = 0
    wait_s: float = 0.0
    # setup 3 (beyond the paper): after the first pause P1 walks `leave_xy_m` out of the door, stays
    # away for away_s, walks `return_xy_m` back in, approaches the robot again and then guides it
    leave_xy_m: np.ndarray | None = None
    away_s: float = 0.0
    return_xy_m: np.ndarray | None = None
    leave_mps: float = 0.35
    returned: bool = False
    aux_waypoint: int = 0

    def step(self, dt_s: float, robot_xy) -> None:
        p, q = self.person, self.params
        self.t_s += dt_s
        dist_robot = float(np.hypot(*(np.asarray(robot_xy) - p.xy)))
        target_speed = 0.0
        goal = None
        if self.state == "pause" and self.leave_xy_m is not None and not self.returned \
                and self.t_s - self.state_since_s >= q.pause_s:
            self._enter("leave")
            self.aux_waypoint = 0
        if self.state == "away" and self.t_s - self.state_since_s >= self.away_s:
            self._enter("return")
            self.aux_waypoint = 0
        if self.state in ("leave", "return"):
            route = self.leave_xy_m if self.state == "leave" else self.return_xy_m
            assert route is not None
            while self.aux_waypoint < len(route) and np.hypot(*(route[self.aux_waypoint] - p.xy)) <= q.waypoint_tol_m:
                self.aux_waypoint += 1
            if self.state == "return" and dist_robot <= q.approach_stop_m:
                self.aux_waypoint = len(route)  # the robot waits in the way: stop in front of it, not walk through it
            if self.aux_waypoint >= len(route):
                if self.state == "leave":
                    self._enter("away")
                else:
                    self.returned = True
                    self._enter("approach")
            else:
                goal = route[self.aux_waypoint]
                target_speed = self.leave_mps
                if self.state == "return":  # as when approaching: slow down to stop at approach_stop_m
                    target_speed = min(target_speed, max(0.05, dist_robot - q.approach_stop_m))
        if self.state == "approach":
            if dist_robot <= q.approach_stop_m:
                self._enter("pause")
            else:
                goal = np.asarray(robot_xy, dtype=float)
                # slow down close to the robot so it stops at approach_stop_m
                target_speed = min(q.cruise_mps, max(0.05, dist_robot - q.approach_stop_m))
        if self.state == "pause" and self.t_s - self.state_since_s >= q.pause_s:
            self._enter("guide")
        if self.state == "guide" and dist_robot > q.wait_far_m:
            self._enter("wait")
            self.waits += 1
        elif self.state == "wait" and dist_robot < q.resume_near_m:
            self._enter("guide")
        if self.state == "wait":
            self.wait_s += dt_s
        if self.state == "guide":
            while self.waypoint < len(self.route_xy_m):
                w = self.route_xy_m[self.waypoint]
                # back from leaving (setup 3), a waypoint where the robot stands is not walked to
                if np.hypot(*(w - p.xy)) > q.waypoint_tol_m and not (
                        self.returned and np.hypot(*(w - np.asarray(robot_xy))) < q.approach_stop_m):
                    break
                self.waypoint += 1
            if self.waypoint >= len(self.route_xy_m):
                self._enter("done")
            else:
                goal = self.route_xy_m[self.waypoint]
                wob = 1 + q.speed_wobble * math.sin(2 * math.pi * self.t_s / q.wobble_period_s + q.wobble_phase)
                target_speed = q.cruise_mps * wob
        # speed with limited acceleration, heading with limited turn rate
        dv = np.clip(target_speed - p.speed_mps, -q.accel_mps2 * dt_s, q.accel_mps2 * dt_s)
        p.speed_mps = max(0.0, p.speed_mps + float(dv))
        if goal is not None:
            want = bearing(p.xy, goal)
            turn = np.clip(wrap_angle(want - p.yaw_rad), -q.turn_radps * dt_s, q.turn_radps * dt_s)
            p.yaw_rad = wrap_angle(p.yaw_rad + float(turn))
            # a sharp turn slows the walk down
            if abs(wrap_angle(want - p.yaw_rad)) > math.radians(60):
                p.speed_mps *= 0.5
        elif self.state in ("pause", "wait"):
            want = bearing(p.xy, robot_xy)
            turn = np.clip(wrap_angle(want - p.yaw_rad), -q.turn_radps * dt_s, q.turn_radps * dt_s)
            p.yaw_rad = wrap_angle(p.yaw_rad + float(turn))
        step_m = p.speed_mps * dt_s
        if step_m > 0:
            p.move_dir_rad = p.yaw_rad
            p.x_m += step_m * math.cos(p.yaw_rad)
            p.y_m += step_m * math.sin(p.yaw_rad)
            self.walked_m += step_m
            if self.state == "guide":
                self.guided_m += step_m
        _advance_gait(p, dt_s)
        # gaze: at the robot when approaching, pausing, waiting or when the schedule says so
        look = self.state in ("approach", "pause", "wait") or (self.state in ("guide", "return")
                                                               and in_schedule(self.schedule, self.t_s))
        p.gaze_rad = bearing(p.xy, robot_xy) if look else p.yaw_rad
        update_looking(p, robot_xy)

    def _enter(self, state: str) -> None:
        self.state = state
        self.state_since_s = self.t_s


@dataclass
class Bystander:
    """P2..P5: standing still at a fixed place with a small sway, looking around now and then."""

    person: Person
    home_xy_m: tuple[float, float]
    sway_amp_m: tuple[float, float]
    sway_period_s: tuple[float, float]
    sway_phase: tuple[float, float]
    gaze_times_s: np.ndarray  # times at which the gaze changes
    gaze_offsets_rad: np.ndarray  # gaze relative to the body heading after each change
    t_s: float = 0.0

    def step(self, dt_s: float, robot_xy) -> None:
        p = self.person
        self.t_s += dt_s
        t = self.t_s
        p.sway_m = tuple(a * math.sin(2 * math.pi * t / T + ph) for a, T, ph in
                         zip(self.sway_amp_m, self.sway_period_s, self.sway_phase))
        i = int(np.searchsorted(self.gaze_times_s, t, side="right")) - 1
        off = float(self.gaze_offsets_rad[max(i, 0)])
        p.gaze_rad = wrap_angle(p.yaw_rad + off)
        _advance_gait(p, dt_s)
        update_looking(p, robot_xy)


NAMES = ("Anna", "Ben", "Clara", "David", "Eva")
TORSO_COLOURS = ((50, 60, 140), (40, 110, 60), (130, 40, 40), (70, 70, 70), (30, 90, 120))
SKIN_COLOURS = ((205, 150, 122), (190, 135, 105), (215, 165, 140), (170, 118, 90), (200, 145, 115))


@dataclass
class Wanderer:
    """An extra person of a crowded scene: walks slowly round a small circle about a home place
    (radius 0 stands still), looking along the way or at the robot now and then."""

    person: Person
    home_xy_m: tuple[float, float]
    radius_m: float
    angular_radps: float  # signed: the direction round the circle
    angle_rad: float
    gaze_times_s: np.ndarray
    looks_at_robot: np.ndarray  # after each gaze change: look at the robot (True) or ahead
    t_s: float = 0.0

    def step(self, dt_s: float, robot_xy) -> None:
        p = self.person
        self.t_s += dt_s
        if self.radius_m > 0 and self.angular_radps:
            self.angle_rad = wrap_angle(self.angle_rad + self.angular_radps * dt_s)
            p.x_m = self.home_xy_m[0] + self.radius_m * math.cos(self.angle_rad)
            p.y_m = self.home_xy_m[1] + self.radius_m * math.sin(self.angle_rad)
            p.yaw_rad = wrap_angle(self.angle_rad + math.copysign(math.pi / 2, self.angular_radps))
            p.move_dir_rad = p.yaw_rad
            p.speed_mps = abs(self.angular_radps) * self.radius_m
        i = max(int(np.searchsorted(self.gaze_times_s, self.t_s, side="right")) - 1, 0)
        p.gaze_rad = bearing(p.xy, robot_xy) if self.looks_at_robot[i] else p.yaw_rad
        _advance_gait(p, dt_s)
        update_looking(p, robot_xy)


@dataclass
class Crosser:
    """Setup 3: someone who walks to and fro between two places across P1's way back, once the guide
    has left the room (standing at the first place before), looking at the robot now and then."""

    person: Person
    a_xy_m: tuple[float, float]
    b_xy_m: tuple[float, float]
    speed_mps: float
    guide: Guide
    gaze_times_s: np.ndarray
    looks_at_robot: np.ndarray
    towards_b: bool = True
    t_s: float = 0.0

    def step(self, dt_s: float, robot_xy) -> None:
        p = self.person
        self.t_s += dt_s
        moving = self.guide.state not in ("approach", "pause", "leave") or self.guide.returned
        p.speed_mps = self.speed_mps if moving else 0.0
        if moving:
            goal = np.asarray(self.b_xy_m if self.towards_b else self.a_xy_m)
            d = goal - np.array([p.x_m, p.y_m])
            dist = float(np.hypot(*d))
            if dist < 0.05:
                self.towards_b = not self.towards_b
            else:
                step_m = min(dist, self.speed_mps * dt_s)
                p.yaw_rad = math.atan2(d[1], d[0])
                p.move_dir_rad = p.yaw_rad
                p.x_m += step_m * math.cos(p.yaw_rad)
                p.y_m += step_m * math.sin(p.yaw_rad)
        i = max(int(np.searchsorted(self.gaze_times_s, self.t_s, side="right")) - 1, 0)
        p.gaze_rad = bearing(p.xy, robot_xy) if self.looks_at_robot[i] else p.yaw_rad
        _advance_gait(p, dt_s)
        update_looking(p, robot_xy)


def make_crossers(rng: np.random.Generator, guide: Guide, crossings: dict) -> list[Crosser]:
    """Setup 3's others (P2.. in `crossings`: person id -> (a, b) places), each at a seeded speed,
    height, start direction and gaze, named after the bystander of the same number."""
    out = []
    for k, (pid, (a, b)) in enumerate(crossings.items(), start=1):
        person = Person(pid, NAMES[k % len(NAMES)], a[0], a[1], bearing(a, b), height_m=float(rng.uniform(1.58, 1.92)),
                        leg_half_sep_m=float(rng.uniform(0.06, 0.10)), phase_rad=float(rng.uniform(0, 2 * math.pi)),
                        torso_rgb=TORSO_COLOURS[k % 5], skin_rgb=SKIN_COLOURS[k % 5])
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(1.5, 5.0, size=300))])
        out.append(Crosser(person, a, b, float(rng.uniform(0.25, 0.45)), guide, times, rng.uniform(size=301) < 0.5))
    return out


def make_extra_people(rng: np.random.Generator, n: int, bounds_xy_m: tuple[float, float, float, float],
                      taken_xy_m, free, *, robot_xy=(0.0, 0.0), min_separation_m: float = 0.6,
                      robot_clear_m: float = 1.0, wander_fraction: float = 0.5,
                      first_number: int = 6) -> list[Wanderer]:
    """n extra people (P<first_number>...) at places drawn from rng inside bounds (x0, y0, x1, y1),
    at least min_separation_m from each other and from taken_xy_m, robot_clear_m from the robot and
    where free(x, y) holds (not in furniture); about wander_fraction of them walk a small circle.
    When the room is too full for the separation, it shrinks step by step (never an endless loop)."""
    x0, y0, x1, y1 = bounds_xy_m
    placed = [tuple(map(float, xy)) for xy in taken_xy_m]
    out: list[Wanderer] = []
    sep = min_separation_m
    for k in range(n):
        home = None
        for attempt in range(4000):
            if attempt and attempt % 400 == 0:
                sep *= 0.85
            x, y = float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))
            if math.hypot(x - robot_xy[0], y - robot_xy[1]) < robot_clear_m or not free(x, y):
                continue
            if all(math.hypot(x - a, y - b) >= sep for a, b in placed):
                home = (x, y)
                break
        if home is None:
            home = (x, y)
        placed.append(home)
        wanders = bool(rng.uniform() < wander_fraction)
        radius = float(rng.uniform(0.12, 0.25)) if wanders else 0.0
        speed = float(rng.uniform(0.08, 0.25))
        omega = (speed / radius if radius else 0.0) * (1 if rng.uniform() < 0.5 else -1)
        angle = float(rng.uniform(-math.pi, math.pi))
        number = first_number + k
        hx, hy = home
        person = Person(f"P{number}", f"Extra{number}", hx + radius * math.cos(angle), hy + radius * math.sin(angle),
                        float(rng.uniform(-math.pi, math.pi)), height_m=float(rng.uniform(1.55, 1.95)),
                        leg_half_sep_m=float(rng.uniform(0.06, 0.10)), phase_rad=float(rng.uniform(0, 2 * math.pi)),
                        torso_rgb=TORSO_COLOURS[number % 5], skin_rgb=SKIN_COLOURS[number % 5])
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(2.0, 8.0, size=200))])
        out.append(Wanderer(person, home, radius, omega, angle, times, rng.uniform(size=201) < 0.4))
    return out


@dataclass
class Crowd:
    """Everyone in the room: the guide first, then the bystanders, then any extra people."""

    guide: Guide
    bystanders: list[Bystander] = field(default_factory=list)
    extras: list[Wanderer | Crosser] = field(default_factory=list)

    @property
    def people(self) -> list[Person]:
        return [self.guide.person] + [b.person for b in self.bystanders] + [w.person for w in self.extras]

    def step(self, dt_s: float, robot_xy) -> None:
        self.guide.step(dt_s, robot_xy)
        for b in self.bystanders:
            b.step(dt_s, robot_xy)
        for w in self.extras:
            w.step(dt_s, robot_xy)


def make_crowd(rng: np.random.Generator, route_xy_m, p1_start_xy_m, standing_xy_m: dict,
               bystander_ids: tuple[str, ...], *, robot_xy=(0.0, 0.0), look_fraction_range=(0.4, 0.8),
               cruise_range_mps=(0.12, 0.30), route_jitter_m=0.08) -> Crowd:
    """The people of one run (paper 7): P1's speed, gaze schedule, route variation and stopping
    distance, and the bystanders' sway and gaze, drawn from rng."""
    route = np.asarray(route_xy_m, dtype=np.float64).copy()
    jitter = np.clip(rng.normal(0.0, route_jitter_m, size=route.shape), -2 * route_jitter_m, 2 * route_jitter_m)
    jitter[-2:] = 0.0  # the door and the corridor point stay put
    jitter[-2:, 0] = rng.uniform(-0.12, 0.12)  # but where in the door one walks varies
    route += jitter
    look = float(rng.uniform(*look_fraction_range))
    params = GuideParams(cruise_mps=float(rng.uniform(*cruise_range_mps)),
                         approach_stop_m=float(rng.uniform(0.65, 0.90)),
                         pause_s=float(rng.uniform(1.5, 3.5)), look_fraction=look,
                         wobble_phase=float(rng.uniform(0, 2 * math.pi)),
                         wobble_period_s=float(rng.uniform(5.0, 10.0)))
    sx, sy = p1_start_xy_m
    sx += float(rng.uniform(-0.1, 0.1))
    sy += float(rng.uniform(-0.1, 0.1))
    p1 = Person("P1", NAMES[0], sx, sy, bearing((sx, sy), robot_xy), height_m=float(rng.uniform(1.65, 1.90)),
                leg_half_sep_m=float(rng.uniform(0.06, 0.095)), phase_rad=float(rng.uniform(0, 2 * math.pi)),
                torso_rgb=TORSO_COLOURS[0], skin_rgb=SKIN_COLOURS[0])
    guide = Guide(p1, route, params, gaze_schedule(rng, look))
    bys = []
    for k, pid in enumerate(bystander_ids, start=1):
        hx, hy = standing_xy_m[pid]
        yaw = float(rng.uniform(-math.pi, math.pi))
        person = Person(pid, NAMES[k % len(NAMES)], hx, hy, yaw, height_m=float(rng.uniform(1.58, 1.92)),
                        leg_half_sep_m=float(rng.uniform(0.06, 0.10)), phase_rad=0.0,
                        torso_rgb=TORSO_COLOURS[k % 5], skin_rgb=SKIN_COLOURS[k % 5])
        n = 200
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(2.0, 8.0, size=n))])
        offsets = rng.uniform(-1.3, 1.3, size=n + 1)
        bys.append(Bystander(person, (hx, hy), tuple(rng.uniform(0.005, 0.02, size=2)),
                             tuple(rng.uniform(3.0, 6.0, size=2)), tuple(rng.uniform(0, 2 * math.pi, size=2)),
                             times, offsets))
    return Crowd(guide, bys)
