"""The simulated world of the experiment (paper 7): the office, its people (setup 1: P1 and P2;
setup 2: P1..P5; setup 3, beyond the paper: P1 leaves and comes back among P2..P4 who cross), the robot, the laser, the pan-tilt camera and the ground truth.

Lockstep-friendly and deterministic: the caller drives time with step(dt_s, wheel_cmd); every
random draw comes from streams split off the seed, one per consumer (people, laser, camera), so
asking for more or fewer camera frames does not change the scans or the people.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from anchorbot.common.messages import GroundTruth, LaserScan, Odometry, PanTiltState, TruePerson
from anchorbot.services.sim import camera_geometry as cg
from anchorbot.services.sim import laser_model, robot_model
from anchorbot.services.sim.camera_render import FaceTexture, Renderer, placeholder_face
from anchorbot.services.sim.people import (
    BODY_RADIUS_M,
    LEG_RADIUS_M,
    Crowd,
    make_crossers,
    make_crowd,
    make_extra_people,
)
from anchorbot.services.sim.robot_model import RobotParams, RobotState, TwistCommand, WheelCommand
from anchorbot.services.sim.room import Room, office, segment_distance

SETUP_PEOPLE = {"setup1": ("P2",), "setup2": ("P2", "P3", "P4", "P5"), "setup3": ()}  # setup 3: crossers


@dataclass(frozen=True)
class WorldConfig:
    """Everything that shapes a run; the seed draws P1's speed, gaze and route variation."""

    setup: Literal["setup1", "setup2", "setup3"] = "setup1"
    laser: laser_model.LaserParams = field(default_factory=laser_model.LaserParams)
    camera: cg.CameraParams = field(default_factory=cg.CameraParams)
    pan_tilt: cg.PanTiltParams = field(default_factory=cg.PanTiltParams)
    robot: RobotParams = field(default_factory=RobotParams)
    look_fraction_range: tuple[float, float] | None = None  # None: by setup (setup 2 looks less)
    cruise_range_mps: tuple[float, float] = (0.12, 0.30)
    extra_people: int = 0  # a crowded scene: standing and wandering people at seeded places (load tests)


