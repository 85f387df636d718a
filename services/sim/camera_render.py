"""Renders the pan-tilt camera's colour frame of the office (paper 6.2, 7): floor, walls, wooden
furniture and people (legs, torso, a head ellipsoid with skin, hair and a face texture where the
person faces the camera) under the room's varying lighting, plus Gaussian camera noise.

Per-pixel ray casting in numpy with a depth buffer; every object is tested only inside the pixel
rectangle its projected bounding box covers. Pure: the noise comes from the Generator passed in,
the face texture from a callable name -> 43x37 grey image (the eigenface model's
`coefficients_to_image` in the lead's wiring; `placeholder_face` by default).
"""
from __future__ import annotations

import math
import zlib
from typing import Callable, Sequence

import numpy as np

from anchorbot.services.sim.camera_geometry import CameraParams, pixel_rays_camera, pixel_rays_world, project
from anchorbot.services.sim.people import HEAD_HALF_HEIGHT_M, HEAD_HALF_WIDTH_M, Person
from anchorbot.services.sim.room import Room

FACE_W_PX, FACE_H_PX = 37, 43  # the paper's face-space sample size (width x height)
FACE_W_M, FACE_H_M = 0.13, 0.15  # the part of the face the 37x43 sample covers: brows to mouth
FACE_TOP_M = 0.065  # top of that part above the head centre
LEG_TOP_M = 0.85
LEG_RADIUS_M = 0.07
TORSO_RADIUS_M = 0.19
TROUSER_RGB = (45, 45, 55)

FaceTexture = Callable[[str], np.ndarray]


def placeholder_face(name: str) -> np.ndarray:
    """A simple procedural 43x37 grey face (eyes, brows, nose and mouth darker than the skin),
    slightly different per name; stands in until the shipped eigenface model renders faces."""
    h = zlib.crc32(name.encode())
    img = np.full((FACE_H_PX, FACE_W_PX), 180.0, dtype=np.float32)
    yy, xx = np.mgrid[0:FACE_H_PX, 0:FACE_W_PX].astype(np.float32)
    eye_row = 14 + (h % 3)
    eye_dx = 8.5 + (h >> 3) % 2
    for cx in (18 - eye_dx, 18 + eye_dx):
        img -= 110 * np.exp(-(((xx - cx) / 3.2) ** 2 + ((yy - eye_row) / 1.9) ** 2))  # eye
        img -= 50 * np.exp(-(((xx - cx) / 4.5) ** 2 + ((yy - eye_row + 4.5) / 1.1) ** 2))  # brow
    img -= 45 * np.exp(-(((xx - 18) / 2.2) ** 2 + ((yy - 25) / 2.0) ** 2))  # nose tip shadow
    img -= 20 * np.exp(-(((xx - 18) / 1.2) ** 2 + ((yy - 20) / 5.0) ** 2))  # nose ridge side
    mouth_row = 33 + (h >> 5) % 2
    img -= 85 * np.exp(-(((xx - 18) / (6.0 + (h >> 7) % 2)) ** 2 + ((yy - mouth_row) / 1.5) ** 2))  # mouth
    img -= 25 * (np.abs(xx - 18) / 18.0) ** 3  # cheeks fall away to the sides
    return np.clip(img, 0, 255).astype(np.uint8)


