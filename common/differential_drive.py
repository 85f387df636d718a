"""The kinematics of a differential drive: a twist (v, omega) to the two wheels' rim speeds and to the
drives' velocity targets in encoder counts/s (CiA 402 0x60FF).

One definition for the base's CANopen master (services/base/wheel_drives.py). Pure. (The simulator's
lockstep gate used to repeat it to wait for exact wheel targets; the step barrier,
common/step_barrier.py, needs no knowledge of the base's arithmetic.)
"""
from __future__ import annotations

import math


def wheel_speeds_mps(linear_mps: float, angular_radps: float, wheel_base_m: float,
                     max_wheel_speed_mps: float) -> tuple[float, float]:
    """Left and right rim speeds, scaled down together when either exceeds max_wheel_speed_mps."""
    half = 0.5 * wheel_base_m * angular_radps
    left, right = linear_mps - half, linear_mps + half
    peak = max(abs(left), abs(right))
    if peak > max_wheel_speed_mps:
        left, right = left * max_wheel_speed_mps / peak, right * max_wheel_speed_mps / peak
    return left, right


def speed_to_cps(speed_mps: float, wheel_radius_m: float, counts_per_rev: int) -> float:
    """A rim speed in encoder counts per second."""
    return speed_mps / (2.0 * math.pi * wheel_radius_m) * counts_per_rev


def wheel_targets_cps(linear_mps: float, angular_radps: float, *, wheel_radius_m: float, wheel_base_m: float,
                      counts_per_rev: int, max_wheel_speed_mps: float) -> tuple[int, int]:
    """The (left, right) velocity targets in counts/s the master sends for a twist."""
    left, right = wheel_speeds_mps(linear_mps, angular_radps, wheel_base_m, max_wheel_speed_mps)
    return (int(round(speed_to_cps(left, wheel_radius_m, counts_per_rev))),
            int(round(speed_to_cps(right, wheel_radius_m, counts_per_rev))))
