"""Bounded inputs (issue 15): every array and string of the message types has a maximum, a payload
longer than its kind's maximum is refused before decoding (and counted, never queued), a wrong type
in any field is a CodecError (a dict where a float array belongs raised TypeError), and a flood of
5 MB payloads leaves a real service's resident memory where it was."""
from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, _to_wire, decode, encode, max_payload_bytes
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.tools.ops import launcher
from tests.mcap_support import zenoh_hub

ROOT = Path(__file__).resolve().parents[1]
COV = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
LEG = m.LegPercept(bearing_rad=0.1, range_m=1.2, is_pair=True, x_m=1.19, y_m=0.12, covariance=COV)
LONG = "N" * m.MAX_NAME
NAMES = tuple(m.IdentityScore(name=f"{k:03d}" + LONG[3:], probability=0.5) for k in range(m.MAX_NAMES))
FACE = m.FacePercept(bearing_rad=0.1, distance_m=1.5, height_m=1.7, box_px=(10, 10, 30, 36), identity=NAMES)
PERSON = m.PersonAnchor(anchor_id=1, x_m=1.0, y_m=0.0, covariance=COV, bearing_rad=0.0, distance_m=1.0,
                        grounded=True, legs_grounded=True, face_grounded=False, height_m=1.7, name=NAMES,
                        legs_last_stamp_ns=2**63, face_last_stamp_ns=2**63)
KEYS = {f"anchorbot/{'r' * 40}/{'k' * (m.MAX_TEXT - 54)}{i:03d}": 2**63 for i in range(m.MAX_HEALTH_KEYS)}


def _jpeg(n: int) -> bytes:
    return b"\xff\xd8" + b"\x00" * (n - 2)


#: the largest valid message of each kind: every array and string at its bound
LARGEST: list[m.Message] = [
    m.LaserScan(stamp_ns=2**64 - 1, seq=2**63, frame_id=LONG, angle_min_rad=-math.pi,
                angle_increment_rad=2 * math.pi / m.MAX_BEAMS, range_max_m=1000.0, ranges_m=np.ones(m.MAX_BEAMS)),
    m.CameraImage(stamp_ns=2**64 - 1, seq=2**63, width_px=m.MAX_IMAGE_SIDE, height_px=m.MAX_IMAGE_SIDE,
                  jpeg=_jpeg(m.MAX_JPEG_BYTES)),
    m.VelocityCommand(stamp_ns=2**64 - 1, linear_mps=1.0, angular_radps=1.0, source="s" * m.MAX_TEXT,
                      responds_to_ns=2**64 - 1),
    m.InterestCommand(stamp_ns=2**64 - 1, description="d" * 200, operator=LONG),
    m.EnrolCommand(stamp_ns=2**64 - 1, name=LONG, anchor_id=2**63, operator=LONG),
    m.LegPercepts(stamp_ns=2**64 - 1, scan_seq=2**63, percepts=(LEG,) * m.MAX_LEG_PERCEPTS, processing_ns=2**63),
    m.FacePercepts(stamp_ns=2**64 - 1, image_seq=2**63, percepts=(FACE,) * m.MAX_FACES, processing_ns=2**63),
    m.PersonAnchors(stamp_ns=2**64 - 1, anchors=(PERSON,) * m.MAX_ANCHORS, dropped_late_total=2**63),
    m.AnchorOfInterest(stamp_ns=2**64 - 1, anchor_id=2**63, reason="r" * m.MAX_TEXT, target_name="t" * m.MAX_TEXT),
    m.Health(stamp_ns=2**64 - 1, service=LONG, handled=KEYS, rejected=KEYS, dropped=KEYS, queued=KEYS,
             detail="d" * m.MAX_DETAIL),
    m.GroundTruth(stamp_ns=2**64 - 1, robot_x_m=0.0, robot_y_m=0.0, robot_yaw_rad=0.0,
                  people=(m.TruePerson(person_id=LONG, name=LONG, x_m=0.0, y_m=0.0, yaw_rad=0.0, height_m=1.8),)
                  * m.MAX_PEOPLE),
    m.StepDone(stamp_ns=2**64 - 1, service=LONG, incarnation=2**63, consumed=KEYS, published=KEYS),
]


