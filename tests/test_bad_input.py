"""Malformed input: 10,000 bad payloads on every input key of every service, over a real Zenoh
session into the real service processes (base, anchoring, vision; the simulator has no inputs in
realtime). Kinds: garbage bytes, truncated msgpack, msgpack that is not a map, a valid message of
the wrong kind, a wrong schema version, missing or unknown fields, wrong types, out-of-range values,
NaN/inf where not allowed, huge arrays and strings, and (camera) JPEG-looking garbage the codec
passes and the image decoder refuses. Every payload is checked here first to be really invalid.

Asserted: no service crashes; per key, Health.rejected + Health.dropped equals what was sent and
Health.handled stays 0. The queues are made deep enough for the whole flood ([runtime] depths =
10,000), so every payload reaches the decoder and Health.dropped stays 0 (at the default depths the
flood outruns the services: sensor keys then drop their oldest, as designed, and a command that
waits longer than command_block_s on a full queue is dropped; both counted). Afterwards each service turns valid input into the right
output. Each service runs under its own robot name, so no service's output lands on another's input.
"""
from __future__ import annotations

import collections
import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode, encode
from anchorbot.common.transport import ZenohTransport
from anchorbot.services.vision.camera_source import FrameError, decode_camera_image, encode_camera_image
from anchorbot.tools.ops import launcher
from anchorbot.tools.ops.soak import FACE, LEG, PERSON  # the valid templates the soak fuzzes too
from tests.net_support import free_port, free_udp_port
from tests.synthetic_scans import leg_scan
from tests.vision_frames import synthetic_frame

ROOT = Path(__file__).resolve().parents[1]
N_PER_KEY = 10_000
POOL = 1_000       # distinct payloads per key, each checked to be invalid, sent N_PER_KEY / POOL times
HUGE_EVERY = 500  # one payload in 500 is a huge array or string




# ---------------------------------------------------------------- valid templates and bad mutations

