"""services/base/leg_motion.py: segment motion between scans with the laser's own motion removed,
and the motion columns train-legs --motion-lag appends (issue 10's next step)."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.base.leg_motion import MOTION_CAP_M, NO_MOTION, motion_features, relative_pose
from services.base.scan_file import ScanSet
from tools.train.leg_dataset import Rows, with_motion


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
    out = with_motion(rows, [s, s], [True, None], lag=2, progress=False)
    assert out.X.shape == (4, 32)
    assert (out.X[0, 30:] == NO_MOTION).all()            # scan 0 has no scan 2 earlier
    assert abs(out.X[1, 30] - 0.3) < 1e-9                # 0.3 m in front of where the wall was
    assert (out.X[2:, 30:] == NO_MOTION).all()           # a pasted / simulated set
