"""Face textures of the simulated people from the shipped eigenface model (paper 6.2): every person
gets fixed face-space coefficients, drawn from a seed of their own (the name's CRC-32), so the same
person has the same face in every run and the vision pipeline's face space verifies and tells them
apart. Pure: the face space comes in as an argument (the sim service loads the model file)."""
from __future__ import annotations

import zlib

import numpy as np

from services.sim.camera_render import FaceTexture
from services.vision.eigenface import FaceSpace, coefficients_to_image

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
