"""Differential-drive kinematics of the simulated robot (a PeopleBot-like base): wheel velocities
or (v, omega) in, limited speed and acceleration, exact arc integration, and a collision stop.

Pure: step() takes the state, the command, the time step and a clearance function.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

from anchorbot.common.angle import wrap_angle
from anchorbot.common.robot_geometry import PAPER_ROBOT


@dataclass(frozen=True)
class RobotParams:
    """Geometry and limits. The wheel velocities are rim speeds (m/s); encoders count wheel angle.
    The geometry defaults are the paper's robot (common/robot_geometry.py; the sim service passes
    [robot.geometry])."""

    wheel_base_m: float = PAPER_ROBOT.wheel_base_m
    wheel_radius_m: float = PAPER_ROBOT.wheel_radius_m
    radius_m: float = 0.26  # footprint circle for collisions
    max_linear_mps: float = 0.7
    max_angular_radps: float = 2.0
    max_wheel_mps: float = PAPER_ROBOT.max_wheel_speed_mps
    max_linear_accel_mps2: float = 0.8
    max_angular_accel_radps2: float = 3.0
    laser_x_m: float = PAPER_ROBOT.laser.x_m  # laser ahead of the axle centre
    laser_y_m: float = PAPER_ROBOT.laser.y_m  # laser left of the axle centre
    laser_yaw_rad: float = PAPER_ROBOT.laser.yaw_rad  # laser's 0-degree beam, counter-clockwise from the heading
    laser_z_m: float = PAPER_ROBOT.laser_height_m
    camera_x_m: float = PAPER_ROBOT.camera_x_m
    camera_z_m: float = PAPER_ROBOT.camera_height_m
    max_substep_s: float = 0.02


@dataclass(frozen=True)
class WheelCommand:
    """Target rim speeds of the left and right wheels (what the CAN drives report as actual)."""

    left_mps: float
    right_mps: float


@dataclass(frozen=True)
class TwistCommand:
    """Target forward speed and turn rate in the robot frame."""

    linear_mps: float
    angular_radps: float


@dataclass(frozen=True)
class RobotState:
    """Pose in the world frame, current velocity, integrated wheel travel and the bumper flag."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    left_travel_m: float = 0.0
    right_travel_m: float = 0.0
    collided: bool = False

    def wheel_speeds_mps(self, params: RobotParams) -> tuple[float, float]:
        h = params.wheel_base_m / 2
        return self.linear_mps - self.angular_radps * h, self.linear_mps + self.angular_radps * h

    def wheel_angles_rad(self, params: RobotParams) -> tuple[float, float]:
        return self.left_travel_m / params.wheel_radius_m, self.right_travel_m / params.wheel_radius_m


def to_twist(cmd: WheelCommand | TwistCommand | None, params: RobotParams) -> tuple[float, float]:
    """(v, omega) of a command; wheel speeds are first clipped to max_wheel_mps."""
    if cmd is None:
        return 0.0, 0.0
    if isinstance(cmd, TwistCommand):
        return float(cmd.linear_mps), float(cmd.angular_radps)
    lft = max(-params.max_wheel_mps, min(params.max_wheel_mps, float(cmd.left_mps)))
    rgt = max(-params.max_wheel_mps, min(params.max_wheel_mps, float(cmd.right_mps)))
    return (lft + rgt) / 2, (rgt - lft) / params.wheel_base_m


def limit(v: float, w: float, prev_v: float, prev_w: float, dt_s: float, p: RobotParams) -> tuple[float, float]:
    """Clip (v, omega) to the speed limits, the wheel limit and the acceleration limits."""
    v = max(-p.max_linear_mps, min(p.max_linear_mps, v))
    w = max(-p.max_angular_radps, min(p.max_angular_radps, w))
    # keep both wheels below max_wheel_mps by scaling the command down uniformly
    peak = abs(v) + abs(w) * p.wheel_base_m / 2
    if peak > p.max_wheel_mps:
        s = p.max_wheel_mps / peak
        v, w = v * s, w * s
    dv = max(-p.max_linear_accel_mps2 * dt_s, min(p.max_linear_accel_mps2 * dt_s, v - prev_v))
    dw = max(-p.max_angular_accel_radps2 * dt_s, min(p.max_angular_accel_radps2 * dt_s, w - prev_w))
    return prev_v + dv, prev_w + dw


def integrate(x: float, y: float, yaw: float, v: float, w: float, dt_s: float) -> tuple[float, float, float]:
    """Exact pose after driving at constant (v, omega) for dt_s (an arc, or a line if omega = 0)."""
    if abs(w) < 1e-9:
        return x + v * dt_s * math.cos(yaw), y + v * dt_s * math.sin(yaw), yaw
    yaw2 = yaw + w * dt_s
    r = v / w
    return x + r * (math.sin(yaw2) - math.sin(yaw)), y - r * (math.cos(yaw2) - math.cos(yaw)), wrap_angle(yaw2)


def step(state: RobotState, cmd: WheelCommand | TwistCommand | None, dt_s: float, params: RobotParams,
         clearance: Callable[[float, float], float] | None = None) -> RobotState:
    """Advance the robot by dt_s under cmd (held constant), in sub-steps of at most max_substep_s.

    clearance(x, y) gives the distance from the robot centre to the nearest obstacle; a sub-step that
    would bring it below radius_m and closer than before is refused: the robot stops (velocities
    zero) and `collided` is set. Moving away from an obstacle stays possible."""
    if dt_s <= 0:
        return state
    v_cmd, w_cmd = to_twist(cmd, params)
    n = max(1, math.ceil(dt_s / params.max_substep_s - 1e-9))
    h = dt_s / n
    s = replace(state, collided=False)
    for _ in range(n):
        v, w = limit(v_cmd, w_cmd, s.linear_mps, s.angular_radps, h, params)
        x2, y2, yaw2 = integrate(s.x_m, s.y_m, s.yaw_rad, v, w, h)
        if clearance is not None and (v != 0.0):
            c_new = clearance(x2, y2)
            if c_new < params.radius_m and c_new < clearance(s.x_m, s.y_m) - 1e-9:
                s = replace(s, linear_mps=0.0, angular_radps=0.0, collided=True)
                continue
        half = params.wheel_base_m / 2
        s = RobotState(x2, y2, yaw2, v, w, s.left_travel_m + (v - w * half) * h,
                       s.right_travel_m + (v + w * half) * h, s.collided)
    return s
