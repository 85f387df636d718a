"""`anchorbot experiment`: one short lockstep run of each setup (all four services as processes),
scored against the ground truth: P1 becomes the anchor of interest, stays grounded, is followed."""
from __future__ import annotations

import math

import pytest

from tools.experiment import RunConfig, analyse, enrol_people, run_once

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def identities(tmp_path_factory):
    return enrol_people(tmp_path_factory.mktemp("ids") / "identities.npz", ["Anna", "Ben", "Clara", "David", "Eva"])


@pytest.mark.parametrize("setup", [1, 2])
def test_short_run_follows_p1(setup, identities, tmp_path):
    cfg = RunConfig(setup=setup, seed=3, max_duration_s=35.0, identities=identities, log_dir=tmp_path / "logs")
    rec = run_once(cfg)
    r = analyse(rec, cfg)
    assert r["sim_s"] >= 34.0, r
    assert r.get("t_s") is not None, f"no anchor of interest: {r.get('failure')}"
    timeline = r["aoi_timeline"]
    assert any(who == "P1" for _, _, who in timeline), "P1 never became the anchor of interest"
    assert timeline[-1][2] == "P1", f"the anchor of interest is not P1 at the end: {timeline[-5:]}"
    assert r["person_grounded_pct"] > 80.0 and r["legs_grounded_pct"] > 80.0, r
    assert r["lost"] == 0 and not (r["failure"] or "").startswith("The robot lost"), r
    # the robot moved with P1 and is still close behind
    plot = r["_plot"]
    rx, ry = plot["robot"][-1]
    px, py = plot["people"]["P1"][-1]
    assert r["robot_path_m"] > 0.5, r["robot_path_m"]
    assert math.hypot(px - rx, py - ry) < 2.2
    assert 4.0 < r["laser_hz"] < 5.2 and 2.5 < r["faces_hz"] < 3.5
    assert r["mota"] > 0.5, r["mota"]


def test_reruns_give_the_same_numbers(identities, tmp_path):
    """Lockstep: the same events and counts; continuous figures within 2 % (odometry and pan-tilt
    state reach anchoring and base outside the lockstep gate, so a pose can be interpolated from
    one more or one fewer sample)."""
    cfg = RunConfig(setup=1, seed=5, max_duration_s=20.0, identities=identities, log_dir=tmp_path / "a")
    a = analyse(run_once(cfg), cfg)
    b = analyse(run_once(cfg), cfg)
    for k in ("lost", "id_switches", "ok", "anchors_created"):
        assert a.get(k) == b.get(k), (k, a.get(k), b.get(k))
    for k in ("t_s", "v0_mps", "person_grounded_pct", "legs_grounded_pct", "face_grounded_pct",
              "legs_per_step", "faces_per_step", "mota"):
        assert a[k] == pytest.approx(b[k], rel=0.02, abs=0.02), (k, a[k], b[k])