TEMPLATES: dict[type, m.Message] = {
    m.LaserScan: m.LaserScan(stamp_ns=5, angle_min_rad=-1.5, angle_increment_rad=0.01, range_max_m=8.0,
                             ranges_m=np.ones(300, np.float32)),
    m.Odometry: m.Odometry(stamp_ns=5, x_m=0.0, y_m=0.0, yaw_rad=0.0),
    m.PanTiltState: m.PanTiltState(stamp_ns=5, pan_rad=0.0, tilt_rad=0.0),
    m.CameraImage: m.CameraImage(stamp_ns=5, width_px=4, height_px=4, jpeg=b"\xff\xd8\xff\xe0garbage"),
    m.PanTiltCommand: m.PanTiltCommand(stamp_ns=5, pan_rad=0.1, tilt_rad=0.0),
    m.InterestCommand: m.InterestCommand(stamp_ns=5, description="nearest"),
    m.EnrolCommand: m.EnrolCommand(stamp_ns=5, name="Anna"),
    m.LegPercepts: m.LegPercepts(stamp_ns=5, percepts=(LEG,)),
    m.FacePercepts: m.FacePercepts(stamp_ns=5, percepts=(FACE,)),
    m.AnchorOfInterest: m.AnchorOfInterest(stamp_ns=5, anchor_id=1),
    m.PersonAnchors: m.PersonAnchors(stamp_ns=5, anchors=(PERSON,)),
}
NAN, INF = float("nan"), float("inf")
# (field path, bad value) per kind: out of range, NaN/inf where not allowed, wrong type, wrong size
FIELD_FAULTS: dict[type, list[tuple[tuple, object]]] = {
    m.LaserScan: [(("angle_increment_rad",), 0.0), (("angle_increment_rad",), 1.0), (("angle_increment_rad",), NAN),
                  (("angle_min_rad",), NAN), (("angle_min_rad",), INF), (("angle_min_rad",), 10.0),
                  (("range_max_m",), 0.0), (("range_max_m",), 5000.0), (("range_max_m",), NAN),
                  (("range_min_m",), 9.0), (("ranges_m",), b"abc"), (("ranges_m",), [[1.0, 2.0]]),
                  (("seq",), -3), (("frame_id",), 7)],
    m.Odometry: [(("x_m",), NAN), (("y_m",), INF), (("yaw_rad",), NAN), (("linear_mps",), -INF), (("x_m",), "1m")],
    m.PanTiltState: [(("pan_rad",), NAN), (("tilt_rad",), INF), (("fov_h_rad",), 0.0), (("fov_h_rad",), 4.0),
                     (("moving",), "maybe")],
    m.CameraImage: [(("width_px",), 0), (("width_px",), 9000), (("height_px",), -1), (("jpeg",), b"ab"),
                    (("jpeg",), b"PNG\x00not a jpeg"), (("jpeg",), "text")],
    m.PanTiltCommand: [(("pan_rad",), 4.0), (("pan_rad",), NAN), (("tilt_rad",), 2.0), (("tilt_rad",), -INF),
                       (("anchor_id",), "one")],
    m.InterestCommand: [(("description",), ""), (("description",), "x" * 201), (("description",), 5)],
    m.EnrolCommand: [(("name",), ""), (("name",), "bad/name!"), (("n_frames",), 0), (("n_frames",), 51),
                     (("name",), "x" * 65)],
    m.LegPercepts: [(("percepts", 0, "x_m"), NAN), (("percepts", 0, "bearing_rad"), 4.0),
                    (("percepts", 0, "covariance"), {"xx_m2": 1.0, "xy_m2": 5.0, "yy_m2": 1.0}),
                    (("percepts", 0, "covariance", "xx_m2"), -1.0), (("percepts", 0, "score"), 2.0),
                    (("percepts", 0, "range_m"), INF), (("processing_ns",), -1), (("percepts",), 3)],
    m.FacePercepts: [(("pan_rad",), NAN), (("fov_h_rad",), 0.0), (("percepts", 0, "distance_m"), -1.0),
                     (("percepts", 0, "box_px"), [1, 2, 3]), (("percepts", 0, "height_m"), NAN),
                     (("percepts", 0, "identity", 0, "probability"), 1.5), (("image_seq",), -1)],
    m.AnchorOfInterest: [(("x_m",), NAN), (("bearing_rad",), 5.0), (("distance_m",), -1.0), (("anchor_id",), "a")],
    m.PersonAnchors: [(("anchors", 0, "x_m"), NAN), (("anchors", 0, "legs_state"), "walk"),
                      (("dropped_late_total",), -1), (("anchors", 0, "anchor_id"), -2),
                      (("anchors", 0, "covariance", "yy_m2"), NAN)],
}
OTHER_KINDS = [encode(t) for t in TEMPLATES.values()]


def _wire(msg: m.Message) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _set(obj, path, value):
    for p in path[:-1]:
        obj = obj[p]
    obj[path[-1]] = value


def _copy(obj):
    if isinstance(obj, dict):
        return {k: _copy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_copy(v) for v in obj]
    return obj


def _huge(cls: type, rng: np.random.Generator) -> bytes:
    w = _wire(TEMPLATES[cls])
    d = w["d"]
    if cls is m.LaserScan:
        d["ranges_m"] = np.ones(200_000, "<f4").tobytes()  # spans 2000 rad
    elif cls is m.CameraImage:
        d["jpeg"] = b"\xff\xd8" + rng.bytes(1_000_000)  # passes the codec; the JPEG decoder refuses it
    elif cls in (m.LegPercepts, m.FacePercepts, m.PersonAnchors):
        field = {m.LegPercepts: "percepts", m.FacePercepts: "percepts", m.PersonAnchors: "anchors"}[cls]
        item = d[field][0]
        d[field] = [item] * 5_000 + [{**item, "bearing_rad": NAN}]
    else:
        name = {m.InterestCommand: "description", m.EnrolCommand: "name"}.get(cls, "frame_id")
        if name in d:
            d[name] = "y" * 1_000_000
        else:
            d["bogus"] = list(range(100_000))
    return msgpack.packb(w, use_bin_type=True)


