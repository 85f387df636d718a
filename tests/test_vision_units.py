"""Pure helpers of the vision service: pan-tilt interpolation at image time, the choice of the face
to enrol, frame decoding and exposure checks."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common.messages import CameraImage
from anchorbot.services.vision.camera_source import (
    FrameError,
    check_exposure,
    decode_camera_image,
    encode_camera_image,
    parse_device,
)
from anchorbot.services.vision.enrolment import EnrolmentSession, choose_face, samples_per_frame
from anchorbot.services.vision.pan_tilt_history import PanTiltHistory


def test_pan_tilt_interpolates_between_states_and_clamps_outside():
    h = PanTiltHistory(span_ns=10_000)
    assert not h.at(5).known and (h.at(5).pan_rad, h.at(5).tilt_rad) == (0.0, 0.0)
    h.add(100, 0.0, 0.0, 0.8)
    h.add(200, 0.4, -0.2, 0.6)
    mid = h.at(150)
    assert mid.known and mid.exact
    assert (mid.pan_rad, mid.tilt_rad, mid.fov_h_rad) == pytest.approx((0.2, -0.1, 0.7))
    assert h.at(100).pan_rad == 0.0 and h.at(200).pan_rad == pytest.approx(0.4)
    before, after = h.at(50), h.at(900)
    assert not before.exact and before.pan_rad == 0.0
    assert not after.exact and after.pan_rad == pytest.approx(0.4)


def test_pan_tilt_late_state_goes_in_its_place_and_old_ones_are_dropped():
    h = PanTiltHistory(span_ns=1000)
    h.add(300, 0.3, 0.0)
    h.add(100, 0.1, 0.0)      # late
    assert h.at(200).pan_rad == pytest.approx(0.2)
    h.add(2000, 1.0, 0.0)
    assert len(h) == 1        # 100 and 300 are more than 1000 ns behind the newest


def test_pan_interpolates_along_the_short_arc():
    h = PanTiltHistory()
    h.add(0, math.pi - 0.1, 0.0)
    h.add(100, -math.pi + 0.1, 0.0)
    assert abs(h.at(50).pan_rad) == pytest.approx(math.pi, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**9), st.floats(-1.5, 1.5), st.floats(-0.5, 0.5)),
                min_size=1, max_size=20), st.integers(0, 10**9))
def test_interpolated_state_lies_between_its_neighbours(states, t):
    h = PanTiltHistory(span_ns=10**10)
    for s, p, q in states:
        h.add(s, p, q)
    got = h.at(t)
    pans = [p for _, p, _ in states]
    tilts = [q for _, _, q in states]
    assert min(pans) - 1e-9 <= got.pan_rad <= max(pans) + 1e-9
    assert min(tilts) - 1e-9 <= got.tilt_rad <= max(tilts) + 1e-9


def test_choose_face_by_bearing_or_size():
    assert choose_face([], [], 0.0, 0.3) is None
    assert choose_face([0.3, -0.2, 0.05], [20, 40, 30], 0.0, 0.3) == 2
    assert choose_face([0.3, -0.2], [20, 40], 1.2, 0.3) is None          # nobody near the target
    assert choose_face([0.3, -0.2], [20, 40], None, 0.3) == 1           # no target: the largest
    assert choose_face([math.pi - 0.05], [20], -math.pi + 0.05, 0.3) == 0  # wraps around


def test_enrolment_session_counts_frames_and_expires():
    e = EnrolmentSession("Ann", None, 2, started_ns=0, timeout_ns=100)
    assert not e.done and not e.expired(100) and e.expired(101)
    e.add(np.zeros((3, 5)))
    e.add(np.ones((3, 5)))
    assert e.done and not e.expired(10**9) and e.coefficients().shape == (6, 5)
    assert samples_per_frame(10) == 5 and samples_per_frame(50) == 1 and samples_per_frame(3) == 17


def test_decode_rejects_corrupt_and_wrong_size_and_exposure_checks():
    img = np.random.default_rng(0).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    msg = encode_camera_image(img, 5, 1)
    assert decode_camera_image(msg).shape == (24, 32, 3)
    with pytest.raises(FrameError, match="corrupt"):
        decode_camera_image(CameraImage(stamp_ns=1, width_px=32, height_px=24, jpeg=b"\xff\xd8garbage"))
    with pytest.raises(FrameError, match="32x24"):
        decode_camera_image(msg.model_copy(update={"width_px": 64}))
    with pytest.raises(FrameError, match="black"):
        check_exposure(np.zeros((24, 32, 3), np.uint8), 6, 249)
    with pytest.raises(FrameError, match="saturated"):
        check_exposure(np.full((24, 32, 3), 255, np.uint8), 6, 249)
    check_exposure(img, 6, 249)
    grey = cv2.imencode(".jpg", img[..., 0])[1].tobytes()     # a grey JPEG decodes to 3 channels
    assert decode_camera_image(CameraImage(stamp_ns=1, width_px=32, height_px=24, jpeg=grey)).shape[2] == 3
    assert parse_device("0") == 0 and parse_device(2) == 2 and parse_device("/dev/video1") == "/dev/video1"
