"""Face textures of the simulated people (paper 6.2): either real photos of people the shipped face
model never saw (`photo_texture`, the default since issue 11: common/face_split.py's SIM_PEOPLE), or
reconstructions from the shipped eigenface model (`eigenface_texture`: every person gets fixed
face-space coefficients from a seed of their own, so such faces lie in the detector's face space by
construction). The same person has the same face in every run. Pure: images and the face space come
in as arguments (services/sim/face_photos.py reads the files)."""
from __future__ import annotations

import zlib
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from anchorbot.services.sim.camera_render import FACE_H_PX, FACE_W_PX, FaceTexture
from anchorbot.services.sim.people import NAMES
from anchorbot.services.vision.eigenface import ORL_CENTRAL_BOX, FaceSpace, coefficients_to_image

# Coefficients are drawn as N(0, scale^2 * eigenvalue): 0.5 keeps the faces well inside face space
# (verified from 0.8 m to 2 m at 189x139) while distinct enough to identify.
DEFAULT_SCALE = 0.5


def person_coefficients(space: FaceSpace, name: str, scale: float = DEFAULT_SCALE) -> np.ndarray:
    """The fixed face-space coefficients of the person called `name`."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return rng.standard_normal(space.n_components) * np.sqrt(np.maximum(space.eigenvalues, 0.0)) * scale


def eigenface_texture(space: FaceSpace, scale: float = DEFAULT_SCALE) -> FaceTexture:
    """name -> 43x37 grey face rendered from the person's coefficients (cached per name)."""
    cache: dict[str, np.ndarray] = {}

    def texture(name: str) -> np.ndarray:
        if name not in cache:
            cache[name] = coefficients_to_image(space, person_coefficients(space, name, scale))
        return cache[name]

    return texture


def central_crop(img: np.ndarray) -> np.ndarray:
    """The central face (brows to below the mouth, cheek to cheek) of an ORL-like grey photo (face
    filling the frame) as the renderer's 43x37 texture: the part of the head the texture covers."""
    h, w = img.shape[:2]
    left, top, cw, ch = ORL_CENTRAL_BOX
    x0, y0 = int(round(left * w / 92.0)), int(round(top * h / 112.0))
    x1, y1 = int(round((left + cw) * w / 92.0)), int(round((top + ch) * h / 112.0))
    return cv2.resize(np.ascontiguousarray(img[y0:y1, x0:x1]), (FACE_W_PX, FACE_H_PX), interpolation=cv2.INTER_AREA)


def typical_photo(imgs: Sequence[np.ndarray]) -> np.ndarray:
    """The person's photo whose central crop is nearest the mean of their crops (a frontal, neutral
    one: ORL also holds turned heads and closed eyes), as a 43x37 texture."""
    crops = np.stack([central_crop(im).astype(np.float32) for im in imgs])
    z = (crops - crops.mean((1, 2), keepdims=True)) / (crops.std((1, 2), keepdims=True) + 1.0)
    d = ((z - z.mean(0)) ** 2).sum((1, 2))
    return crops[int(np.argmin(d))].astype(np.uint8)


def photo_texture(photos: Mapping[str, Sequence[np.ndarray]], assigned: Sequence[str] = NAMES) -> FaceTexture:
    """name -> 43x37 grey face cropped from a real photo. `photos`: photo person -> grey images (the
    simulator's side of the split, in order). The simulator's names (`assigned`, the experiment's
    Anna..Eva) wear distinct people, in order; any other name the person its CRC-32 picks."""
    keys = list(photos)
    if not keys:
        raise ValueError("photo_texture needs at least one person's photos")
    cache: dict[str, np.ndarray] = {}

    def texture(name: str) -> np.ndarray:
        if name not in cache:
            i = list(assigned).index(name) if name in assigned else zlib.crc32(name.encode())
            cache[name] = typical_photo(photos[keys[i % len(keys)]])
        return cache[name]

    return texture
