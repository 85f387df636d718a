"""The leg tracker in eval track's pipeline on a real recording: Leigh et al.'s positive_1 set (one
person walking, legs labelled), the person = the mean of the labelled legs of a scan."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.services.base.leg_tracker import LegTrackerParams, with_candidate_threshold
from anchorbot.tools.eval.track import evaluate, load_sequence

ROOT = Path(__file__).resolve().parents[1]
POSITIVE = ROOT / ".." / "shared" / "data" / "laser" / "leg_tracker" / "training" / "positive_1_extracted"

pytestmark = pytest.mark.skipif(not (POSITIVE / "scans.csv").is_file(),
                                reason=f"real laser data not found at {POSITIVE} (../shared/data is absent)")


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    folder = tmp_path_factory.mktemp("positive_1")
    for name in ("scans.csv", "meta.json", "legs.csv"):
        (folder / name).symlink_to(POSITIVE.resolve() / name)
    legs = np.loadtxt(POSITIVE / "legs.csv", delimiter=",", skiprows=1, ndmin=2)
    rows = ["scan_idx,bag_time,person_id,x,y"]
    for k in np.unique(legs[:, 0]).astype(int):
        x, y = legs[legs[:, 0] == k, 1:].mean(axis=0)
        rows.append(f"{k},0,P,{x:.4f},{y:.4f}")
    (folder / "gt_people.csv").write_text("\n".join(rows) + "\n")
    return load_sequence(folder)


def test_tracker_in_the_pipeline_tracks_the_walker_better_than_the_detector_alone(sequence):
    detector = make_detector("paper", max_mean_range_m=8.0)  # the paper rule out to 8 m: clutter too
    params = LegTrackerParams()
    off = evaluate(sequence, detector, "general", max_age_s=sequence.scan_period_s)
    on = evaluate(sequence, with_candidate_threshold(detector, params), "general", max_age_s=sequence.scan_period_s,
                  tracker_params=params)
    # measured: off MOTA 0.59 (67 misses, 11 FP, 2 IDsw), on 0.71 (47 misses, 10 FP, 1 IDsw)
    assert on["num_false_positives"] <= off["num_false_positives"] and on["num_misses"] < off["num_misses"]
    assert on["mota"] >= off["mota"] + 0.05 and on["mota"] > 0.6
    assert on["num_switches"] <= 2 and on["anchors_created"] <= 3
