"""Robot frame <-> odometry frame for positions and covariances (REP 103)."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.percept import Pose2D


def rotation(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def robot_to_odom(xy_m: tuple[float, float], cov_m2, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """A robot-frame position Gaussian expressed in the odometry frame at the given robot pose."""
    r = rotation(pose.yaw_rad)
    mean = r @ np.asarray(xy_m, dtype=float) + np.array([pose.x_m, pose.y_m])
    cov = r @ np.asarray(cov_m2, dtype=float) @ r.T
    return mean, 0.5 * (cov + cov.T)


def robot_to_odom_many(xy_m, cov_m2, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """robot_to_odom for m percepts at once (means (m, 2), covariances (m, 2, 2)): the same 2x2
    products, stacked, so each result equals robot_to_odom's bit for bit."""
    r = rotation(pose.yaw_rad)
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    cv = np.asarray(cov_m2, dtype=float).reshape(-1, 2, 2)
    mean = (r @ xy[:, :, None])[:, :, 0] + np.array([pose.x_m, pose.y_m])
    cov = r @ cv @ r.T
    return mean, 0.5 * (cov + cov.transpose(0, 2, 1))


def odom_to_polar(xy_odom: np.ndarray | Sequence[float], pose: Pose2D) -> tuple[float, float]:
    """Bearing (rad, counter-clockwise from the robot's heading) and distance (m) of an odom point."""
    dx, dy = float(xy_odom[0]) - pose.x_m, float(xy_odom[1]) - pose.y_m
    return wrap_angle(math.atan2(dy, dx) - pose.yaw_rad), math.hypot(dx, dy)


def odom_to_polar_many(xy_odom: np.ndarray, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(xy_odom, dtype=float).reshape(-1, 2) - np.array([pose.x_m, pose.y_m])
    bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose.yaw_rad)
    return bearing, np.hypot(d[:, 0], d[:, 1])
