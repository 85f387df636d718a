"""tools/eval/dev_suite.py on the shared real data: a small suite (few scans per sequence) whose labels
lie on composited returns, is the same per seed, is regenerated only when stale, and runs under
`eval track --suite dev`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.base.scan_file import read_scan_folder
from anchorbot.tools.eval import dev_suite
from anchorbot.tools.eval import track as eval_track
from anchorbot.tools.eval.dev_suite import SuiteConfig

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
needs_data = pytest.mark.skipif(not (DATA / "laser" / "leg_tracker" / "training").is_dir()
                                or not (DATA / "laser" / "carmen" / "intel-corrected.log").is_file(),
                                reason=f"real laser data not found at {DATA} (developer machines only)")
SMALL = SuiteConfig(seed=5, scans_per_sequence=60, static_negative2=1, moving_negative2=1, moving_intel=1, stationary_demo=1,
                    following=1, sim_duration_s=4.0, moving_scenes=3, scene_scans=60, following_crowd=1)
SCENES = ("moving-intel-cross-1", "moving-negative2-stand-1", "moving-intel-pass-1")
REAL = ("static-negative2-1", "moving-negative2-1", "moving-intel-1", *SCENES, "stationary-demo-1", "following-1",
        "following-crowd-1")


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("dev-suite")
    return out, dev_suite.ensure(out, SMALL, DATA, progress=False)


@needs_data
def test_suite_has_every_kind_with_provenance(suite):
    out, paths = suite
    assert [p.name for p in paths] == [*REAL, "sim-setup1", "sim-setup2"]
    for p in paths[:len(REAL)]:
        meta = json.loads((p / "meta.json").read_text())
        assert meta["source"]["seed"] == 5 and meta["source"]["background"]
        assert all(q["source"].startswith("laser/leg_tracker/training/positive_") for q in meta["source"]["people"])
        off = meta["source"]["label_to_visible_returns_centroid_m"]  # legs' centre vs what is seen of them
        assert off["median"] < 0.12 and off["max"] < 0.35, (p.name, off)
        seq = eval_track.load_sequence(p)
        assert seq.n_scans == 60 and len(seq.gt_pid) > 0
        assert (seq.odom is not None) == p.name.startswith(("moving", "following"))
    meta = json.loads((out / "following-1" / "meta.json").read_text())
    assert meta["target"] == "T" and set(meta["laser_pose"]) == {"x_m", "y_m", "yaw_rad"}


@needs_data
def test_labels_lie_on_composited_returns(suite):
    _, paths = suite
    for p in paths[:len(REAL)]:
        s = read_scan_folder(p)[0]
        a = s.angles_rad()
        seq = eval_track.load_sequence(p)
        for k, xy in zip(seq.gt_scan, seq.gt_xy):
            r = s.ranges_m[k]
            ok = np.isfinite(r)
            pts = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])
            d = np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1])
            assert np.sum(d < 0.35) >= 3, f"{p.name} scan {k}: label {xy} has {np.sum(d < 0.35)} returns near it"


@needs_data
def test_same_seed_same_suite_other_seed_other_people(suite, tmp_path):
    out, _ = suite
    again = dev_suite.generate(tmp_path / "again", SMALL.model_copy(update={"sim_duration_s": 0.0}), DATA,
                               progress=False)
    for s in again["sequences"]:
        for f in ("scans.csv", "gt_people.csv", "meta.json"):
            assert (tmp_path / "again" / s["name"] / f).read_bytes() == (out / s["name"] / f).read_bytes()
    other = dev_suite.generate(tmp_path / "other", SMALL.model_copy(update={"seed": 6, "sim_duration_s": 0.0,
                                                                           "moving_intel": 0, "following": 0,
                                                                           "stationary_demo": 0}),
                               DATA, progress=False)
    name = other["sequences"][0]["name"]
    assert (tmp_path / "other" / name / "gt_people.csv").read_bytes() != (out / name / "gt_people.csv").read_bytes()


@needs_data
def test_regenerated_only_when_stale(suite):
    out, paths = suite
    stamp = (out / "suite.json").stat().st_mtime_ns
    assert dev_suite.ensure(out, SMALL, DATA, progress=False) == paths
    assert (out / "suite.json").stat().st_mtime_ns == stamp
    manifest = json.loads((out / "suite.json").read_text())
    manifest["hash"] = "stale"
    (out / "suite.json").write_text(json.dumps(manifest))
    assert dev_suite.ensure(out, SMALL, DATA, progress=False) == paths
    assert json.loads((out / "suite.json").read_text())["hash"] == dev_suite.config_hash(SMALL)


@needs_data
def test_eval_track_runs_the_suite(suite, monkeypatch, capsys):
    out, paths = suite
    monkeypatch.setattr(dev_suite, "DEFAULT_CONFIG", SMALL)
    code = eval_track.main(["--suite", "dev", "--suite-dir", str(out), "--json", "--quiet", "--preset", "paper",
                            "--bearing-deg", "-80", "12", "--max-age", "scan"])
    res = json.loads(capsys.readouterr().out)["results"]
    assert code == 0 and set(res) == {p.name for p in paths}
    assert all(r["num_misses"] is not None for r in res.values())
    code = eval_track.main(["--suite", "dev", "--suite-dir", str(out), "--json", "--quiet", "--preset", "paper",
                            "--mode", "following"])
    res = json.loads(capsys.readouterr().out)["results"]
    assert code == 0 and set(res) == {"following-1", "following-crowd-1", "sim-setup1", "sim-setup2"}
    assert res["following-1"]["target"] == "T" and res["following-1"]["valid_frames"] > 0


def _world_labels(p: Path) -> dict:
    """person id -> (scan indices, labels in the world frame by the sequence's odometry)."""
    seq = eval_track.load_sequence(p)
    odom = np.loadtxt(p / "odom.csv", delimiter=",", skiprows=1, ndmin=2)
    out = {}
    for pid in sorted(set(seq.gt_pid)):
        m = np.asarray(seq.gt_pid) == pid
        k = np.asarray(seq.gt_scan)[m]
        x, y, yaw = odom[k, 1], odom[k, 2], odom[k, 3]
        lx, ly = np.asarray(seq.gt_xy)[m].T
        out[pid] = (k, np.column_stack([x + np.cos(yaw) * lx - np.sin(yaw) * ly, y + np.sin(yaw) * lx + np.cos(yaw) * ly]))
    return out


@needs_data
def test_scenes_are_what_they_say_while_the_robot_moves(suite):
    """A 'stand' scene's standing people stay put in the world while the robot drives; in a 'cross'
    scene two walkers come within 1 m of each other at the same scan (they cross)."""
    out, _ = suite
    meta = json.loads((out / "moving-negative2-stand-1" / "meta.json").read_text())["source"]
    assert meta["scenario"] == "stand" and meta["robot_path_m"] > 1.0
    world = _world_labels(out / "moving-negative2-stand-1")
    standing = [q["person_id"] for q in meta["people"] if q["role"].startswith("stands")]
    assert standing
    for pid in standing:
        _, w = world[pid]
        assert np.hypot(*(w - np.median(w, axis=0)).T).max() < 0.3, pid
    world = _world_labels(out / "moving-intel-cross-1")
    (ka, wa), (kb, wb) = world["P1"], world["P2"]
    both, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    assert len(both) and np.hypot(*(wa[ia] - wb[ib]).T).min() < 1.0


@needs_data
def test_a_crowd_walker_crosses_between_the_robot_and_the_target(suite):
    out, _ = suite
    meta = json.loads((out / "following-crowd-1" / "meta.json").read_text())
    crosser = [q for q in meta["source"]["people"] if q.get("role") == "crosses between the robot and the target"]
    assert meta["target"] == "T" and len(crosser) == 1
    seq = eval_track.load_sequence(out / "following-crowd-1")
    lab = {(k, pid): xy for k, pid, xy in zip(seq.gt_scan, seq.gt_pid, seq.gt_xy)}
    k = crosser[0]["through_scan"]
    near = [k + d for d in range(-3, 4) if (k + d, crosser[0]["person_id"]) in lab and (k + d, "T") in lab]
    assert near, "crosser and target never both visible around the crossing"
    a, t = lab[(near[0], crosser[0]["person_id"])], lab[(near[0], "T")]
    assert np.hypot(*a) < np.hypot(*t)


def test_a_person_standing_sideways_hides_a_leg():
    """dev_suite._person_scan with a leg axis along the line of sight: the far leg is behind the near
    one (fewer returns, all on the near leg); across it both legs are seen side by side."""
    from anchorbot.tools.eval import scan_composite as sc

    t = np.linspace(np.pi / 2, 3 * np.pi / 2, 12)
    legs = np.array([[2.0, 0.12], [2.0, -0.12]])
    arcs = [np.column_stack([c[0] + 0.06 * np.cos(t), c[1] + 0.06 * np.sin(t)]) for c in legs]
    track = dev_suite.Track("synthetic", 0, np.array([[2.0, 0.0]]), [np.vstack(arcs)], 0.1333, [legs])
    angles = np.linspace(-np.pi / 2, np.pi / 2, 721)
    bg = dev_suite.Background("empty", "none", np.full((1, 721), np.inf), np.zeros(1), angles, 0.0, 30.0)
    seen = {}
    for name, axis in (("sideways", 0.0), ("facing", np.pi / 2)):
        p = dev_suite.Person("P1", track, np.zeros(1, dtype=np.int64), np.array([[3.0, 0.0]]), {}, axis)
        pts, links, to = dev_suite._person_scan(p, 0, bg)
        r = sc.cast(angles, pts, links, 30.0)
        fin = np.isfinite(r)
        seen[name] = (fin.sum(), np.c_[r[fin] * np.cos(angles[fin]), r[fin] * np.sin(angles[fin])])
        assert np.allclose(to, [3.0, 0.0])
    n_side, xy_side = seen["sideways"]
    n_face, xy_face = seen["facing"]
    assert np.all(xy_side[:, 0] < 2.95)  # only the near leg (centre 2.88) is seen
    assert n_side < n_face
    assert (xy_face[:, 1] > 0.05).any() and (xy_face[:, 1] < -0.05).any()  # both legs, side by side


def test_scene_people_are_left_out_in_walls_and_beyond_8_m():
    """dev_suite._out_of_scene: a centre 0.2 m before a wall and one 9 m away are left out of their
    scans, one 1 m before the wall is kept (a person is never drawn into a surface)."""
    angles = np.linspace(-np.pi / 2, np.pi / 2, 361)
    with np.errstate(divide="ignore"):
        wall = np.where(np.cos(angles) > 0.05, 3.0 / np.cos(angles), np.inf)  # the line x = 3 m
    bg = dev_suite.Background("wall", "none", np.tile(wall, (3, 1)), np.arange(3) * 0.1, angles, 0.0, 30.0)
    world = np.array([[2.8, 0.0], [2.0, 0.5], [1.0, -9.0]])
    assert dev_suite._out_of_scene(bg, world, np.arange(3)).tolist() == [True, False, True]


def test_missing_data_is_a_one_line_error(tmp_path, capsys):
    assert dev_suite.main(["--out", str(tmp_path / "s"), "--data", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "shared real data is not there" in err
    assert dev_suite.main(["--out", str(tmp_path / "s"), "--scans", "3"]) == 2
    assert "scans_per_sequence" in capsys.readouterr().err


def test_scan_matching_recovers_a_drive_through_a_room_despite_self_returns():
    """tools/eval/scan_matcher.py on scans rendered (scan_composite.cast) along a known arc through a
    room with pillars; 20 beams see the robot's own body at 0.2 m and must not hold it still."""
    from anchorbot.tools.eval import scan_composite as sc
    from anchorbot.tools.eval.scan_matcher import laser_odometry

    angles = -2.356194496154785 + 0.006135923322290182 * np.arange(768)
    corners = np.array([[-3, -2.5], [6, -2.5], [6, 3], [-3, 3], [-3, -2.5]], dtype=float)
    walls = np.vstack([np.linspace(corners[k], corners[k + 1], 200) for k in range(4)])
    pillars = [np.column_stack([x + 0.2 * np.cos(t), y + 0.2 * np.sin(t)])
               for x, y in ((2, 1), (4, -1), (0, -1.5)) for t in [np.linspace(0, 2 * np.pi, 60)]]
    n = 40
    truth = np.array([(0.05 * i, 0.01 * i, 0.03 * i) for i in range(n)])
    rows = []
    for pose in truth:
        r = np.full(768, np.inf)
        for shape in [walls, *pillars]:
            q = sc.to_local(shape, tuple(pose))
            r = np.minimum(r, sc.cast(angles, q, sc.contour_links(q, 0.2), 11.0))
        r[:20] = 0.2
        rows.append(r)
    poses, resid = laser_odometry(np.array(rows), angles, 0.03, 11.0)
    assert np.median(resid[1:]) < 0.02
    assert np.abs(poses[-1, :2] - (truth[-1, :2] - truth[0, :2])).max() < 0.05
    assert abs(poses[-1, 2] - truth[-1, 2]) < np.radians(1.0)