@pytest.mark.parametrize("msg", LARGEST, ids=lambda x: x.kind)
def test_the_largest_valid_message_of_each_kind_fits_its_payload_maximum(msg):
    payload = encode(msg)
    assert len(payload) <= max_payload_bytes(type(msg)), (len(payload), max_payload_bytes(type(msg)))
    assert decode(payload, type(msg)) == msg


def _raw(cls: type[m.Message], fields: dict) -> bytes:
    return msgpack.packb({"v": m.SCHEMA_VERSION, "t": cls.kind, "d": _to_wire(fields)}, use_bin_type=True)


OVER = [  # (kind, fields with one array or string one past its bound)
    (m.LaserScan, dict(stamp_ns=1, angle_min_rad=0.0, angle_increment_rad=1e-4, range_max_m=8.0,
                       ranges_m=np.ones(m.MAX_BEAMS + 1, np.float32))),
    (m.LaserScan, dict(stamp_ns=1, angle_min_rad=0.0, angle_increment_rad=0.01, range_max_m=8.0,
                       ranges_m=np.ones(10, np.float32), frame_id="f" * (m.MAX_NAME + 1))),
    (m.LegPercepts, dict(stamp_ns=1, percepts=[LEG] * (m.MAX_LEG_PERCEPTS + 1))),
    (m.FacePercepts, dict(stamp_ns=1, percepts=[FACE.model_copy(update={"identity": ()})] * (m.MAX_FACES + 1))),
    (m.FacePercepts, dict(stamp_ns=1, percepts=[FACE.model_copy(update={"identity": NAMES + NAMES[:1]})])),
    (m.PersonAnchors, dict(stamp_ns=1, anchors=[PERSON.model_copy(update={"name": ()})] * (m.MAX_ANCHORS + 1))),
    (m.CameraImage, dict(stamp_ns=1, width_px=8, height_px=8, jpeg=_jpeg(8 * 8 * 3 + m.MAX_JPEG_OVERHEAD + 1))),
    (m.CameraImage, dict(stamp_ns=1, width_px=m.MAX_IMAGE_SIDE + 1, height_px=8, jpeg=_jpeg(100))),
    (m.InterestCommand, dict(stamp_ns=1, description="nearest", operator="o" * (m.MAX_NAME + 1))),
    (m.VelocityCommand, dict(stamp_ns=1, linear_mps=0.0, angular_radps=0.0, source="s" * (m.MAX_TEXT + 1))),
    (m.AnchorOfInterest, dict(stamp_ns=1, reason="r" * (m.MAX_TEXT + 1))),
    (m.Health, dict(stamp_ns=1, service="s", detail="d" * (m.MAX_DETAIL + 1))),
    (m.Health, dict(stamp_ns=1, service="s", handled={f"k{i}": 1 for i in range(m.MAX_HEALTH_KEYS + 1)})),
    (m.GroundTruth, dict(stamp_ns=1, robot_x_m=0.0, robot_y_m=0.0, robot_yaw_rad=0.0,
                         people=[dict(person_id="p", x_m=0.0, y_m=0.0, yaw_rad=0.0, height_m=1.7)] * (m.MAX_PEOPLE + 1))),
]


@pytest.mark.parametrize("cls,fields", OVER, ids=[f"{c.kind}-{i}" for i, (c, _) in enumerate(OVER)])
def test_one_past_any_bound_is_a_codec_error(cls, fields):
    with pytest.raises(CodecError):
        decode(_raw(cls, fields), cls, key="k")


