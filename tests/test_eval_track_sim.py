"""Simulator-exported sequences (tools/ops/export_sequence.py) scored end to end by eval track: the
format round-trips through the readers, and the laser-only pipeline follows P1 (setups 1 and 2)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.services.base.scan_file import read_scan_folder
from anchorbot.tools.eval import track as eval_track
from anchorbot.tools.ops.export_sequence import export_sequence
from anchorbot.tools.ops.export_sequence import main as export_main


@pytest.fixture(scope="module")
def detector():
    return make_detector("paper")  # the learned preset's model changes with training; the rule does not


@pytest.fixture(scope="module")
def setup1(tmp_path_factory):
    out = tmp_path_factory.mktemp("setup1")
    export_sequence(out, setup=1, seed=1, duration_s=60.0)  # P1 leaves through the door after ~41 s
    return out


def test_exported_folder_is_in_the_benchmark_format(setup1):
    meta = json.loads((setup1 / "meta.json").read_text())
    assert meta["target"] == "P1" and meta["laser_x_m"] == pytest.approx(0.10)
    s = read_scan_folder(setup1)[0]
    assert s.n_beams == 361 and s.angle_min_rad == pytest.approx(-math.pi / 2)
    assert np.all(np.diff(s.stamps_s) > 0)
    assert np.diff(s.stamps_s).mean() == pytest.approx(1 / 4.6, rel=1e-3)
    assert np.isfinite(s.ranges_m).all() and s.ranges_m.max() < 6.0  # a closed 4.6 x 3.4 m office
    assert (setup1 / "gt_people.csv").read_text().splitlines()[0] == "scan_idx,bag_time,person_id,x,y"
    assert (setup1 / "odom.csv").read_text().splitlines()[0] == "stamp,x,y,yaw"
    seq = eval_track.load_sequence(setup1)
    assert set(seq.gt_pid) == {"P1", "P2"} and seq.odom is not None
    assert seq.gt_pid.count("P1") > 0.9 * s.n_scans  # P1 guides in front of the follower
    # labels are body centres: each labelled P1 is within 0.25 m of some scan point (its legs)
    i = int(seq.gt_scan[seq.gt_pid.index("P1")])
    a = s.angles_rad()
    ok = np.isfinite(s.ranges_m[i])
    pts = np.column_stack([s.ranges_m[i][ok] * np.cos(a[ok]), s.ranges_m[i][ok] * np.sin(a[ok])])
    p1 = seq.gt_xy[seq.gt_pid.index("P1")]
    assert np.hypot(*(pts - p1).T).min() < 0.25


def test_export_is_deterministic_and_static_robot_stays(tmp_path):
    a = export_sequence(tmp_path / "a", setup=2, seed=4, duration_s=8.0, robot="static")
    b = export_sequence(tmp_path / "b", setup=2, seed=4, duration_s=8.0, robot="static")
    assert a["scans"] == b["scans"] == 37
    for name in ("scans.csv", "gt_people.csv", "odom.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    odom = eval_track.read_odom(tmp_path / "a" / "odom.csv")
    assert np.ptp(odom[:, 1:], axis=0).max() == 0.0


def test_export_cli_refuses_to_overwrite(setup1, capsys):
    assert export_main([str(setup1), "--duration", "1"]) == 2
    assert "--force" in capsys.readouterr().err


def test_setup1_sequence_scores(setup1, detector):
    seq = eval_track.load_sequence(setup1)
    f = eval_track.evaluate(seq, detector, "following")
    assert f["target"] == "P1" and f["valid_frames"] == seq.gt_pid.count("P1")
    assert f["misses_pct"] < 3.0 and f["num_switches"] <= 1
    assert f["motp"] < 0.12
    g = eval_track.evaluate(seq, detector, "general")
    # measured (seed 1): MOTA 0.67, MOTP 0.077 m, 1 switch, 83 misses (P2 stands with one leg hiding
    # the other, and single legs found no anchor), 24 false positives
    assert g["mota"] > 0.55 and g["motp"] < 0.12 and g["num_switches"] <= 3
    assert g["idf1"] > 0.6


def test_setup2_sequence_scores(tmp_path, detector):
    export_sequence(tmp_path, setup=2, seed=1, duration_s=60.0)
    seq = eval_track.load_sequence(tmp_path)
    f = eval_track.evaluate(seq, detector, "following")
    assert f["misses_pct"] < 3.0 and f["num_switches"] <= 2 and f["motp"] < 0.12
    g = eval_track.evaluate(seq, detector, "general")
    # measured (seed 1): MOTA 0.45, MOTP 0.099 m, 5 switches, 288 misses, 121 false positives
    assert g["mota"] > 0.3 and g["motp"] < 0.15 and g["num_switches"] <= 10
    assert g["num_false_positives"] < 200
