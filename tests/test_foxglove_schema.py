"""anchorbot -> Foxglove conversion: every output is one of foxglove-sdk's typed messages and decodes
with the SDK's protobuf descriptors, enum values are the SDK's, and the geometry is right."""
from __future__ import annotations

import math

import cv2
import foxglove.messages as fox
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common import messages as m
from anchorbot.tools.ops import foxglove_schema as fs
from tests import anchoring_scenario as scenario
from tests.foxglove_protobuf import decode


def _decoded(out: list[fs.FoxgloveMessage], topic: str):
    fm = next(o for o in out if o.topic == topic)
    return decode(fm.schema_name, fm.message.encode())


def test_channels_use_the_sdk_protobuf_schemas():
    for topic, cls in fs.CHANNELS.items():
        schema = fs.schema_of(cls)
        assert schema.encoding == "protobuf" and schema.name == f"foxglove.{cls.__name__}", topic
    scan = decode("foxglove.LaserScan", b"").DESCRIPTOR
    assert {f.name for f in scan.fields} == {"timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges",
                                             "intensities"}
    image = decode("foxglove.CompressedImage", b"").DESCRIPTOR
    assert image.fields_by_name["data"].type == image.fields_by_name["data"].TYPE_BYTES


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


def test_every_conversion_decodes_with_the_sdk_descriptors():
    conv = fs.FoxgloveConverter()
    seen = set()
    for msg in sample_messages():
        for fm in conv.convert(msg):
            assert isinstance(fm.message, fs.CHANNELS[fm.topic]), fm.topic
            data = fm.message.encode()
            decoded = decode(fm.schema_name, data)
            assert decoded.ListFields(), f"{fm.topic}: nothing decoded"
            assert decoded.SerializeToString() == data, f"{fm.topic}: fields the descriptors do not know"
            seen.add(fm.topic)
    assert seen == set(fs.CHANNELS), f"topics never produced: {set(fs.CHANNELS) - seen}"


def test_laser_scan_geometry_and_no_return_beams():
    scan = sample_messages()[0]
    fox_scan = _decoded(fs.FoxgloveConverter().convert(scan), fs.TOPIC_LASER)
    assert fox_scan.start_angle == pytest.approx(-math.pi / 2)
    assert fox_scan.end_angle == pytest.approx(math.pi / 2)
    assert len(fox_scan.ranges) == 181
    assert list(fox_scan.ranges[5:8]) == [0.0, 0.0, 0.0]
    assert fox_scan.ranges[0] == pytest.approx(3.0)
    assert (fox_scan.timestamp.seconds, fox_scan.timestamp.nanos) == (scenario.T0 // 10**9, scenario.T0 % 10**9)
    assert fox_scan.frame_id == "laser"


def test_camera_image_is_the_jpeg_bytes():
    img = sample_messages()[1]
    out = fs.FoxgloveConverter().convert(img)
    fox_img = _decoded(out, fs.TOPIC_IMAGE)
    assert fox_img.format == "jpeg" and fox_img.data == img.jpeg
    assert len(out[0].message.encode()) < len(img.jpeg) + 64, "no base64: the JPEG plus a few header bytes"


def test_persons_that_go_are_deleted_and_faces_become_boxes():
    conv = fs.FoxgloveConverter()
    msgs = sample_messages()
    first = _decoded(conv.convert(msgs[6]), fs.TOPIC_PERSONS)
    assert [e.id for e in first.entities] == ["person/1", "person/2"]
    assert {kv.key: kv.value for kv in first.entities[0].metadata}["grounded"] == "true"
    assert len(first.deletions) == 0
    line = first.entities[0].lines[0]
    assert line.type == int(fox.LinePrimitiveLineType.LineLoop) and len(line.points) == 24
    second = _decoded(conv.convert(msgs[7]), fs.TOPIC_PERSONS)
    assert [d.id for d in second.deletions] == ["person/2"]
    assert second.deletions[0].type == int(fox.SceneEntityDeletionType.MatchingId)
    faces = next(msg for msg in msgs if isinstance(msg, m.FacePercepts) and msg.percepts)
    boxes = _decoded(conv.convert(faces), fs.TOPIC_FACE_BOXES)
    left, top, w, h = faces.percepts[0].box_px
    corner = boxes.points[0].points[2]
    assert (corner.x, corner.y) == (left + w, top + h)
    assert boxes.points[0].type == int(fox.PointsAnnotationType.LineLoop)
    assert boxes.texts[0].text.startswith("alice")


def test_interest_arrow_then_its_deletion():
    conv = fs.FoxgloveConverter()
    msgs = sample_messages()
    shown = _decoded(conv.convert(msgs[4]), fs.TOPIC_INTEREST)
    assert shown.entities[0].id == "interest" and shown.entities[0].texts[0].text == "following P1: nearest"
    gone = _decoded(conv.convert(msgs[5]), fs.TOPIC_INTEREST)
    assert [d.id for d in gone.deletions] == ["interest"] and len(gone.entities) == 0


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
    q = fs.quaternion_xyzw(yaw, pitch)
    assert sum(v * v for v in q) == pytest.approx(1.0)
    # rotate the x axis by a pure yaw quaternion: (cos yaw, sin yaw, 0)
    x, y, z, w = fs.quaternion_xyzw(yaw)
    rx = 1 - 2 * (y * y + z * z)
    ry = 2 * (x * y + z * w)
    assert (rx, ry) == pytest.approx((math.cos(yaw), math.sin(yaw)), abs=1e-9)
