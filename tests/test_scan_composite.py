"""tools/eval/scan_composite.py: nearest return wins, occlusion, field of view, place keeps the shape,
solid legs when moved closer, no-return encodings of the background."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.tools.eval.scan_composite import (
    cast,
    insert,
    person_points,
    place,
    resample,
    scan_points,
    to_local,
    to_world,
    transform_points,
)

ANG_180 = np.linspace(-math.pi / 2, math.pi / 2, 361)
ANG_270 = -2.356194496154785 + 0.006135923322290182 * np.arange(768)


def leg(cx: float, cy: float, radius: float = 0.06, n: int = 40) -> np.ndarray:
    """The sensor-facing half of a circle around (cx, cy), in bearing order."""
    b = math.atan2(cy, cx)
    t = np.linspace(b + math.pi / 2, b + 3 * math.pi / 2, n)[::-1]
    return np.column_stack([cx + radius * np.cos(t), cy + radius * np.sin(t)])


def beam_of(angles, x, y):
    return int(np.argmin(np.abs(angles - math.atan2(y, x))))


def test_nearest_return_wins_over_background_and_background_wins_when_nearer():
    bg = np.full(361, 5.0)
    bg[beam_of(ANG_180, 1, 0)] = 0.5  # something nearer than the inserted point
    pts = np.array([[2.0, 0.0], [2.0 * math.cos(0.3), 2.0 * math.sin(0.3)]])
    out = insert(bg, ANG_180, pts, 10.0)
    assert out[beam_of(ANG_180, 1, 0)] == pytest.approx(0.5)
    assert out[beam_of(ANG_180, math.cos(0.3), math.sin(0.3))] == pytest.approx(2.0)
    untouched = np.ones(361, bool)
    untouched[[beam_of(ANG_180, 1, 0), beam_of(ANG_180, math.cos(0.3), math.sin(0.3))]] = False
    assert np.all(out[untouched] == 5.0)


def test_a_person_behind_another_is_hidden():
    front = leg(1.5, 0.0, 0.15)
    back = leg(3.0, 0.0, 0.1)  # narrower in angle than the front one: fully behind it
    out = insert(insert(np.full(361, np.inf), ANG_180, back, 10.0), ANG_180, front, 10.0)
    hit = np.isfinite(out)
    assert hit.sum() > 5
    assert np.all(out[hit] < 1.6)  # no beam reaches the rear person
    # the same in the other insertion order
    out2 = insert(insert(np.full(361, np.inf), ANG_180, front, 10.0), ANG_180, back, 10.0)
    assert np.allclose(out, out2)


def test_points_outside_the_field_of_view_and_beyond_range_are_dropped():
    pts = np.array([[-1.0, 0.0], [0.0, -2.0 + 1e-9], [-0.1, 2.0], [12.0, 0.0]])
    out = insert(np.full(361, np.inf), ANG_180, pts, 10.0)
    assert np.all(np.isinf(out[1:-1]))
    # 270 deg: the point behind-left at 120 deg is in view, straight behind is not
    pts = np.array([[math.cos(math.radians(120)), math.sin(math.radians(120))], [-1.0, 0.0]])
    out = insert(np.full(768, np.inf), ANG_270, pts, 10.0)
    assert np.isfinite(out).sum() == 1
    assert out[beam_of(ANG_270, *pts[0])] == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, 0.0, -1.0, 11.0])
def test_no_return_backgrounds_become_inf_and_take_the_insert(bad):
    bg = np.full(361, 4.0)
    bg[170:190] = bad
    pts = leg(2.0, 0.0)
    out = insert(bg, ANG_180, pts, 10.0)
    assert not np.isnan(out).any()
    hit = (out < 3)
    assert hit.sum() >= 3
    assert np.all(np.isinf(out[170:190][~hit[170:190]]))
    assert np.all(out[:160] == 4.0)


@settings(max_examples=60, deadline=None)
@given(fx=st.floats(0.5, 5), fy=st.floats(-2, 2), tr=st.floats(0.5, 8), tb=st.floats(-1.4, 1.4))
def test_place_keeps_the_shape_in_the_line_of_sight_frame(fx, fy, tr, tb):
    pts = np.vstack([leg(fx, fy - 0.1), leg(fx + 0.05, fy + 0.12)])
    to = (tr * math.cos(tb), tr * math.sin(tb))
    moved = place(pts, (fx, fy), to)

    def local(p, c):  # (radial, tangential) coordinates about c
        u = np.array(c) / np.hypot(*c)
        d = p - np.array(c)
        return np.column_stack([d @ u, d @ np.array([-u[1], u[0]])])

    assert np.allclose(local(pts, (fx, fy)), local(moved, to), atol=1e-9)
    # rigid: pairwise distances kept
    d0 = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    d1 = np.hypot(*(moved[:, None] - moved[None]).transpose(2, 0, 1))
    assert np.allclose(d0, d1, atol=1e-9)


def test_a_leg_moved_closer_is_solid_not_striped():
    # recorded far away with the 270 deg laser: few points
    far = leg(6.0, 0.0, 0.06, n=40)
    r_far = cast(ANG_270, far, None, 11.0)
    pts = person_points(r_far, ANG_270, np.array([[6.0, 0.0]]))
    assert 2 <= len(pts) <= 8
    near = place(pts, (6.0, 0.0), (0.8, 0.0))
    out = insert(np.full(768, np.inf), ANG_270, near, 11.0)
    hit = np.flatnonzero(np.isfinite(out))
    assert len(hit) > 2 * len(pts)  # more beams than points
    assert np.all(np.diff(hit) == 1)  # contiguous
    # unjoined points (a gap larger than max_gap_m) would stay apart
    striped = insert(np.full(768, np.inf), ANG_270, near, 11.0, connect=np.zeros(len(near) - 1, bool))
    assert np.isfinite(striped).sum() <= len(near)


def test_person_points_takes_only_returns_near_legs():
    bg = np.full(361, 6.0)
    with_leg = insert(bg, ANG_180, leg(2.0, 0.5), 10.0)
    pts = person_points(with_leg, ANG_180, np.array([[2.0, 0.5]]))
    assert len(pts) >= 3
    assert np.all(np.hypot(pts[:, 0] - 2.0, pts[:, 1] - 0.5) <= 0.25)
    assert len(person_points(with_leg, ANG_180, np.zeros((0, 2)))) == 0
    assert len(person_points(np.full(361, np.nan), ANG_180, np.array([[2.0, 0.5]]))) == 0


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-5, 5), y=st.floats(-5, 5), yaw=st.floats(-3.1, 3.1), x2=st.floats(-5, 5), yaw2=st.floats(-3, 3))
def test_frames_round_trip(x, y, yaw, x2, yaw2):
    pts = np.array([[1.0, 2.0], [-0.5, 0.3]])
    assert np.allclose(to_local(to_world(pts, (x, y, yaw)), (x, y, yaw)), pts)
    back = transform_points(transform_points(pts, (x, y, yaw), (x2, 0.0, yaw2)), (x2, 0.0, yaw2), (x, y, yaw))
    assert np.allclose(back, pts)


def test_resample_keeps_a_wall_continuous_at_finer_beams():
    ang1 = np.linspace(-math.pi / 2, math.pi / 2, 181)[:-1]  # 1 deg beams
    wall = 3.0 / np.maximum(np.cos(ang1), 1e-3)  # wall at x = 3
    wall[np.abs(ang1) > 1.2] = np.inf
    out = resample(wall, ang1, ANG_180, 0.0, 30.0, max_gap_m=0.2, gap_per_m=0.05)
    inside = np.abs(ANG_180) < 1.15
    assert np.all(np.isfinite(out[inside]))
    assert np.allclose(out[inside] * np.cos(ANG_180[inside]), 3.0, atol=1e-6)
    p, con = scan_points(wall, ang1, 0.0, 30.0, 0.2, 0.05)
    assert len(con) == len(p) - 1 and con.all()


def test_transform_scan_sees_the_same_wall_from_another_pose():
    from anchorbot.tools.eval.scan_composite import transform_scan

    wall = 3.0 / np.maximum(np.cos(ANG_180), 1e-3)
    wall[np.abs(ANG_180) > 1.2] = np.inf
    ahead = transform_scan(wall, ANG_180, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, 30.0)
    mid = np.abs(ANG_180) < 0.9
    # points go to the beam their bearing falls in: off the beam centre by up to half a beam
    assert np.allclose(ahead[mid] * np.cos(ANG_180[mid]), 2.0, atol=0.02)
    turned = transform_scan(wall, ANG_180, (0.0, 0.0, 0.0), (0.0, 0.0, 0.2), 0.0, 30.0)
    b = np.argmin(np.abs(ANG_180 + 0.2))  # straight ahead of the old laser is now at -0.2 rad
    assert turned[b] == pytest.approx(3.0, abs=0.02)
