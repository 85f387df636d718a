"""Wheel odometry and the emulated CiA 402 drive model: pure, deterministic, no CAN."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from anchorbot.common import cia402
from anchorbot.common.cia402 import DriveState
from anchorbot.services.base.odometry import DiffDriveOdometry, count_delta
from anchorbot.services.sim.drive_emulator import DriveModel

R, B, CPR = 0.1, 0.4, 4096
M_PER_COUNT = 2 * math.pi * R / CPR


def test_straight_line_and_turn_in_place():
    odo = DiffDriveOdometry(R, B, CPR)
    odo.update(0, 0, 0)
    pose = odo.update(CPR, CPR, 1_000_000_000)  # one wheel turn each
    assert pose.x_m == pytest.approx(2 * math.pi * R) and pose.y_m == pytest.approx(0.0)
    assert pose.linear_mps == pytest.approx(2 * math.pi * R)
    # turn in place by +90 deg (left wheel back, right forward)
    arc_counts = round((math.pi / 2) * B / 2 / M_PER_COUNT)
    pose = odo.update(CPR - arc_counts, CPR + arc_counts, 2_000_000_000)
    assert pose.yaw_rad == pytest.approx(math.pi / 2, abs=M_PER_COUNT / B * 2)
    assert pose.x_m == pytest.approx(2 * math.pi * R)


@given(start_left=st.integers(-(2**31), 2**31 - 1), start_right=st.integers(-(2**31), 2**31 - 1),
       steps=st.lists(st.tuples(st.integers(-5000, 5000), st.integers(-5000, 5000)), min_size=1, max_size=30))
def test_pose_depends_only_on_deltas_so_int32_wrap_is_invisible(start_left, start_right, steps):
    wrap = lambda v: (v + 2**31) % 2**32 - 2**31  # noqa: E731
    a, b = DiffDriveOdometry(R, B, CPR), DiffDriveOdometry(R, B, CPR)
    la, ra, lb, rb = 0, 0, start_left, start_right
    a.update(la, ra, 0)
    b.update(lb, rb, 0)
    for i, (dl, dr) in enumerate(steps, start=1):
        la, ra, lb, rb = la + dl, ra + dr, wrap(lb + dl), wrap(rb + dr)
        pa, pb = a.update(la, ra, i * 10_000_000), b.update(lb, rb, i * 10_000_000)
    assert (pb.x_m, pb.y_m, pb.yaw_rad) == pytest.approx((pa.x_m, pa.y_m, pa.yaw_rad), abs=1e-9)


@given(radius_m=st.floats(0.3, 5.0), n=st.integers(4, 200))
def test_constant_curvature_closes_a_circle_in_any_step_size(radius_m, n):
    """Driving a full circle of radius r in n equal steps returns to the start (exact arc integration)."""
    odo = DiffDriveOdometry(R, B, CPR)
    left_total = 2 * math.pi * (radius_m - B / 2) / M_PER_COUNT
    right_total = 2 * math.pi * (radius_m + B / 2) / M_PER_COUNT
    odo.update(0, 0, 0)
    pose = None
    for i in range(1, n + 1):
        pose = odo.update(round(left_total * i / n), round(right_total * i / n), i)
    # rounding to counts perturbs each step by < 1 count per wheel
    assert math.hypot(pose.x_m, pose.y_m) < 0.01 * radius_m + 4 * M_PER_COUNT * n ** 0.5
    assert abs(math.atan2(math.sin(pose.yaw_rad), math.cos(pose.yaw_rad))) < 2 * n * M_PER_COUNT / B + 1e-6


def test_count_delta_unwraps():
    assert count_delta(2**31 - 10, -(2**31) + 5) == 15
    assert count_delta(-(2**31) + 5, 2**31 - 10) == -15


def _enabled_drive() -> DriveModel:
    m = DriveModel(profile_acceleration_cps2=10_000, profile_deceleration_cps2=10_000,
                   quick_stop_deceleration_cps2=40_000)
    m.mode_of_operation = cia402.PROFILE_VELOCITY_MODE
    for cw, state in ((cia402.CW_SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
                      (cia402.CW_SWITCH_ON, DriveState.SWITCHED_ON),
                      (cia402.CW_ENABLE_OPERATION, DriveState.OPERATION_ENABLED)):
        assert m.write_controlword(cw) is state
        assert cia402.decode_state(m.statusword) is state
    return m


def test_state_machine_refuses_to_skip_and_quick_stop_ramps_on_its_own_deceleration():
    m = DriveModel()
    assert m.write_controlword(cia402.CW_ENABLE_OPERATION) is DriveState.SWITCH_ON_DISABLED
    m = _enabled_drive()
    m.write_target_velocity(5_000)
    for _ in range(100):
        m.step(0.01)
    assert m.velocity_cps == 5_000  # 0.5 s ramp at 10 000 counts/s^2, then steady
    # ramp + steady: 0.5 * 5000 * 0.5 + 5000 * 0.5
    assert m.position_counts == pytest.approx(1250 + 2500)
    assert m.statusword & cia402.SW_TARGET_REACHED
    assert m.write_controlword(cia402.CW_QUICK_STOP) is DriveState.QUICK_STOP_ACTIVE
    assert not m.statusword & cia402.SW_QUICK_STOP  # active low
    m.step(0.1)
    assert m.velocity_cps == pytest.approx(1_000)
    m.step(0.1)
    assert m.velocity_cps == 0.0 and m.state is DriveState.QUICK_STOP_ACTIVE
    m.write_target_velocity(5_000)
    m.step(0.1)
    assert m.velocity_cps == 0.0  # stays stopped in QUICK STOP ACTIVE (option code 6)
    assert m.write_controlword(cia402.CW_ENABLE_OPERATION) is DriveState.OPERATION_ENABLED


def test_master_heartbeat_loss_faults_the_drive_after_the_consumer_time():
    m = _enabled_drive()
    m.heartbeat_consumer_s = 0.2
    m.write_target_velocity(4_000)
    for _ in range(50):
        m.master_heartbeat()
        m.step(0.01)
    assert m.velocity_cps == 4_000
    t = 0.01  # the loop above stepped 10 ms after the last beat
    while m.state is DriveState.OPERATION_ENABLED:
        m.step(0.001)
        t += 0.001
    assert t == pytest.approx(0.2, abs=0.0015)
    assert m.state is DriveState.FAULT_REACTION_ACTIVE and m.fault_reason == "master heartbeat lost"
    while m.state is DriveState.FAULT_REACTION_ACTIVE:
        m.step(0.001)
        t += 0.001
    assert m.state is DriveState.FAULT and m.velocity_cps == 0.0
    assert t == pytest.approx(0.2 + 4_000 / 40_000, abs=0.003)
    assert m.write_controlword(cia402.CW_ENABLE_OPERATION) is DriveState.FAULT  # needs a reset
    m.write_controlword(cia402.CW_FAULT_RESET)
    assert m.state is DriveState.SWITCH_ON_DISABLED


def test_no_heartbeat_watch_before_the_first_beat():
    m = _enabled_drive()
    m.heartbeat_consumer_s = 0.1
    for _ in range(100):
        m.step(0.01)
    assert m.state is DriveState.OPERATION_ENABLED


def test_object_dictionary_layout_matches_the_pdo_mapping():
    od = cia402.object_dictionary(3)
    assert od[0x1400][1].default == 0x203 and od[0x1800][1].default == 0x183 and od[0x1801][1].default == 0x283
    assert od[0x1600][1].default == 0x60400010 and od[0x1600][2].default == 0x60FF0020
    assert od[0x1A00][2].default == 0x60640020 and od[0x1A01][1].default == 0x606C0020
    assert cia402.consumer_heartbeat_entry(0x7F, 200) == 0x007F00C8
