"""Regression tests on real data: identification on ORL and detection on dlib_train keep their
measured figures (thresholds = measured minus a small margin)."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small products: a BLAS thread pool on a shared, loaded machine only slows them (up to 100x)."""
    with threadpool_limits(1):
        yield

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces"
ORL = DATA / "orl"
DLIB = DATA / "dlib_train"


def _args(**kw):
    d = dict(train_per_person=5, splits=2, seed=0, components=60, all_only=False, png=None, lighting="none")
    d.update(kw)
    return argparse.Namespace(**d)


@pytest.mark.skipif(not ORL.is_dir(), reason="../shared/data/faces/orl absent")
def test_identification_orl_regression():
    from anchorbot.services.vision.identification import IdentifierConfig
    from anchorbot.tools.eval.faces import eval_closed_set
    from anchorbot.tools.train.face_images import load_people
    people = load_people(ORL)
    names = list(people)
    methods = ["anchorbot GMM", "cv2 Eigenface", "cv2 LBPH"]
    # measured (5 splits): 9 people 0.982 / 1.00 at 20 % rejection (PCA space); 40 people 0.962
    # (PCA+LDA space; split seed 0: 0.960 vs LBPH 0.955, Eigenface 0.925)
    nine, _ = eval_closed_set(people, names[:9], _args(), IdentifierConfig(), methods)
    assert nine["anchorbot GMM"]["accuracy"]["mean"] >= 0.95             # paper: 0.89
    assert nine["anchorbot GMM"]["accepted_correct_at_20pct_rejection"]["mean"] >= 0.98   # paper: >0.96
    allp, _ = eval_closed_set(people, names, _args(splits=1), IdentifierConfig(), methods)
    assert allp["anchorbot GMM"]["accuracy"]["mean"] >= 0.95
    assert allp["anchorbot GMM"]["accuracy"]["mean"] >= allp["cv2 LBPH"]["accuracy"]["mean"]
    assert allp["anchorbot GMM"]["accuracy"]["mean"] >= allp["cv2 Eigenface"]["accuracy"]["mean"] + 0.02


@pytest.mark.skipif(not DLIB.is_dir(), reason="../shared/data/faces/dlib_train absent")
@pytest.mark.parametrize("preset, min_found, max_fp", [
    ("paper", 13, 45),        # measured: 14/18 found, 39 false positives
    ("verified", 17, 1),      # measured: 17/18 found, 0 false positives (Haar: 17/18, 1)
])
def test_detection_dlib_regression(preset, min_found, max_fp):
    from anchorbot.tools.eval.face_detection import make_pipeline, match
    from anchorbot.tools.train.face_images import load_boxes
    tp = fp = n = 0
    for li in load_boxes(DLIB):
        dets = [d.box for d in make_pipeline(None, preset).process(li.bgr, 0.0, 0.0, 0)]
        found, f = match(dets, li.boxes, li.ignore)
        tp += len(found)
        fp += f
        n += sum(not i for i in li.ignore)
    assert tp >= min_found
    assert fp <= max_fp
