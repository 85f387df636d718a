"""Differential-drive kinematics of the simulated robot (services/sim/robot_model.py)."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.sim import robot_model as rm

P = rm.RobotParams()


def _drive(cmd, seconds, state=None, clearance=None, dt=0.05):
    s = state or rm.RobotState()
    for _ in range(int(round(seconds / dt))):
        s = rm.step(s, cmd, dt, P, clearance)
    return s


def test_straight_line_from_equal_wheels():
    s = _drive(rm.WheelCommand(0.3, 0.3), 5.0)
    # ramp at 0.8 m/s^2 to 0.3 m/s takes 0.375 s: 0.3 * 5 - 0.3 * 0.375 / 2
    assert s.x_m == pytest.approx(1.5 - 0.05625, abs=0.01)
    assert abs(s.y_m) < 1e-9 and abs(s.yaw_rad) < 1e-9
    assert s.left_travel_m == pytest.approx(s.x_m) and s.right_travel_m == pytest.approx(s.x_m)
    assert s.wheel_angles_rad(P)[0] == pytest.approx(s.x_m / P.wheel_radius_m)


def test_turn_in_place():
    s = _drive(rm.TwistCommand(0.0, 1.0), 2.0)
    assert math.hypot(s.x_m, s.y_m) < 1e-9
    assert s.yaw_rad == pytest.approx(2.0 - 1.0 / 3.0 / 2, abs=0.01)  # ramp 1/3 s at 3 rad/s^2
    assert s.left_travel_m == pytest.approx(-s.right_travel_m)
    left, right = s.wheel_speeds_mps(P)
    assert right == pytest.approx(P.wheel_base_m / 2) and left == pytest.approx(-P.wheel_base_m / 2)


def test_arc_matches_circle():
    s = _drive(rm.TwistCommand(0.2, 0.5), 20.0)
    # the ramp is short; after it the robot moves on a circle of radius 0.4 m around (0, 0.4)
    assert math.hypot(s.x_m, s.y_m - 0.4) == pytest.approx(0.4, abs=0.01)


def test_speed_and_acceleration_limits():
    s = rm.step(rm.RobotState(), rm.TwistCommand(5.0, 0.0), 0.1, P)
    assert s.linear_mps == pytest.approx(P.max_linear_accel_mps2 * 0.1)
    s = _drive(rm.TwistCommand(5.0, 0.0), 3.0)
    assert s.linear_mps == pytest.approx(P.max_linear_mps)
    s = _drive(rm.TwistCommand(0.0, 10.0), 3.0)
    assert s.angular_radps == pytest.approx(P.max_angular_radps)
    s = _drive(rm.WheelCommand(3.0, 3.0), 3.0)
    assert max(map(abs, s.wheel_speeds_mps(P))) <= P.max_wheel_mps + 1e-9


@settings(max_examples=50, deadline=None)
@given(v=st.floats(-2, 2), w=st.floats(-5, 5))
def test_wheels_never_exceed_limit(v, w):
    s = _drive(rm.TwistCommand(v, w), 2.0, dt=0.1)
    assert max(map(abs, s.wheel_speeds_mps(P))) <= P.max_wheel_mps + 1e-9
    assert abs(s.linear_mps) <= P.max_linear_mps + 1e-9


def test_collision_stops_and_backing_off_works():
    wall_x = 1.0
    clearance = lambda x, y: wall_x - x  # noqa: E731
    s = _drive(rm.TwistCommand(0.4, 0.0), 6.0, clearance=clearance)
    assert s.collided and s.linear_mps == 0.0
    assert wall_x - s.x_m >= P.radius_m - 0.02
    assert wall_x - s.x_m < P.radius_m + 0.02
    back = _drive(rm.TwistCommand(-0.2, 0.0), 1.0, state=s, clearance=clearance)
    assert not back.collided and back.x_m < s.x_m - 0.1
    turn = _drive(rm.TwistCommand(0.0, 1.0), 1.0, state=s, clearance=clearance)
    assert abs(turn.yaw_rad) > 0.5  # turning on the spot is never blocked


def test_world_robot_stops_at_a_wall():
    from anchorbot.services.sim.world import World, WorldConfig
    world = World(WorldConfig(), seed=0)
    world.crowd.bystanders.clear()
    world.crowd.guide.person.x_m = 3.0  # out of the way
    world.crowd.guide.person.y_m = -1.3
    world.robot = rm.RobotState(0.0, 0.0, math.pi)
    for _ in range(100):
        world.step(0.05, rm.TwistCommand(0.3, 0.0))
    # the back wall is at x = -0.60 and the shelf there ends at y = 0.45: the robot stops at it
    assert world.robot.x_m == pytest.approx(-0.60 + P.radius_m, abs=0.03)
    assert world.robot.linear_mps == 0.0
