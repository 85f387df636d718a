"""`anchorbot eval track` on hand-made sequences with known answers (tools/eval/track.py): exact
leg scans of people on straight lines, an occlusion, a static false-positive leg pair, a track
that is lost and re-created (one ID switch); the matching equals py-motmetrics'; bad input."""
from __future__ import annotations

import json
import math
from pathlib import Path

import motmetrics as mm
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.services.base.scan_file import write_scan_folder
from anchorbot.tools.eval import track as eval_track
from anchorbot.tools.eval.mot_accumulator import FastMOTAccumulator
from anchorbot.tools.eval.track import TrackDataError, TrackRun, accumulate, compute_metrics, evaluate, load_sequence
from tests.synthetic_scans import leg_scan

N_BEAMS = 361
ANGLE_MIN = -math.pi / 2
INC = math.radians(0.5)
ANGLES = ANGLE_MIN + INC * np.arange(N_BEAMS)
DT_S = 0.1
PARAMS = AnchoringParameters(remove_after_s=4.0)  # pinned: the expected counts below depend on it


def write_sequence(folder: Path, n: int, people, clutter=(), hidden=(), meta: dict | None = None,
                   odom: list | None = None) -> Path:
    """people: {pid: f(i) -> (x, y) or None (absent, unlabelled)}; legs 0.2 m apart across the
    beam; `hidden`: (pid, i) pairs whose legs are left out of the scan but still labelled;
    clutter: fixed unlabelled leg circles."""
    rows, gt = [], []
    for i in range(n):
        legs = list(clutter)
        for pid, f in people.items():
            p = f(i)
            if p is None:
                continue
            gt.append(f"{i},{i * DT_S:.3f},{pid},{p[0]:.4f},{p[1]:.4f}")
            if (pid, i) in hidden:
                continue
            b = math.atan2(p[1], p[0])
            ux, uy = -math.sin(b), math.cos(b)  # across the beam
            legs += [(p[0] + 0.1 * ux, p[1] + 0.1 * uy), (p[0] - 0.1 * ux, p[1] - 0.1 * uy)]
        rows.append(leg_scan(ANGLES, legs, wall_m=4.0))
    write_scan_folder(folder, np.array(rows), np.arange(n) * DT_S, angle_min_rad=ANGLE_MIN,
                      angle_increment_rad=INC, range_min_m=0.02, range_max_m=8.0, extra_meta=meta)
    (folder / "gt_people.csv").write_text("scan_idx,bag_time,person_id,x,y\n" + "\n".join(gt) + "\n")
    if odom is not None:
        (folder / "odom.csv").write_text("stamp,x,y,yaw\n" + "".join(f"{t},{x},{y},{a}\n" for t, x, y, a in odom))
    return folder


def line(start, end, n):
    return lambda i: (start[0] + (end[0] - start[0]) * i / (n - 1), start[1] + (end[1] - start[1]) * i / (n - 1))


@pytest.fixture(scope="module")
def detector():
    return make_detector("paper")


def score(folder, detector, mode="general", max_age_s=math.inf, target=None):
    return evaluate(load_sequence(folder), detector, mode, target, PARAMS, max_age_s)


def test_two_people_on_straight_lines_are_tracked_perfectly(tmp_path, detector):
    n = 30
    f = write_sequence(tmp_path, n, {"P1": line((2.5, 0.8), (1.0, 0.8), n), "P2": line((1.0, -0.8), (2.5, -0.8), n)})
    r = score(f, detector)
    assert (r["mota"], r["num_switches"], r["num_misses"], r["num_false_positives"]) == (1.0, 0, 0, 0)
    assert r["idf1"] == 1.0 and r["num_matches"] == 2 * n and r["num_frames"] == n
    assert r["motp"] < 0.08  # the pair centre is the legs' front surface, ~4 cm nearer than the body centre
    assert r["anchors_created"] == 2


def test_occluded_person_misses_are_counted_exactly(tmp_path, detector):
    n = 30
    hidden = {("P1", i) for i in range(10, 14)}
    f = write_sequence(tmp_path, n, {"P1": line((2.5, 0.5), (1.6, 0.5), n)}, hidden=hidden)
    grounded = score(f, detector, max_age_s=0.0)  # hypotheses: anchors grounded in this scan only
    assert grounded["num_misses"] == 4 and grounded["num_switches"] == 0
    assert grounded["mota"] == pytest.approx(1 - 4 / n)
    every = score(f, detector)  # every published anchor: the ungrounded prediction covers the gap
    assert every["num_misses"] == 0 and every["num_switches"] == 0 and every["mota"] == 1.0
    follow = score(f, detector, "following", max_age_s=0.0)
    assert (follow["valid_frames"], follow["num_misses"], follow["num_switches"]) == (n, 4, 0)
    assert follow["misses_pct"] == pytest.approx(100 * 4 / n)


