"""`anchorbot eval track` in Leigh et al.'s conventions: the laser-frame bearing sector, one scan
period as --max-age, the JSON `results`, the laser's full mounting pose, and bad input (one-line
errors with exit 2, or counted)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.tools.eval import track as eval_track
from anchorbot.tools.eval.track import TrackDataError, evaluate, laser_to_eval, load_sequence
from tests.test_eval_track_metrics import DT_S, PARAMS, line, write_sequence


@pytest.fixture(scope="module")
def detector():
    return make_detector("paper")


def polar(r, deg):
    return (r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg)))


def run_cli(capsys, *args) -> tuple[int, dict | None, str]:
    """The CLI with the detector straight into the core (--tracker off): these tests are about the
    scoring conventions, not about how soon the leg tracker founds a person."""
    code = eval_track.main([*map(str, args), "--quiet", "--preset", "paper", "--tracker", "off"])
    cap = capsys.readouterr()
    return code, (json.loads(cap.out) if code == 0 and "--json" in args else None), cap.err


def test_bearing_sector_drops_labels_and_hypotheses_outside_before_matching(tmp_path, detector):
    n = 20
    # P1 at -30 deg (inside -80..12), P2 at +40 deg (outside): P2's anchor must not be a false positive
    f = write_sequence(tmp_path, n, {"P1": lambda i: polar(2.0, -30), "P2": lambda i: polar(2.0, 40)})
    seq = load_sequence(f)
    every = evaluate(seq, detector, params=PARAMS)
    assert every["num_objects"] == 2 * n and every["mota"] == 1.0
    sector = evaluate(seq, detector, params=PARAMS, bearing_deg=(-80.0, 12.0))
    assert (sector["num_objects"], sector["num_matches"], sector["num_false_positives"]) == (n, n, 0)
    assert sector["labels_scored"] == n and sector["mota"] == 1.0
    none = evaluate(seq, detector, params=PARAMS, bearing_deg=(50.0, 60.0))
    assert none["labels_scored"] == 0 and none["num_false_positives"] == 0


def test_sector_is_in_the_laser_frame_of_a_yawed_laser_on_a_turning_robot(tmp_path, detector):
    """A person standing at odom (2.5, 0.5); the robot turns in place; the laser sits at (0.3, -0.2)
    on the base, yawed by +0.6 rad. Labels (laser frame, computed here) and anchors must agree in
    the odometry frame, and the sector must use the laser-frame bearing at each scan."""
    n = 30
    mount = (0.3, -0.2, 0.6)
    world = np.array([[2.5, 0.5]])
    yaws = [-0.9 + 0.03 * i for i in range(n)]

    def laser_xy(i):
        yaw = yaws[i] + mount[2]
        c, s = math.cos(yaws[i]), math.sin(yaws[i])
        lx, ly = c * mount[0] - s * mount[1], s * mount[0] + c * mount[1]
        dx, dy = world[0, 0] - lx, world[0, 1] - ly
        return (math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy)

    odom = [(i * DT_S, 0.0, 0.0, yaws[i]) for i in range(n)]
    f = write_sequence(tmp_path, n, {"P1": laser_xy},
                       meta={"laser_pose": {"x_m": mount[0], "y_m": mount[1], "yaw_rad": mount[2]}}, odom=odom)
    seq = load_sequence(f)
    assert seq.laser_pose == mount
    gt = eval_track.gt_frames(seq)
    assert np.allclose(np.vstack([xy for _, xy in gt]), world, atol=1e-3)
    r = evaluate(seq, detector, params=PARAMS)
    assert r["mota"] == 1.0 and r["motp"] < 0.08 and r["anchors_created"] == 1
    # the person's bearing in the laser frame sweeps from about +9 to -42 deg as the robot turns left
    bearings = [math.degrees(math.atan2(laser_xy(i)[1], laser_xy(i)[0])) for i in range(n)]
    inside = sum(1 for b in bearings if -80 <= b <= -10)
    s = evaluate(seq, detector, params=PARAMS, bearing_deg=(-80.0, -10.0))
    assert s["labels_scored"] == inside and 0 < inside < n
    assert s["num_false_positives"] == 0 and s["num_matches"] == inside


def test_laser_to_eval_full_pose():
    p = laser_to_eval(np.array([[1.0, 0.0]]), np.array([[1.0, 2.0, math.pi / 2]]), (0.5, 0.1, math.pi / 2))
    # base frame: (0.5, 0.1) + R(90) (1, 0) = (0.5, 1.1); odom: (1, 2) + R(90) (0.5, 1.1) = (-0.1, 2.5)
    assert np.allclose(p, [[-0.1, 2.5]])
    assert np.allclose(laser_to_eval(np.array([[1.0, 0.0]]), np.zeros((1, 3)), 0.25), [[1.25, 0.0]])


def test_json_results_per_sequence_and_max_age_scan(tmp_path, capsys):
    n = 15
    a = write_sequence(tmp_path / "a", n, {"P1": line((2.0, 0.8), (1.5, 0.8), n)}, meta={"target": "P1"})
    b = write_sequence(tmp_path / "b", n, {"P1": line((2.0, -0.4), (1.5, -0.4), n)}, meta={"target": "P1"})
    code, out, _ = run_cli(capsys, a, b, "--json", "--bearing-deg", "-80", "12", "--max-age", "scan")
    assert code == 0
    assert set(out["results"]) == {"a", "b"}
    for name in ("a", "b"):
        res = out["results"][name]
        for k in ("mota", "motp", "idf1", "num_switches", "num_misses", "num_false_positives"):
            assert k in res
    assert out["results"]["b"]["mota"] == 1.0 and out["results"]["a"]["labels_scored"] == 0
    assert out["max_age_s"] == "scan" and out["sequences"][0]["max_age_s"] == pytest.approx(DT_S)
    assert out["sequences"][0]["bearing_deg"] == [-80.0, 12.0]
    code, out, _ = run_cli(capsys, a, "--json", "--mode", "following", "--max-age", "0.5")
    res = out["results"]["a"]
    assert code == 0 and res["num_misses"] == 0 and res["valid_frames"] == n and res["mota"] is None


def test_nan_inf_and_zero_scans_are_counted_not_fatal(tmp_path, detector):
    n = 12
    f = write_sequence(tmp_path, n, {"P1": lambda i: (1.5, 0.2)})
    text = (f / "scans.csv").read_text().splitlines()
    n_beams = len(text[1].split(",")) - 3
    for row, value in ((3, "nan"), (4, "inf"), (5, "0")):
        text[row + 1] = ",".join(text[row + 1].split(",")[:3] + [value] * n_beams)
    (f / "scans.csv").write_text("\n".join(text) + "\n")
    r = evaluate(load_sequence(f), detector, params=PARAMS, max_age_s=0.0)
    assert r["empty_scans"] == 3 and r["num_misses"] == 3 and r["num_switches"] == 0
    # the CLI's default pipeline (leg tracker included) too; paper rule: independent of the shipped model
    assert eval_track.main([str(f), "--quiet", "--json", "--preset", "paper"]) == 0


def _one_line_error(capsys, args, match: str) -> None:
    code = eval_track.main([*map(str, args), "--quiet", "--preset", "paper"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("eval track: "), err
    assert match in err, err


def _break(f, name, fn):
    p = f / name
    p.write_text(fn(p.read_text()))


@pytest.mark.parametrize("name,fn,match", [
    ("scans.csv", lambda t: "\n".join(",".join(r.split(",")[:3]) for r in t.splitlines()) + "\n",
     "expected rows of idx, stamp, bag_time, ranges"),  # zero beams
    ("scans.csv", lambda t: t.replace("\n2,", "\n2,nan,", 1).rsplit(",", 1)[0] + "\n", "malformed row"),
    ("scans.csv", lambda t: "\n".join([t.splitlines()[0]] + [",".join(["1", "nan"] + r.split(",")[2:])
                                                             for r in t.splitlines()[1:]]) + "\n", "stamp"),
    ("meta.json", lambda t: "[1, 2]", "not a JSON object"),
    ("meta.json", lambda t: '"scans"', "not a JSON object"),
    ("meta.json", lambda t: "{", "not valid JSON"),
    ("meta.json", lambda t: t.replace('"scans"', '"laser_pose": {"x_m": "far"}, "scans"', 1),
     "laser_pose values must be numbers"),
    ("meta.json", lambda t: t.replace('"scans"', '"laser_pose": [0, 0, 0], "scans"', 1), "laser_pose must be"),
    ("meta.json", lambda t: t.replace('"scans"', '"laser_x_m": "x", "scans"', 1), "laser_x_m is not a number"),
])
def test_malformed_sequences_are_one_line_errors(tmp_path, capsys, name, fn, match):
    f = write_sequence(tmp_path, 4, {"P1": lambda i: (1.5, 0.2)})
    _break(f, name, fn)
    _one_line_error(capsys, [f], match)


def test_stamps_going_backwards_are_refused(tmp_path):
    f = write_sequence(tmp_path, 4, {"P1": lambda i: (1.5, 0.2)})
    rows = (f / "scans.csv").read_text().splitlines()
    r = rows[3].split(",")
    r[1] = "-5"
    rows[3] = ",".join(r)
    (f / "scans.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(TrackDataError, match="stamps go backwards at scan 2"):
        load_sequence(f)


def test_cli_argument_errors(tmp_path, capsys):
    f = write_sequence(tmp_path, 4, {"P1": lambda i: (1.5, 0.2)})
    _one_line_error(capsys, [], "give sequence folders or --suite dev")
    _one_line_error(capsys, [f, "--bearing-deg", "12", "-80"], "MIN exceeds MAX")
    with pytest.raises(SystemExit) as e:
        eval_track.main([str(f), "--max-age", "soon", "--quiet"])
    assert e.value.code == 2
    assert "neither seconds nor 'scan'" in capsys.readouterr().err


def test_pooled_totals_sum_the_events():
    rs = [{"sequence": "a", "scans": 10, "num_switches": 1, "num_misses": 2, "num_false_positives": 3,
           "num_objects": 20, "num_matches": 17, "motp": 0.1},
          {"sequence": "sim-b", "scans": 5, "num_switches": 0, "num_misses": 0, "num_false_positives": 1,
           "num_objects": 10, "num_matches": 10, "motp": 0.4}]
    t = eval_track.totals(rs, "general")
    assert t["all"]["mota"] == pytest.approx(1 - 7 / 30) and t["real"]["mota"] == pytest.approx(1 - 6 / 20)
    assert t["all"]["motp"] == pytest.approx((0.1 * 17 + 0.4 * 10) / 27)
    f = eval_track.totals([{"sequence": "a", "num_switches": 2, "num_misses": 5, "valid_frames": 50}], "following")
    assert f == {"all": {"sequences": 1, "valid_frames": 50, "num_switches": 2, "num_misses": 5, "misses_pct": 10.0}}


def test_pooled_idf1_is_motmetrics_overall_idf1():
    """IDF1 over several sequences from the summed identity counts (2 IDTP / (2 IDTP + IDFP + IDFN)),
    as py-motmetrics' OVERALL row pools it, not a mean of the sequences' IDF1 (issue 10: the dev
    suite's pooled IDF1 was printed as null)."""
    import motmetrics as mm

    def acc_of(frames):
        acc = mm.MOTAccumulator(auto_id=True)
        for gt, hyp in frames:
            acc.update([g for g, _ in gt], [h for h, _ in hyp],
                       mm.distances.norm2squared_matrix(np.array([p for _, p in gt]).reshape(-1, 2),
                                                        np.array([p for _, p in hyp]).reshape(-1, 2), max_d2=0.5625))
        return acc

    a = acc_of([([(10, (0, 0)), (11, (2, 0))], [(1, (0.1, 0)), (2, (2.1, 0))])] * 5
               + [([(10, (0, 0)), (11, (2, 0))], [(3, (0.1, 0))])] * 5)
    b = acc_of([([(12, (1, 1))], [(7, (1, 1.2)), (8, (5, 5))])] * 3 + [([(12, (1, 1))], [])] * 4)
    rs = []
    for name, acc in (("moving-a", a), ("moving-b", b)):
        m = eval_track.compute_metrics(acc, "general")
        rs.append({"sequence": name, "scans": 10, **m})
    overall = mm.metrics.create().compute_many([a, b], metrics=["idf1"], names=["a", "b"],
                                                generate_overall=True).loc["OVERALL", "idf1"]
    t = eval_track.totals(rs, "general")["all"]
    assert t["idf1"] == pytest.approx(float(overall))
    assert t["idf1"] != pytest.approx(np.mean([r["idf1"] for r in rs]))   # not the mean of the two
    assert eval_track.totals([{**rs[0], "idtp": None}], "general")["all"]["idf1"] is None
