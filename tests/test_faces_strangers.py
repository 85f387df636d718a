"""Stranger rejection at run-time enrolment on real data (ORL): a universal background model is the
"unknown" class. Honest protocol: the identification space and the background model come from
s4..s29 only; s1..s3 are enrolled at run time from 5 images each (jittered as the vision service
does); their other 5 images must be recognised and the never-seen s30..s40 (110 images) rejected.
The offset of the unknown class is the shipped model's, calibrated by train-faces on held-out folds."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small products: a BLAS thread pool on a shared, loaded machine only slows them (up to 100x)."""
    with threadpool_limits(1):
        yield

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"


@pytest.fixture(scope="module")
def people():
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")
    from anchorbot.tools.train.face_images import load_people
    return load_people(ORL)


def _identify(ident, space, imgs):
    from anchorbot.services.vision.eigenface import STANDARDIZE, preprocess
    return [r.name for r in ident.identify_many(space.project(np.stack([preprocess(im, STANDARDIZE)
                                                                         for im in imgs])))]


def test_strangers_rejected_with_background_model_from_other_people(people):
    from anchorbot.services.vision.face_model_file import load_face_model
    from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier
    from anchorbot.tools.train.faces import enrol_from_images, fit_identity_with_background

    offset = load_face_model()["identify"].meta["background_offset"]
    rng = np.random.default_rng(0)
    space, ubm = fit_identity_with_background(people, [f"s{i}" for i in range(4, 30)], 60, rng, ubm_components=16)
    ident = FaceIdentifier(space.eigenvalues, background=ubm)
    ident.config = replace(ident.config, background_offset=offset)
    for n in ("s1", "s2", "s3"):
        enrol_from_images(ident, space, n, people[n][:5], rng)
    genuine = [(n, got) for n in ("s1", "s2", "s3") for got in _identify(ident, space, people[n][5:])]
    strangers = _identify(ident, space, [im for i in range(30, 41) for im in people[f"s{i}"]])
    correct = np.mean([n == got for n, got in genuine])
    rejected = np.mean([got == UNKNOWN for got in strangers])
    # measured: 14/15 enrolled images correct, 108/110 strangers rejected (shipped offset -2.0)
    assert correct >= 0.85, genuine
    assert rejected >= 0.95, strangers
    # the broad-Gaussian unknown class (no background model) is worse on the balance of the two
    broad = FaceIdentifier(space.eigenvalues, samples=ident.samples, models=ident.models)
    b_correct = np.mean([n == got for n, got in
                         [(n, g) for n in ("s1", "s2", "s3") for g in _identify(broad, space, people[n][5:])]])
    b_rejected = np.mean([got == UNKNOWN for got in _identify(broad, space, [im for i in range(30, 41)
                                                                              for im in people[f"s{i}"]])])
    assert (correct + rejected) / 2 > (b_correct + b_rejected) / 2 + 0.05, (b_correct, b_rejected)


def test_shipped_model_carries_a_background_model_that_the_pipeline_attaches():
    from anchorbot.services.vision.face_model_file import load_face_model, load_skin_prior
    from anchorbot.services.vision.face_pipeline import FacePipeline
    from anchorbot.services.vision.identification import FaceIdentifier
    from anchorbot.services.vision.skin_model import SkinSegmenter
    spaces = load_face_model()
    bg = spaces["identify"].meta["background"]
    assert bg.means.shape[0] >= 4 and np.isfinite(spaces["identify"].meta["background_offset"])
    ident = FaceIdentifier(spaces["identify"].eigenvalues)
    locus, glob = load_skin_prior()
    FacePipeline(spaces["detect"], SkinSegmenter(locus, glob), identify_space=spaces["identify"], identifier=ident)
    assert ident.background is bg
    assert ident.config.background_offset == spaces["identify"].meta["background_offset"]


def test_never_enrolled_people_come_out_unknown_at_the_service_decision(people):
    """Issue 11: the paper's 9 people (s1..s9) enrolled from 5 images each, the other 31 strangers in
    people-disjoint folds (identity space and background model from the other folds' people): at an
    unknown-class offset of -1.0 >= 95 % of the strangers' faces are "unknown" and >= 0.99 of the
    enrolled faces correct at 20 % rejection (measured 0.961 and 0.991; at the shipped -2.0, 0.865)."""
    from anchorbot.tools.eval.strangers import evaluate_strangers

    names = list(people)
    (r,) = evaluate_strangers(people, names[:9], names[9:], [-1.0])
    assert r["stranger_images"] == 310 and r["enrolled_test_images"] == 135
    assert r["strangers_unknown"] >= 0.95, r
    assert r["correct_at_20pct_rejection"] >= 0.99, r
    assert r["accepted_correct"] >= 0.98, r


@pytest.mark.parametrize("lighting", ["none", "strong"])
def test_lighting_normalised_identifier_meets_the_stranger_goal_at_its_shipped_offset(people, lighting):
    """Issue 11's stranger goal for `[vision] identification = "lighting_normalised"` at the offset
    its model file ships (train-identity's calibration on other people): s1..s9 enrolled, the other
    31 strangers in people-disjoint folds, as above; in normal light and under a strong lamp
    (measured at +1.0: 0.971 / 0.968 unknown, 1.000 / 1.000 correct at 20 % rejection; the paper
    identifier at its shipped -2.0: 0.865 / 0.926 unknown, 0.991 / 0.491 correct)."""
    from anchorbot.services.vision.face_model_file import load_face_model
    from anchorbot.services.vision.identity_model_file import LIGHTING_NORMALISED_MODEL
    from anchorbot.services.vision.lighting import TAN_TRIGGS_HOG
    from anchorbot.tools.eval.faces import relit
    from anchorbot.tools.eval.strangers import evaluate_strangers
    offset = load_face_model(LIGHTING_NORMALISED_MODEL)["identify"].meta["background_offset"]
    names = list(people)
    (r,) = evaluate_strangers(people, names[:9], names[9:], [offset], preprocessing=TAN_TRIGGS_HOG, mirror=True,
                              relight=lambda imgs, s: relit(imgs, lighting, 8000 + s))
    assert r["strangers_unknown"] >= 0.95, r
    assert r["correct_at_20pct_rejection"] >= 0.99 and r["accepted_correct"] >= 0.99, r
    assert r["enrolled_correct"] >= 0.8, r
