"""services/base/leg_motion.py: segment motion between scans with the laser's own motion removed,
the motion columns train-legs appends, and the detector computing the same columns on the robot."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common.laser_mount import LaserMount
from anchorbot.services.base.leg_classifier import TreeEnsemble
from anchorbot.services.base.leg_detection import FEATURE_NAMES, LEARNED_GATES, LegDetector
from anchorbot.services.base.leg_model_file import LegModelError, load_model, make_detector, save_model
from anchorbot.services.base.leg_motion import (
    MOTION_CAP_M,
    MOTION_FEATURES,
    NO_MOTION,
    ScanMotion,
    free_space_features,
    motion_features,
    motion_kernel,
    relative_pose,
)
from anchorbot.services.base.scan_file import ScanSet
from anchorbot.tools.train.leg_dataset import Rows, earlier_scan, with_motion


def _in_laser(points_world: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    d = points_world - (x, y)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


@settings(max_examples=100, deadline=None)
@given(st.floats(-2, 2), st.floats(-2, 2), st.floats(-math.pi, math.pi), st.floats(-0.3, 0.3),
       st.floats(-0.3, 0.3), st.floats(-0.5, 0.5))
def test_a_static_object_does_not_move_whatever_the_laser_did(x0, y0, t0, dx, dy, dt):
    world = np.array([[3.0, 1.0], [3.05, 1.02], [-1.0, 2.0], [0.5, -2.5]])
    earlier, now = (x0, y0, t0), (x0 + dx, y0 + dy, t0 + dt)
    seen_then, seen_now = _in_laser(world, earlier), _in_laser(world, now)
    m = motion_features(seen_now[:1], seen_then, relative_pose(earlier, now))
    assert m[0, 0] < 1e-9
    # without the laser's motion removed the same object seems to move (unless the laser stood still)
    if math.hypot(dx, dy) > 0.05:
        assert motion_features(seen_now[:1], seen_then)[0, 0] > 1e-3


def test_a_moved_leg_its_partner_and_the_caps():
    earlier = np.array([[2.0, 0.0], [2.0, 0.3]])       # two legs
    now = np.array([[2.0, 0.0], [2.2, 0.3], [5.0, 5.0]])  # stance leg stays, swing leg 0.2 m on, clutter far off
    m = motion_features(now, earlier)
    np.testing.assert_allclose(m[:2, 0], [0.0, 0.2], atol=1e-12)
    assert m[2, 0] == MOTION_CAP_M                       # nothing near it before: capped
    np.testing.assert_allclose(m[:2, 1], [0.2, 0.0], atol=1e-12)  # each leg's partner
    assert m[2, 1] == NO_MOTION                          # no partner within 0.5 m
    assert (motion_features(now, np.zeros((0, 2)))[:, 0] == MOTION_CAP_M).all()
    assert motion_features(np.zeros((0, 2)), earlier).shape == (0, 2)


def test_train_legs_motion_columns_per_set_kind():
    """Standing sets compare with the scan `lag` earlier as it is, sets that are no sequence get none."""
    a = np.linspace(-0.5, 0.5, 11)
    ranges = np.tile(np.full(11, 4.0), (4, 1))
    s = ScanSet("walk", "", ranges, np.arange(4.0), float(a[0]), float(a[1] - a[0]), 0.0, 10.0)
    xy = np.array([[4.0, 0.0], [3.7, 0.0], [4.0, 0.0], [3.7, 0.0]])
    rows = Rows(np.zeros((4, 30)), np.zeros(4, int), np.array([0, 0, 1, 1]), None, np.array([0, 2, 0, 2]), xy)
    out = with_motion(rows, [s, s], [True, None], lag_s=2.0, progress=False)
    assert out.X.shape == (4, 32)
    assert (out.X[0, 30:] == NO_MOTION).all()            # scan 0 has no scan 2 earlier
    assert abs(out.X[1, 30] - 0.3) < 1e-9                # 0.3 m in front of where the wall was
    assert (out.X[2:, 30:] == NO_MOTION).all()           # a pasted / simulated set


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 9), st.integers(0, 60), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-1, 1),
       st.integers(0, 10 ** 6))
def test_the_compiled_kernel_equals_the_reference(k, n, x, y, t, seed):
    rng = np.random.default_rng(seed)
    c, e = rng.uniform(-3, 3, (k, 2)), rng.uniform(-3, 3, (n, 2))
    np.testing.assert_allclose(motion_kernel(c, e, x, y, t, MOTION_CAP_M, 0.5, NO_MOTION),
                               _motion_oracle(c, e, (x, y, t)), atol=1e-12)
    np.testing.assert_allclose(motion_features(c, e, (x, y, t)), _motion_oracle(c, e, (x, y, t)), atol=1e-12)


def _motion_oracle(c: np.ndarray, p: np.ndarray, pose: tuple[float, float, float],
                   cap_m: float = MOTION_CAP_M, partner_radius_m: float = 0.5) -> np.ndarray:
    """motion_features written the plain numpy way (the test's oracle for the compiled kernel)."""
    out = np.full((len(c), 2), NO_MOTION)
    if not len(c):
        return out
    if len(p):
        x, y, t = pose
        ct, st = math.cos(t), math.sin(t)
        q = np.column_stack([ct * p[:, 0] - st * p[:, 1] + x, st * p[:, 0] + ct * p[:, 1] + y])
        m = np.minimum(np.sqrt(((c[:, None, :] - q[None, :, :]) ** 2).sum(-1)).min(axis=1), cap_m)
    else:
        m = np.full(len(c), cap_m)
    out[:, 0] = m
    dd = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(dd, np.inf)
    near = dd < partner_radius_m
    out[:, 1] = np.where(near.any(axis=1), np.where(near, m[None, :], NO_MOTION).max(axis=1), NO_MOTION)
    return out


def test_earlier_scan_is_chosen_by_age_not_by_count():
    t = np.array([0.0, 0.08, 0.2, 0.3, 0.4, 5.0, 5.08])
    got = earlier_scan(t, 0.2)
    assert got.tolist() == [-1, -1, 0, 1, 2, -1, -1]     # 5.0 has no scan 0.1-0.3 s before it
    assert earlier_scan(np.array([0.0, 3.35, 6.7]), 0.27).tolist() == [-1, -1, -1]  # the Intel log's gaps


def test_scan_motion_uses_the_scan_nearest_the_lag_and_starts_again_when_time_goes_back():
    m = ScanMotion(0.2)
    wall = np.array([[2.0, y] for y in np.linspace(-1, 1, 41)])
    leg = np.array([[1.5, 0.0]])
    assert (m.features(leg, wall, 0.0, None) == NO_MOTION).all()        # nothing earlier
    m.features(leg, wall, 0.1, None)
    got = m.features(leg, wall, 0.2, None)                               # against the scan at 0.0
    assert got[0, 0] == pytest.approx(0.5)
    assert (m.features(leg, wall, 0.05, None) == NO_MOTION).all()        # time went back: history cleared
    assert (m.features(leg, wall, None, None) == NO_MOTION).all()        # no stamp: no motion
    with pytest.raises(ValueError, match="positive"):
        ScanMotion(0.0)


def test_a_post_stays_put_while_the_robot_drives_past_it():
    """The laser's motion comes in as poses (odometry and mounting): a static post has no motion."""
    m = ScanMotion(0.2)
    post_world = np.array([[3.0, 0.5]])
    mount = (0.1, 0.05, 0.3)
    out = None
    for i, stamp in enumerate((0.0, 0.1, 0.2)):
        base = (0.4 * i, 0.05 * i, 0.1 * i)
        lp = LaserMount(x_m=mount[0], y_m=mount[1], yaw_rad=mount[2]).pose_in_odom(base)
        c, s_ = math.cos(lp[2]), math.sin(lp[2])
        d = post_world - lp[:2]
        seen = np.column_stack([c * d[:, 0] + s_ * d[:, 1], -s_ * d[:, 0] + c * d[:, 1]])
        out = m.features(seen, seen, stamp, lp)
    assert out[0, 0] < 1e-9
    assert ScanMotion(0.2).features(post_world, post_world, 0.0, None).shape == (1, 2)


def _leg_scan(leg_y: float, post_y: float = -0.6):
    """A wall at 6 m, a leg-sized circle at (2, leg_y) and a post of the same size at (2.5, post_y)."""
    inc = math.radians(0.5)
    a = -0.5 * inc * 360 + inc * np.arange(361)
    r = np.full(361, 6.0)
    for cx, cy in ((2.0, leg_y), (2.5, post_y)):
        proj = cx * np.cos(a) + cy * np.sin(a)
        disc = proj ** 2 - (cx * cx + cy * cy - 0.06 ** 2)
        hit = (disc > 0) & (proj > 0)
        r[hit] = np.minimum(r[hit], proj[hit] - np.sqrt(disc[hit]))
    return r, a


def _motion_stump(tmp_path, lag_s: float = 0.2):
    """A one-split model on the motion column: moved more than 0.1 m = leg (probability 0.9, else 0.1)."""
    col = len(FEATURE_NAMES) + MOTION_FEATURES.index("motion_m")
    model = TreeEnsemble(np.array([0]), np.array([col, 0, 0]), np.array([0.1, 0.0, 0.0]), np.array([1, -1, -1]),
                         np.array([2, -1, -1]), np.array([0.0, 0.1, 0.9]), knots_x=np.array([0.0, 1.0]),
                         knots_y=np.array([0.0, 1.0]), feature_names=FEATURE_NAMES + MOTION_FEATURES)
    path = tmp_path / "motion.npz"
    params = LEARNED_GATES.model_copy(update={"score_threshold": 0.5, "pair_score_threshold": 0.5})
    save_model(path, model, params, {"what": "test"}, motion_lag_s=lag_s)
    return path


def test_the_detector_feeds_the_motion_columns_to_its_model(tmp_path):
    """End to end through the model file and the compiled scorer: of two leg-sized segments, only the
    one that moved since the scan `lag` earlier is a leg; without stamps neither is."""
    det = make_detector("learned", _motion_stump(tmp_path))
    assert det.motion is not None and det.motion.lag_s == pytest.approx(0.2)
    found = []
    for i, stamp in enumerate((0.0, 0.1, 0.2, 0.3)):
        r, a = _leg_scan(0.3 * i)
        found.append(det.detect_detail(r, a, 0.0, 10.0, stamp_s=stamp).leg_xy)
    assert len(found[0]) == len(found[1]) == 0                  # nothing 0.2 s earlier yet
    for xy in found[2:]:
        assert len(xy) == 1 and abs(xy[0, 0] - 2.0) < 0.1       # the walker, not the post at 2.5 m
    det.motion.reset()
    r, a = _leg_scan(0.0)
    assert len(det.detect_detail(r, a, 0.0, 10.0).leg_xy) == 0  # no stamp: no motion, no leg


def test_a_motion_model_file_must_say_its_lag(tmp_path):
    path = _motion_stump(tmp_path)
    model, _ = load_model(path)
    assert model.motion_lag_s == pytest.approx(0.2)
    z = dict(np.load(path))
    z["motion_lag_s"] = np.array(0.0)
    np.savez(tmp_path / "nolag.npz", **z)
    with pytest.raises(LegModelError, match="motion lag"):
        load_model(tmp_path / "nolag.npz")
    plain = LegDetector(LEARNED_GATES)
    assert plain.motion is None


def test_free_space_share_counts_points_where_the_laser_saw_through():
    """The experiment's other motion measure: a point is in space seen through if the earlier beam at its
    bearing returned farther (or nothing)."""
    inc = math.radians(1.0)
    earlier = np.full(91, 5.0)                      # a wall at 5 m, beams -45..45 deg
    pts = np.array([[2.0, 0.0], [2.0, 0.05], [5.0, 0.0]])
    out = free_space_features(pts, np.array([0, 0, 1]), 2, earlier, math.radians(-45), inc,
                              centres_xy=np.array([[2.0, 0.02], [5.0, 0.0]]))
    assert out[0, 0] == 1.0 and out[1, 0] == 0.0    # in front of the wall / on it
    assert (out[:, 1] == NO_MOTION).all()            # no partner within 0.5 m
    assert (free_space_features(pts, np.array([0, 0, 1]), 2, None, 0.0, inc) == NO_MOTION).all()


def test_the_reference_scorer_reads_motion_columns_as_no_motion(tmp_path):
    """bench legs' plain-Python baseline has no scan memory: a motion model scores as without motion."""
    from anchorbot.services.base.leg_detection_reference import tree_score
    model, _ = load_model(_motion_stump(tmp_path))
    score = tree_score(model)
    assert score([0.0] * len(FEATURE_NAMES)) == pytest.approx(0.1)         # NO_MOTION (-1) <= 0.1: not a leg
    assert score([0.0] * len(FEATURE_NAMES) + [0.4, -1.0]) == pytest.approx(0.9)


@pytest.mark.parametrize("tool", ["eval legs", "bench legs"])
def test_a_missing_model_file_is_one_line_and_exit_2(tool, tmp_path, capsys):
    from anchorbot.tools.bench.legs import main as bench_main
    from anchorbot.tools.eval.legs import main as eval_main
    main = eval_main if tool == "eval legs" else bench_main
    assert main(["--model", str(tmp_path / "none.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no model file" in err[0]
