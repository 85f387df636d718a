"""The laser's pose on the base: common/laser_mount.py (part of the robot geometry, [robot.geometry.laser]).

Kept as an import path for the base's modules and tools that read it from here.
"""
from anchorbot.common.laser_mount import DEFAULT_LASER_X_M, LaserMount

__all__ = ["DEFAULT_LASER_X_M", "LaserMount"]
