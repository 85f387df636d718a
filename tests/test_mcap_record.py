"""anchorbot record over a real Zenoh stream: mcap-info shows the channels and counts, raw channels
read back bit-exact, foxglove channels decode with foxglove-sdk's protobuf descriptors, metadata is there, and the
CLI finalises the file on SIGINT."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from anchorbot.common import keys
from anchorbot.common.transport import ZenohTransport
from anchorbot.tools.ops import mcap_info
from anchorbot.tools.ops.foxglove_schema import CHANNELS, TOPIC_IMAGE, schema_of
from anchorbot.tools.ops.record import McapRecorder
from tests.foxglove_protobuf import decode
from tests.mcap_support import scenario_payloads, zenoh_hub

ROOT = Path(__file__).resolve().parents[1]
GARBAGE = b"\x93not-an-anchorbot-payload"


def _record(tmp_path: Path, stream, foxglove=True) -> tuple[Path, McapRecorder]:
    path = tmp_path / "run.mcap"
    with zenoh_hub() as (hub, endpoint):
        client = ZenohTransport(mode="client", connect=(endpoint,))
        rec = McapRecorder(path, "sim", foxglove=foxglove, config_text='[robot]\nname = "sim"\n',
                           config_file="test.toml")
        rec.start()
        client.subscribe(keys.everything("sim"), rec.on_sample)
        time.sleep(0.3)
        for _, key, payload in stream:
            hub.publish(key, payload)
        deadline = time.monotonic() + 10
        while rec.received < len(stream) and time.monotonic() < deadline:
            time.sleep(0.01)
        client.close()
        rec.stop()
    return path, rec


def _camera_payloads(n: int) -> list[tuple[int, str, bytes]]:
    import cv2
    import numpy as np

    from anchorbot.common.codec import encode
    from anchorbot.common.messages import CameraImage
    from tests.anchoring_scenario import T0

    out = []
    for i in range(n):
        img = np.full((48, 64, 3), 40 * i, np.uint8)
        jpeg = cv2.imencode(".jpg", img)[1].tobytes()
        msg = CameraImage(stamp_ns=T0 + i * 100_000_000, width_px=64, height_px=48, jpeg=jpeg)
        out.append((0, keys.CAMERA_IMAGE.key("sim"), encode(msg)))
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    stream = scenario_payloads(3.0) + [(0, keys.ODOMETRY.key("sim"), GARBAGE)] + _camera_payloads(3)
    path, rec = _record(tmp_path_factory.mktemp("rec"), stream)
    return stream, path, rec


@pytest.mark.zenoh
def test_mcap_info_lists_every_key_with_its_count(recording):
    stream, path, rec = recording
    info = mcap_info.read_info(path)
    assert info.finalised
    want = Counter(key for _, key, _ in stream)
    raw = {c.topic: c for c in info.channels if c.message_encoding == "msgpack"}
    assert {k: c.count for k, c in raw.items()} == dict(want)
    assert raw[keys.LEG_PERCEPTS.key("sim")].schema == "anchorbot.leg_percepts.v1"
    assert raw[keys.LEG_PERCEPTS.key("sim")].metadata["anchorbot_kind"] == "leg_percepts"
    fox = {c.topic: c for c in info.channels if c.message_encoding == "protobuf"}
    assert {"/tf", "/percepts/legs", "/percepts/faces", "/camera/faces"} <= set(fox)
    assert fox["/tf"].count == want[keys.ODOMETRY.key("sim")] - 1 + want[keys.PAN_TILT_STATE.key("sim")]
    assert info.metadata["anchorbot"]["robot"] == "sim"
    assert info.metadata["anchorbot"]["version"].startswith("0.")
    assert info.metadata["config"]["toml"].startswith("[robot]")
    assert rec.undecodable == {keys.ODOMETRY.key("sim"): 1}
    # the CLI prints the same, as text and as JSON
    out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.mcap_info", str(path), "--json"], cwd=ROOT,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    as_json = json.loads(out.stdout)
    assert as_json["messages"] == info.messages
    text = mcap_info.format_info(info)
    assert "anchorbot/sim/percept/legs" in text and "foxglove.SceneUpdate" in text


@pytest.mark.zenoh
def test_raw_channels_read_back_bit_exact_with_stamps_as_publish_time(recording):
    stream, path, _ = recording
    sent: dict[str, list[bytes]] = {}
    for _, key, payload in stream:
        sent.setdefault(key, []).append(payload)
    got: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding != "msgpack":
                continue
            got.setdefault(channel.topic, []).append(message.data)
            assert schema.encoding == "jsonschema" and json.loads(schema.data)["title"].startswith("anchorbot.")
            if message.data != GARBAGE:
                import msgpack
                assert message.publish_time == msgpack.unpackb(message.data)["d"]["stamp_ns"]
            else:
                assert message.publish_time == message.log_time
    assert got == sent, "per key, same payloads in the same order, byte for byte"


@pytest.mark.zenoh
def test_foxglove_channels_decode_with_the_sdk_descriptors(recording):
    stream, path, _ = recording
    n = 0
    images = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            sdk = schema_of(CHANNELS[channel.topic])
            assert (schema.encoding, schema.name, schema.data) == ("protobuf", sdk.name, bytes(sdk.data))
            decoded = decode(schema.name, message.data, bytes(schema.data))
            assert decoded.SerializeToString() == message.data, f"{channel.topic}: fields the schema does not know"
            if channel.topic == TOPIC_IMAGE:
                images.append(decoded)
            n += 1
    assert n > 100
    import msgpack
    sent_jpegs = [msgpack.unpackb(p)["d"]["jpeg"] for _, k, p in stream if k == keys.CAMERA_IMAGE.key("sim")]
    assert sent_jpegs and [i.data for i in images] == sent_jpegs, "camera frames are the JPEG bytes as sent"
    assert {i.format for i in images} == {"jpeg"}


@pytest.mark.zenoh
def test_cli_stops_on_sigint_and_finalises_the_file(tmp_path):
    out = tmp_path / "cli.mcap"
    with zenoh_hub() as (hub, endpoint):
        proc = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.ops.record", "--connect", endpoint, "-o", str(out),
                                 "--progress-s", "0.5"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        try:
            stream = scenario_payloads(1.0)
            deadline = time.monotonic() + 15
            # the file appears when the recorder has started; its subscription follows at once
            while time.monotonic() < deadline and not out.exists():
                time.sleep(0.05)
            time.sleep(0.5)
            for _, key, payload in stream:
                hub.publish(key, payload)
            time.sleep(1.0)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    info = mcap_info.read_info(out)
    assert info.finalised, "summary written after Ctrl-C"
    assert sum(c.count for c in info.channels if c.message_encoding == "msgpack") == len(stream)
    assert "anchorbot/sim/percept/legs" in err and "messages received" in err


def test_cli_help_explains():
    out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.record", "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 0 and "--duration" in out.stdout and "--connect" in out.stdout
