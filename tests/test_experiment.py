"""`anchorbot experiment`: one short lockstep run of each setup (all four services as processes),
scored against the ground truth: P1 becomes the anchor of interest, stays grounded, is followed."""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import pytest

from anchorbot.common.messages import PanTiltState
from anchorbot.tools.eval.experiment import RunConfig, analyse, enrol_people, run_once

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
    assert r["lockstep_timeouts"] == 0, rec.sim_detail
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
    # In setup 1 seed 3 P2 stands sideways to the robot: one leg hides the other, the laser sees a
    # single leg, and the paper's find needs a pair, so P2 is never anchored and MOTA is 0.5 (P1
    # tracked throughout, P2 missed). Lower means P1's track broke.
    assert r["mota"] >= 0.45, r["mota"]


WALL_CLOCK_FIGURES = ("wall_s", "latency_scan_p50_ms", "latency_scan_p95_ms", "latency_image_p50_ms",
                      "latency_image_p95_ms")


def test_reruns_give_the_same_numbers(identities, tmp_path):
    """Lockstep, all four services, the same seed, two runs side by side: the same ground truth,
    the same velocity commands value by value, the same person anchors, every figure exactly equal
    (the wall-clock latencies aside), and no lockstep wait timed out."""
    cfgs = [RunConfig(setup=1, seed=5, max_duration_s=20.0, identities=identities, log_dir=tmp_path / n)
            for n in ("a", "b")]
    with ThreadPoolExecutor(2) as pool:
        recs = list(pool.map(run_once, cfgs))
    a, b = (analyse(r, c) for r, c in zip(recs, cfgs))
    assert a["lockstep_timeouts"] == 0 and b["lockstep_timeouts"] == 0, (recs[0].sim_detail, recs[1].sim_detail)
    ta, tb = (sorted(r.truth, key=lambda g: g.stamp_ns) for r in recs)
    assert len(ta) >= 200 and ta == tb
    # every answer of the base (responds_to_ns: the scan or anchor of interest it answers); the
    # others are its watchdog's zero stops (before the first anchor of interest; after the sim has
    # gone, the wall-clock heartbeat), which do not move the robot
    va, vb = ([(v.stamp_ns, v.responds_to_ns, v.linear_mps, v.angular_radps, v.source) for v in r.velocity
               if v.responds_to_ns is not None] for r in recs)
    assert len(va) > 100 and any(v[2] != 0.0 for v in va), "the robot never drove"
    assert va == vb
    others = [v for r in recs for v in r.velocity if v.responds_to_ns is None]
    assert all(v.source.startswith("stop:") and v.linear_mps == v.angular_radps == 0.0 for v in others), others
    oa, ob = (sorted(r.odometry, key=lambda o: o.stamp_ns) for r in recs)
    assert oa == ob, f"odometry differs ({len(oa)} vs {len(ob)} samples)"
    assert len(oa) > 380, len(oa)  # sampled every 50 ms of sim time (20 s: 400) and at every scan (~90)
    pa, pb = ([p for p in r.pan_tilt if isinstance(p, PanTiltState)] for r in recs)
    assert len(pa) > 350 and sorted(pa, key=lambda p: p.stamp_ns) == sorted(pb, key=lambda p: p.stamp_ns)
    aa, ab = (sorted(r.anchors, key=lambda x: x.stamp_ns) for r in recs)
    assert len(aa) > 100 and aa == ab
    fa, fb = ({k: v for k, v in x.items() if k not in WALL_CLOCK_FIGURES and not k.startswith("_")} for x in (a, b))
    assert fa == fb
