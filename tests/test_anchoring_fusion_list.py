"""Fusion list (paper, section 4) and fusion model formulas (paper, section 6.4)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.anchoring.fusion_list import FACE, LEGS, FusionList, Signature
from anchorbot.services.anchoring.fusion_model import fuse_gaussian, fuse_names, fuse_scalar
from anchorbot.services.anchoring.motion_model import NS_PER_S, ConstantVelocityModel, RandomWalkModel

MS = 1_000_000


def leg(stamp_ms: int, x: float, y: float, var: float = 0.04, key: int = 0) -> Signature:
    return Signature(stamp_ms * MS, LEGS, key, (x, y), ((var, 0.0), (0.0, var)))


def face(stamp_ms: int, x: float, y: float, h: float, names: dict[str, float], key: int = 0) -> Signature:
    return Signature(stamp_ms * MS, FACE, key, (x, y), ((0.09, 0.0), (0.0, 0.09)), h, 0.01,
                     tuple(sorted(names.items())))


def test_paper_formulas_scalar_and_matrix_agree():
    mu, var = fuse_scalar(1.0, 0.5, 2.0, 0.25)
    assert np.isclose(mu, (1.0 * 0.25 + 2.0 * 0.5) / 0.75)
    assert np.isclose(var, 0.5 * 0.25 / 0.75)
    m, c = fuse_gaussian(np.array([1.0, -1.0]), np.diag([0.5, 0.1]), np.array([2.0, 0.0]), np.diag([0.25, 0.3]))
    assert np.allclose(m, [fuse_scalar(1.0, 0.5, 2.0, 0.25)[0], fuse_scalar(-1.0, 0.1, 0.0, 0.3)[0]])
    assert np.allclose(np.diag(c), [fuse_scalar(1.0, 0.5, 2.0, 0.25)[1], fuse_scalar(-1.0, 0.1, 0.0, 0.3)[1]])


def test_smaller_variance_weighs_more():
    mu, _ = fuse_scalar(0.0, 1.0, 10.0, 0.01)
    assert mu > 9.8


def test_random_walk_variance_grows_linearly_mean_unchanged():
    model = RandomWalkModel(q_m2_per_s=0.5)
    mean, cov = model.predict(np.array([1.0, 2.0]), np.eye(2) * 0.1, 2.0)
    assert np.array_equal(mean, [1.0, 2.0]) and np.allclose(cov, np.eye(2) * 1.1)
    _, cov0 = model.predict(np.array([1.0, 2.0]), np.eye(2) * 0.1, 0.0)
    assert np.allclose(cov0, np.eye(2) * 0.1)


def test_names_and_height_only_from_faces():
    fl = FusionList()
    fl.insert(leg(0, 1.0, 0.0))
    assert fl.latest().height_m is None and fl.latest().names is None
    fl.insert(face(100, 1.0, 0.0, 1.70, {"alice": 0.8, "unknown": 0.2}))
    s = fl.latest()
    assert s.height_m == 1.70 and s.names["alice"] > 0.7
    fl.insert(face(200, 1.0, 0.0, 1.60, {"alice": 0.8, "unknown": 0.2}))
    assert np.isclose(fl.latest().height_m, 1.65) and fl.latest().names["alice"] > 0.9
    fl.insert(leg(300, 1.0, 0.0))
    assert np.isclose(fl.latest().height_m, 1.65)


def test_name_fusion_floor_keeps_recovery_possible():
    p = fuse_names(None, {"alice": 1.0})
    for _ in range(3):
        p = fuse_names(p, {"bob": 1.0})
    assert p["bob"] > p["alice"]


def test_late_face_inserted_in_place_recomputes_later_entries():
    fl = FusionList()
    for t in (0, 200, 400):
        fl.insert(leg(t, 1.0 + t / 1000, 0.0))
    before = fl.recomputed_count
    fl.insert(face(100, 1.1, 0.1, 1.7, {"bob": 1.0}))
    assert [e.stamp_ns // MS for e in fl.entries] == [0, 100, 200, 400]
    assert fl.recomputed_count - before == 3  # the face entry and the two later ones
    ref = FusionList()
    for sig in sorted(fl.entries, key=Signature.order_key):
        ref.insert(sig)
    assert ref.latest().same_as(fl.latest())


def test_horizon_drops_old_entries_and_rejects_too_late():
    fl = FusionList(horizon_ns=2 * NS_PER_S)
    for t in range(0, 5000, 500):
        fl.insert(leg(t, 1.0, 0.0))
    assert fl.dropped_count == 5 and len(fl) == 5  # 0..2000 ms older than 4500-2000
    assert not fl.insert(leg(1000, 5.0, 5.0)) and fl.rejected_count == 1
    assert fl.latest().mean[0] == 1.0


def test_duplicates_and_zero_dt():
    fl = FusionList()
    assert fl.insert(leg(100, 1.0, 0.0))
    assert not fl.insert(leg(100, 1.0, 0.0)) and fl.duplicate_count == 1
    assert fl.insert(leg(100, 1.2, 0.0, key=1))  # another percept at the same time: dt = 0
    assert np.all(np.isfinite(fl.latest().cov)) and 1.0 < fl.latest().mean[0] < 1.2


def test_state_at_predicts_between_entries():
    fl = FusionList(RandomWalkModel(q_m2_per_s=1.0))
    fl.insert(leg(0, 1.0, 0.0, var=0.01))
    fl.insert(leg(1000, 2.0, 0.0, var=0.01))
    s = fl.state_at(500 * MS)
    assert np.isclose(s.mean[0], 1.0) and np.isclose(s.cov[0, 0], 0.01 + 0.5)
    assert fl.state_at(-1000 * MS) is not None  # before everything: no crash


def test_constant_velocity_model_beside_random_walk():
    """Compared, not substituted: on a walking person the CV model predicts ahead closer."""
    sigs = [leg(t, 0.001 * t, 0.0, var=0.0025) for t in range(0, 2000, 200)]
    err = {}
    for model in (RandomWalkModel(), ConstantVelocityModel()):
        fl = FusionList(model)
        for s in sigs:
            fl.insert(s)
        err[model.name] = abs(fl.state_at(2500 * MS).mean[0] - 2.5)
    assert err["constant_velocity"] < 0.1 < err["random_walk"]


_sig = st.builds(
    lambda t, src, key, x, y, v, h, p: (
        leg(t, x, y, v, key) if src == LEGS else face(t, x, y, h, {"alice": p, "bob": 1 - p}, key)),
    st.integers(0, 1900), st.sampled_from([LEGS, FACE]), st.integers(0, 2),
    st.floats(-5, 5), st.floats(-5, 5), st.floats(0.001, 1.0), st.floats(1.0, 2.0), st.floats(0, 1))


@settings(max_examples=150, deadline=None)
@given(st.lists(_sig, min_size=1, max_size=12, unique_by=Signature.order_key), st.randoms(use_true_random=False),
       st.sampled_from(["random_walk", "constant_velocity"]))
def test_any_arrival_order_gives_in_order_state(sigs, rnd, model_name):
    model = RandomWalkModel() if model_name == "random_walk" else ConstantVelocityModel()
    in_order = FusionList(model)
    for s in sorted(sigs, key=Signature.order_key):
        in_order.insert(s)
    shuffled = list(sigs)
    rnd.shuffle(shuffled)
    other = FusionList(model)
    for s in shuffled:
        other.insert(s)
    assert other.latest().same_as(in_order.latest())
    assert other.entries == in_order.entries
    assert other.rejected_count == other.dropped_count == 0