def bad_payload(cls: type, i: int, rng: np.random.Generator) -> tuple[str, bytes]:
    """The i-th malformed payload for a key carrying `cls`, and its kind."""
    if i % HUGE_EVERY == HUGE_EVERY - 1:
        return "huge", _huge(cls, rng)
    valid = encode(TEMPLATES[cls])
    kind = ("garbage", "truncated", "not_a_map", "wrong_kind", "version", "missing", "unknown_field",
            "field", "field", "field", "jpeg")[i % (11 if cls is m.CameraImage else 10)]
    if kind == "garbage":
        return kind, rng.bytes(int(rng.integers(0, 300)))
    if kind == "truncated":
        return kind, valid[:int(rng.integers(0, len(valid)))]
    if kind == "not_a_map":
        return kind, msgpack.packb([[1, 2], 3, "laser", None, b"\x00", 1.5][int(rng.integers(0, 6))])
    if kind == "wrong_kind":
        other = [p for p in OTHER_KINDS if msgpack.unpackb(p)["t"] != cls.kind]
        return kind, other[int(rng.integers(0, len(other)))]
    w = _wire(TEMPLATES[cls])
    if kind == "version":
        w["v"] = [0, 2, "1", None, 1.5][int(rng.integers(0, 5))]
    elif kind == "missing":
        required = [n for n, f in cls.model_fields.items() if f.is_required()]
        del w["d"][required[int(rng.integers(0, len(required)))]]
    elif kind == "unknown_field":
        w["d"]["bogus_field"] = int(rng.integers(0, 100))
    elif kind == "field":
        faults = FIELD_FAULTS[cls] + [(("stamp_ns",), -1), (("stamp_ns",), "now"), (("stamp_ns",), None)]
        path, value = faults[int(rng.integers(0, len(faults)))]
        w["d"] = _copy(w["d"])
        _set(w["d"], path, value)
    elif kind == "jpeg":
        w["d"]["jpeg"] = b"\xff\xd8" + rng.bytes(int(rng.integers(2, 400)))
    return kind, msgpack.packb(w, use_bin_type=True)


def really_bad(cls: type, payload: bytes) -> bool:
    """True when the service must refuse it: the codec does, or (camera) the JPEG decoder does."""
    try:
        msg = decode(payload, cls)
    except CodecError:
        return True
    if cls is m.CameraImage:
        try:
            decode_camera_image(msg)
        except FrameError:
            return True
    return False


def test_every_generated_payload_is_refused():
    rng = np.random.default_rng(1)
    kinds = collections.Counter()
    for cls in TEMPLATES:
        for i in range(600):
            kind, p = bad_payload(cls, i, rng)
            kinds[kind] += 1
            assert really_bad(cls, p), f"{cls.__name__} {kind} payload #{i} is valid"
    assert set(kinds) >= {"garbage", "truncated", "not_a_map", "wrong_kind", "version", "missing",
                          "unknown_field", "field", "jpeg", "huge"}


# ---------------------------------------------------------------- the flood

SERVICES = {  # service -> its input keys in this deployment (base with drives and pan-tilt enabled)
    "base": [keys.LASER_SCAN, keys.ANCHOR_OF_INTEREST, keys.PAN_TILT_COMMAND],
    "anchoring": [keys.LEG_PERCEPTS, keys.FACE_PERCEPTS, keys.ODOMETRY, keys.PAN_TILT_STATE, keys.INTEREST_COMMAND],
    "vision": [keys.CAMERA_IMAGE, keys.PAN_TILT_STATE, keys.ENROL_COMMAND, keys.ANCHOR_OF_INTEREST,
               keys.PERSON_ANCHORS],
}


class HealthWatch:
    def __init__(self):
        self.lock = threading.Lock()
        self.last: dict[str, m.Health] = {}
        self.outputs: dict[str, list] = collections.defaultdict(list)

    def on_health(self, key: str, payload: bytes) -> None:
        h = decode(payload, m.Health, key)
        robot = key.split("/")[1]
        with self.lock:
            self.last[robot] = h

    def collect(self, topic):
        def on(key: str, payload: bytes) -> None:
            with self.lock:
                self.outputs[topic.suffix].append(decode(payload, topic.message, key))
        return on


