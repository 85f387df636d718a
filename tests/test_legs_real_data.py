"""Leg detection on the real recorded scans of ../shared/data: regression of every measured figure,
fast vs reference agreement, the scan-file reader's errors, and the shipped model file.

Figures (measured with `anchorbot eval legs`, shipped model, full sets): the thresholds below are
the measured values minus a small margin (recall) or plus one (false positives per scan).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.base.leg_detection import LegDetector
from anchorbot.services.base.leg_detection_reference import detect_legs_reference, tree_score
from anchorbot.services.base.leg_model_file import LegModelError, load_model, make_detector
from anchorbot.services.base.scan_file import ScanFileError, read_carmen_log, read_scan_folder, read_scans
from anchorbot.tools.eval.legs import evaluate_set, summarise
from anchorbot.tools.train.leg_dataset import collect, split_halves
from anchorbot.tools.train.legs import TrainConfig, fit_sklearn, flatten
from tests.test_legs_detection import assert_same_percepts

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
TRAIN = DATA / "laser" / "leg_tracker" / "training"
INTEL = DATA / "laser" / "carmen" / "intel-corrected.log"
needs_data = pytest.mark.skipif(not TRAIN.is_dir() or not INTEL.is_file(),
                                reason=f"real laser data not found at {DATA} (developer machines only)")

# preset -> set -> minimum recall; paper measured 0.395, 0.483, 0.382, 0.790, 0.607, 0.504
MIN_RECALL = {
    "paper": {"positive_1_extracted": 0.37, "positive_2_extracted": 0.45, "positive_3_extracted": 0.36,
              "positive_4_extracted": 0.77, "positive_6_extracted": 0.58, "positive_7_extracted": 0.48},
    "learned": {},  # filled from LEARNED_RECALL below
}
# measured (shipped model with the pair rule, in-sample): 0.747, 0.690, 0.534, 0.824, 0.927, 0.800 (the
# range-balanced model of 2026-12-18; before it 0.815, 0.681, 0.553, 0.843, 0.931, 0.829)
LEARNED_RECALL = {"positive_1_extracted": 0.72, "positive_2_extracted": 0.67, "positive_3_extracted": 0.51,
                  "positive_4_extracted": 0.80, "positive_6_extracted": 0.91, "positive_7_extracted": 0.78}
MIN_RECALL["learned"] = LEARNED_RECALL
# preset -> unlabelled group -> maximum leg-classified segments per scan
MAX_FP = {
    "paper": {"negative_2": 2.52, "intel-corrected": 0.27},      # measured 2.462, 0.240
    "learned": {"negative_2": 0.06, "intel-corrected": 0.01},    # measured 0.046, 0.001
}


@pytest.fixture(scope="module")
def sets():
    paths = sorted(p for p in TRAIN.glob("positive_*_extracted") if p.name[9].isdigit())
    out = []
    for p in paths + [TRAIN / "negative_2", INTEL]:
        out.extend(read_scans(p))
    return out


@needs_data
@pytest.mark.parametrize("preset", ["paper", "learned"])
def test_recall_and_false_positives_do_not_regress(sets, preset):
    det = make_detector(preset)
    rows = [evaluate_set(det, s) for s in sets]
    for r in rows:
        if r["labelled"]:
            assert r["recall"] >= MIN_RECALL[preset][r["set"]], (preset, r["set"], r["recall"])
    summary = summarise(rows)
    for group, limit in MAX_FP[preset].items():
        got = summary[f"fp_legs_per_scan[{group}]"]
        assert got <= limit, (preset, group, got)


@needs_data
@pytest.mark.parametrize("preset", ["paper", "learned"])
def test_fast_detector_matches_reference_on_real_scans(sets, preset):
    det = make_detector(preset)
    clf = tree_score(det.classifier) if det.classifier is not None else None
    checked = 0
    for s in sets:
        a = s.angles_rad()
        for i in range(0, s.n_scans, max(s.n_scans // 6, 1)):
            fast = det.detect_detail(s.ranges_m[i], a, s.range_min_m, s.range_max_m)
            _, pairs, percepts = detect_legs_reference(s.ranges_m[i].tolist(), a.tolist(), det.params, clf,
                                                       s.range_min_m, s.range_max_m)
            assert_same_percepts(percepts, fast.percepts, tol=1e-6)
            checked += len(percepts)
    assert checked > 5


@needs_data
def test_laser_scan_messages_from_files_detect_like_arrays(sets):
    s = sets[0]
    det = make_detector("paper")
    for i, scan in zip(range(5), s.laser_scans()):
        a = det.detect(scan)
        b = LegDetector(det.params).detect_arrays(s.ranges_m[i], s.angles_rad(), s.range_min_m, s.range_max_m)
        assert_same_percepts(b, a, tol=1e-5)   # float32 ranges in the message


@needs_data
def test_readers_give_the_documented_shapes(sets):
    by_name = {s.name: s for s in sets}
    assert by_name["positive_1_extracted"].ranges_m.shape == (197, 768)
    assert by_name["positive_1_extracted"].legs.shape == (324, 3)
    assert {"negative_2/left_scan", "negative_2/rear_scan", "negative_2/right_scan"} <= set(by_name)
    intel = by_name["intel-corrected"]
    assert intel.ranges_m.shape == (910, 180) and intel.angle_min_rad == pytest.approx(-math.pi / 2)
    assert intel.angle_increment_rad == pytest.approx(math.pi / 180)


def test_malformed_files_raise_scan_file_error(tmp_path):
    with pytest.raises(ScanFileError, match="does not exist"):
        read_scans(tmp_path / "nope")
    with pytest.raises(ScanFileError, match="no meta.json"):
        read_scan_folder(tmp_path)
    (tmp_path / "meta.json").write_text("{not json")
    with pytest.raises(ScanFileError, match="not valid JSON"):
        read_scan_folder(tmp_path)
    (tmp_path / "meta.json").write_text('{"scans": {"angle_min": -1, "angle_increment": 0.01, '
                                        '"range_min": 0, "range_max": 10, "n_ranges": 3}}')
    (tmp_path / "scans.csv").write_text("idx,stamp,bag_time,r0,r1,r2\n0,1,1,1.0,x,2\n")
    with pytest.raises(ScanFileError, match="malformed row"):
        read_scan_folder(tmp_path)
    (tmp_path / "scans.csv").write_text("idx,stamp,bag_time,r0,r1\n0,1,1,1.0,2\n")
    with pytest.raises(ScanFileError, match="meta.json says 3"):
        read_scan_folder(tmp_path)
    (tmp_path / "scans.csv").write_text("idx,stamp,bag_time,r0,r1,r2\n0,1,1,1.0,nan,0\n")
    s = read_scan_folder(tmp_path)[0]
    assert s.ranges_m.shape == (1, 3) and np.isnan(s.ranges_m[0, 1])
    (tmp_path / "meta.json").write_text('{"scans": {"angle_min": -1, "angle_increment": -0.01, '
                                        '"range_min": 0, "range_max": 10}}')
    with pytest.raises(ScanFileError, match="angle_increment"):
        read_scan_folder(tmp_path)
    log = tmp_path / "x.log"
    log.write_text("ODOM 1 2 3\nFLASER 3 1.0 2.0\n")
    with pytest.raises(ScanFileError, match="FLASER says 3 beams"):
        read_carmen_log(log)
    log.write_text("PARAM a b\n")
    with pytest.raises(ScanFileError, match="no FLASER"):
        read_carmen_log(log)
    log.write_text("FLASER 3 1.0 2.0 3.0 0 0 0 0 0 0 12.5 host 12.5\n")
    c = read_carmen_log(log)
    assert c.ranges_m.tolist() == [[1.0, 2.0, 3.0]] and c.stamps_s.tolist() == [12.5]


def test_shipped_model_loads_and_bad_model_is_a_clear_error(tmp_path):
    model, params = load_model()
    assert model.n_trees > 0 and 0 < params.score_threshold < 1
    with pytest.raises(LegModelError, match="train-legs"):
        load_model(tmp_path / "missing.npz")
    with pytest.raises(LegModelError, match="unknown leg preset"):
        make_detector("nonsense")
    x = np.zeros((3, len(model.feature_names)))
    p = model.predict_proba(x)
    assert p.shape == (3,) and np.all((p >= 0) & (p <= 1))


HELD_OUT_MIN_RECALL = 0.48      # measured 0.509
HELD_OUT_MAX_FP_INTEL = 0.02    # measured 0.007


@needs_data
def test_one_held_out_fold_does_not_regress(sets):
    """Leave-one-set-out, one fold: train on five positive sets + the first half of every negative
    file (no pasting, no sim; a 10-tree forest to stay fast), test on positive_2 + the second
    halves, threshold at 0.1 FP/scan of that fold's negative_2 half. Measured: recall 0.509, FP 0.0995
    (negative_2) / 0.007 (Intel) per scan."""
    held = "positive_2_extracted"
    negs = [split_halves(s) for s in sets if s.legs is None]
    train = [s for s in sets if s.legs is not None and s.name != held] + [a for a, _ in negs]
    rows = collect(train, make_detector("learned").params, progress=False)
    assert len(rows.y) > 10000
    _, params = load_model()
    model = flatten(fit_sklearn(rows.X, rows.y, TrainConfig(kind="forest", n_estimators=10, max_depth=10)))
    params = params.model_copy(update={"pair_score_threshold": 1.0})   # one threshold: the pair rule off
    det = LegDetector(params.model_copy(update={"score_threshold": 0.0}), model)
    neg2 = [b for _, b in negs if b.group == "negative_2"]
    scores = np.sort(np.concatenate([det.detect_detail(s.ranges_m[i], s.angles_rad(), s.range_min_m,
                                                       s.range_max_m).leg_score
                                     for s in neg2 for i in range(s.n_scans)]))[::-1]
    threshold = float(scores[int(0.1 * sum(s.n_scans for s in neg2))])
    det = LegDetector(params.model_copy(update={"score_threshold": min(threshold + 1e-9, 1.0)}), model)
    summary = summarise([evaluate_set(det, s) for s in [s for s in sets if s.name == held] + [b for _, b in negs]])
    assert summary["recall_all_labelled"] >= HELD_OUT_MIN_RECALL, summary
    assert summary["fp_legs_per_scan[negative_2]"] <= 0.11, summary
    assert summary["fp_legs_per_scan[intel-corrected]"] <= HELD_OUT_MAX_FP_INTEL, summary
