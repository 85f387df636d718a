"""anchorbot -> Foxglove conversion: every output validates against the SDK-derived JSON schema
(strictly: no unknown field), enum values match the SDK, and the geometry is right."""
from __future__ import annotations

import base64
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import messages as m
from tests import anchoring_scenario as scenario
from tests.mcap_support import validate
from tools import foxglove_schema as fs


def _enum(schema_name: str, path: list[str]) -> dict[str, int]:
    s = fs.json_schema(schema_name)
    for p in path:
        s = s["properties"][p] if "properties" in s else s["items"]["properties"][p]
    return {o["title"]: o["const"] for o in s["oneOf"]}


def test_enum_constants_match_the_sdk_descriptors():
    assert _enum("foxglove.SceneUpdate", ["entities", "lines", "type"])["LINE_LOOP"] == fs.LINE_LOOP
    assert _enum("foxglove.ImageAnnotations", ["points", "type"])["LINE_LOOP"] == fs.POINTS_LINE_LOOP
    assert _enum("foxglove.SceneUpdate", ["deletions", "type"])["MATCHING_ID"] == fs.DELETE_MATCHING_ID


def test_schemas_carry_the_official_field_names():
    scan = fs.json_schema("foxglove.LaserScan")
    assert scan["title"] == "foxglove.LaserScan"
    assert set(scan["properties"]) == {"timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges",
                                       "intensities"}
    assert set(fs.json_schema("foxglove.CompressedImage")["properties"]) == {"timestamp", "frame_id", "data", "format"}
    tf = fs.json_schema("foxglove.FrameTransform")["properties"]
    assert {"parent_frame_id", "child_frame_id", "translation", "rotation"} <= set(tf)
    assert fs.json_schema("foxglove.CompressedImage")["properties"]["data"]["contentEncoding"] == "base64"


def _jpeg() -> bytes:
    img = np.zeros((48, 64, 3), np.uint8)
    img[10:30, 20:40] = (40, 120, 200)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _anchor(i: int, x: float, legs: bool, face: bool) -> m.PersonAnchor:
    return m.PersonAnchor(anchor_id=i, x_m=x, y_m=0.5, covariance=m.Covariance2(xx_m2=0.04, xy_m2=0.01, yy_m2=0.02),
                          bearing_rad=0.3, distance_m=1.2, height_m=1.7 if face else None,
                          name=(m.IdentityScore(name="alice", probability=0.9),) if face else (),
                          grounded=legs or face, legs_grounded=legs, face_grounded=face)


def sample_messages() -> list[m.Message]:
    t = scenario.T0
    ranges = np.full(181, 3.0, np.float32)
    ranges[5] = np.nan
    ranges[6] = np.inf
    ranges[7] = 0.0
    out: list[m.Message] = [
        m.LaserScan(stamp_ns=t, angle_min_rad=-math.pi / 2, angle_increment_rad=math.pi / 180, range_max_m=8.0,
                    ranges_m=ranges),
        m.CameraImage(stamp_ns=t, width_px=64, height_px=48, jpeg=_jpeg()),
        m.Odometry(stamp_ns=t, x_m=1.0, y_m=2.0, yaw_rad=0.5),
        m.PanTiltState(stamp_ns=t, pan_rad=0.2, tilt_rad=0.1),
        m.AnchorOfInterest(stamp_ns=t, anchor_id=1, reason="nearest", x_m=1.0, y_m=0.5),
        m.AnchorOfInterest(stamp_ns=t + 1, anchor_id=None),
        m.PersonAnchors(stamp_ns=t, anchors=(_anchor(1, 1.0, True, True), _anchor(2, 2.0, True, False))),
        m.PersonAnchors(stamp_ns=t + 1, anchors=(_anchor(1, 1.1, False, False),)),
        m.GroundTruth(stamp_ns=t, robot_x_m=0, robot_y_m=0, robot_yaw_rad=0,
                      people=(m.TruePerson(person_id="p1", name="P1", x_m=1, y_m=0, yaw_rad=0, height_m=1.7),)),
    ]
    out += [msg for _, _, msg in scenario.inputs(3.0) if isinstance(msg, (m.LegPercepts, m.FacePercepts))]
    return out


