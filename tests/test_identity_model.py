"""The lighting-normalised identification space (issue 11) that `[vision] identification =
"lighting_normalised"` runs: the shipped file, its method lookup, and `anchorbot train-identity`
rebuilding it from ORL's model people (a clear one-line error for a folder it cannot use)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorbot.common.face_split import MODEL_PEOPLE, SIM_PEOPLE
from anchorbot.services.vision.face_model_file import load_face_model
from anchorbot.services.vision.identity_model_file import LIGHTING_NORMALISED_MODEL, identification_space
from anchorbot.services.vision.lighting import TAN_TRIGGS_HOG, TAN_TRIGGS_HOG_VALUES

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"


def test_the_shipped_lighting_normalised_space_has_its_background_model_and_offset():
    paper = load_face_model()["identify"]
    assert identification_space("paper", paper) is paper
    space = identification_space("lighting_normalised", paper)
    assert space.preprocessing == TAN_TRIGGS_HOG and space.basis.shape[1] == TAN_TRIGGS_HOG_VALUES
    assert space.meta["projection"] == "pca+lda" and space.n_components == len(MODEL_PEOPLE) - 1
    assert space.meta["background"].means.shape == (16, space.n_components)
    assert np.isfinite(space.meta["background_offset"])
    prov = json.loads(LIGHTING_NORMALISED_MODEL.with_suffix(".json").read_text())   # how it was made
    assert prov["tool"] == "anchorbot train-identity" and prov["people_names"] == list(MODEL_PEOPLE)
    assert prov["identify"]["background"]["offset"] == space.meta["background_offset"]
    # not the paper's space: enrolled people of one do not load into the other (identity_store checks)
    assert not np.allclose(space.eigenvalues[:10], paper.eigenvalues[:10])
    with pytest.raises(ValueError, match="unknown identification method"):
        identification_space("fisherface", paper)


def test_train_identity_refuses_a_folder_without_enough_people(tmp_path, capsys):
    from anchorbot.tools.train.identity_model import main

    for i in range(3):
        (tmp_path / f"s{i + 11}").mkdir()
        cv2.imwrite(str(tmp_path / f"s{i + 11}" / "1.pgm"), np.full((112, 92), 128, np.uint8))
    assert main(["--faces", str(tmp_path), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("train-identity: 3 people") and "\n" not in err
    assert main(["--faces", str(tmp_path / "absent"), "--out", str(tmp_path / "m.npz")]) == 2
    assert "no such folder" in capsys.readouterr().err


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
def test_train_identity_builds_a_space_of_the_model_people_that_tells_new_people_apart(tmp_path):
    from anchorbot.services.vision.identification import FaceIdentifier
    from anchorbot.tools.train.face_images import load_people
    from anchorbot.tools.train.identity_model import main

    out = tmp_path / "id.npz"
    assert main(["--faces", str(ORL), "--out", str(out), "--rounds", "1"]) == 0
    space = load_face_model(out)["identify"]
    assert out.with_suffix(".json").is_file() and space.preprocessing == TAN_TRIGGS_HOG
    people = load_people(ORL)
    # people the space never saw (SIM_PEOPLE), enrolled from 5 images, the other 5 identified
    ident = FaceIdentifier(space.eigenvalues)
    rng = np.random.default_rng(0)
    names = list(SIM_PEOPLE[:5])
    for n in names:
        ident.enrol(n, space.project(np.stack([space.prepare(im) for im in people[n][:5]])), rng)
    labels, post = ident.posteriors(space.project(np.stack([space.prepare(im) for n in names
                                                           for im in people[n][5:]])))
    got = [labels[j] for j in post[:, :-1].argmax(1)]      # the best enrolled person (closed set)
    truth = [n for n in names for _ in range(5)]
    assert np.mean([g == t for g, t in zip(got, truth)]) >= 0.9, list(zip(got, truth))
