"""A face in the simulated camera image is found by the vision pipeline (issue 5, item 6): the
simulator renders its people's faces (real photos of people the face model never saw, issue 11, or
the shipped eigenface model's reconstructions), and the vision service's own pipeline, built from
the same settings, finds them at the right bearing."""
from __future__ import annotations

import math

import pytest

from anchorbot.common.face_split import ORL_DIR
from anchorbot.common.settings import load_settings
from anchorbot.services.sim.face_photos import read_sim_photos
from anchorbot.services.sim.face_texture import eigenface_texture, photo_texture
from anchorbot.services.sim.oracle_follower import OracleFollower
from anchorbot.services.sim.world import World, WorldConfig
from anchorbot.services.vision.face_model_file import load_face_model
from anchorbot.services.vision.service import VisionSettings, build_pipeline


@pytest.fixture(scope="module", params=["photo", "eigenface"])
def pipeline_and_world(request):
    if request.param == "photo" and not read_sim_photos():
        pytest.skip(f"ORL photos of the simulator's people not found at {ORL_DIR}")
    settings = load_settings(VisionSettings, env={})  # config/sim.toml: the simulator's calibration
    pipeline, _ = build_pipeline(settings.vision)
    texture = (photo_texture(read_sim_photos()) if request.param == "photo"
               else eigenface_texture(load_face_model()["detect"]))
    world = World(WorldConfig(setup="setup1"), seed=0, face_texture=texture)
    return pipeline, world


def test_p1_looking_at_the_camera_is_found_at_its_true_bearing(pipeline_and_world):
    pipeline, world = pipeline_and_world
    follower = OracleFollower()
    found = checked = 0
    t_ns = 0
    for k in range(2400):  # 120 s: P1 approaches, then guides the (truth-following) robot
        p1 = next(p for p in world.people if p.person_id == "P1")
        rx, ry, ryaw = world.robot.x_m, world.robot.y_m, world.robot.yaw_rad
        dx, dy = p1.xy[0] - rx, p1.xy[1] - ry
        dist, bearing = math.hypot(dx, dy), math.atan2(math.sin(math.atan2(dy, dx) - ryaw),
                                                       math.cos(math.atan2(dy, dx) - ryaw))
        world.command_pan_tilt(bearing, math.atan2(p1.height_m - 0.12 - world.config.robot.camera_z_m, max(dist, 0.3)))
        world.step(0.05, follower.command((rx, ry), ryaw, tuple(p1.xy)))
        t_ns += 50_000_000
        if k % 10 or not (p1.looking_at_robot and 0.9 < dist < 2.2 and abs(bearing) < 0.35):
            continue
        state = world.pan_tilt_state(t_ns)
        if abs(state.pan_rad - bearing) > math.radians(5):
            continue  # the head is still turning
        checked += 1
        faces = pipeline.process(world.render(t_ns), state.pan_rad, state.tilt_rad, t_ns)
        if any(abs(f.attributes.bearing_rad - bearing) < math.radians(6) and abs(f.attributes.distance_m - dist) < 0.6
               for f in faces):
            found += 1
        if checked >= 8:
            break
    print(f"P1 found in {found} of {checked} frames")
    assert checked >= 4, f"the script showed P1's face to the camera only {checked} times"
    assert found >= checked - 1, f"found P1's face (bearing within 6 deg, distance within 0.6 m) in {found} of {checked} frames"
