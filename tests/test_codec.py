"""Codec and message types: round trips, float32-as-bytes, and every kind of bad payload."""
from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from anchorbot.common import keys
from anchorbot.common.codec import CodecError, decode, encode
from anchorbot.common.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    AnchorOfInterest,
    CameraImage,
    ClockTick,
    Covariance2,
    EnrolCommand,
    FacePercept,
    FacePercepts,
    GroundTruth,
    Health,
    IdentityScore,
    InterestCommand,
    LaserScan,
    LegPercept,
    LegPercepts,
    Odometry,
    PanTiltCommand,
    PanTiltState,
    PersonAnchor,
    PersonAnchors,
    StepDone,
    TruePerson,
    VelocityCommand,
)

COV = Covariance2(xx_m2=0.01, xy_m2=0.002, yy_m2=0.02)
JPEG = b"\xff\xd8\xff\xe0" + b"\x00" * 16 + b"\xff\xd9"

SAMPLES = [
    LaserScan(stamp_ns=10, seq=3, angle_min_rad=-math.pi / 2, angle_increment_rad=math.radians(0.5),
              range_max_m=8.0, ranges_m=np.linspace(0.5, 7.5, 361)),
    Odometry(stamp_ns=11, x_m=1.0, y_m=-2.0, yaw_rad=0.3, linear_mps=0.2, angular_radps=-0.1),
    PanTiltState(stamp_ns=12, pan_rad=0.2, tilt_rad=-0.1),
    CameraImage(stamp_ns=13, width_px=189, height_px=139, jpeg=JPEG),
    VelocityCommand(stamp_ns=14, linear_mps=0.3, angular_radps=0.1, source="base"),
    PanTiltCommand(stamp_ns=15, pan_rad=0.5, tilt_rad=0.1, anchor_id=4),
    InterestCommand(stamp_ns=16, description="follow alice", operator="op"),
    EnrolCommand(stamp_ns=17, name="alice", n_frames=5),
    LegPercepts(stamp_ns=18, scan_seq=3, percepts=(
        LegPercept(bearing_rad=0.1, range_m=1.2, is_pair=True, x_m=1.19, y_m=0.12, covariance=COV),
        LegPercept(bearing_rad=-0.4, range_m=2.0, is_pair=False, x_m=1.84, y_m=-0.78, covariance=COV),
    )),
    FacePercepts(stamp_ns=19, pan_rad=0.1, percepts=(
        FacePercept(bearing_rad=0.05, distance_m=1.5, height_m=1.65, box_px=(10, 20, 30, 35),
                    identity=(IdentityScore(name="alice", probability=0.8),
                              IdentityScore(name="unknown", probability=0.2))),
    )),
    PersonAnchors(stamp_ns=20, anchors=(
        PersonAnchor(anchor_id=1, x_m=1.0, y_m=0.5, covariance=COV, bearing_rad=0.46, distance_m=1.1,
                     height_m=1.7, grounded=True, legs_grounded=True, face_grounded=False,
                     legs_last_stamp_ns=20, legs_state="track"),
    )),
    AnchorOfInterest(stamp_ns=21, anchor_id=1, reason="approach"),
    Health(stamp_ns=22, service="base", handled={"k": 3}, rejected={"k": 1}),
    GroundTruth(stamp_ns=23, robot_x_m=0, robot_y_m=0, robot_yaw_rad=0,
                people=(TruePerson(person_id="P1", x_m=1, y_m=0, yaw_rad=3.1, height_m=1.7),)),
    ClockTick(stamp_ns=24),
    StepDone(stamp_ns=25, service="base", incarnation=7, consumed={"sim/clock": 3, "sensor/laser/scan": 1},
             published={"percept/legs": 1}),
]


def test_every_family_has_a_sample():
    assert {type(s) for s in SAMPLES} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg):
    assert decode(encode(msg), type(msg), key="k") == msg


def test_float_arrays_travel_as_little_endian_float32_bytes():
    scan = SAMPLES[0]
    raw = msgpack.unpackb(encode(scan))
    assert raw["v"] == SCHEMA_VERSION and raw["t"] == "laser_scan"
    assert isinstance(raw["d"]["ranges_m"], bytes)
    assert np.array_equal(np.frombuffer(raw["d"]["ranges_m"], "<f4"), scan.ranges_m)


def test_messages_are_frozen_and_arrays_read_only():
    scan = SAMPLES[0]
    with pytest.raises(ValidationError):
        scan.seq = 5  # type: ignore[misc]
    with pytest.raises(ValueError):
        scan.ranges_m[0] = 1.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(0.0, 30.0, width=32), st.just(math.inf), st.just(math.nan)),
                max_size=800),
       st.floats(-math.pi, 0.0), st.floats(1e-4, 0.01))
def test_laser_scan_round_trip_property(ranges, angle_min, inc):
    scan = LaserScan(stamp_ns=1, angle_min_rad=angle_min, angle_increment_rad=inc, range_max_m=30.0,
                     ranges_m=ranges)
    back = decode(encode(scan), LaserScan)
    assert back == scan
    assert back.ranges_m.dtype == np.dtype("<f4")


