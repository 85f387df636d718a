"""Reading the simulator's face textures per [sim].faces (the shell around face_texture.py):
"photo" wears the held-out people's real photos (common/face_split.py SIM_PEOPLE, read from the
shared ORL folder), "eigenface" the shipped model's reconstructions, "placeholder" the procedural
face. Without the photo folder (an end user's machine has no ../shared) "photo" falls back to
"eigenface" and says so in the log."""
from __future__ import annotations

import logging
from pathlib import Path

import cv2

from anchorbot.common.face_split import ORL_DIR, SIM_PEOPLE
from anchorbot.services.sim.camera_render import FaceTexture

log = logging.getLogger(__name__)
FACE_KINDS = ("photo", "eigenface", "placeholder")


def read_sim_photos(orl_dir: Path = ORL_DIR) -> dict:
    """SIM_PEOPLE's grey photos {person: [images]} from an ORL-layout folder (empty if absent)."""
    out = {}
    for person in SIM_PEOPLE:
        d = Path(orl_dir) / person
        files = sorted(d.glob("*.pgm"), key=lambda p: int(p.stem) if p.stem.isdigit() else 0) if d.is_dir() else []
        imgs = [im for im in (cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files) if im is not None]
        if imgs:
            out[person] = imgs
    return out


def load_face_texture(kind: str, orl_dir: Path = ORL_DIR) -> FaceTexture | None:
    """The renderer's face texture callable for `kind` (None: the renderer's placeholder)."""
    if kind not in FACE_KINDS:
        raise ValueError(f"faces {kind!r}: one of {', '.join(FACE_KINDS)}")
    if kind == "placeholder":
        return None
    if kind == "photo":
        from anchorbot.services.sim.face_texture import photo_texture
        photos = read_sim_photos(orl_dir)
        if photos:
            return photo_texture(photos)
        log.warning("face photos not found at %s: the simulated faces are eigenface reconstructions", orl_dir)
    from anchorbot.services.sim.face_texture import eigenface_texture
    from anchorbot.services.vision.face_model_file import load_face_model
    return eigenface_texture(load_face_model()["detect"])
