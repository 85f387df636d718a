"""Geometry of the pan-tilt camera 1.40 m above the floor (paper 6.2, 7): pinhole projection for a
given pan/tilt, per-pixel viewing rays, and the finite pan and tilt speed of a Sony EVI-D31-like head.

Pan is positive to the left, tilt positive up (as PanTiltState); image u to the right, v down.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

RESOLUTIONS = {"189x139": (189, 139), "320x240": (320, 240), "640x480": (640, 480)}


@dataclass(frozen=True)
class CameraParams:
    width_px: int = 189
    height_px: int = 139
    fov_h_rad: float = math.radians(48.0)
    fov_v_rad: float = math.radians(37.0)
    noise_sigma: float = 3.0  # grey levels per channel

    @property
    def fx(self) -> float:
        return (self.width_px / 2) / math.tan(self.fov_h_rad / 2)

    @property
    def fy(self) -> float:
        return (self.height_px / 2) / math.tan(self.fov_v_rad / 2)

    @property
    def cx(self) -> float:
        return (self.width_px - 1) / 2

    @property
    def cy(self) -> float:
        return (self.height_px - 1) / 2


def camera_basis(yaw_world_rad: float, tilt_rad: float) -> np.ndarray:
    """Rows forward, left, up of the camera in the world frame, for the world azimuth of the
    optical axis (robot yaw + pan) and the tilt."""
    ca, sa = math.cos(yaw_world_rad), math.sin(yaw_world_rad)
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    return np.array([[ct * ca, ct * sa, st], [-sa, ca, 0.0], [-st * ca, -st * sa, ct]])


def project(points_xyz: np.ndarray, cam_xyz, yaw_world_rad: float, tilt_rad: float,
            cam: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2: u, v) of world points and their depth along the optical axis (N,);
    points with depth <= 0 are behind the camera (their pixels are meaningless)."""
    p = np.atleast_2d(np.asarray(points_xyz, dtype=np.float64)) - np.asarray(cam_xyz, dtype=np.float64)
    basis = camera_basis(yaw_world_rad, tilt_rad)
    f, l, u = p @ basis[0], p @ basis[1], p @ basis[2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        uv = np.stack([cam.cx - cam.fx * l / f, cam.cy - cam.fy * u / f], axis=1)
    return uv, f


def pixel_rays_camera(cam: CameraParams) -> np.ndarray:
    """Unnormalised viewing rays of every pixel centre in (forward, left, up), shape (H, W, 3)."""
    u = np.arange(cam.width_px, dtype=np.float32)
    v = np.arange(cam.height_px, dtype=np.float32)
    uu, vv = np.meshgrid(u, v)
    rays = np.empty((cam.height_px, cam.width_px, 3), dtype=np.float32)
    rays[..., 0] = 1.0
    rays[..., 1] = -(uu - cam.cx) / cam.fx
    rays[..., 2] = -(vv - cam.cy) / cam.fy
    return rays


def pixel_rays_world(rays_cam: np.ndarray, yaw_world_rad: float, tilt_rad: float) -> np.ndarray:
    """The camera-frame rays turned into the world frame (H, W, 3), float32, not normalised."""
    basis = camera_basis(yaw_world_rad, tilt_rad).astype(np.float32)
    return rays_cam @ basis


@dataclass(frozen=True)
class PanTiltParams:
    """Limits of the pan-tilt head (EVI-D31: +-100 deg pan at up to 80 deg/s, +-25 deg tilt at 50 deg/s)."""

    pan_min_rad: float = math.radians(-100.0)
    pan_max_rad: float = math.radians(100.0)
    tilt_min_rad: float = math.radians(-25.0)
    tilt_max_rad: float = math.radians(25.0)
    pan_speed_radps: float = math.radians(80.0)
    tilt_speed_radps: float = math.radians(50.0)


@dataclass(frozen=True)
class PanTilt:
    """Current and target angles of the head."""

    pan_rad: float = 0.0
    tilt_rad: float = 0.0
    target_pan_rad: float = 0.0
    target_tilt_rad: float = 0.0

    @property
    def moving(self) -> bool:
        return abs(self.pan_rad - self.target_pan_rad) > 1e-6 or abs(self.tilt_rad - self.target_tilt_rad) > 1e-6


def command(state: PanTilt, pan_rad: float, tilt_rad: float, params: PanTiltParams) -> PanTilt:
    """Set a new absolute target, clipped to the mechanical limits."""
    return replace(state, target_pan_rad=min(max(pan_rad, params.pan_min_rad), params.pan_max_rad),
                   target_tilt_rad=min(max(tilt_rad, params.tilt_min_rad), params.tilt_max_rad))


def advance(state: PanTilt, dt_s: float, params: PanTiltParams) -> PanTilt:
    """Move towards the target at the maximum speed of each axis for dt_s."""
    def toward(cur: float, tgt: float, speed: float) -> float:
        d = tgt - cur
        lim = speed * max(dt_s, 0.0)
        return tgt if abs(d) <= lim else cur + math.copysign(lim, d)

    return replace(state, pan_rad=toward(state.pan_rad, state.target_pan_rad, params.pan_speed_radps),
                   tilt_rad=toward(state.tilt_rad, state.target_tilt_rad, params.tilt_speed_radps))
