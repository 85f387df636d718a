"""The simulator's people wear real photos of people the face model never saw (issue 11): the split
of the shared face data by person, the photo textures (fixed per name, distinct for the experiment's
people, not the eigenface reconstructions) and the [sim].faces setting."""
from __future__ import annotations

import numpy as np
import pytest

from anchorbot.common.face_split import MODEL_PEOPLE, ORL_DIR, SIM_PEOPLE, model_people, sim_people
from anchorbot.services.sim.camera_render import FACE_H_PX, FACE_W_PX
from anchorbot.services.sim.face_photos import load_face_texture, read_sim_photos
from anchorbot.services.sim.face_texture import central_crop, photo_texture, typical_photo
from anchorbot.services.sim.people import NAMES

needs_orl = pytest.mark.skipif(not ORL_DIR.is_dir(), reason=f"ORL faces not found at {ORL_DIR}")


def test_split_is_by_person_and_disjoint():
    assert not set(SIM_PEOPLE) & set(MODEL_PEOPLE)
    assert len(SIM_PEOPLE) >= len(NAMES) and len(MODEL_PEOPLE) >= 20   # LDA wants >= 20 people
    people = {f"s{i}": [i] for i in range(1, 41)}
    assert set(model_people(people)) == set(MODEL_PEOPLE) and list(sim_people(people)) == list(SIM_PEOPLE)


def _fake_photos(n: int) -> dict:
    rng = np.random.default_rng(0)
    return {f"q{k}": [rng.integers(0, 256, (112, 92), dtype=np.uint8) for _ in range(3)] for k in range(n)}


def test_photo_texture_is_fixed_per_name_and_distinct_for_the_experiments_people():
    photos = _fake_photos(10)
    tex = photo_texture(photos)
    faces = [tex(n) for n in NAMES]
    assert all(f.shape == (FACE_H_PX, FACE_W_PX) and f.dtype == np.uint8 for f in faces)
    assert len({f.tobytes() for f in faces}) == len(NAMES)
    again = photo_texture(photos)
    assert all(np.array_equal(again(n), f) for n, f in zip(reversed(NAMES), reversed(faces)))  # order-free
    assert np.array_equal(tex("Anna"), typical_photo(photos["q0"]))
    assert tex("someone else").shape == (FACE_H_PX, FACE_W_PX)
    with pytest.raises(ValueError):
        photo_texture({})


def test_typical_photo_is_the_crop_nearest_the_persons_mean():
    base = np.tile(np.linspace(40, 220, 92, dtype=np.float32), (112, 1)).astype(np.uint8)
    turned = np.ascontiguousarray(base[:, ::-1])            # the odd one out
    imgs = [turned, base, base, base]
    assert np.array_equal(typical_photo(imgs), central_crop(base))


@needs_orl
def test_sim_photos_are_the_held_out_people_and_not_eigenface_reconstructions():
    photos = read_sim_photos()
    assert list(photos) == list(SIM_PEOPLE) and all(len(v) == 10 for v in photos.values())
    tex = load_face_texture("photo")
    eig = load_face_texture("eigenface")
    for n in NAMES:
        assert not np.array_equal(tex(n), eig(n))
    assert load_face_texture("placeholder") is None
    with pytest.raises(ValueError, match="one of photo"):
        load_face_texture("cartoon")


def test_photo_falls_back_to_eigenface_without_the_data(tmp_path, caplog):
    tex = load_face_texture("photo", orl_dir=tmp_path / "absent")
    assert "eigenface reconstructions" in caplog.text
    assert tex("Anna").shape == (FACE_H_PX, FACE_W_PX)


def test_sim_setting_defaults_to_photo_faces():
    from anchorbot.services.sim.service import SimSection
    assert SimSection().faces == "photo"