@pytest.mark.parametrize("payload, reason", [
    (b"", "not msgpack"),
    (b"\xc1garbage", "not msgpack"),
    (msgpack.packb([1, 2, 3]), "not a map"),
    (msgpack.packb({"v": 99, "t": "laser_scan", "d": {}}), "schema version"),
    (msgpack.packb({"v": SCHEMA_VERSION, "t": "odometry", "d": {}}), "message kind"),
    (msgpack.packb({"v": SCHEMA_VERSION, "t": "laser_scan"}), "no field map"),
    (msgpack.packb({"v": SCHEMA_VERSION, "t": "laser_scan", "d": {"stamp_ns": 1}}), "invalid laser_scan"),
])
def test_bad_payloads_raise_codec_error_naming_key_and_reason(payload, reason):
    with pytest.raises(CodecError) as info:
        decode(payload, LaserScan, key="anchorbot/r/sensor/laser/scan")
    assert info.value.key == "anchorbot/r/sensor/laser/scan"
    assert reason in info.value.reason
    assert str(info.value).startswith("anchorbot/r/sensor/laser/scan: ")


def _scan_fields(**over):
    d = {"stamp_ns": 1, "angle_min_rad": -1.0, "angle_increment_rad": 0.01, "range_max_m": 8.0,
         "ranges_m": np.ones(10, "<f4").tobytes()}
    d.update(over)
    return msgpack.packb({"v": SCHEMA_VERSION, "t": "laser_scan", "d": d})


@pytest.mark.parametrize("over, where", [
    ({"angle_increment_rad": -0.01}, "angle_increment_rad"),
    ({"angle_increment_rad": 3.0}, "angle_increment_rad"),
    ({"angle_increment_rad": float("nan")}, "angle_increment_rad"),
    ({"ranges_m": b"\x00\x01\x02"}, "ranges_m"),
    ({"stamp_ns": -5}, "stamp_ns"),
    ({"extra_field": 1}, "extra_field"),
    ({"ranges_m": np.ones(4000, "<f4").tobytes()}, "360 deg"),  # within MAX_BEAMS, 40 rad
])
def test_invalid_scans_are_rejected_with_the_field(over, where):
    with pytest.raises(CodecError) as info:
        decode(_scan_fields(**over), LaserScan, key="k")
    assert where in info.value.reason


def test_covariance_must_be_positive_semidefinite():
    with pytest.raises(ValueError):
        Covariance2(xx_m2=0.01, xy_m2=0.5, yy_m2=0.01)


def test_camera_image_must_be_jpeg():
    with pytest.raises(ValueError):
        CameraImage(stamp_ns=1, width_px=10, height_px=10, jpeg=b"\x89PNG....")


def test_keys_are_built_in_one_place():
    assert keys.LASER_SCAN.key("sim") == "anchorbot/sim/sensor/laser/scan"
    assert keys.everything("sim") == "anchorbot/sim/**"
    assert keys.topic_for_key("sim", "anchorbot/sim/percept/legs") is keys.LEG_PERCEPTS
    assert keys.topic_for_key("sim", "anchorbot/other/percept/legs") is None
    assert all(t.suffix.startswith(("cmd/", "op/")) for t in keys.TOPICS if not t.sensor_stream)
    with pytest.raises(ValueError):
        keys.robot_prefix("bad/name")
    assert len({t.suffix for t in keys.TOPICS}) == len(keys.TOPICS)


def _wire_by_definition(value):
    """The wire form as the codec defines it (models: maps of their fields in declaration order;
    float arrays: little-endian float32 bytes; sequences: lists), written the plain recursive way."""
    from pydantic import BaseModel
    if isinstance(value, BaseModel):
        return {name: _wire_by_definition(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, np.ndarray):
        return value.astype("<f4", copy=False).tobytes()
    if isinstance(value, (tuple, list)):
        return [_wire_by_definition(v) for v in value]
    if isinstance(value, dict):
        return {k: _wire_by_definition(v) for k, v in value.items()}
    return value


def _percepts_as_the_detector_builds_them():
    """LegPercepts whose percepts skipped validation (leg_detection._construct), with numpy floats."""
    from anchorbot.services.base.leg_detection import LegDetector
    a = np.linspace(-1.2, 1.2, 361)
    r = np.full(361, 4.0)
    r[170:182] = 1.5   # one leg-sized object in front of a wall
    percepts = LegDetector().detect_arrays(r, a)
    assert percepts
    return LegPercepts(stamp_ns=1, scan_seq=2, percepts=percepts)


@pytest.mark.parametrize("msg", SAMPLES + [None], ids=lambda m: type(m).__name__ if m else "detector percepts")
def test_encode_gives_the_defined_wire_bytes(msg):
    """encode's exact-type dispatch (issue 15: 3-4.6x faster on the laser path's messages) writes the
    bytes of the definition, field order included, for models, arrays, maps, numpy scalars, enums."""
    msg = msg if msg is not None else _percepts_as_the_detector_builds_them()
    want = msgpack.packb({"v": SCHEMA_VERSION, "t": msg.kind, "d": _wire_by_definition(msg)}, use_bin_type=True)
    assert encode(msg) == want
    assert encode(msg) == want   # second time through the field-name cache
    assert decode(encode(msg), type(msg), key="k") == msg