def _box_corners(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float) -> list:
    return [[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]


class Renderer:
    """Static room geometry and per-pixel rays prepared once; render() draws one frame."""

    def __init__(self, room: Room, cam: CameraParams, face_texture: FaceTexture = placeholder_face):
        self.room = room
        self.cam = cam
        self.face_texture = face_texture
        self._faces: dict[str, np.ndarray] = {}
        self.rays_cam = pixel_rays_camera(cam)
        self.walls = room.wall_segments().astype(np.float32)
        self.wall_rgb = np.array([w.rgb for w in room.walls], dtype=np.float32)
        n = self.walls[:, 2:4] - self.walls[:, 0:2]
        normal_angle = np.arctan2(n[:, 0], -n[:, 1])
        self.wall_shade = (0.88 + 0.10 * np.cos(normal_angle - 0.6)).astype(np.float32)
        self.boxes = room.boxes
        self.box_rgb = np.array([b.rgb for b in room.boxes], dtype=np.float32).reshape(-1, 3)
        self.box_corners = np.array([[[x, y, z] for x in (b.x_min_m, b.x_max_m) for y in (b.y_min_m, b.y_max_m)
                                      for z in (b.z_min_m, b.z_max_m)] for b in room.boxes]).reshape(-1, 8, 3)
        self.wall_corners = np.array([[[w.x0_m, w.y0_m, 0.0], [w.x1_m, w.y1_m, 0.0], [w.x0_m, w.y0_m, w.height_m],
                                       [w.x1_m, w.y1_m, w.height_m]] * 2 for w in room.walls]).reshape(-1, 8, 3)
        self._fx, self._fy, self._cx, self._cy = cam.fx, cam.fy, cam.cx, cam.cy

    def _face(self, name: str) -> np.ndarray:
        tex = self._faces.get(name)
        if tex is None:
            t = np.asarray(self.face_texture(name), dtype=np.float32)
            if t.ndim == 3:
                t = t.mean(axis=2)
            if t.shape != (FACE_H_PX, FACE_W_PX):
                raise ValueError(f"face texture must be {FACE_H_PX}x{FACE_W_PX}, got {t.shape}")
            # normalise so that its border is the skin tone: no seam where the texture ends
            border = np.median(np.concatenate([t[0], t[-1], t[:, 0], t[:, -1]]))
            tex = np.clip(t / max(float(border), 1.0), 0.05, 1.6).astype(np.float32)
            self._faces[name] = tex
        return tex

    def render(self, cam_xyz, yaw_world_rad: float, tilt_rad: float, people: Sequence[Person],
               rng: np.random.Generator | None) -> np.ndarray:
        """One BGR uint8 frame (H, W, 3) seen from cam_xyz with optical axis azimuth yaw_world_rad."""
        cam = self.cam
        D = pixel_rays_world(self.rays_cam, yaw_world_rad, tilt_rad)
        dx, dy, dz = D[..., 0], D[..., 1], D[..., 2]
        cx, cy, cz = (float(v) for v in cam_xyz)
        room = self.room
        # material index per pixel: 0 floor, 1 ceiling, then walls, boxes, then people parts
        n_walls, n_boxes = len(self.walls), len(self.boxes)
        base_box = 2 + n_walls
        base_people = base_box + n_boxes
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t_floor = np.where(dz < 0, -cz / dz, np.inf).astype(np.float32)
            t_ceil = np.where(dz > 0, (room.ceiling_z_m - cz) / dz, np.inf).astype(np.float32)
        tbest = np.minimum(t_floor, t_ceil)
        mat = np.where(t_floor <= t_ceil, 0, 1).astype(np.int16)
        shade = np.where(mat == 0, np.float32(1.0), np.float32(0.92)).astype(np.float32)
        # walls: 2-D ray-segment intersection of the horizontal ray component
        wall_rects = self._rects(self.wall_corners, cam_xyz, yaw_world_rad, tilt_rad)
        for i, (x0, y0, x1, y1) in enumerate(self.walls):
            sl = wall_rects[i]
            if sl is None:
                continue
            ex, ey = x1 - x0, y1 - y0
            ax, ay = x0 - cx, y0 - cy
            wdx, wdy, tb = dx[sl], dy[sl], tbest[sl]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                inv = 1.0 / (wdx * ey - wdy * ex)
                t = (ax * ey - ay * ex) * inv
                s = (ax * wdy - ay * wdx) * inv
            m = (t > 0) & (s >= 0) & (s <= 1) & (t < tb)
            tb[m] = t[m]
            mat[sl][m] = 2 + i
            shade[sl][m] = self.wall_shade[i]
        # boxes: slab test inside their projected rectangle
        box_rects = self._rects(self.box_corners, cam_xyz, yaw_world_rad, tilt_rad)
        for j, b in enumerate(self.boxes):
            sl = box_rects[j]
            if sl is None:
                continue
            ddx, ddy, ddz = dx[sl], dy[sl], dz[sl]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                tx0, tx1 = (b.x_min_m - cx) / ddx, (b.x_max_m - cx) / ddx
                ty0, ty1 = (b.y_min_m - cy) / ddy, (b.y_max_m - cy) / ddy
                tz0, tz1 = (b.z_min_m - cz) / ddz, (b.z_max_m - cz) / ddz
            nx, ny, nz = np.minimum(tx0, tx1), np.minimum(ty0, ty1), np.minimum(tz0, tz1)
            near = np.maximum(np.maximum(nx, ny), nz)
            far = np.minimum(np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1)), np.maximum(tz0, tz1))
            tb = tbest[sl]
            m = (near <= far) & (near > 0) & (near < tb)
            if not m.any():
                continue
            tb[m] = near[m]
            mat[sl][m] = base_box + j
            face_shade = np.where(nz >= np.maximum(nx, ny), np.float32(1.0),
                                  np.where(nx >= ny, np.float32(0.86), np.float32(0.76)))
            shade[sl][m] = face_shade[m]
        # people: legs and torso as vertical cylinders, the head as an ellipsoid
        heads = []
        person_rgb = []
        parts = []  # (kind, material, geometry) of every person part, corners batched for one projection
        corners = []
        for k, p in enumerate(people):
            px, py = (float(v) for v in p.xy)
            base = base_people + 4 * k  # trousers, torso, neck, head
            person_rgb += [TROUSER_RGB, p.torso_rgb, p.skin_rgb, p.skin_rgb]
            shoulder = p.height_m - 0.27
            cyls = [(lx, ly, LEG_RADIUS_M, 0.0, LEG_TOP_M, base) for lx, ly in p.legs_xy()]
            cyls += [(px, py, TORSO_RADIUS_M, LEG_TOP_M, shoulder, base + 1), (px, py, 0.05, shoulder, shoulder + 0.08, base + 2)]
            for x, y, r, z0, z1, mtl in cyls:
                parts.append(("cyl", (x, y, r, z0, z1, mtl)))
                corners.append(_box_corners(x - r, y - r, x + r, y + r, z0, z1))
            hc = p.head_xyz()
            parts.append(("head", (k, p, hc, base + 3)))
            corners.append(_box_corners(hc[0] - HEAD_HALF_WIDTH_M, hc[1] - HEAD_HALF_WIDTH_M, hc[0] + HEAD_HALF_WIDTH_M,
                                        hc[1] + HEAD_HALF_WIDTH_M, hc[2] - HEAD_HALF_HEIGHT_M, hc[2] + HEAD_HALF_HEIGHT_M))
        rects = self._rects(np.array(corners).reshape(-1, 8, 3), cam_xyz, yaw_world_rad, tilt_rad) if parts else []
        for (kind, geom), sl in zip(parts, rects):
            if sl is None:
                continue
            if kind == "cyl":
                self._cylinder(*geom, sl, cam_xyz, D, tbest, mat, shade)
            else:
                k, p, hc, mtl = geom
                if self._head(hc, mtl, sl, cam_xyz, D, tbest, mat, shade):
                    heads.append((k, p, hc, sl))
        palette = np.concatenate([np.array([room.floor_rgb, room.ceiling_rgb], dtype=np.float32), self.wall_rgb,
                                  self.box_rgb, np.array(person_rgb, dtype=np.float32).reshape(-1, 3)])
        albedo = palette[mat] * shade[..., None]
        # heads: hair at the back and top, skin at the front with the face texture
        for k, p, hc, sl in heads:
            m = mat[sl] == base_people + 4 * k + 3
            if not m.any():
                continue
            tt = tbest[sl][m]
            qx = cx + tt * dx[sl][m] - hc[0]
            qy = cy + tt * dy[sl][m] - hc[1]
            qz = cz + tt * dz[sl][m] - hc[2]
            g = p.gaze_rad
            f = qx * math.cos(g) + qy * math.sin(g)
            lat = -qx * math.sin(g) + qy * math.cos(g)
            phi = np.arctan2(lat, f)
            skin = (np.abs(phi) < math.radians(95)) & (qz < 0.075)
            grey = np.ones_like(tt)
            tex = self._face(p.name)
            inface = skin & (f > 0) & (np.abs(lat) < FACE_W_M / 2) & (qz < FACE_TOP_M) & (qz > FACE_TOP_M - FACE_H_M)
            if inface.any():
                col = ((lat[inface] + FACE_W_M / 2) / FACE_W_M * FACE_W_PX).astype(np.int32).clip(0, FACE_W_PX - 1)
                row = ((FACE_TOP_M - qz[inface]) / FACE_H_M * FACE_H_PX).astype(np.int32).clip(0, FACE_H_PX - 1)
                grey[inface] = tex[row, col]
            rgb = np.where(skin[:, None], np.array(p.skin_rgb, np.float32)[None] * grey[:, None],
                           np.array(p.hair_rgb, np.float32)[None])
            a = albedo[sl]
            a[m] = rgb * shade[sl][m][:, None]
        # lighting from the hit point's position in the room
        hx = cx + np.minimum(tbest, 50.0) * dx
        hy = cy + np.minimum(tbest, 50.0) * dy
        img = albedo * room.lighting.gain_rgb(hx, hy)
        if rng is not None and cam.noise_sigma > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cam.noise_sigma)
        return np.ascontiguousarray(np.clip(img, 0, 255).astype(np.uint8)[..., ::-1])

    def _rects(self, corners: np.ndarray, cam_xyz, yaw: float, tilt: float) -> list:
        """Per object (K, 8 corner points), the pixel slice its projection covers; None when it
        cannot be seen, the whole image when it reaches behind the camera."""
        k = corners.shape[0]
        uv, depth = project(corners.reshape(-1, 3), cam_xyz, yaw, tilt, self.cam)
        uv = uv.reshape(k, 8, 2)
        depth = depth.reshape(k, 8)
        W, H = self.cam.width_px, self.cam.height_px
        behind = depth <= 0.02
        with np.errstate(invalid="ignore"):
            u0 = np.floor(uv[..., 0].min(axis=1)) - 1
            u1 = np.ceil(uv[..., 0].max(axis=1)) + 2
            v0 = np.floor(uv[..., 1].min(axis=1)) - 1
            v1 = np.ceil(uv[..., 1].max(axis=1)) + 2
        out = []
        full = np.s_[:, :]
        for i in range(k):
            if behind[i].all():
                out.append(None)
            elif behind[i].any():
                out.append(full)
            else:
                a, b = max(int(u0[i]), 0), min(int(u1[i]), W)
                c, d = max(int(v0[i]), 0), min(int(v1[i]), H)
                out.append(np.s_[c:d, a:b] if a < b and c < d else None)
        return out

    def _cylinder(self, x: float, y: float, r: float, z0: float, z1: float, material: int, sl, cam_xyz,
                  D, tbest, mat, shade) -> None:
        cx, cy, cz = (float(v) for v in cam_xyz)
        ddx, ddy, ddz = D[..., 0][sl], D[..., 1][sl], D[..., 2][sl]
        fx, fy = cx - x, cy - y
        a = ddx * ddx + ddy * ddy
        b = ddx * fx + ddy * fy
        c = fx * fx + fy * fy - r * r
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        z = cz + t * ddz
        tb = tbest[sl]
        m = (disc > 0) & (t > 0) & (z >= z0) & (z <= z1) & (t < tb)
        if not m.any():
            return
        tb[m] = t[m]
        mat[sl][m] = material
        # Lambert-like fall-off towards the silhouette
        shade[sl][m] = (0.62 + 0.38 * np.sqrt(np.maximum(disc[m], 0)) / (np.sqrt(a[m]) * r)).astype(np.float32)

    def _head(self, hc, material: int, sl, cam_xyz, D, tbest, mat, shade) -> bool:
        a_h, c_h = HEAD_HALF_WIDTH_M, HEAD_HALF_HEIGHT_M
        k = a_h / c_h  # scale z so the ellipsoid becomes a sphere of radius a_h
        cx, cy, cz = (float(v) for v in cam_xyz)
        ddx, ddy, ddz = D[..., 0][sl], D[..., 1][sl], D[..., 2][sl] * k
        fx, fy, fz = cx - hc[0], cy - hc[1], (cz - hc[2]) * k
        a = ddx * ddx + ddy * ddy + ddz * ddz
        b = ddx * fx + ddy * fy + ddz * fz
        c = fx * fx + fy * fy + fz * fz - a_h * a_h
        disc = b * b - a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        tb = tbest[sl]
        m = (disc > 0) & (t > 0) & (t < tb)
        if not m.any():
            return False
        tb[m] = t[m]
        mat[sl][m] = material
        shade[sl][m] = (0.70 + 0.30 * np.sqrt(np.maximum(disc[m], 0)) / (np.sqrt(a[m]) * a_h)).astype(np.float32)
        return True
