"""Face percept attributes (paper 6.2): bearing from the pan-tilt angles at acquisition time plus
the pixel position, distance from face size (distance ~ 1/size), height above the ground."""
from __future__ import annotations

import math
from dataclasses import dataclass

from anchorbot.common.robot_geometry import PAPER_ROBOT


@dataclass(frozen=True)
class CameraModel:
    """Pinhole pan-tilt camera. face_width_m is the calibrated constant: the real width of the
    central-face window, so distance = face_width_m * focal_px / window_px."""

    hfov_rad: float = math.radians(60.0)
    camera_height_m: float = PAPER_ROBOT.camera_height_m  # [robot.geometry]
    face_width_m: float = 0.115

    def focal_px(self, image_width_px: int) -> float:
        return (image_width_px / 2.0) / math.tan(self.hfov_rad / 2.0)


@dataclass(frozen=True)
class FaceAttributes:
    bearing_rad: float      # robot frame, counter-clockwise, 0 straight ahead
    elevation_rad: float    # above the horizontal
    distance_m: float       # along the line of sight
    height_m: float         # face centre above the ground


def face_attributes(cam: CameraModel, u_px: float, v_px: float, window_w_px: float,
                    image_w_px: int, image_h_px: int, pan_rad: float, tilt_rad: float) -> FaceAttributes:
    """Attributes of a face whose central window (width window_w_px) is centred at pixel (u, v)."""
    f = cam.focal_px(image_w_px)
    bearing = pan_rad + math.atan2((image_w_px - 1) / 2.0 - u_px, f)     # left of centre = positive
    elevation = tilt_rad + math.atan2((image_h_px - 1) / 2.0 - v_px, f)  # above centre = positive
    distance = cam.face_width_m * f / max(window_w_px, 1e-6)
    height = cam.camera_height_m + distance * math.sin(elevation)
    return FaceAttributes(math.atan2(math.sin(bearing), math.cos(bearing)), elevation, distance, height)
