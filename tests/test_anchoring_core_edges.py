"""Frames and time edge cases, several persons, removal, descriptions, active search, message mapping."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.description import parse_description, resolve_description
from anchorbot.services.anchoring.frame import robot_to_odom
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.pose_history import PanTiltHistory, PoseHistory

MS = 1_000_000
S = 1_000_000_000


def test_pose_history_interpolates_and_handles_odd_time():
    h = PoseHistory(5 * S)
    h.add(0, Pose2D(0.0, 0.0, math.pi - 0.1))
    h.add(100 * MS, Pose2D(1.0, 0.0, -math.pi + 0.1))  # across the +-pi seam
    p = h.at(50 * MS)
    assert math.isclose(p.x_m, 0.5) and math.isclose(abs(p.yaw_rad), math.pi, abs_tol=1e-9)
    h.add(100 * MS, Pose2D(2.0, 0.0, 0.0))  # duplicate stamp replaces
    h.add(50 * MS, Pose2D(9.0, 9.0, 0.0))  # out of order: kept sorted
    assert h.at(50 * MS).x_m == 9.0 and h.at(100 * MS).x_m == 2.0
    assert h.at(-5 * S).x_m == 0.0 and h.at(99 * S).x_m == 2.0 and h.clamped_count == 2
    pt = PanTiltHistory(S)
    assert pt.at(0) is None
    pt.add(0, PanTilt(0.0))
    pt.add(10 * S, PanTilt(1.0))  # older sample beyond the span is dropped
    assert len(pt) == 1


def test_percept_lands_where_the_robot_was_at_its_time():
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_odometry(1 * S, Pose2D(1.0, 0.0, math.pi / 2))
    core.on_legs(500 * MS, [LegPercept(1.0, 0.0)])  # robot at (0.5, 0) heading 45 deg
    (pp,) = core.supervisor.persons.values()
    m = pp.fusion.latest().mean
    assert np.allclose(m, [0.5 + math.sqrt(0.5), math.sqrt(0.5)], atol=1e-9)
    mean, cov = robot_to_odom((1.0, 0.0), ((0.04, 0.0), (0.0, 0.01)), Pose2D(0, 0, math.pi / 2))
    assert np.allclose(mean, [0, 1]) and np.allclose(cov, [[0.01, 0], [0, 0.04]])


def test_duplicates_zero_dt_and_backwards_time_never_crash():
    core = AnchoringCore()
    core.on_odometry(1 * S, Pose2D(0.0, 0.0, 0.0))
    core.on_legs(1 * S, [LegPercept(1.0, 0.0)])
    core.on_legs(1 * S, [LegPercept(1.0, 0.0)])  # the same scan again
    assert core.counts["duplicate_scans"] == 1
    core.on_legs(900 * MS, [LegPercept(1.0, 0.0)])  # a little back in time: stale
    assert core.counts["stale_scans"] == 1
    core.on_faces(1 * S, [FacePercept(0.0, 1.0, 1.7)], pan_tilt=PanTilt(0.0))  # dt = 0 to the legs
    out = core.step(1 * S)
    assert len(out.persons) == 1 and out.persons[0].face_grounded
    out = core.step(500 * MS)  # step going backwards
    assert len(out.persons) == 1 and all(np.isfinite(out.persons[0].cov_m2).ravel())
    core.on_odometry(100 * S, Pose2D(0.0, 0.0, 0.0))
    core.on_legs(10 * MS, [LegPercept(1.0, 0.0)])  # a replay restarted: reset, then anchored anew
    assert core.counts["time_resets"] == 1 and len(core.supervisor.persons) == 1
    core.on_legs(20 * MS, [])  # no pose history yet for this time: the origin, counted
    core.step(0)


def test_find_only_in_front_and_within_3m_and_legs_need_pair():
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_legs(100 * MS, [LegPercept(3.5, 0.0), LegPercept(-1.0, 0.0), LegPercept(1.0, 0.5, is_pair=False),
                            LegPercept(1.5, -1.0)])
    views = core.step(100 * MS).persons
    assert len(views) == 1 and math.isclose(views[0].x_m, 1.5)


def test_two_people_keep_their_identities_and_stale_anchor_is_removed():
    core = AnchoringCore(AnchoringParameters(remove_after_s=1.0))
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    a, b = np.array([1.5, 0.5]), np.array([1.5, -0.5])
    core.on_legs(0, [LegPercept(*a), LegPercept(*b)])
    ids = {(1 if v.y_m > 0 else -1): v.anchor_id for v in core.step(0).persons}
    for k in range(1, 10):  # they walk towards each other's side a bit, percepts listed swapped
        a, b = a + [0.05, -0.03], b + [0.05, 0.03]
        core.on_legs(k * 200 * MS, [LegPercept(*b), LegPercept(*a)])
    views = {v.anchor_id: v for v in core.step(9 * 200 * MS).persons}
    assert views[ids[1]].y_m > views[ids[-1]].y_m
    for k in range(10, 20):  # person b leaves the view
        a = a + [0.0, 0.0]
        core.on_legs(k * 200 * MS, [LegPercept(*a)])
    out = core.step(19 * 200 * MS)
    assert [v.anchor_id for v in out.persons] == [ids[1]]
    assert out.counters["anchors_removed"] == 1


def _views(core, now):
    return core.step(now).persons


def test_descriptions_parse_and_resolve():
    assert parse_description("follow the tallest person").superlative == "tallest"
    assert parse_description("follow Alice").name == "alice"
    assert parse_description("anchor:7").anchor_id == 7 and parse_description("none").clear
    assert parse_description("follow the small person").predicates == frozenset({"small"})
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(0.0, fov_h_rad=math.radians(100)))
    core.on_legs(0, [LegPercept(2.0, 0.6), LegPercept(1.4, -0.6)])
    core.on_faces(50 * MS, [FacePercept(math.atan2(0.6, 2.0), math.hypot(2.0, 0.6), 1.85, identity=(("bob", 0.9),)),
                            FacePercept(math.atan2(-0.6, 1.4), math.hypot(1.4, 0.6), 1.55, identity=(("alice", 0.9),))])
    views = _views(core, 60 * MS)
    far = next(v for v in views if v.x_m > 1.7).anchor_id
    near = next(v for v in views if v.x_m < 1.7).anchor_id
    p = core.params
    assert resolve_description(parse_description("follow the tallest person"), views, p) == far
    assert resolve_description(parse_description("follow the nearest person"), views, p) == near
    assert resolve_description(parse_description("follow the small person"), views, p) == near
    assert resolve_description(parse_description("follow bob"), views, p) == far
    assert resolve_description(parse_description("follow carol"), views, p) is None
    core.on_interest_command(70 * MS, "follow the tallest person")
    assert core.step(70 * MS).interest.anchor_id == far


def test_active_search_rebinds_to_the_named_person():
    """The robot follows someone whose face says 'bob' while the operator asked for alice: the
    camera visits the candidates and the anchor of interest moves to the face that says alice."""
    core = AnchoringCore(AnchoringParameters(search_dwell_s=0.5))
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(0.0))
    people = [np.array([1.5, 0.0]), np.array([2.0, 1.2]), np.array([2.0, -1.2])]
    core.on_legs(0, [LegPercept(*p) for p in people])
    ids = [v.anchor_id for v in sorted(_views(core, 0), key=lambda v: v.y_m)]  # right, middle, left
    core.on_interest_command(10 * MS, f"anchor:{ids[1]}")
    out = core.step(10 * MS)
    assert out.interest.anchor_id == ids[1]
    core.on_interest_command(20 * MS, "follow alice")  # alice is not identified yet: search
    out = core.step(20 * MS)
    assert out.interest.searching and out.interest.anchor_id is None
    core.on_interest_command(30 * MS, f"anchor:{ids[1]}")  # bound again; its face says bob
    core.step(30 * MS)
    core.supervisor.target_name = "alice"
    for t in (90 * MS, 100 * MS):  # two faces (identity_min_faces) say bob
        core.on_legs(t, [LegPercept(*p) for p in people])
        core.on_faces(t, [FacePercept(0.0, 1.5, 1.7, identity=(("bob", 0.95), ("alice", 0.02)))])
        out = core.step(t)
    assert out.interest.anchor_id is None and out.interest.searching  # contradiction -> search
    looked_at = []
    for k in range(1, 40):
        t = 100 * MS + k * 100 * MS
        core.on_legs(t, [LegPercept(*p) for p in people])
        pt = core.pan_tilts.latest()
        faces = []
        for p, who in zip(people, ["bob", "carol", "alice"]):
            b = math.atan2(p[1], p[0])
            if abs(b - pt.pan_rad) < pt.fov_h_rad / 2:
                faces.append(FacePercept(b, float(np.hypot(*p)), 1.7, identity=((who, 0.95),)))
        core.on_faces(t, faces, pan_tilt=pt)
        out = core.step(t)
        if out.pan_tilt_request is not None:
            looked_at.append(out.pan_tilt_request.reason)
            core.on_pan_tilt(t, PanTilt(out.pan_tilt_request.pan_rad))
        if out.interest.anchor_id is not None:
            break
    alice = next(v.anchor_id for v in out.persons if v.y_m < -1.0)
    assert out.interest.anchor_id == alice and "search" in looked_at
    assert out.interest.reason.startswith("search")


def test_only_the_anchor_of_interest_steers_the_camera():
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(0.0))
    core.on_legs(0, [LegPercept(2.0, 1.5), LegPercept(2.0, -1.5)])  # nobody close: no interest
    out = core.step(0)
    assert out.interest.anchor_id is None and out.pan_tilt_request is None
    core.on_interest_command(1, "follow the nearest person")
    out = core.step(1)
    assert out.pan_tilt_request.anchor_id == out.interest.anchor_id is not None


def test_message_mapping_round_trip():
    from anchorbot.common import messages as msg
    from anchorbot.services.anchoring import message_mapping as mm
    core = AnchoringCore()
    stamp, pose = mm.pose_from_odometry(msg.Odometry(stamp_ns=0, x_m=0.0, y_m=0.0, yaw_rad=0.0))
    core.on_odometry(stamp, pose)
    lm = msg.LegPercepts(stamp_ns=10, percepts=(msg.LegPercept(
        bearing_rad=0.0, range_m=0.8, is_pair=True, x_m=0.8, y_m=0.0,
        covariance=msg.Covariance2(xx_m2=0.01, yy_m2=0.01)),))
    core.on_legs(*mm.legs_from_message(lm))
    fm = msg.FacePercepts(stamp_ns=20, pan_rad=0.0, percepts=(msg.FacePercept(
        bearing_rad=0.0, distance_m=0.8, height_m=1.7, box_px=(1, 2, 3, 4),
        identity=(msg.IdentityScore(name="alice", probability=0.9),)),))
    s, faces, pt = mm.faces_from_message(fm)
    core.on_faces(s, faces, pan_tilt=pt)
    out = core.step(30)
    pa = mm.anchors_message(out)
    assert pa.anchors[0].face_grounded and pa.anchors[0].legs_state == "track"
    assert mm.interest_message(out).anchor_id == 0
    if out.pan_tilt_request is not None:
        mm.pan_tilt_command(out.pan_tilt_request, 30)
