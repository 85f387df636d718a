"""Identification under strong lighting (issue 11): Tan-Triggs normalisation before the face space
removes smooth shading, the seeded relighting of the evaluation, and on real faces (ORL, the
paper's 9 people, 5 training images each, test images under a strong side or top lamp) the
lighting-normalised identifier beats the paper's and cv2 Fisherface in the same run."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from anchorbot.services.vision.eigenface import FACE_PIXELS, STANDARDIZE, preprocess
from anchorbot.services.vision.lighting import (
    TAN_TRIGGS,
    TAN_TRIGGS_HOG,
    TAN_TRIGGS_HOG_VALUES,
    tan_triggs,
    tan_triggs_hog_vector,
    tan_triggs_vector,
)
from anchorbot.tools.train.face_relighting import relight

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"


def _face() -> np.ndarray:
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:112, 0:92].astype(np.float32)
    img = 140 + 25 * np.sin(xx / 5.0) * np.cos(yy / 7.0) + rng.normal(0, 8, (112, 92))
    for cx, cy in ((30, 45), (62, 45)):
        img -= 70 * np.exp(-(((xx - cx) / 6) ** 2 + ((yy - cy) / 3) ** 2))
    return np.clip(img, 0, 255).astype(np.uint8)


def _corr(a, b) -> float:
    return float(np.corrcoef(np.ravel(a), np.ravel(b))[0, 1])


def test_tan_triggs_removes_a_side_light_gradient_that_standardising_keeps():
    img = _face()
    gain = np.exp(np.linspace(-1.0, 1.0, 92))[None, :]          # 7x brighter on the right
    lit = np.clip(img * gain * 0.5, 0, 255).astype(np.uint8)
    tt, std = _corr(tan_triggs(img), tan_triggs(lit)), _corr(preprocess(img, STANDARDIZE), preprocess(lit, STANDARDIZE))
    assert tt > 0.75 and tt > std + 0.3, (tt, std)
    v = preprocess(img, TAN_TRIGGS)
    assert v.shape == (FACE_PIXELS,) and v.dtype == np.float32 and np.array_equal(v, tan_triggs_vector(img))
    assert abs(float(v.mean()) - 128) < 1 and abs(float(v.std()) - 48) < 1
    with pytest.raises(ValueError):
        tan_triggs(np.zeros((5, 5), np.float32))


def test_relighting_is_seeded_and_strong():
    img = _face()
    a = relight(img, np.random.default_rng(3), "strong")
    b = relight(img, np.random.default_rng(3), "strong")
    assert np.array_equal(a, b) and a.shape == img.shape and a.dtype == np.uint8
    assert not np.array_equal(a, relight(img, np.random.default_rng(4), "strong"))
    assert relight(img, np.random.default_rng(3), "none") is img
    # one side of the face much darker than the other (left/right or top/bottom)
    h, w = a.shape
    halves = [a[:, : w // 2].mean() / max(a[:, w // 2:].mean(), 1), a[: h // 2].mean() / max(a[h // 2:].mean(), 1)]
    assert max(max(r, 1 / r) for r in halves) > 1.5


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
def test_strong_light_identification_beats_the_paper_identifier_and_fisherface():
    from anchorbot.tools.eval.faces import IdentifierConfig, eval_closed_set
    from anchorbot.tools.train.face_images import load_people

    people = load_people(ORL)
    names = list(people)[:9]
    args = argparse.Namespace(splits=1, seed=0, train_per_person=5, components=60, lighting="strong")
    with threadpool_limits(1):
        table, n_test = eval_closed_set(people, names, args, IdentifierConfig(),
                                        ["anchorbot GMM", "anchorbot GMM+TT", "cv2 Fisherface"])
    acc = {m: t["accuracy"]["mean"] for m, t in table.items()}
    # measured (seed 0): TT 1.000, the paper's 0.467, Fisherface 0.622
    assert n_test == 45
    assert acc["anchorbot GMM+TT"] >= 0.95, acc
    assert acc["anchorbot GMM+TT"] > acc["cv2 Fisherface"] + 0.1 and acc["anchorbot GMM+TT"] > acc["anchorbot GMM"] + 0.2, acc


def test_tan_triggs_hog_vector_is_pixels_then_hog_of_equal_weight_and_ignores_side_light():
    img = _face()
    v = preprocess(img, TAN_TRIGGS_HOG)
    assert v.shape == (TAN_TRIGGS_HOG_VALUES,) and v.dtype == np.float32 and np.array_equal(v, tan_triggs_hog_vector(img))
    assert np.allclose(v[:FACE_PIXELS], tan_triggs_vector(img) - 128.0, atol=1e-3)
    px, hog = np.linalg.norm(v[:FACE_PIXELS]), np.linalg.norm(v[FACE_PIXELS:])
    assert abs(px / hog - 1.0) < 0.01, (px, hog)
    gain = np.exp(np.linspace(-1.0, 1.0, 92))[None, :]
    lit = np.clip(img * gain * 0.5, 0, 255).astype(np.uint8)
    assert _corr(v[FACE_PIXELS:], tan_triggs_hog_vector(lit)[FACE_PIXELS:]) > 0.75
    # a face space of these longer vectors fits; the pixel spaces keep their size check
    from anchorbot.services.vision.eigenface import fit_face_space
    x = np.stack([tan_triggs_hog_vector(np.roll(img, k, axis=1)) for k in range(4)])
    assert fit_face_space(x, 3, TAN_TRIGGS_HOG).basis.shape == (3, TAN_TRIGGS_HOG_VALUES)
    with pytest.raises(ValueError):
        fit_face_space(x, 3, STANDARDIZE)


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
def test_strong_light_identification_of_40_people_reaches_the_goal_with_hog_of_the_normalised_image():
    """Issue 11's goal: >= 0.95 for 40 people with 5 training images, ahead of cv2 Fisherface and
    of the Tan-Triggs pixels alone in the same run (one split; 5 splits: 0.971, 0.938, Fisherface 0.598)."""
    from anchorbot.tools.eval.faces import IdentifierConfig, eval_closed_set
    from anchorbot.tools.train.face_images import load_people

    people = load_people(ORL)
    args = argparse.Namespace(splits=1, seed=0, train_per_person=5, components=60, lighting="strong")
    with threadpool_limits(1):
        table, n_test = eval_closed_set(people, list(people), args, IdentifierConfig(),
                                        ["anchorbot GMM+TT", "anchorbot GMM+TT+HOG", "cv2 Fisherface"])
    acc = {m: t["accuracy"]["mean"] for m, t in table.items()}
    # measured (seed 0): TT+HOG 0.965, TT 0.925, Fisherface 0.535
    assert n_test == 200
    assert acc["anchorbot GMM+TT+HOG"] >= 0.95, acc
    assert acc["anchorbot GMM+TT+HOG"] > acc["anchorbot GMM+TT"] and acc["anchorbot GMM+TT+HOG"] > acc["cv2 Fisherface"] + 0.2, acc