def test_every_conversion_validates_strictly_against_its_schema():
    conv = fs.FoxgloveConverter()
    seen = set()
    for msg in sample_messages():
        for fm in conv.convert(msg):
            assert fs.CHANNELS[fm.topic] == fm.schema
            validate(fm.payload, fs.json_schema(fm.schema, strict=True))
            seen.add(fm.topic)
    assert seen == set(fs.CHANNELS), f"topics never produced: {set(fs.CHANNELS) - seen}"


def test_strict_validation_catches_a_misspelt_field():
    bad = {"timestamp": {"sec": 1, "nsec": 0}, "frame_id": "laser", "start_angel": 0.0}
    with pytest.raises(Exception):  # noqa: B017 (jsonschema's error, or AssertionError without it)
        validate(bad, fs.json_schema("foxglove.LaserScan", strict=True))


def test_laser_scan_geometry_and_no_return_beams():
    scan = sample_messages()[0]
    out = fs.FoxgloveConverter().convert(scan)
    fox = next(o for o in out if o.topic == fs.TOPIC_LASER).payload
    assert fox["start_angle"] == pytest.approx(-math.pi / 2)
    assert fox["end_angle"] == pytest.approx(math.pi / 2)
    assert len(fox["ranges"]) == 181
    assert fox["ranges"][5:8] == [0.0, 0.0, 0.0]
    assert fox["timestamp"] == {"sec": scenario.T0 // 10**9, "nsec": scenario.T0 % 10**9}


def test_camera_image_is_the_jpeg_bytes_base64():
    img = sample_messages()[1]
    fox = fs.FoxgloveConverter().convert(img)[0].payload
    assert fox["format"] == "jpeg" and base64.b64decode(fox["data"]) == img.jpeg


def test_persons_that_go_are_deleted_and_faces_become_boxes():
    conv = fs.FoxgloveConverter()
    msgs = sample_messages()
    first = conv.convert(msgs[6])[0].payload
    assert [e["id"] for e in first["entities"]] == ["person/1", "person/2"]
    assert first["deletions"] == []
    second = conv.convert(msgs[7])[0].payload
    assert [d["id"] for d in second["deletions"]] == ["person/2"]
    faces = next(msg for msg in msgs if isinstance(msg, m.FacePercepts) and msg.percepts)
    boxes = next(o for o in conv.convert(faces) if o.topic == fs.TOPIC_FACE_BOXES).payload
    left, top, w, h = faces.percepts[0].box_px
    assert boxes["points"][0]["points"][2] == {"x": left + w, "y": top + h}
    assert boxes["texts"][0]["text"].startswith("alice")


@settings(max_examples=50, deadline=None)
@given(st.floats(0.001, 1.0), st.floats(0.001, 1.0), st.floats(-0.99, 0.99))
def test_covariance_ellipse_points_lie_at_two_sigma(xx, yy, rho):
    cov = m.Covariance2(xx_m2=xx, yy_m2=yy, xy_m2=rho * math.sqrt(xx * yy))
    inv = np.linalg.inv(cov.as_array())
    for x, y in fs.covariance_ellipse(cov, sigmas=2.0):
        v = np.array([x, y])
        assert v @ inv @ v == pytest.approx(4.0, rel=1e-6, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5))
def test_quaternion_is_unit_and_yaw_rotates_x_counter_clockwise(yaw, pitch):
    q = fs.quaternion(yaw, pitch)
    assert sum(v * v for v in q.values()) == pytest.approx(1.0)
    qy = fs.quaternion(yaw)
    # rotate the x axis by a pure yaw quaternion: (cos yaw, sin yaw, 0)
    x, y, z, w = qy["x"], qy["y"], qy["z"], qy["w"]
    rx = 1 - 2 * (y * y + z * z)
    ry = 2 * (x * y + z * w)
    assert (rx, ry) == pytest.approx((math.cos(yaw), math.sin(yaw)), abs=1e-9)