def test_forty_thousand_leg_percepts_are_refused_before_decoding():
    payload = _raw(m.LegPercepts, dict(stamp_ns=1, percepts=[LEG] * 40_000))
    t0 = time.perf_counter()
    with pytest.raises(CodecError) as err:
        decode(payload, m.LegPercepts, key="legs")
    took = time.perf_counter() - t0
    assert "bytes" in err.value.reason and "at most" in err.value.reason, "refused by length, not parsed"
    assert took < 0.5, f"{took:.3f} s to refuse it (the issue saw anchoring stall 5 s)"


def test_an_oversize_payload_is_counted_and_never_queued():
    bus = MemoryBus()
    seen = []
    service = Service(ServiceSpec("anchoring", inputs={keys.LEG_PERCEPTS: lambda s, msg: seen.append(msg)}),
                      MemoryTransport(bus), "r")
    key = keys.LEG_PERCEPTS.key("r")
    service.inject(keys.LEG_PERCEPTS, b"\x00" * (max_payload_bytes(m.LegPercepts) + 1))
    assert service.rejected[key] == 1 and service.queue_lengths()[key] == 0
    service.inject(keys.LEG_PERCEPTS, encode(m.LegPercepts(stamp_ns=1)))
    assert service.queue_lengths()[key] == 1


# ---------------------------------------------------------------- wrong types, fuzzed

TEMPLATES: list[m.Message] = [
    m.LaserScan(stamp_ns=5, angle_min_rad=-1.5, angle_increment_rad=0.01, range_max_m=8.0,
                ranges_m=np.ones(30, np.float32)),
    m.Odometry(stamp_ns=5, x_m=0.0, y_m=0.0, yaw_rad=0.0),
    m.PanTiltState(stamp_ns=5, pan_rad=0.0, tilt_rad=0.0),
    m.CameraImage(stamp_ns=5, width_px=4, height_px=4, jpeg=b"\xff\xd8\xff\xe0garbage"),
    m.VelocityCommand(stamp_ns=5, linear_mps=0.1, angular_radps=0.0, source="x", responds_to_ns=4),
    m.PanTiltCommand(stamp_ns=5, pan_rad=0.1, tilt_rad=0.0, anchor_id=3),
    m.InterestCommand(stamp_ns=5, description="nearest", operator="op"),
    m.EnrolCommand(stamp_ns=5, name="Anna", anchor_id=2),
    m.LegPercepts(stamp_ns=5, percepts=(LEG,)),
    m.FacePercepts(stamp_ns=5, percepts=(FACE.model_copy(update={"identity": NAMES[:2]}),)),
    m.PersonAnchors(stamp_ns=5, anchors=(PERSON.model_copy(update={"name": NAMES[:2]}),)),
    m.AnchorOfInterest(stamp_ns=5, anchor_id=1, target_name="Anna"),
    m.Health(stamp_ns=5, service="base", handled={"a": 1}),
    m.GroundTruth(stamp_ns=5, robot_x_m=0.0, robot_y_m=0.0, robot_yaw_rad=0.0,
                  people=(m.TruePerson(person_id="p", x_m=0.0, y_m=0.0, yaw_rad=0.0, height_m=1.7),)),
    m.ClockTick(stamp_ns=5),
    m.StepDone(stamp_ns=5, service="base", consumed={"sim/clock": 2}, published={"percept/legs": 1}),
]

WRONG = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-2**64, max_value=2**64 - 1) | st.floats()
    | st.text(max_size=8) | st.binary(max_size=9),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=8)