class World:
    """State of one simulated run. Time starts at 0 and advances only through step()."""

    def __init__(self, config: WorldConfig = WorldConfig(), seed: int = 0, *, room: Room | None = None,
                 face_texture: FaceTexture = placeholder_face):
        if config.setup not in SETUP_PEOPLE:
            raise ValueError(f"unknown setup {config.setup!r}; expected one of {sorted(SETUP_PEOPLE)}")
        self.config = config
        self.seed = seed
        self.room = room or office()
        ss = np.random.SeedSequence(seed)
        people_ss, laser_ss, camera_ss = ss.spawn(3)
        self._laser_rng = np.random.default_rng(laser_ss)
        self._camera_rng = np.random.default_rng(camera_ss)
        look = config.look_fraction_range or ((0.25, 0.6) if config.setup == "setup2" else (0.45, 0.85))
        x0, y0, yaw0 = self.room.robot_start
        route = self.room.return_route_xy_m if config.setup == "setup3" else self.room.route_xy_m
        self.crowd: Crowd = make_crowd(np.random.default_rng(people_ss), route, self.room.p1_start_xy_m,
                                       self.room.standing_xy_m, SETUP_PEOPLE[config.setup], robot_xy=(x0, y0),
                                       look_fraction_range=look, cruise_range_mps=config.cruise_range_mps)
        if config.setup == "setup3":  # beyond the paper: P1 leaves and comes back among crossers
            rng3 = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(4,)))  # setups 1, 2 unchanged
            g = self.crowd.guide
            g.leave_xy_m, g.return_xy_m = np.asarray(self.room.leave_xy_m), np.asarray(self.room.return_xy_m)
            g.away_s = float(rng3.uniform(10.0, 20.0))
            self.crowd.extras = list(make_crossers(rng3, g, self.room.crossings))
        if config.extra_people:  # a stream of its own: setups 1 and 2 draw exactly what they drew before
            extra_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))
            r, margin = self.room, 0.35
            taken = [self.room.p1_start_xy_m] + [self.room.standing_xy_m[p.person_id]
                                                 for p in self.crowd.people[1:]]
            self.crowd.extras = make_extra_people(
                extra_rng, config.extra_people, (r.x_min_m + margin, r.y_min_m + margin, r.x_max_m - margin,
                                                 r.y_max_m - margin), taken, self._free_floor, robot_xy=(x0, y0))
        self.robot = RobotState(x0, y0, yaw0)
        self.pan_tilt = cg.PanTilt()
        self.time_ns = 0
        self._scan_seq = 0
        self._static_laser = self.room.laser_segments(config.laser.height_m)
        self._static_footprint = self.room.footprint_segments()
        self._renderer = Renderer(self.room, config.camera, face_texture)
        self.last_cmd: WheelCommand | TwistCommand | None = None

    # ------------------------------------------------------------ time
    def step(self, dt_s: float, wheel_cmd: WheelCommand | TwistCommand | None = None) -> None:
        """Advance people, robot and pan-tilt head by dt_s with the wheel command held constant
        (None: the last command; the drives keep their last target, as a real CAN drive does)."""
        if dt_s < 0:
            raise ValueError("dt_s must be >= 0")
        if wheel_cmd is not None:
            self.last_cmd = wheel_cmd
        self.crowd.step(dt_s, (self.robot.x_m, self.robot.y_m))
        self.robot = robot_model.step(self.robot, self.last_cmd, dt_s, self.config.robot, self.clearance)
        self.pan_tilt = cg.advance(self.pan_tilt, dt_s, self.config.pan_tilt)
        self.time_ns += int(round(dt_s * 1e9))

    def command_pan_tilt(self, pan_rad: float, tilt_rad: float) -> None:
        """New absolute pan-tilt target; the head moves there at its finite speed in step()."""
        self.pan_tilt = cg.command(self.pan_tilt, pan_rad, tilt_rad, self.config.pan_tilt)

    # ------------------------------------------------------------ geometry
    @property
    def people(self):
        return self.crowd.people

    def _free_floor(self, x_m: float, y_m: float, margin_m: float = 0.3) -> bool:
        """No furniture footprint within margin_m of (x, y): a place a person can stand."""
        return not any(b.z_min_m < 1.5 and b.x_min_m - margin_m <= x_m <= b.x_max_m + margin_m
                       and b.y_min_m - margin_m <= y_m <= b.y_max_m + margin_m for b in self.room.boxes)

    def clearance(self, x_m: float, y_m: float) -> float:
        """Distance from a point to the nearest wall, furniture footprint or person's body edge."""
        d = float(segment_distance(np.array([[x_m, y_m]]), self._static_footprint).min())
        for b in self.room.boxes:
            if b.z_min_m < 1.5 and b.x_min_m <= x_m <= b.x_max_m and b.y_min_m <= y_m <= b.y_max_m:
                return 0.0
        for p in self.people:
            px, py = p.xy
            d = min(d, math.hypot(x_m - px, y_m - py) - BODY_RADIUS_M)
        return d

    def laser_pose(self) -> tuple[float, float, float]:
        """The laser's world pose: the robot's, moved by the laser's mounting pose on the base."""
        r, p = self.robot, self.config.robot
        c, s = math.cos(r.yaw_rad), math.sin(r.yaw_rad)
        if p.laser_y_m == 0.0 and p.laser_yaw_rad == 0.0:  # the experiment's mounting, as always computed
            return r.x_m + p.laser_x_m * c, r.y_m + p.laser_x_m * s, r.yaw_rad
        return (r.x_m + p.laser_x_m * c - p.laser_y_m * s, r.y_m + p.laser_x_m * s + p.laser_y_m * c,
                r.yaw_rad + p.laser_yaw_rad)

    def camera_xyz(self) -> np.ndarray:
        r, p = self.robot, self.config.robot
        return np.array([r.x_m + p.camera_x_m * math.cos(r.yaw_rad), r.y_m + p.camera_x_m * math.sin(r.yaw_rad),
                         p.camera_z_m])

    def leg_circles(self) -> np.ndarray:
        legs = [leg for p in self.people for leg in p.legs_xy()]
        out = np.empty((len(legs), 3))
        for i, (x, y) in enumerate(legs):
            out[i] = (x, y, LEG_RADIUS_M)
        return out

    # ------------------------------------------------------------ sensors
    def scan_ranges(self) -> np.ndarray:
        """The laser's ranges now (float32, inf = no return), consuming the laser noise stream."""
        lx, ly, yaw = self.laser_pose()
        return laser_model.scan_ranges((lx, ly), yaw, self.config.laser, self._static_laser, self.leg_circles(),
                                       self._laser_rng)

    def scan(self, stamp_ns: int | None = None) -> LaserScan:
        """A LaserScan of the current state stamped stamp_ns (default: the world time)."""
        msg = laser_model.to_message(self.scan_ranges(), self.time_ns if stamp_ns is None else stamp_ns,
                                     self._scan_seq, self.config.laser)
        self._scan_seq += 1
        return msg

    def render(self, stamp_ns: int | None = None, pan_rad: float | None = None,
               tilt_rad: float | None = None) -> np.ndarray:
        """The camera frame (BGR uint8, height x width x 3) at pan/tilt (default: the head's state)."""
        pan = self.pan_tilt.pan_rad if pan_rad is None else pan_rad
        tilt = self.pan_tilt.tilt_rad if tilt_rad is None else tilt_rad
        return self._renderer.render(self.camera_xyz(), self.robot.yaw_rad + pan, tilt, self.people, self._camera_rng)

    def pan_tilt_state(self, stamp_ns: int | None = None) -> PanTiltState:
        c = self.config.camera
        return PanTiltState(stamp_ns=self.time_ns if stamp_ns is None else stamp_ns, pan_rad=self.pan_tilt.pan_rad,
                            tilt_rad=self.pan_tilt.tilt_rad, fov_h_rad=c.fov_h_rad, fov_v_rad=c.fov_v_rad,
                            moving=self.pan_tilt.moving)

    def odometry(self, stamp_ns: int | None = None) -> Odometry:
        """Perfect odometry (the world frame is the odom frame at start); the CAN drive simulation
        derives its encoder counts from robot.left_travel_m / right_travel_m instead."""
        r = self.robot
        return Odometry(stamp_ns=self.time_ns if stamp_ns is None else stamp_ns, x_m=r.x_m, y_m=r.y_m,
                        yaw_rad=r.yaw_rad, linear_mps=r.linear_mps, angular_radps=r.angular_radps)

    def truth(self, stamp_ns: int | None = None) -> GroundTruth:
        r = self.robot
        people = tuple(TruePerson(person_id=p.person_id, name=p.name, x_m=float(p.xy[0]), y_m=float(p.xy[1]), yaw_rad=p.yaw_rad,
                                  height_m=p.height_m, looking_at_robot=p.looking_at_robot) for p in self.people)
        return GroundTruth(stamp_ns=self.time_ns if stamp_ns is None else stamp_ns, robot_x_m=r.x_m,
                           robot_y_m=r.y_m, robot_yaw_rad=r.yaw_rad, people=people)

    # ------------------------------------------------------------ the run
    @property
    def guide_state(self) -> str:
        """P1's script state: approach, pause, guide, wait or done (left through the door)."""
        return self.crowd.guide.state

    @property
    def done(self) -> bool:
        return self.crowd.guide.state == "done"