@pytest.mark.zenoh
@pytest.mark.timeout(170)
def test_ten_thousand_bad_payloads_per_input_key(tmp_path, record_property):
    import zenoh

    tag = f"{os.getpid()}"
    robots = {name: f"bad{name[:4]}{tag}" for name in SERVICES}
    hub = f"tcp/127.0.0.1:{free_port()}"
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("ANCHORBOT_")}
    base_env.update(PYTHONPATH=str(ROOT), ANCHORBOT_CONFIG=str(ROOT / "config" / "sim.toml"),
                    ANCHORBOT_ZENOH__LISTEN='["tcp/127.0.0.1:0"]', ANCHORBOT_ZENOH__CONNECT=f'["{hub}"]',
                    ANCHORBOT_RUNTIME__HEALTH_PERIOD_S="0.2", ANCHORBOT_LOG__REJECT_LOG_PERIOD_S="30",
                    # queues deep enough for the whole flood: every payload reaches the decoder
                    ANCHORBOT_RUNTIME__SENSOR_QUEUE_DEPTH=str(N_PER_KEY),
                    ANCHORBOT_RUNTIME__COMMAND_QUEUE_DEPTH=str(N_PER_KEY),
                    ANCHORBOT_BASE__CAN__PORT=str(free_udp_port()), ANCHORBOT_BASE__PTZ__PORT=str(free_udp_port()),
                    ANCHORBOT_BASE__CAN__CHANNEL="239.74.201.7",  # nobody answers: drives retried, degraded
                    ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"))
    watch = HealthWatch()
    procs, logs = {}, {}
    sent: dict[tuple[str, str], int] = collections.Counter()
    with ZenohTransport(mode="peer", listen=[hub], connect=[]) as t:
        for name, robot in robots.items():
            t.subscribe(keys.health_status(robot, name), watch.on_health)
        t.subscribe(keys.LEG_PERCEPTS.key(robots["base"]), watch.collect(keys.LEG_PERCEPTS))
        t.subscribe(keys.PERSON_ANCHORS.key(robots["anchoring"]), watch.collect(keys.PERSON_ANCHORS))
        t.subscribe(keys.FACE_PERCEPTS.key(robots["vision"]), watch.collect(keys.FACE_PERCEPTS))
        try:
            for name, robot in robots.items():
                logs[name] = open(tmp_path / f"{name}.log", "wb")
                procs[name] = launcher.spawn(launcher.service_argv(name), logs[name],
                                             {**base_env, "ANCHORBOT_ROBOT__NAME": robot}, ROOT, new_session=False)
            # while they start: the payloads, each checked to be really invalid
            rng = np.random.default_rng(2024)
            plan = []
            handler_level: dict[str, int] = {}
            for name, topics in SERVICES.items():
                for topic in topics:
                    made = [bad_payload(topic.message, i, rng) for i in range(POOL)]
                    payloads = [p for _, p in made]
                    assert all(really_bad(topic.message, p) for p in payloads)
                    # refused by the handler, not the codec: the runtime counts those handled AND rejected
                    handler_level[topic.key(robots[name])] = sum(
                        N_PER_KEY // POOL for kind, p in made if kind == "jpeg" or (kind == "huge" and topic is keys.CAMERA_IMAGE))
                    plan.append((name, topic.key(robots[name]), payloads))
            _wait(lambda: set(watch.last) >= set(robots.values()), 60, "every service's health", tmp_path)
            time.sleep(1.0)  # the services' subscriptions reach the hub
            pubs = {key: t.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                    for _, key, _ in plan}
            t_send = time.monotonic()
            for i in range(N_PER_KEY):
                for name, key, payloads in plan:
                    pubs[key].put(payloads[i % POOL])
                    sent[(name, key)] += 1
            t_sent = time.monotonic()
            for p in pubs.values():
                p.undeclare()

            def accounted() -> bool:
                with watch.lock:
                    last = dict(watch.last)
                for name, key, _ in plan:
                    h = last[robots[name]]
                    if h.rejected.get(key, 0) + h.dropped.get(key, 0) < sent[(name, key)]:
                        return False
                return True
            _wait(accounted, 60, "every bad payload counted", tmp_path)
            t_counted = time.monotonic()
            time.sleep(0.5)
            assert all(p.poll() is None for p in procs.values()), _tails(tmp_path)
            with watch.lock:
                last = dict(watch.last)
            rows = []
            for name, key, _ in plan:
                h = last[robots[name]]
                rej, drop, ok = h.rejected.get(key, 0), h.dropped.get(key, 0), h.handled.get(key, 0)
                suffix = key.split("/", 2)[2]
                rows.append(f"{name:<9} {suffix:<20} sent {sent[(name, key)]:6d} rejected {rej:6d} dropped {drop:6d}")
                record_property(f"{name}:{suffix}:rejected", rej)
                record_property(f"{name}:{suffix}:dropped", drop)
                assert rej + drop == sent[(name, key)], rows[-1]
                assert drop == 0, f"queues of depth {N_PER_KEY} dropped: {rows[-1]}"
                assert ok <= handler_level[key], f"{name} handled {ok} bad payloads on {key}"
            print(f"\nbad input: {len(plan)} keys x {N_PER_KEY} payloads sent in {t_sent - t_send:.1f} s, all "
                  f"counted {t_counted - t_sent:.1f} s later (payloads made and checked while the services "
                  f"started)\n"
                  + "\n".join(rows))

            # afterwards: valid input still gives the right output
            now = time.time_ns()
            n = 361
            angles = -math.pi / 2 + math.radians(0.5) * np.arange(n)
            scan = m.LaserScan(stamp_ns=now, seq=1, angle_min_rad=-math.pi / 2, angle_increment_rad=math.radians(0.5),
                               range_max_m=8.0, ranges_m=leg_scan(angles, [(1.5, 0.1), (1.5, -0.1)]).astype(np.float32))
            t.publish(keys.LASER_SCAN.key(robots["base"]), encode(scan))
            for k in range(6):
                legs = m.LegPercepts(stamp_ns=now + k * 200_000_000, scan_seq=k, percepts=(LEG,))
                t.publish(keys.LEG_PERCEPTS.key(robots["anchoring"]), encode(legs))
                time.sleep(0.05)
            t.publish(keys.CAMERA_IMAGE.key(robots["vision"]),
                      encode(encode_camera_image(synthetic_frame(centre_x=220), now, 7)))

            def out(suffix, pred):
                with watch.lock:
                    return [x for x in watch.outputs[suffix] if pred(x)]
            _wait(lambda: out("percept/legs", lambda x: x.stamp_ns == now), 15, "leg percepts", tmp_path)
            legs_out = out("percept/legs", lambda x: x.stamp_ns == now)[0]
            assert any(p.is_pair and abs(p.bearing_rad) < 0.1 and 1.3 < p.range_m < 1.9 for p in legs_out.percepts), legs_out
            _wait(lambda: out("anchor/persons", lambda x: x.stamp_ns >= now + 5 * 200_000_000 and x.anchors), 15,
                  "person anchors", tmp_path)
            persons = out("anchor/persons", lambda x: x.stamp_ns >= now + 5 * 200_000_000 and x.anchors)[-1]
            assert any(abs(a.distance_m - LEG.range_m) < 0.2 and a.legs_grounded for a in persons.anchors), persons
            _wait(lambda: out("percept/faces", lambda x: x.stamp_ns == now), 15, "face percepts", tmp_path)
            faces = out("percept/faces", lambda x: x.stamp_ns == now)[0]
            assert faces.percepts and all(-0.3 < p.bearing_rad < -0.1 for p in faces.percepts), faces
            assert all(p.poll() is None for p in procs.values()), _tails(tmp_path)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            codes = {}
            for name, p in procs.items():
                try:
                    codes[name] = p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    codes[name] = "killed"
            for f in logs.values():
                f.close()
    assert all(c == 0 for c in codes.values()), f"exit codes {codes}\n{_tails(tmp_path)}"


def _wait(pred, timeout_s: float, what: str, tmp_path: Path) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{_tails(tmp_path)}")


def _tails(tmp_path: Path) -> str:
    out = []
    for name in SERVICES:
        p = tmp_path / f"{name}.log"
        if p.exists():
            out.append(f"--- {name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-12:]))
    return "\n".join(out)
