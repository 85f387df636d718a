"""`python -m anchorbot.services.vision` as a process over a real Zenoh session: CameraImages in, FacePercepts
out with the image's stamp, a corrupt frame counted, a clean stop on SIGTERM; and a video file
played by the process itself with --file."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import cv2
import pytest

from anchorbot.common import keys
from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import CameraImage, FacePercepts, Health
from anchorbot.common.transport import ZenohTransport
from anchorbot.services.vision.camera_source import encode_camera_image
from anchorbot.tools.ops import launcher
from tests.net_support import Inbox, free_port
from tests.vision_frames import synthetic_frame

ROOT = Path(__file__).resolve().parents[1]


def write_config(tmp_path: Path, robot: str, endpoint: str, listen: bool = True) -> Path:
    p = tmp_path / "vision.toml"
    ends = (json.dumps([endpoint]), "[]") if listen else ("[]", json.dumps([endpoint]))
    p.write_text(f'[robot]\nname = "{robot}"\n[zenoh]\nmode = "peer"\nlisten = {ends[0]}\n'
                 f'connect = {ends[1]}\nmulticast_scouting = false\n[runtime]\nhealth_period_s = 0.2\n'
                 f'sensor_queue_depth = 16\n[vision]\nidentities_file = "{tmp_path / "people.npz"}"\n')
    return p


def start(tmp_path, robot, endpoint, *extra, listen=True):
    config = write_config(tmp_path, robot, endpoint, listen)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return launcher.spawn(launcher.service_argv("vision", "--config", str(config), *extra), subprocess.PIPE, env,
                          ROOT, new_session=False, stdin=None, stderr=subprocess.PIPE, text=True)


@pytest.mark.zenoh
def test_vision_process_publishes_face_percepts_counts_bad_frames_and_stops(tmp_path):
    robot = "v" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    child = start(tmp_path, robot, endpoint)
    faces, health, alive = Inbox(), Inbox(), Inbox()
    image_key = keys.CAMERA_IMAGE.key(robot)
    try:
        with ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint]) as t:
            t.subscribe(keys.FACE_PERCEPTS.key(robot), lambda k, p: faces.add(decode(p, FacePercepts, k)))
            t.subscribe(keys.health_status(robot, "vision"), lambda k, p: health.add(decode(p, Health, k)))
            t.subscribe_liveliness(keys.liveliness_all(robot), lambda k, a: alive.add((k, a)))
            assert alive.wait(lambda xs: (keys.liveliness(robot, "vision"), True) in xs, timeout=20), \
                f"service never came up: {child.stderr.read() if child.poll() is not None else ''}"
            time.sleep(0.3)
            good = encode_camera_image(synthetic_frame(centre_x=220), 0, 0)
            t.publish(image_key, encode(CameraImage(stamp_ns=5, seq=1, width_px=320, height_px=240,
                                                    jpeg=b"\xff\xd8" + b"\x00" * 100)))
            for seq in range(2, 6):
                t.publish(image_key, encode(good.model_copy(update={"stamp_ns": 1_000_000 * seq, "seq": seq})))
                time.sleep(0.05)
            assert faces.wait(lambda xs: len(xs) >= 4, timeout=10), faces.items
            assert health.wait(lambda xs: xs[-1].rejected.get(image_key) == 1 and
                               xs[-1].handled.get(image_key) == 4, timeout=5), health.items[-1:]  # the corrupt one is not handled
            child.send_signal(signal.SIGTERM)
            rc = child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    err = child.stderr.read()
    assert rc == 0, err
    assert "corrupt JPEG" in err
    msgs = faces.items
    assert [x.image_seq for x in msgs] == [2, 3, 4, 5]
    for x in msgs:
        assert x.stamp_ns == 1_000_000 * x.image_seq and x.processing_ns > 0
        assert x.percepts and all(-0.3 < p.bearing_rad < -0.1 for p in x.percepts)   # right of centre


@pytest.mark.zenoh
def test_vision_process_plays_a_video_file(tmp_path):
    video = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (320, 240))
    for k in range(5):
        vw.write(synthetic_frame(centre_x=120 + 20 * k))
    vw.release()
    robot = "v" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    faces, images = Inbox(), Inbox()
    child = None
    # we listen and subscribe first; the process connects to us and learns our subscriptions
    with ZenohTransport(mode="peer", listen=[endpoint], connect=[]) as t:
        t.subscribe(keys.FACE_PERCEPTS.key(robot), lambda k, p: faces.add(decode(p, FacePercepts, k)))
        t.subscribe(keys.CAMERA_IMAGE.key(robot), lambda k, p: images.add(decode(p, CameraImage, k)))
        try:
            child = start(tmp_path, robot, endpoint, "--file", str(video), "--rate", "5", "--exit-when-done",
                          listen=False)
            rc = child.wait(30)
        finally:
            if child is not None and child.poll() is None:
                child.kill()
    err = child.stderr.read()
    assert rc == 0, err
    assert "end of file after 5 frames" in err
    # the first frame may go out before the process knows our subscription
    assert len(faces.items) >= 4 and len(images.items) >= 4, (faces.items, err[-2000:])
    stamps = {i.seq: i.stamp_ns for i in images.items}
    for x in faces.items:
        assert x.image_seq not in stamps or stamps[x.image_seq] == x.stamp_ns
