"""The identification space by method name, for `[vision] identification` (issue 11): "paper" is the
face model's own space (standardised grey levels, paper 6.2); "lighting_normalised" the space that
`anchorbot train-identity` writes (Tan-Triggs pixels plus HOG of the Tan-Triggs image,
services/vision/lighting.py) with its own background model and unknown-class offset. File shell."""
from __future__ import annotations

from pathlib import Path

from anchorbot.services.vision.eigenface import FaceSpace
from anchorbot.services.vision.face_model_file import load_face_model

LIGHTING_NORMALISED_MODEL = Path(__file__).with_name("identity_model_lighting.npz")
METHODS = ("paper", "lighting_normalised")


def identification_space(method: str, face_model_space: FaceSpace) -> FaceSpace:
    """The identification space of `method`: the face model's for "paper", else read from its file
    (OSError, KeyError or ValueError when the file is missing or not an identification model)."""
    if method == "paper":
        return face_model_space
    if method != "lighting_normalised":
        raise ValueError(f"unknown identification method {method!r}; one of {', '.join(METHODS)}")
    return load_face_model(LIGHTING_NORMALISED_MODEL)["identify"]
