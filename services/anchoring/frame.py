"""Robot frame <-> odometry frame for positions and covariances (REP 103)."""
from __future__ import annotations

import math

import numpy as np

from services.anchoring.percept import Pose2D
from services.anchoring.pose_history import wrap_angle


def rotation(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def robot_to_odom(xy_m: tuple[float, float], cov_m2, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """A robot-frame position Gaussian expressed in the odometry frame at the given robot pose."""
    r = rotation(pose.yaw_rad)
    mean = r @ np.asarray(xy_m, dtype=float) + np.array([pose.x_m, pose.y_m])
    cov = r @ np.asarray(cov_m2, dtype=float) @ r.T
    return mean, 0.5 * (cov + cov.T)


def robot_to_odom_many(xy_m: np.ndarray, cov_m2: np.ndarray, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    """robot_to_odom for m percepts at once: means (m, 2) and covariances (m, 2, 2), with R C R^T
    written out per element (the same products and sums as the matrix form)."""
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    cv = np.asarray(cov_m2, dtype=float).reshape(-1, 4)
    x, y = xy[:, 0], xy[:, 1]
    mean = np.empty_like(xy)
    mean[:, 0] = (c * x + -s * y) + pose.x_m
    mean[:, 1] = (s * x + c * y) + pose.y_m
    c00, c01, c10, c11 = cv[:, 0], cv[:, 1], cv[:, 2], cv[:, 3]
    a00, a01 = c * c00 + -s * c10, c * c01 + -s * c11
    a10, a11 = s * c00 + c * c10, s * c01 + c * c11
    out = np.empty_like(cv)
    b01, b10 = a00 * s + a01 * c, a10 * c + a11 * -s
    out[:, 0] = a00 * c + a01 * -s
    out[:, 1] = out[:, 2] = 0.5 * (b01 + b10)
    out[:, 3] = a10 * s + a11 * c
    return mean, out.reshape(-1, 2, 2)


def odom_to_polar(xy_odom: np.ndarray, pose: Pose2D) -> tuple[float, float]:
    """Bearing (rad, counter-clockwise from the robot's heading) and distance (m) of an odom point."""
    dx, dy = float(xy_odom[0]) - pose.x_m, float(xy_odom[1]) - pose.y_m
    return wrap_angle(math.atan2(dy, dx) - pose.yaw_rad), math.hypot(dx, dy)


def odom_to_polar_many(xy_odom: np.ndarray, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(xy_odom, dtype=float).reshape(-1, 2) - np.array([pose.x_m, pose.y_m])
    bearing = (np.arctan2(d[:, 1], d[:, 0]) - pose.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    return bearing, np.hypot(d[:, 0], d[:, 1])
