"""The vision service over MemoryTransport: face percepts with the image's stamp and pan/tilt,
bad frames counted and skipped, enrolment and its persistence, a video-file source."""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import decode, encode
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.vision.camera_source import encode_camera_image
from anchorbot.services.vision.service import DEBUG_IMAGE, VisionSettings, build_service
from tests.net_support import Inbox
from tests.vision_frames import ORL, orl_frame, synthetic_frame

ROBOT = "vt"
needs_orl = pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")


def settings(tmp_path: Path, **vision):
    lines = [f'[robot]\nname = "{ROBOT}"\n[runtime]\nhealth_period_s = 0.1\nsensor_queue_depth = 64\n',
             f'[vision]\nidentities_file = "{tmp_path / "people.npz"}"\n']
    for k, v in vision.items():
        lines.append(f"{k} = {v!r}\n".replace("'", '"').replace("True", "true").replace("False", "false"))
    p = tmp_path / "vision.toml"
    p.write_text("".join(lines))
    return load_settings(VisionSettings, p, env={})


class Running:
    """A vision service on a MemoryBus, run in a thread; a peer transport to talk to it."""

    def __init__(self, tmp_path: Path, **kw):
        self.bus = MemoryBus()
        self.peer = MemoryTransport(self.bus)
        self.faces, self.health, self.images, self.debug = Inbox(), Inbox(), Inbox(), Inbox()
        self.peer.subscribe(keys.FACE_PERCEPTS.key(ROBOT), lambda k, p: self.faces.add(decode(p, m.FacePercepts, k)))
        self.peer.subscribe(keys.health_status(ROBOT, "vision"), lambda k, p: self.health.add(decode(p, m.Health, k)))
        self.peer.subscribe(keys.CAMERA_IMAGE.key(ROBOT), lambda k, p: self.images.add(decode(p, m.CameraImage, k)))
        self.peer.subscribe(DEBUG_IMAGE.key(ROBOT), lambda k, p: self.debug.add(decode(p, m.CameraImage, k)))
        overrides = {k: kw.pop(k) for k in list(kw) if k in ("path", "source", "rate_hz", "loop", "exit_when_done")}
        self.transport = MemoryTransport(self.bus)
        self.service = build_service(settings(tmp_path, **kw), self.transport, **overrides)
        self.thread = threading.Thread(target=self.service.run, kwargs={"install_signals": False}, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 5
        while self.service.state != "running" and time.monotonic() < deadline:
            time.sleep(0.01)

    def send(self, topic, msg):
        self.peer.publish(topic.key(ROBOT), encode(msg) if isinstance(msg, m.Message) else msg)

    def image(self, bgr, stamp_ns, seq):
        self.send(keys.CAMERA_IMAGE, encode_camera_image(bgr, stamp_ns, seq))

    def close(self):
        self.service.stop()
        self.thread.join(5)
        self.transport.close()
        self.peer.close()
        assert not self.thread.is_alive()


@pytest.fixture
def run(tmp_path):
    made = []

    def start(**kw):
        r = Running(tmp_path, **kw)
        made.append(r)
        return r

    yield start
    for r in made:
        if r.thread.is_alive():
            r.close()


def wait_faces(r, n, timeout=10.0):
    assert r.faces.wait(lambda xs: len(xs) >= n, timeout), f"{len(r.faces.items)} FacePercepts, wanted {n}"
    return r.faces.items


def warm_up(r, bgr, n=2):
    """The adaptive skin model (paper 6.2) locks on a face after its first verification: a stream's
    first frame may split a face into several skin regions, so tests start with a few frames."""
    before = len(r.faces.items)
    for i in range(n):
        r.image(bgr, 1 + i, 100_000 + i)
    wait_faces(r, before + n)


def test_synthetic_face_gives_percept_with_image_stamp_and_bearing(run):
    """No data needed: the shipped model's mean face, left of centre, bearing positive (CCW)."""
    r = run(debug_image=True)
    r.image(synthetic_frame(centre_x=100), 123_456_789, 7)
    (msg,) = wait_faces(r, 1)
    assert msg.stamp_ns == 123_456_789 and msg.image_seq == 7
    assert msg.processing_ns > 0
    assert (msg.pan_rad, msg.tilt_rad) == (0.0, 0.0)
    # the mean face in a flat skin patch is a weak face: JPEG may make it two overlapping windows
    assert 1 <= len(msg.percepts) <= 2
    f_px = 160 / math.tan(math.radians(24))
    expected = math.atan2(159.5 - 100, f_px)
    for f in msg.percepts:
        assert f.bearing_rad == pytest.approx(expected, abs=0.06)
        assert 0.3 < f.distance_m < 3.0 and 1.0 < f.height_m < 2.2
    assert r.debug.wait(lambda xs: len(xs) == 1)
    dbg = r.debug.items[0]
    assert dbg.stamp_ns == msg.stamp_ns and (dbg.width_px, dbg.height_px) == (320, 240)
    assert r.health.wait(lambda xs: "no_pan_tilt=1" in xs[-1].detail)


@needs_orl
def test_orl_face_bearing_uses_pan_tilt_interpolated_at_image_time(run):
    r = run()
    # the camera pans from 0 to 0.4 rad between t=1 s and t=2 s; the image was taken at t=1.5 s
    r.send(keys.PAN_TILT_STATE, m.PanTiltState(stamp_ns=1_000_000_000, pan_rad=0.0, tilt_rad=0.0))
    r.send(keys.PAN_TILT_STATE, m.PanTiltState(stamp_ns=2_000_000_000, pan_rad=0.4, tilt_rad=0.1,
                                               fov_h_rad=math.radians(48)))
    r.send(keys.PAN_TILT_STATE, m.PanTiltState(stamp_ns=3_000_000_000, pan_rad=0.4, tilt_rad=0.1))
    warm_up(r, orl_frame("s3", 2, centre_x=240))
    r.image(orl_frame("s3", 1, centre_x=240), 1_500_000_000, 1)
    msg = wait_faces(r, 3)[-1]
    assert msg.stamp_ns == 1_500_000_000
    assert msg.pan_rad == pytest.approx(0.2) and msg.tilt_rad == pytest.approx(0.05)
    assert len(msg.percepts) == 1
    f = msg.percepts[0]
    f_px = 160 / math.tan(math.radians(24))
    assert f.bearing_rad == pytest.approx(0.2 + math.atan2(159.5 - 240, f_px), abs=0.04)  # right of centre
    assert f.elevation_rad > 0.05 and f.residual > 0


@needs_orl
def test_bad_frames_are_counted_and_skipped_and_the_service_keeps_running(run):
    r = run()
    warm_up(r, orl_frame("s3", 2))
    good = encode_camera_image(orl_frame("s3", 1), 10, 0)
    corrupt = m.CameraImage(stamp_ns=11, seq=1, width_px=320, height_px=240,
                            jpeg=good.jpeg[:200] + b"\x00" * 50)
    wrong_size = good.model_copy(update={"seq": 2, "width_px": 640, "height_px": 480})
    black = encode_camera_image(np.zeros((240, 320, 3), np.uint8), 13, 3)
    white = encode_camera_image(np.full((240, 320, 3), 255, np.uint8), 14, 4)
    for msg in (corrupt, wrong_size, black, white):
        r.send(keys.CAMERA_IMAGE, msg)
    r.send(keys.CAMERA_IMAGE, b"not msgpack")
    r.send(keys.CAMERA_IMAGE, good.model_copy(update={"stamp_ns": 20, "seq": 5}))
    msgs = wait_faces(r, 3)[2:]
    key = keys.CAMERA_IMAGE.key(ROBOT)
    assert r.health.wait(lambda xs: xs[-1].rejected.get(key) == 5), r.health.items[-1]
    assert [x.image_seq for x in msgs] == [5] and len(msgs[0].percepts) == 1
    assert r.thread.is_alive() and r.service.errors == 0


def two_faces(k):
    from tests.vision_frames import background, orl_image, paste_face
    img = background(320, 240, k)
    paste_face(img, orl_image("s3", k), 90, 36, 64)     # left (bearing +0.19 rad): Ann
    paste_face(img, orl_image("s7", k), 235, 36, 64)    # right (bearing -0.21 rad): Bob
    return img


def enrol_ann_and_bob(r):
    """Ann is the anchor of interest (bearing +0.2); Bob is named by anchor id (PersonAnchors)."""
    warm_up(r, two_faces(10))
    r.send(keys.ANCHOR_OF_INTEREST, m.AnchorOfInterest(stamp_ns=1, anchor_id=3, bearing_rad=0.2))
    r.send(keys.ENROL_COMMAND, m.EnrolCommand(stamp_ns=1, name="Ann", n_frames=5, operator="test"))
    time.sleep(0.05)
    for k in range(1, 6):
        r.image(two_faces(k), 1000 + k, k)
    assert r.health.wait(lambda xs: "enrolled=1" in xs[-1].detail), r.health.items[-1].detail
    cov = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
    r.send(keys.PERSON_ANCHORS, m.PersonAnchors(stamp_ns=2, anchors=(
        m.PersonAnchor(anchor_id=3, x_m=1.5, y_m=0.3, covariance=cov, bearing_rad=0.2, distance_m=1.5,
                       grounded=True, legs_grounded=True, face_grounded=True),
        m.PersonAnchor(anchor_id=5, x_m=1.5, y_m=-0.3, covariance=cov, bearing_rad=-0.2, distance_m=1.5,
                       grounded=True, legs_grounded=True, face_grounded=True))))
    r.send(keys.ENROL_COMMAND, m.EnrolCommand(stamp_ns=2, name="Bob", anchor_id=5, n_frames=5))
    time.sleep(0.05)
    for k in range(1, 6):
        r.image(two_faces(k), 2000 + k, 10 + k)
    assert r.health.wait(lambda xs: "enrolled=2" in xs[-1].detail), r.health.items[-1].detail


def names_by_seq(msgs):
    return {x.image_seq: [p.identity[0].name if p.identity else None for p in x.percepts] for x in msgs}


@needs_orl
def test_enrolment_identifies_the_people_and_persists_across_a_restart(run, tmp_path):
    r = run()
    enrol_ann_and_bob(r)
    assert (tmp_path / "people.npz").is_file()
    r.close()

    r2 = run()   # a restart: the people come back from the file
    assert r2.service.shell.identifier.names == ["Ann", "Bob"]
    warm_up(r2, orl_frame("s3", 10))
    n0 = len(r2.faces.items)
    for i, k in enumerate(range(6, 11)):     # their other images, alone in the frame
        r2.image(orl_frame("s3", k, seed=k), 3000 + k, 20 + i)
        r2.image(orl_frame("s7", k, seed=k), 4000 + k, 30 + i)
    msgs = wait_faces(r2, n0 + 10)[n0:]
    names = names_by_seq(msgs)
    ann = [names[20 + i] for i in range(5)]
    bob = [names[30 + i] for i in range(5)]
    assert sum("Ann" in n and "Bob" not in n for n in ann) >= 4, ann
    assert sum("Bob" in n and "Ann" not in n for n in bob) >= 4, bob
    p = next(x for x in msgs if x.percepts).percepts[0].identity
    assert {s.name for s in p} == {"Ann", "Bob", "unknown"}
    assert sum(s.probability for s in p) == pytest.approx(1.0, abs=1e-3)


@needs_orl
def test_strangers_are_rejected_as_unknown(run):
    r = run()
    enrol_ann_and_bob(r)
    n0 = len(r.faces.items)
    for i, k in enumerate(range(6, 11)):
        r.image(orl_frame("s1", k, seed=k), 5000 + k, 40 + i)
    msgs = wait_faces(r, n0 + 5)[n0:]
    names = [n for ns in names_by_seq(msgs).values() for n in ns]
    assert names.count("unknown") >= 4, names


@needs_orl
def test_enrolment_times_out_without_faces(run, caplog):
    r = run(enrol_timeout_s=0.3)
    r.send(keys.ENROL_COMMAND, m.EnrolCommand(stamp_ns=1, name="Bob", n_frames=3))
    r.image(synthetic_frame() * 0 + 120, 5, 0)  # a flat grey frame: no face
    assert r.health.wait(lambda xs: xs[-1].rejected.get("enrol:Bob") == 1, timeout=5), r.health.items[-1]
    assert r.service.shell.enrolment is None and r.service.shell.identifier.names == []


def write_video(path: Path, frames: list[np.ndarray], fps: float = 20.0) -> Path:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def test_video_file_source_publishes_camera_images_and_percepts(run, tmp_path):
    video = write_video(tmp_path / "walk.avi", [synthetic_frame(centre_x=100 + 10 * k) for k in range(6)])
    t0 = time.time_ns()
    # 10 Hz: the service keeps up with the file even on a loaded machine (at 50 Hz a busy 2-core
    # machine dropped the oldest frames from the bounded sensor queue: 4 of 6 percepts)
    r = run(source="file", path=str(video), rate_hz=10.0, exit_when_done=True)
    msgs = wait_faces(r, 6)
    assert r.images.wait(lambda xs: len(xs) == 6)
    imgs = r.images.items
    assert [i.seq for i in imgs] == list(range(6))
    assert [x.image_seq for x in msgs] == list(range(6))
    assert [x.stamp_ns for x in msgs] == [i.stamp_ns for i in imgs]       # percept stamp = grab time
    assert all(t0 <= s <= time.time_ns() for s in (x.stamp_ns for x in msgs))
    gaps = np.diff([i.stamp_ns for i in imgs]) / 1e9
    assert float(np.median(gaps)) > 0.05   # paced at 10 Hz, not a burst (no upper bound: a loaded machine is slower)
    assert sum(len(x.percepts) for x in msgs) >= 5
    bearings = [x.percepts[0].bearing_rad for x in msgs if x.percepts]
    assert bearings == sorted(bearings, reverse=True)                      # moving right
    r.thread.join(5)
    assert not r.thread.is_alive(), "exit_when_done did not stop the service"


def test_missing_video_file_is_a_startup_error(tmp_path):
    from anchorbot.common.service_main import StartupError
    with pytest.raises(StartupError, match="not found"):
        build_service(settings(tmp_path), MemoryTransport(), source="file", path=str(tmp_path / "nope.avi"))