def _paths(obj, prefix=()):
    """Every field path of a wire dict, into nested maps and the first element of lists."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list) and obj:
        yield prefix + (0,)
        yield from _paths(obj[0], prefix + (0,))


def _replaced(obj, path, value):
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(obj, dict):
        return {k: (_replaced(v, rest, value) if k == head else v) for k, v in obj.items()}
    return [(_replaced(v, rest, value) if i == head else v) for i, v in enumerate(obj)]


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_any_wrong_type_in_any_field_is_a_codec_error_or_a_valid_message(data):
    template = data.draw(st.sampled_from(TEMPLATES), label="kind")
    wire = _to_wire(template)
    path = data.draw(st.sampled_from(list(_paths(wire))), label="field")
    value = data.draw(WRONG, label="value")
    try:
        payload = msgpack.packb({"v": m.SCHEMA_VERSION, "t": template.kind, "d": _replaced(wire, path, value)},
                                use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return  # not even msgpack
    try:
        msg = decode(payload, type(template), key="k")
    except CodecError:
        return
    assert isinstance(msg, type(template))


def test_a_dict_where_the_ranges_belong_is_a_codec_error():
    wire = _to_wire(TEMPLATES[0])
    wire["ranges_m"] = {"0": 1.0}
    with pytest.raises(CodecError) as err:
        decode(msgpack.packb({"v": m.SCHEMA_VERSION, "t": "laser_scan", "d": wire}), m.LaserScan, key="scan")
    assert "ranges_m" in err.value.reason


# ---------------------------------------------------------------- memory under a flood of 5 MB payloads

def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.zenoh
def test_resident_memory_of_a_service_stays_put_under_5_mb_payloads(tmp_path):
    from tests.mcap_support import Collector
    with zenoh_hub() as (hub, endpoint):
        cfg = tmp_path / "anchoring.toml"
        cfg.write_text(f'[robot]\nname = "sim"\n[zenoh]\nmode = "client"\nconnect = {json.dumps([endpoint])}\n'
                       f'[runtime]\nhealth_period_s = 0.2\n[log]\nlevel = "ERROR"\n')
        proc = launcher.spawn(launcher.service_argv("anchoring", "--config", str(cfg)), subprocess.DEVNULL,
                              dict(os.environ), ROOT, new_session=False, stdin=None, stderr=subprocess.PIPE, text=True)
        health = Collector()
        hub.subscribe(keys.health_status("sim", "anchoring"), health)
        key = keys.LEG_PERCEPTS.key("sim")

        def counts() -> tuple[int, int]:
            with health.cond:
                last = health.items[-1][2] if health.items else None
            h = decode(last, m.Health) if last else None
            return (h.rejected.get(key, 0), h.handled.get(key, 0)) if h else (-1, -1)

        def settle(deadline: float) -> None:
            """A small valid scan after the big ones (one publisher: in order): once one is handled,
            every payload before it has been dealt with (or dropped by Zenoh under congestion)."""
            handled = counts()[1]
            while counts()[1] <= handled:  # again after each health period: a congested link drops samples
                assert time.monotonic() < deadline and proc.poll() is None, "anchoring stopped answering"
                hub.publish(key, encode(m.LegPercepts(stamp_ns=time.time_ns(), percepts=(LEG,))))
                health.wait_for(len(health.items) + 1, 1)

        try:
            assert health.wait_for(1, 30), f"anchoring never published its health: {proc.stderr.read()}"
            big = _raw(m.LegPercepts, dict(stamp_ns=1, percepts=[LEG] * 31_000))  # 5 MB of valid msgpack
            assert len(big) > 5e6
            deadline = time.monotonic() + 60
            for _ in range(3):  # warm up: the transport's buffers for a 5 MB sample exist after this
                hub.publish(key, big)
            settle(deadline)
            before, rejected_before = _rss_mb(proc.pid), counts()[0]
            n = 40
            for i in range(n):
                hub.publish(key, big)
                if i % 10 == 9:  # let it keep up
                    settle(deadline)
            after, rejected = _rss_mb(proc.pid), counts()[0] - rejected_before
            print(f"anchoring RSS {before:.1f} MB before, {after:.1f} MB after {n} x {len(big) / 1e6:.1f} MB "
                  f"payloads ({rejected} arrived and were rejected)")
            assert rejected >= n // 2, f"only {rejected} of {n} 5 MB payloads arrived"
            assert after - before < 50, f"resident memory grew {after - before:.1f} MB"
        finally:
            proc.terminate()
            proc.wait(10)
