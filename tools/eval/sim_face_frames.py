"""Labelled face-detection frames from the simulator (issue 11): the office of experiment setup 2
(P1 walking, four bystanders, wooden furniture) at seeded moments, the camera turned at a person or
anywhere, rendered at the simulator's camera resolution with the faces the simulator's people wear
(real photos of common/face_split.py's SIM_PEOPLE, whom the face model never saw). Boxes come from
the ground truth: a face turned within 30 deg of the camera is labelled; turned 30-60 deg, smaller
than 12 px, cut by the image border or behind a nearer person, it is `ignore` (neither a miss nor a
false positive); the back of a head is no face."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.sim import camera_geometry as cg
from anchorbot.services.sim.people import HEAD_HALF_HEIGHT_M, HEAD_HALF_WIDTH_M
from anchorbot.services.sim.world import World, WorldConfig
from anchorbot.tools.train.face_images import LabelledImage

FACE_UP_M = 0.09            # face box top above the head centre (brows and forehead)
MIN_FACE_PX = 12.0          # smaller faces are ignore boxes


def face_boxes(world: World, pan_rad: float, tilt_rad: float):
    """[(box (left, top, w, h), ignore)] of the people's faces in the frame at pan/tilt."""
    cam = world.config.camera
    cam_xyz = world.camera_xyz()
    yaw = world.robot.yaw_rad + pan_rad
    heads = [p.head_xyz() for p in world.people]
    if not heads:
        return []
    uv, depth = cg.project(np.array(heads), cam_xyz, yaw, tilt_rad, cam)
    out = []
    for i, p in enumerate(world.people):
        f = float(depth[i])
        if f <= 0.2:
            continue
        u, v = uv[i]
        w = 2 * HEAD_HALF_WIDTH_M * cam.fx / f
        top = v - FACE_UP_M * cam.fy / f
        bottom = v + HEAD_HALF_HEIGHT_M * cam.fy / f
        box = (u - w / 2, top, w, bottom - top)
        if box[0] + box[2] < 0 or box[0] > cam.width_px or bottom < 0 or top > cam.height_px:
            continue
        to_cam = math.atan2(cam_xyz[1] - p.xy[1], cam_xyz[0] - p.xy[0])
        turn = abs(wrap_angle(p.gaze_rad - to_cam))
        if turn > math.radians(60):
            continue                                        # the back or the side of the head
        cut = box[0] < 0 or box[1] < 0 or box[0] + box[2] > cam.width_px or bottom > cam.height_px
        hidden = any(float(depth[j]) < f and abs(uv[j][0] - u) < 0.22 * cam.fx / float(depth[j])
                     for j in range(len(heads)) if j != i and depth[j] > 0.2)
        ignore = turn > math.radians(30) or w / 1.25 < MIN_FACE_PX or cut or hidden
        out.append((tuple(float(x) for x in box), ignore))
    return out


def sim_frames(n: int = 60, seed: int = 0, width_px: int = 189, height_px: int = 139,
               faces: str = "photo") -> list[LabelledImage]:
    """`n` labelled frames: world seeds seed..seed+n-1, each stepped a seeded 0-40 s; every other
    frame the camera is turned at a random person's head, the others anywhere (-90..90 deg)."""
    from anchorbot.services.sim.face_photos import load_face_texture

    tex = load_face_texture(faces)
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        cfg = WorldConfig(setup="setup2", camera=cg.CameraParams(width_px=width_px, height_px=height_px))
        world = World(cfg, seed=seed + k, **({"face_texture": tex} if tex is not None else {}))
        for _ in range(int(rng.uniform(0, 40) / 0.25)):
            world.step(0.25)
        cam_xyz = world.camera_xyz()
        if k % 2 == 0 and world.people:
            p = world.people[int(rng.integers(len(world.people)))]
            h = p.head_xyz()
            bearing = math.atan2(h[1] - cam_xyz[1], h[0] - cam_xyz[0])
            pan = wrap_angle(bearing - world.robot.yaw_rad + rng.normal(0, 0.1))
            tilt = math.atan2(h[2] - cam_xyz[2], math.hypot(h[0] - cam_xyz[0], h[1] - cam_xyz[1]))
        else:
            pan, tilt = float(rng.uniform(-math.pi / 2, math.pi / 2)), float(rng.uniform(-0.1, 0.25))
        img = world.render(pan_rad=pan, tilt_rad=tilt)
        labels = face_boxes(world, pan, tilt)
        out.append(LabelledImage(f"sim-seed{seed + k}.png", img, [tuple(int(round(x)) for x in b) for b, _ in labels],
                                 [ig for _, ig in labels]))
    return out
