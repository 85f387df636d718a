"""Learned leg classifier: scikit-learn trees flattened to arrays (equal to predict_proba), calibration,
the model file, candidates below the threshold for a tracker, and the pasting augmentation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from anchorbot.services.base.leg_classifier import TreeEnsemble
from anchorbot.services.base.leg_detection import FEATURE_NAMES, LEARNED_GATES, N_FEATURES, LegDetector
from anchorbot.services.base.leg_detection_reference import tree_score
from anchorbot.services.base.leg_model_file import LegModelError, load_model, save_model
from anchorbot.services.base.leg_segments import leg_decision_kernel
from anchorbot.services.base.scan_file import ScanSet
from anchorbot.tools.train.leg_dataset import Person, Rows, collect, paste_people, render_polyline
from anchorbot.tools.train.legs import (
    MODEL_FEATURES,
    Part,
    TrainConfig,
    calibration_knots,
    choose_thresholds,
    fit_sklearn,
    flatten,
    partner_scores,
    sklearn_raw,
    with_calibration,
)


def toy(n: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, N_FEATURES))
    y = ((X[:, 3] + 0.5 * X[:, 14] - 0.3 * X[:, 25] + 0.3 * rng.normal(size=n)) > 0.2).astype(int)
    return X, y


@pytest.mark.parametrize("kind", ["hgb", "forest", "extra"])
def test_flattened_trees_equal_sklearn_predict_proba(kind):
    X, y = toy()
    est = fit_sklearn(X, y, TrainConfig(kind=kind, max_iter=20, n_estimators=8, max_depth=6))
    model = flatten(est)
    Xt, _ = toy(300, seed=1)
    cols = [FEATURE_NAMES.index(c) for c in MODEL_FEATURES]
    p_sk = est.predict_proba(Xt[:, cols])[:, 1]
    raw = model.raw(Xt)
    np.testing.assert_allclose(raw, sklearn_raw(est, Xt), rtol=1e-12, atol=1e-12)
    # uncalibrated: hgb's raw is log-odds (sigmoid = predict_proba), a forest's raw is predict_proba
    np.testing.assert_allclose(1.0 / (1.0 + np.exp(-raw)) if kind == "hgb" else raw, p_sk, rtol=1e-9, atol=1e-12)
    ref = tree_score(with_calibration(model, (np.array([-100.0, 100.0]), np.array([-100.0, 100.0]))))
    np.testing.assert_allclose([ref(list(r)) for r in Xt[:20]], raw[:20], rtol=1e-9, atol=1e-9)


def test_calibration_is_monotone_and_matches_the_knots():
    rng = np.random.default_rng(2)
    raw = rng.normal(size=2000)
    y = (rng.random(2000) < 1 / (1 + np.exp(-2 * raw))).astype(int)
    kx, ky = calibration_knots(raw, y)
    assert (np.diff(kx) > 0).all() and (np.diff(ky) >= 0).all() and ky[0] >= 0 and ky[-1] <= 1
    X, yy = toy()
    m = with_calibration(flatten(fit_sklearn(X, yy, TrainConfig(max_iter=10))), (kx, ky))
    r = m.raw(X[:50])
    np.testing.assert_allclose(m.predict_proba(X[:50]), np.interp(r, kx, ky), atol=1e-12)


def test_inconsistent_tree_arrays_are_rejected():
    z = np.zeros(3)
    i = np.array([1, -1, -1])
    with pytest.raises(ValueError, match="inconsistent"):
        TreeEnsemble(np.array([0]), np.zeros(3, int), z, i, i, np.zeros(2))
    with pytest.raises(ValueError, match="child"):
        TreeEnsemble(np.array([0]), np.zeros(3, int), z, np.array([0, -1, -1]), np.array([1, -1, -1]), z)
    with pytest.raises(ValueError, match="knots"):
        TreeEnsemble(np.array([0]), np.zeros(3, int), z, i, np.array([2, -1, -1]), z,
                     knots_x=np.array([1.0, 0.0]), knots_y=np.array([0.0, 1.0]))


def test_model_file_round_trip_and_clear_errors(tmp_path):
    X, y = toy()
    model = with_calibration(flatten(fit_sklearn(X, y, TrainConfig(max_iter=10))),
                             (np.array([-3.0, 0.0, 3.0]), np.array([0.0, 0.4, 1.0])))
    path = tmp_path / "m.npz"
    save_model(path, model, LEARNED_GATES, {"what": "test"})
    got, params = load_model(path)
    assert params == LEARNED_GATES and got.n_trees == model.n_trees
    np.testing.assert_array_equal(got.predict_proba(X), model.predict_proba(X))
    np.savez(tmp_path / "old.npz", feature=np.zeros((2, 2), np.int16), feature_names=np.array(FEATURE_NAMES))
    with pytest.raises(LegModelError, match="format"):
        load_model(tmp_path / "old.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(LegModelError, match="train-legs"):
        load_model(tmp_path / "junk.npz")


def _two_legs_scan():
    inc = math.radians(0.5)
    a = -0.5 * inc * 360 + inc * np.arange(361)
    r = np.full(361, 6.0)
    for b, d in ((0.05, 2.0), (0.2, 2.0), (-0.6, 3.0)):
        cx, cy = d * math.cos(b), d * math.sin(b)
        proj = cx * np.cos(a) + cy * np.sin(a)
        disc = proj ** 2 - (cx * cx + cy * cy - 0.06 ** 2)
        hit = (disc > 0) & (proj > 0)
        r[hit] = np.minimum(r[hit], proj[hit] - np.sqrt(disc[hit]))
    return r, a


class _ByDistance:
    """A stand-in classifier: 0.8 for segments nearer than 2.5 m, 0.2 beyond."""

    def predict_proba(self, f):
        return np.where(f[:, FEATURE_NAMES.index("distance_m")] < 2.5, 0.8, 0.2)


def test_candidates_below_the_threshold_are_listed_but_make_no_percepts():
    r, a = _two_legs_scan()
    params = LEARNED_GATES.model_copy(update={"score_threshold": 0.6})
    legs_only = LegDetector(params, _ByDistance()).detect_detail(r, a)
    assert legs_only.is_leg is None and len(legs_only.leg_index) == 2 and len(legs_only.pairs) == 1
    with_cand = LegDetector(params.model_copy(update={"candidate_min_score": 0.1}), _ByDistance()).detect_detail(r, a)
    assert len(with_cand.leg_index) == 3 and with_cand.is_leg.tolist().count(True) == 2 and with_cand.n_legs == 2
    assert [p.is_pair for p in with_cand.percepts] == [True]
    i, j = with_cand.pairs[0]
    assert with_cand.is_leg[i] and with_cand.is_leg[j]
    assert with_cand.leg_score.min() == pytest.approx(0.2)


class _Weak:
    """A stand-in classifier: every segment scores 0.4 (below the single-leg threshold)."""

    def predict_proba(self, f):
        return np.full(len(f), 0.4)


def test_weak_legs_backed_by_a_partner_are_legs_and_a_lone_one_is_not():
    """The pair rule: two weak segments 0.3 m apart back each other (a person's legs); the weak
    segment alone 1 m away stays a candidate; off (pair threshold >= the single one) none is a leg."""
    r, a = _two_legs_scan()
    params = LEARNED_GATES.model_copy(update={"score_threshold": 0.6, "pair_score_threshold": 0.3})
    d = LegDetector(params, _Weak()).detect_detail(r, a)
    assert len(d.leg_index) == 3 and d.n_legs == 2
    near = np.hypot(*d.leg_xy.T) < 2.5
    assert d.is_leg.tolist() == near.tolist()
    assert [p.is_pair for p in d.percepts] == [True]
    off = LegDetector(params.model_copy(update={"pair_score_threshold": 0.6}), _Weak()).detect_detail(r, a)
    assert off.n_legs == 0 and not off.percepts
    centres = np.array([[0.0, 0.0], [0.4, 0.0], [3.0, 0.0], [3.5, 0.0]])
    got = leg_decision_kernel(centres, np.arange(4), np.array([0.5, 0.35, 0.9, 0.2]), 0.6, 0.3, 0.5)
    assert got.tolist() == [True, True, True, False]   # 3.5 m: below the pair threshold; 0.5 m apart is too far
    assert leg_decision_kernel(centres, np.arange(2), np.array([0.5, 0.35]), 0.6, 0.3, 0.4).tolist() == [False, False]


def test_pair_thresholds_keep_the_false_positive_budget_from_leg_free_scans_only():
    """choose_thresholds: single legs take half the budget, partner-backed weaker ones the rest, in
    every leg-free group; only leg-free rows decide (labelled rows do not move the thresholds)."""
    rng = np.random.default_rng(0)
    parts, meta = [], []   # meta: (label, part, scan, x, y) per row
    for k in range(2):
        s = ScanSet(f"neg{k}", "", np.ones((100, 4)), np.zeros(100), 0.0, 0.1, 0.0, 10.0, legs=None, group="neg")
        parts.append(Part(s, "negative", frozenset([s.name]), k))
        for i in range(100):   # 4 segments a scan, two of them 0.3 m apart
            meta += [(0, k, i, x, yy) for x, yy in ((0.0, 0.0), (0.3, 0.0), (3.0, 1.0), (-2.0, 4.0))]
    lab = ScanSet("lab", "", np.ones((10, 4)), np.zeros(10), 0.0, 0.1, 0.0, 10.0, legs=np.zeros((0, 3)), group="lab")
    parts.append(Part(lab, "labelled", frozenset(["lab"])))
    meta += [(1, 2, i, 0.0, 0.0) for i in range(10)]
    m = np.array(meta)
    y = m[:, 0].astype(int)
    rows = Rows(np.zeros((len(m), N_FEATURES)), y, m[:, 1].astype(int), np.full(len(m), -1), m[:, 2].astype(int),
                m[:, 3:5])
    score = rng.uniform(0.0, 1.0, len(y))
    fold = [(np.arange(len(y)), score)]
    hi, lo = choose_thresholds(fold, rows, parts, target_fp=0.2, pair_share=0.5)
    assert 0.01 <= lo < hi
    neg = rows.y == 0
    m = np.minimum(score, partner_scores(np.arange(len(y)), score, rows, 0.5))
    leg = (score >= hi) | (m >= lo)
    assert (leg & neg).sum() <= 0.2 * 200 and (score[neg] >= hi).sum() <= 0.1 * 200
    score2 = score.copy()
    score2[~neg] = 0.0
    assert choose_thresholds([(np.arange(len(y)), score2)], rows, parts, 0.2, 0.5) == (hi, lo)
    assert choose_thresholds(fold, rows, parts, 0.2, 0.0)[1] == 1.0


def test_render_polyline_and_paste_nearest_wins():
    a = np.linspace(-0.3, 0.3, 61)
    wall = np.column_stack([np.full(5, 2.0), np.linspace(-1, 1, 5)])
    r = render_polyline(wall, a)
    np.testing.assert_allclose(r, 2.0 / np.cos(a), rtol=1e-12)
    assert np.isinf(render_polyline(wall[:2] * [1, 0.1], a)).sum() > 50   # a short polyline misses most beams
    bg = ScanSet("bg", "", np.full((3, 61), 5.0), np.zeros(3), -0.3, 0.01, 0.0, 10.0, legs=None, group="bg")
    leg = np.column_stack([np.full(4, 2.0), np.linspace(-0.05, 0.05, 4)])
    person = Person((leg,), np.array([[2.05, 0.0]]), 0)
    out = paste_people(bg, [person], 4, np.random.default_rng(0), range_m=(1.0, 3.0), max_people=1, noise_m=0.0)
    assert out.legs.shape == (4, 3)
    for i, x, y in out.legs:
        d = math.hypot(x, y)
        assert 1.0 <= d <= 3.1
        near = np.flatnonzero(out.ranges_m[int(i)] < 4.9)
        assert near.size >= 2 and (out.ranges_m[int(i)][near] < d).all()  # the leg's front, in front of the wall
    rows = collect([out], LEARNED_GATES, progress=False)
    assert rows.y.sum() >= 3 and (rows.source == 0).all()


def test_forest_pruning_below_the_floor_is_exact():
    """The compiled path stops scoring a forest row once it cannot reach the threshold; the legs and
    scores equal those of plain predict_proba on every row (a classifier without the fast path)."""
    X, y = toy(800, seed=3)
    kx, ky = np.array([0.0, 0.3, 0.6, 1.0]), np.array([0.0, 0.2, 0.7, 1.0])
    model = with_calibration(flatten(fit_sklearn(X, y, TrainConfig(kind="forest", n_estimators=12, max_depth=8))),
                             (kx, ky))

    class Plain:
        def predict_proba(self, f):
            return model.predict_proba(f)

    rng = np.random.default_rng(4)
    for thr, cand in ((0.5, 1.0), (0.7, 0.3), (0.95, 1.0)):
        params = LEARNED_GATES.model_copy(update={"score_threshold": thr, "candidate_min_score": cand})
        fast, plain = LegDetector(params, model), LegDetector(params, Plain())
        for _ in range(5):
            r, a = _two_legs_scan()
            r = r + rng.normal(0, 0.01, r.shape)
            d1, d2 = fast.detect_detail(r, a), plain.detect_detail(r, a)
            assert d1.leg_index.tolist() == d2.leg_index.tolist()
            np.testing.assert_allclose(d1.leg_score, d2.leg_score, rtol=1e-12)
    assert model.raw_floor(0.0) == -np.inf and model.raw_floor(0.7) == pytest.approx(0.6, abs=1e-6)


def test_fast_percept_construction_equals_model_construct():
    """The detector builds percepts without pydantic's per-field work; they must equal model_construct's
    (also when the message gains fields with defaults) and validate."""
    from anchorbot.common.messages import Covariance2, LegPercept
    from anchorbot.services.base import leg_detection as ld
    p = ld._percept(1.0, -0.5, (0.1, 0.01, 0.2), True, 0.3, 0.8)
    q = LegPercept.model_construct(bearing_rad=math.atan2(-0.5, 1.0), range_m=math.hypot(1.0, 0.5), is_pair=True,
                                   x_m=1.0, y_m=-0.5, width_m=0.3, score=0.8,
                                   covariance=Covariance2.model_construct(xx_m2=0.1, xy_m2=0.01, yy_m2=0.2))
    assert p == q and p.model_fields_set == q.model_fields_set and p.model_dump() == q.model_dump()
    assert LegPercept.model_validate(p.model_dump()) == p


def test_threshold_keeps_held_out_false_positives_per_scan_under_target():
    """Counted as eval legs counts them: every fold's scores of the negative halves it tests."""
    from anchorbot.tools.train.leg_dataset import Rows
    from anchorbot.tools.train.legs import Part, choose_threshold
    neg = ScanSet("n", "", np.zeros((10, 3)), np.zeros(10), 0.0, 0.1, 0.0, 5.0, legs=None, group="negative_2")
    parts = [Part(neg, "negative", frozenset(["n[:half]"]), 0), Part(neg, "negative", frozenset(["n[half:]"]), 1)]
    rng = np.random.default_rng(0)
    g = np.repeat([0, 1], 50)
    rows = Rows(np.zeros((100, N_FEATURES)), np.zeros(100, int), g)
    folds = [(np.flatnonzero(g == h), rng.random(50)) for h in (0, 1, 0, 1)]
    thr = choose_threshold(folds, rows, parts, 0.3)
    fp = sum(int((s >= thr).sum()) for _, s in folds) / (4 * 10)
    assert fp <= 0.3 and sum(int((s >= thr - 0.02).sum()) for _, s in folds) / 40 > 0.3 - 0.1


def test_train_legs_bad_input_is_a_one_line_error(tmp_path, capsys):
    from anchorbot.tools.train.legs import main
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("train-legs: ") and "does not exist" in err
    assert not (tmp_path / "m.npz").exists()


def test_labelled_sets_resampled_to_the_robot_laser_keep_their_people_and_stay_out_of_their_folds():
    """A labelled set at 0.35 deg also trains at the robot's 0.5 deg (the same people as a coarser laser
    sees them); the copy keeps the labels inside its 180 deg view and is held out with its source."""
    from anchorbot.tools.train.leg_dataset import RESAMPLED_GROUP, robot_geometry
    from anchorbot.tools.train.legs import build_parts, folds

    inc = math.radians(0.3516)
    n = int(math.radians(270) / inc)
    a = -math.radians(135) + inc * np.arange(n)
    legs = []
    R = np.full((4, n), 6.0)
    for i in range(4):
        for b in (0.3, -2.0):   # one leg ahead, one behind the robot's view (bearing -115 deg)
            x, y = 2.0 * math.cos(b), 2.0 * math.sin(b)
            R[i, np.abs(a - b) < 0.06 / 2.0] = 2.0
            legs.append((i, x, y))
    lab = [ScanSet(f"p{k}", "", R.copy(), np.arange(4.0), float(a[0]), inc, 0.0, 10.0, legs=np.array(legs))
           for k in range(2)]
    coarse = robot_geometry(lab[0])
    assert math.isclose(coarse.angle_increment_rad, math.radians(0.5)) and coarse.n_beams == 361
    np.testing.assert_allclose(coarse.legs[:, 1:], [[2 * math.cos(0.3), 2 * math.sin(0.3)]] * 4)
    neg = ScanSet("n", "", np.full((4, n), 6.0), np.arange(4.0), float(a[0]), inc, 0.0, 10.0, group="n")
    parts = build_parts(lab + [neg], paste_scans=0, progress=False)
    roles = [(p.set.name, p.role, p.set.group) for p in parts]
    assert ("p0@0.5deg", "resampled", RESAMPLED_GROUP) in roles and ("p1@0.5deg", "resampled", RESAMPLED_GROUP) in roles
    assert build_parts(lab + [neg], paste_scans=0, progress=False, resampled=False)[1].role != "resampled"
    fl = list(folds(parts))
    assert len(fl) == 4   # each labelled set x each negative half; the copies are never a fold of their own
    for _, train, test in fl:
        held = {parts[i].set.name for i in test if parts[i].role == "labelled"}
        names = {parts[i].set.name for i in test}
        assert {f"{h}@0.5deg" for h in held} <= names
        assert not any(parts[i].set.name.split("@")[0] in held for i in train)


def test_pasted_people_stand_in_free_space():
    """Pasted people keep clearance_m from every background return (not inside walls or furniture);
    with clearance 0 they land anywhere, also on the background."""
    a = np.linspace(-0.6, 0.6, 241)
    r = np.full(241, 2.0)
    r[120:] = 6.0   # a wall at 2 m on the right half, open to 6 m on the left
    bg = ScanSet("bg", "", np.tile(r, (1, 1)), np.zeros(1), -0.6, 0.005, 0.0, 10.0, legs=None, group="bg")
    leg = np.column_stack([np.full(4, 2.0), np.linspace(-0.05, 0.05, 4)])
    person = Person((leg,), np.array([[2.05, 0.0]]), 0)
    wall = np.column_stack([r * np.cos(a), r * np.sin(a)])

    def clearance(out):
        return [float(np.hypot(*(wall - xy).T).min()) for xy in out.legs[:, 1:]]

    free = paste_people(bg, [person], 40, np.random.default_rng(1), range_m=(1.5, 2.5), max_people=1, noise_m=0.0,
                        clearance_m=0.4, tries=20)
    assert len(free.legs) >= 10 and min(clearance(free)) >= 0.4 - 0.06   # label = leg centre, 5 cm off the person's
    anywhere = paste_people(bg, [person], 40, np.random.default_rng(1), range_m=(1.5, 2.5), max_people=1,
                            noise_m=0.0)   # the default: anywhere
    assert min(clearance(anywhere)) < 0.3


def test_dropped_features_are_never_split_on_even_when_they_predict_best():
    """train-legs / eval legs --drop-features (ablations): the classifier of a config that drops a
    column never splits on it, though the toy labels depend on it most."""
    X, y = toy()
    drop = FEATURE_NAMES[3]  # width_m: the toy labels' strongest column
    cfg = TrainConfig(kind="forest", n_estimators=6, max_depth=5, drop_features=(drop,))
    assert drop not in cfg.columns and len(cfg.columns) == len(MODEL_FEATURES) - 1
    model = flatten(fit_sklearn(X, y, cfg, cfg.columns), cfg.columns)
    inner = model.left >= 0
    assert FEATURE_NAMES.index(drop) not in set(model.feature[inner].tolist())
    full = flatten(fit_sklearn(X, y, TrainConfig(kind="forest", n_estimators=6, max_depth=5)))
    assert FEATURE_NAMES.index(drop) in set(full.feature[full.left >= 0].tolist())


def test_range_balance_weights_far_legs_up_to_the_overall_share_and_no_further():
    """train-legs --range-balance: legs in range bins where they are rarer among the segments than
    overall get the factor that restores the overall share (capped); near legs and every non-leg
    keep their weight; off (0) changes nothing."""
    from anchorbot.tools.train.legs import range_balance_factors, row_weights

    col = FEATURE_NAMES.index("mean_m")
    X = np.zeros((40, N_FEATURES))
    # 1.5 m: 10 legs, 10 non-legs; 6.5 m: 2 legs, 18 non-legs. Overall 12 / 28.
    X[:20, col] = 1.5
    X[20:, col] = 6.5
    y = np.array([1] * 10 + [0] * 10 + [1] * 2 + [0] * 18)
    rows = Rows(X, y, np.zeros(40, np.intp))
    w = np.ones(40)
    f = range_balance_factors(rows, w, max_factor=100.0)
    target = 12 / 28
    assert np.allclose(f[:20], 1.0)  # near legs are commoner than overall: not weighted down
    assert np.allclose(f[22:], 1.0)  # non-legs
    assert np.allclose(f[20:22], target * 18 / 2)  # far legs: 2 * f / 18 == overall share
    assert np.allclose(range_balance_factors(rows, w, max_factor=2.0)[20:22], 2.0)  # capped
    parts = [Part(ScanSet("s", "s", np.zeros((1, 2)), np.zeros(1), 0.0, 0.01, 0.0, 10.0, "laser", None, "s"),
                  "labelled", frozenset({"s"}))]
    assert np.allclose(row_weights(rows, parts, TrainConfig(range_balance=0.0)), 1.0)
    assert np.allclose(row_weights(rows, parts, TrainConfig(range_balance=100.0)), f)
