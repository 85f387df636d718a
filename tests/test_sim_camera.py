"""The simulated pan-tilt camera (services/sim/camera_geometry.py, camera_render.py)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.sim import camera_geometry as cg
from anchorbot.services.sim.camera_render import FACE_H_PX, FACE_W_PX, placeholder_face
from anchorbot.services.sim.world import World, WorldConfig


def test_projection_centre_and_directions():
    cam = cg.CameraParams()
    uv, depth = cg.project([[3.0, 0.0, 1.4], [3.0, 0.5, 1.4], [3.0, 0.0, 1.9]], (0.0, 0.0, 1.4), 0.0, 0.0, cam)
    assert uv[0] == pytest.approx((cam.cx, cam.cy))
    assert uv[1, 0] < cam.cx and uv[1, 1] == pytest.approx(cam.cy)  # left of the axis: image left
    assert uv[2, 1] < cam.cy and uv[2, 0] == pytest.approx(cam.cx)  # above: image top
    assert depth == pytest.approx([3.0, 3.0, 3.0])
    # a point at the edge of the horizontal field of view lands at the image border
    a = cam.fov_h_rad / 2
    uv, _ = cg.project([[math.cos(a), -math.sin(a), 1.4]], (0, 0, 1.4), 0.0, 0.0, cam)
    assert uv[0, 0] == pytest.approx(cam.cx + cam.width_px / 2)


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-3, 3), tilt=st.floats(-0.4, 0.4), u=st.integers(0, 188), v=st.integers(0, 138),
       depth=st.floats(0.5, 6.0))
def test_pixel_rays_project_back_to_their_pixel(yaw, tilt, u, v, depth):
    cam = cg.CameraParams()
    rays = cg.pixel_rays_world(cg.pixel_rays_camera(cam), yaw, tilt)
    p = np.array([0.3, -0.2, 1.4]) + depth * rays[v, u].astype(np.float64)
    uv, d = cg.project(p, (0.3, -0.2, 1.4), yaw, tilt, cam)
    assert uv[0] == pytest.approx((u, v), abs=1e-3) and d[0] == pytest.approx(depth, rel=1e-5)


def test_pan_tilt_moves_at_finite_speed_and_clips():
    p = cg.PanTiltParams()
    s = cg.command(cg.PanTilt(), math.radians(60), math.radians(40), p)
    assert s.target_tilt_rad == pytest.approx(p.tilt_max_rad)
    s = cg.advance(s, 0.5, p)
    assert s.pan_rad == pytest.approx(math.radians(40)) and s.moving
    assert s.tilt_rad == pytest.approx(math.radians(25))
    s = cg.advance(s, 0.5, p)
    assert s.pan_rad == pytest.approx(math.radians(60)) and not s.moving
    assert cg.advance(s, 10.0, p) == s


def test_resolutions():
    assert cg.RESOLUTIONS["189x139"] == (189, 139)
    for w, h in cg.RESOLUTIONS.values():
        world = World(WorldConfig(camera=cg.CameraParams(w, h)), seed=0)
        img = world.render(0, 0.0, 0.0)
        assert img.shape == (h, w, 3) and img.dtype == np.uint8


def _world_with_p1_facing_camera(x=1.6, y=0.3, gaze_to_robot=True, face=placeholder_face, noise=3.0):
    world = World(WorldConfig(camera=cg.CameraParams(noise_sigma=noise)), seed=0, face_texture=face)
    world.crowd.bystanders.clear()
    p = world.people[0]
    p.x_m, p.y_m = x, y
    p.yaw_rad = math.atan2(-y, -x)
    p.gaze_rad = p.yaw_rad if gaze_to_robot else p.yaw_rad + math.pi
    return world, p


def test_head_appears_at_its_projected_pixel_with_skin_and_face():
    world, p = _world_with_p1_facing_camera()
    cam = world.config.camera
    img = world.render(0, 0.0, 0.0).astype(np.float32)
    (u, v), = cg.project(p.head_xyz(), world.camera_xyz(), world.robot.yaw_rad, 0.0, cam)[0]
    u, v = int(round(u)), int(round(v))
    assert 0 <= u < cam.width_px and 0 <= v < cam.height_px
    # the skin colour at the cheek below the eyes: r-g chromaticity of skin, red > green > blue
    patch = img[v + 2:v + 5, u - 6:u - 3].reshape(-1, 3)  # BGR
    b, g, r = patch.mean(axis=0)
    assert r > g > b and 0.38 < r / (r + g + b) < 0.55
    # eyes darker than the cheeks: the face texture is there
    head_px = cam.fx * 0.16 / np.hypot(p.x_m, p.y_m)
    grey = img.mean(axis=2)
    row = grey[v - 3:v + 4, int(u - head_px / 2):int(u + head_px / 2)]
    assert row.min() < 0.75 * np.median(grey[v + 6:v + 10, u - 4:u + 4])
    # from behind: hair, no skin
    world2, _ = _world_with_p1_facing_camera(gaze_to_robot=False)
    back = world2.render(0, 0.0, 0.0).astype(np.float32)[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3)
    assert back.mean() < 0.6 * patch.mean()


def test_face_texture_callable_is_used_and_validated():
    calls = []

    def flat(name):
        calls.append(name)
        return np.full((FACE_H_PX, FACE_W_PX), 128, np.uint8)

    world, p = _world_with_p1_facing_camera(face=flat, noise=0.0)
    world.render(0, 0.0, 0.0)
    world.render(0, 0.0, 0.0)
    assert calls == [p.name]  # cached per name
    bad, _ = _world_with_p1_facing_camera(face=lambda n: np.zeros((10, 10)), noise=0.0)
    with pytest.raises(ValueError):
        bad.render(0, 0.0, 0.0)
    face = placeholder_face("Anna")
    assert face.shape == (43, 37) and face.dtype == np.uint8
    assert face[14, 9] < face[25, 3] and face[33, 18] < face[25, 3]


def test_person_out_of_view_when_panned_away_and_noise_is_seeded():
    world, p = _world_with_p1_facing_camera(noise=0.0)
    clean = world.render(0, 0.0, 0.0)
    away = world.render(0, math.radians(90), 0.0)
    assert not np.array_equal(clean, away)
    noisy, _ = _world_with_p1_facing_camera(noise=3.0)
    diff = noisy.render(0, 0.0, 0.0).astype(float) - clean.astype(float)
    assert 2.0 < diff.std() < 4.0