def test_static_false_positive_pair_counts_in_general_mode_only(tmp_path, detector):
    n = 25
    chair = [(2.0, -0.9), (2.0, -1.1)]  # an unlabelled leg pair 2.2 m away
    f = write_sequence(tmp_path, n, {"P1": line((2.4, 0.7), (1.2, 0.7), n)}, clutter=chair)
    g = score(f, detector)
    assert (g["num_false_positives"], g["num_misses"], g["num_switches"]) == (n, 0, 0)
    assert g["mota"] == pytest.approx(1 - n / n)
    fo = score(f, detector, "following", target="P1")
    assert "num_false_positives" not in fo
    assert (fo["num_misses"], fo["num_switches"], fo["valid_frames"]) == (0, 0, n)


def test_track_lost_and_recreated_is_one_id_switch(tmp_path, detector):
    # P1 stands at one place for scans 0-19, is gone (no legs, no labels) for 5 s, then is back
    n = 90
    spot = (1.5, 0.3)
    f = write_sequence(tmp_path, n, {"P1": lambda i: spot if i < 20 or i >= 70 else None})
    r = score(f, detector, max_age_s=0.0)
    assert (r["num_switches"], r["num_misses"], r["num_false_positives"], r["num_matches"]) == (1, 0, 0, 39)
    assert r["mota"] == pytest.approx(1 - 1 / 40)  # 39 matches + the switch frame = 40 labels
    assert r["anchors_created"] == 2
    # every published anchor: the stale one lingers unmatched until it is removed (> 4 s after
    # its last update at scan 19: still there at scan 59, 4.0 s later, gone at scan 60)
    r = score(f, detector)
    assert (r["num_switches"], r["num_false_positives"]) == (1, 40)
    assert r["mota"] == pytest.approx(1 - 41 / 40)


def test_metrics_of_hand_made_hypotheses():
    """The scoring alone: a crossing where the anchors swap is two switches (one per person);
    the 0.75 m gate is inclusive."""
    gt = [(["A", "B"], np.array([[0.0, 0.0], [5.0, 0.0]]))] * 4
    ids = [[1, 2], [1, 2], [2, 1], [2, 1]]
    run = TrackRun(ids, [np.array([[0.1, 0.0], [5.0, 0.2]])] * 4, 0, 0.0, 0.0, 2)
    m = compute_metrics(accumulate(gt, run)[0], "general")
    assert (m["num_switches"], m["num_misses"], m["num_false_positives"]) == (2, 0, 0)
    assert m["motp"] == pytest.approx((0.1 + 0.2) / 2)
    assert m["mota"] == pytest.approx(1 - 2 / 8)
    far = TrackRun([[7]], [np.array([[0.76, 0.0]])], 0, 0.0, 0.0, 1)
    near = TrackRun([[7]], [np.array([[0.75, 0.0]])], 0, 0.0, 0.0, 1)
    one = [(["A"], np.array([[0.0, 0.0]]))]
    assert compute_metrics(accumulate(one, far)[0], "general")["num_misses"] == 1
    assert compute_metrics(accumulate(one, near)[0], "general")["num_matches"] == 1


def test_odometry_moves_the_labels_into_the_anchor_frame(tmp_path, detector):
    """A robot driving forward at 0.2 m/s towards a person standing at odom (3, 0): in the laser
    frame the person approaches; with odom.csv both land at odom (3, 0) plus the laser offset."""
    n = 30
    lx = 0.1
    person = lambda i: (3.0 - 0.02 * i - lx, 0.0)  # noqa: E731  laser frame
    odom = [(i * DT_S, 0.02 * i, 0.0, 0.0) for i in range(n)]
    f = write_sequence(tmp_path, n, {"P1": person}, meta={"laser_x_m": lx}, odom=odom)
    seq = load_sequence(f)
    gt = eval_track.gt_frames(seq)
    assert np.allclose(np.vstack([xy for _, xy in gt]), [3.0, 0.0])
    r = evaluate(seq, detector, "general", params=PARAMS)
    assert r["odom"] and r["mota"] == 1.0 and r["motp"] < 0.08
    hyp = np.vstack(r["_"]["run"].hyp_xy)
    assert np.abs(hyp[:, 0] - 2.96).max() < 0.05  # the anchor stays put in odom: the legs' front surface


