"""common/differential_drive.py: the master's twist -> wheel targets conversion equals the arithmetic
the base's CANopen master and the simulator's former lockstep gate wrote out before."""
from __future__ import annotations

import math

import pytest

from anchorbot.common.differential_drive import speed_to_cps, wheel_speeds_mps, wheel_targets_cps
from anchorbot.common.robot_geometry import PAPER_ROBOT


def _written_out(v: float, w: float, r: float, b: float, cpr: int, vmax: float) -> tuple[int, int]:
    half = 0.5 * b * w
    left, right = v - half, v + half
    peak = max(abs(left), abs(right))
    if peak > vmax:
        left, right = left * vmax / peak, right * vmax / peak
    circumference_m = 2.0 * math.pi * r
    return int(round(left / circumference_m * cpr)), int(round(right / circumference_m * cpr))


@pytest.mark.parametrize("v, w", [(0.2, 0.0), (-0.3, 1.1), (1.4, 3.5), (0.0, -2.0), (0.123456, -0.654321),
                                  (0.9, 0.0), (0.5, 5.0)])
@pytest.mark.parametrize("robot", [(PAPER_ROBOT.wheel_radius_m, PAPER_ROBOT.wheel_base_m, PAPER_ROBOT.counts_per_rev,
                                    PAPER_ROBOT.max_wheel_speed_mps), (0.1, 0.4, 4096, 1.5)])
def test_the_targets_are_the_written_out_arithmetic(v, w, robot):
    r, b, cpr, vmax = robot
    assert wheel_targets_cps(v, w, wheel_radius_m=r, wheel_base_m=b, counts_per_rev=cpr,
                             max_wheel_speed_mps=vmax) == _written_out(v, w, r, b, cpr, vmax)


def test_both_wheels_are_scaled_down_together():
    left, right = wheel_speeds_mps(0.5, 5.0, 0.33, 0.9)
    assert max(abs(left), abs(right)) == pytest.approx(0.9)
    assert (right - left) / (right + left) == pytest.approx((0.5 * 0.33 * 5.0) / 0.5)  # the same curvature
    assert speed_to_cps(2.0 * math.pi * 0.0825, 0.0825, 4096) == pytest.approx(4096)
