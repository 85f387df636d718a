"""Laser ray casting of the simulator on hand-made geometry (services/sim/laser_model.py)."""
import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from anchorbot.services.sim import laser_model as lm


def _dirs(angles):
    a = np.asarray(angles, dtype=float)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def test_wall_at_known_distance():
    wall = np.array([[2.0, -5.0, 2.0, 5.0]])
    angles = np.radians([-60, -30, 0, 30, 60])
    r = lm.cast((0.0, 0.0), _dirs(angles), wall, np.zeros((0, 3)))
    np.testing.assert_allclose(r, 2.0 / np.cos(angles), rtol=1e-12)


def test_segment_end_and_miss():
    wall = np.array([[1.0, 0.0, 1.0, 1.0]])  # only to the left of the x axis
    r = lm.cast((0.0, 0.0), _dirs([math.radians(-10), math.radians(10), math.radians(60)]), wall, np.zeros((0, 3)))
    assert math.isinf(r[0])
    assert r[1] == np.float64(1.0 / math.cos(math.radians(10)))
    assert math.isinf(r[2])  # tan(60 deg) > 1: passes above the end


def test_circle_front_surface():
    circle = np.array([[1.5, 0.0, 0.06]])
    r = lm.cast((0.0, 0.0), _dirs([0.0, math.pi]), np.zeros((0, 4)), circle)
    assert abs(r[0] - 1.44) < 1e-12
    assert math.isinf(r[1])


def test_nearest_of_several():
    segs = np.array([[3.0, -1.0, 3.0, 1.0], [2.0, -1.0, 2.0, 1.0]])
    circles = np.array([[1.0, 0.0, 0.1], [2.5, 0.0, 0.1]])
    r = lm.cast((0.0, 0.0), _dirs([0.0]), segs, circles)
    assert abs(r[0] - 0.9) < 1e-12


@settings(max_examples=60, deadline=None)
@given(cx=st.floats(0.5, 6.0), cy=st.floats(-3.0, 3.0), rad=st.floats(0.02, 0.3))
def test_beam_through_circle_centre_hits_at_distance_minus_radius(cx, cy, rad):
    d = math.hypot(cx, cy)
    a = math.atan2(cy, cx)
    r = lm.cast((0.0, 0.0), _dirs([a]), np.zeros((0, 4)), np.array([[cx, cy, rad]]))
    assert abs(r[0] - (d - rad)) < 1e-9


@settings(max_examples=60, deadline=None)
@given(ox=st.floats(-1, 1), oy=st.floats(-1, 1), yaw=st.floats(-math.pi, math.pi))
def test_box_culling_changes_nothing(ox, oy, yaw):
    """Dropping back faces and segments behind the fan gives the same ranges as casting all."""
    from anchorbot.services.sim.room import office
    room = office()
    # a laser inside a box sees only back faces: not a place the laser can be
    assume(not any(b.x_min_m <= ox <= b.x_max_m and b.y_min_m <= oy <= b.y_max_m
                   for b in room.boxes if b.spans_height(0.30)))
    segs = room.laser_segments(0.30)
    p = lm.LaserParams(noise_sigma_m=0.0, resolution_m=0.0, range_min_m=0.0001, range_max_m=100.0)
    culled = lm.scan_ranges((ox, oy), yaw, p, segs, np.zeros((0, 3)), None)
    ang = yaw + p.angles_rad()
    full = lm.cast((ox, oy), _dirs(ang), segs, np.zeros((0, 3)))
    full[full < p.range_min_m] = np.inf
    np.testing.assert_allclose(culled, full.astype(np.float32))


def test_scan_geometry_noise_and_max_range():
    p = lm.LaserParams()
    assert p.n_beams == 361 and abs(math.degrees(p.angle_increment_rad) - 0.5) < 1e-12
    wall = np.array([[2.0, -50.0, 2.0, 50.0, 0.0]])
    rng = np.random.default_rng(3)
    r = np.stack([lm.scan_ranges((0.0, 0.0), 0.0, p, wall, np.zeros((0, 3)), rng) for _ in range(20)])
    expect = 2.0 / np.cos(p.angles_rad())
    near = expect < 7.0
    err = (r[:, near] - expect[near]).ravel()
    assert 0.007 < err.std() < 0.013 and abs(err.mean()) < 0.002
    assert np.all(np.isinf(r[:, expect > 8.05]))  # beyond range_max_m: no return
    msg = lm.to_message(r[0], 123, 7, p)
    assert msg.stamp_ns == 123 and msg.seq == 7 and len(msg.ranges_m) == 361
    np.testing.assert_allclose(msg.angles_rad()[[0, 180, 360]], [-math.pi / 2, 0.0, math.pi / 2], atol=1e-12)