def test_target_defaults_to_meta_then_to_the_nearest_person(tmp_path):
    n = 6
    people = {"far": lambda i: (2.5, 0.5), "near": lambda i: (1.0, -0.3)}
    seq = load_sequence(write_sequence(tmp_path / "a", n, people))
    assert eval_track.choose_target(seq) == "near"
    seq = load_sequence(write_sequence(tmp_path / "b", n, people, meta={"target": "far"}))
    assert eval_track.choose_target(seq) == "far"
    seq = load_sequence(write_sequence(tmp_path / "c", n, people, meta={"target": "P9"}))
    with pytest.raises(TrackDataError, match="P9"):
        eval_track.choose_target(seq)


def _events_of(acc_cls, frames):
    acc = acc_cls(auto_id=True)
    for o, h, d in frames:
        acc.update(o, h, d)
    return acc.events


@st.composite
def frame_lists(draw):
    frames = []
    for _ in range(draw(st.integers(1, 12))):
        o = sorted(draw(st.sets(st.integers(0, 4), max_size=4)))
        h = sorted(draw(st.sets(st.integers(0, 5), max_size=4)))
        d = np.array(draw(st.lists(st.one_of(st.none(), st.sampled_from([0.1, 0.2, 0.3]),
                                             st.floats(0.0, 0.75)),
                                   min_size=len(o) * len(h), max_size=len(o) * len(h))), dtype=float)
        frames.append((o, h, d.reshape(len(o), len(h))))
    return frames


@settings(max_examples=150, deadline=None)
@given(frame_lists())
def test_fast_accumulator_events_equal_motmetrics(frames):
    """Same events, same order (ties included) as mm.MOTAccumulator.update, so the figures match."""
    a = _events_of(mm.MOTAccumulator, frames)
    b = _events_of(FastMOTAccumulator, frames)
    assert a.equals(b)


# ------------------------------------------------------------------------------ bad input
def test_missing_gt_file_is_a_clear_error(tmp_path, capsys):
    f = write_sequence(tmp_path, 3, {"P1": lambda i: (1.0, 0.0)})
    (f / "gt_people.csv").unlink()
    with pytest.raises(TrackDataError, match=r"gt_people\.csv: missing .*scan_idx,bag_time,person_id,x,y"):
        load_sequence(f)
    assert eval_track.main([str(f), "--quiet", "--preset", "paper"]) == 2
    assert "gt_people.csv: missing" in capsys.readouterr().err


@pytest.mark.parametrize("name,text,message", [
    ("gt_people.csv", "scan_idx,person_id,x,y\n0,P1,1,0\n", r"columns scan_idx,person_id,x,y; expected"),
    ("gt_people.csv", "scan_idx,bag_time,person_id,x,y\n0,0,P1,1\n", r"line 2 has 4 fields, expected 5"),
    ("gt_people.csv", "scan_idx,bag_time,person_id,x,y\n7,0,P1,1,0\n", r"scan_idx 7 outside the 3 scans"),
    ("gt_people.csv", "scan_idx,bag_time,person_id,x,y\n0,0,P1,one,0\n", r"line 2: x 'one' is not a number"),
    ("gt_people.csv", "scan_idx,bag_time,person_id,x,y\n0,0,P1,1,0\n0,0,P1,1,0\n", r"P1 labelled twice"),
    ("odom.csv", "t,x,y,theta\n0,0,0,0\n", r"odom\.csv: columns t,x,y,theta; expected stamp,x,y,yaw"),
    ("odom.csv", "stamp,x,y,yaw\n1,0,0,0\n0,0,0,0\n", r"stamps go backwards"),
])
def test_malformed_files_are_clear_errors(tmp_path, name, text, message):
    f = write_sequence(tmp_path, 3, {"P1": lambda i: (1.0, 0.0)})
    (f / name).write_text(text)
    with pytest.raises(TrackDataError, match=message):
        load_sequence(f)


def test_not_a_sequence_folder(tmp_path):
    with pytest.raises(TrackDataError, match="not a folder"):
        load_sequence(tmp_path / "nope")
    with pytest.raises(TrackDataError, match="no meta.json"):
        load_sequence(tmp_path)


def test_cli_json_summary(tmp_path, capsys):
    n = 12
    f = write_sequence(tmp_path, n, {"P1": line((2.0, 0.4), (1.5, 0.4), n)}, meta={"target": "P1"})
    png = tmp_path / "tracks.png"
    # the detector alone: a person standing at start (0.5 m in 1.1 s) is founded by the leg tracker
    # only once it has moved (tests/test_leg_tracker.py)
    assert eval_track.main([str(f), "--json", "--quiet", "--preset", "paper", "--mode", "following",
                            "--tracker", "off", "--png", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    s = out["sequences"][0]
    assert out["tracker"] == "off"
    assert out["mode"] == "following" and s["target"] == "P1" and s["valid_frames"] == n and s["num_misses"] == 0
    assert s["timing"]["pipeline_scans_per_s"] > 0
    assert png.stat().st_size > 10_000
