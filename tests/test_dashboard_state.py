"""The dashboard's pure state builder: messages in, JSON-able snapshot out."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common import messages as m
from anchorbot.tools.ops.dashboard_state import (
    TIMELINE_WINDOW_S,
    DashboardView,
    Pose,
    build_snapshot,
    ellipse,
    laser_points,
    message_type,
)
from tests.dashboard_scene import PERSON_A, PERSON_B, ROBOT_POSE, T0, scene, suffix


def filled_view(stamp_ns: int = T0) -> DashboardView:
    view = DashboardView("sim")
    for topic, msg in scene(stamp_ns):
        view.ingest(suffix(topic), msg, stamp_ns + 1_000_000)
    view.set_alive("anchoring", True)
    view.set_alive("vision", False)
    return view


def test_snapshot_has_the_scene_and_is_json():
    snap = build_snapshot(filled_view(), T0 + 100_000_000)
    json.dumps(snap)  # plain JSON types only
    assert [p["id"] for p in snap["persons"]] == [1, 2]
    a, b = snap["persons"]
    assert (a["x_m"], a["y_m"]) == PERSON_A and (b["x_m"], b["y_m"]) == PERSON_B
    assert b["name"] == "Alice" and b["interest"] and not a["interest"] and a["name"] == ""
    assert snap["pose"]["x_m"] == ROBOT_POSE[0] and snap["pose"]["yaw_rad"] == ROBOT_POSE[2]
    assert snap["interest"]["id"] == 2
    assert snap["face_boxes"]["boxes"][0]["box_px"] == [140, 60, 40, 50]
    assert snap["face_boxes"]["boxes"][0]["name"] == "Alice"
    assert snap["image"] == {"seq": 7, "stamp_ns": T0, "width_px": 320, "height_px": 240}
    assert snap["truth"] == [{"x_m": 3.05, "y_m": 0.45, "name": "P1"}]
    svc = {s["name"]: s for s in snap["services"]}
    assert svc["anchoring"]["alive"] is True and svc["anchoring"]["rejected"] == 1
    assert svc["vision"]["alive"] is False and svc["vision"]["state"] is None
    assert snap["latency_ms"]["p50"] == pytest.approx(1.0)


def test_laser_and_percepts_are_moved_into_odom_with_the_robot_pose():
    snap = build_snapshot(filled_view(), T0)
    x, y, yaw = ROBOT_POSE
    pts = np.array(snap["laser"]["points"])
    assert len(pts) == 351  # 10 NaN beams dropped
    # every return is 3 m from the robot, and the middle beam (0 rad) points along the robot's yaw
    assert np.allclose(np.hypot(pts[:, 0] - x, pts[:, 1] - y), 3.0, atol=2e-3)
    mid = pts[180 - 10]
    assert mid == pytest.approx([x + 3 * math.cos(yaw), y + 3 * math.sin(yaw)], abs=2e-3)
    leg = snap["legs"][0]  # 1 m straight ahead of the robot
    assert (leg["x_m"], leg["y_m"]) == pytest.approx((x + math.cos(yaw), y + math.sin(yaw)), abs=1e-3)
    face = snap["faces"][0]  # 1.5 m at bearing 0.2
    assert (face["x_m"], face["y_m"]) == pytest.approx(
        (x + 1.5 * math.cos(yaw + 0.2), y + 1.5 * math.sin(yaw + 0.2)), abs=1e-3)


def test_percepts_use_the_pose_at_their_own_acquisition_time():
    view = DashboardView("sim")
    for i in range(10):  # robot drives along x at 1 m/s, odometry at 10 Hz
        view.ingest("sensor/odom", m.Odometry(stamp_ns=T0 + i * 100_000_000, x_m=0.1 * i, y_m=0.0, yaw_rad=0.0), T0)
    cov = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
    view.ingest("percept/legs", m.LegPercepts(stamp_ns=T0 + 310_000_000, percepts=(
        m.LegPercept(bearing_rad=0.0, range_m=1.0, is_pair=True, x_m=1.0, y_m=0.0, covariance=cov),)), T0)
    snap = build_snapshot(view, T0)
    assert snap["legs"][0]["x_m"] == pytest.approx(1.3)  # pose at 0.3 s, not the newest (0.9 m)
    assert snap["pose"]["x_m"] == pytest.approx(0.9)


def test_without_odometry_everything_is_drawn_around_the_origin():
    view = DashboardView("sim")
    view.ingest("sensor/laser/scan", m.LaserScan(stamp_ns=T0, angle_min_rad=0.0, angle_increment_rad=0.1,
                                                  range_max_m=5.0, ranges_m=[1.0, 0.0, np.inf]), T0)
    snap = build_snapshot(view, T0)
    assert snap["pose"] is None and snap["laser"]["points"] == [[1.0, 0.0]]
    assert snap["persons"] == [] and snap["timeline"]["persons"] == []


def test_ellipse_is_two_sigma_and_oriented():
    e = ellipse(m.Covariance2(xx_m2=0.04, xy_m2=0.0, yy_m2=0.01))
    assert e["a_m"] == pytest.approx(0.4) and e["b_m"] == pytest.approx(0.2)
    assert abs(math.sin(e["angle_rad"])) < 1e-6  # major axis along x
    rot = ellipse(m.Covariance2(xx_m2=0.025, xy_m2=0.015, yy_m2=0.025))  # major axis at 45 deg
    assert abs(math.tan(rot["angle_rad"]) - 1.0) < 1e-3
    assert rot["a_m"] == pytest.approx(2 * math.sqrt(0.04)) and rot["b_m"] == pytest.approx(2 * math.sqrt(0.01))


@settings(max_examples=60, deadline=None)
@given(xx=st.floats(0, 4), yy=st.floats(0, 4), rho=st.floats(-1, 1))
def test_ellipse_axes_are_the_covariance_eigenvalues(xx, yy, rho):
    xy = rho * math.sqrt(xx * yy)
    e = ellipse(m.Covariance2(xx_m2=xx, xy_m2=xy, yy_m2=yy))
    assert e["a_m"] >= e["b_m"] >= 0
    # trace and determinant of the 1-sigma ellipse match the covariance
    assert (e["a_m"] / 2) ** 2 + (e["b_m"] / 2) ** 2 == pytest.approx(xx + yy, rel=1e-3, abs=1e-3)


def test_laser_points_are_subsampled():
    scan = m.LaserScan(stamp_ns=T0, angle_min_rad=-math.pi, angle_increment_rad=2 * math.pi / 3600,
                       range_max_m=10.0, ranges_m=np.full(3600, 2.0))
    pts = laser_points(scan, Pose(0, 0, 0), max_points=720)
    assert len(pts) == 720


def person(anchor_id: int, legs: bool, face: bool) -> m.PersonAnchor:
    return m.PersonAnchor(anchor_id=anchor_id, x_m=0, y_m=0, covariance=m.Covariance2(xx_m2=0.01, yy_m2=0.01),
                          bearing_rad=0, distance_m=1, grounded=legs or face, legs_grounded=legs,
                          face_grounded=face)


def test_timeline_runs_merge_and_expire():
    view = DashboardView("sim")
    sec = 1_000_000_000
    for i in range(30):  # 3 s of legs only, then 3 s of legs + face, at 10 Hz
        t = T0 + i * sec // 10
        view.ingest("anchor/persons", m.PersonAnchors(stamp_ns=t, anchors=(person(5, True, i >= 15),)), t)
    snap = build_snapshot(view, T0 + 3 * sec)
    (row,) = snap["timeline"]["persons"]
    assert row["id"] == 5
    assert [r[2] for r in row["runs"]] == [0b101, 0b111]
    assert row["runs"][0][0] == pytest.approx(-3.0) and row["runs"][1][1] == pytest.approx(-0.1)
    assert row["runs"][0][1] == row["runs"][1][0] == pytest.approx(-1.5)  # no gap where the state changes
    # unseen for more than 2 s: a gap
    t = T0 + 6 * sec
    view.ingest("anchor/persons", m.PersonAnchors(stamp_ns=t, anchors=(person(5, True, True),)), t)
    runs = build_snapshot(view, t)["timeline"]["persons"][0]["runs"]
    assert len(runs) == 3 and runs[1][1] == pytest.approx(-3.1) and runs[2][0] == 0.0
    # 61 s later the person has gone from the anchors; its runs expire out of the window
    late = T0 + int((TIMELINE_WINDOW_S + 7) * sec)
    view.ingest("anchor/persons", m.PersonAnchors(stamp_ns=late, anchors=(person(6, True, False),)), late)
    snap = build_snapshot(view, late)
    assert [r["id"] for r in snap["timeline"]["persons"]] == [6]


def test_rates_rejects_and_message_types():
    view = DashboardView("sim")
    for i in range(20):  # 10 Hz for 2 s
        view.ingest("sensor/odom", m.Odometry(stamp_ns=T0, x_m=0, y_m=0, yaw_rad=0), T0 + i * 100_000_000)
    view.reject("percept/legs")
    snap = build_snapshot(view, T0 + 1_950_000_000)
    assert snap["rates_hz"]["sensor/odom"] == pytest.approx(10.0)
    assert snap["rejected"] == {"percept/legs": 1}
    assert message_type("health/status/base") is m.Health
    assert message_type("anchor/persons") is m.PersonAnchors
    assert message_type("nothing/here") is None


def test_without_odometry_the_simulators_true_robot_pose_is_used():
    view = DashboardView("sim")
    view.ingest("sim/truth", m.GroundTruth(stamp_ns=T0, robot_x_m=2.0, robot_y_m=1.0, robot_yaw_rad=math.pi / 2), T0)
    view.ingest("sensor/laser/scan", m.LaserScan(stamp_ns=T0, angle_min_rad=0.0, angle_increment_rad=0.1,
                                                  range_max_m=5.0, ranges_m=[1.0]), T0)
    snap = build_snapshot(view, T0)
    assert snap["pose"]["source"] == "truth" and snap["pose"]["x_m"] == 2.0
    assert snap["laser"]["points"] == [[2.0, 2.0]]  # 1 m ahead of a robot facing +y
    view.ingest("sensor/odom", m.Odometry(stamp_ns=T0, x_m=0.0, y_m=0.0, yaw_rad=0.0), T0)
    snap = build_snapshot(view, T0)
    assert snap["pose"]["source"] == "odometry" and snap["laser"]["points"] == [[1.0, 0.0]]
