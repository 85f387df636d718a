"""anchorbot replay: the schedule (speed, delay, seeded reorder) and real Zenoh delivery to a subscriber."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.writer import Writer

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.tools.ops import replay
from tests.mcap_support import Collector, peer, zenoh_hub

ROOT = Path(__file__).resolve().parents[1]
ODOM, LEGS = keys.ODOMETRY.key("sim"), keys.LEG_PERCEPTS.key("sim")
T0 = 1_700_000_000_000_000_000
STEP_NS = 20_000_000  # 20 ms between recorded messages


def payload(i: int) -> bytes:
    return encode(m.Odometry(stamp_ns=10_000 + i, x_m=float(i), y_m=0.0, yaw_rad=0.0))


def write_recording(path: Path, n: int = 30) -> list[replay.RawMessage]:
    """n messages alternating odom / legs key, 20 ms apart; one foxglove channel that replay ignores."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("anchorbot", {"robot": "sim"})
        ch = {k: w.register_channel(k, "msgpack", 0) for k in (ODOM, LEGS)}
        fox = w.register_channel("/tf", "json", 0)
        for i in range(n):
            key = ODOM if i % 2 == 0 else LEGS
            w.add_message(ch[key], log_time=T0 + i * STEP_NS, data=payload(i), publish_time=10_000 + i)
            w.add_message(fox, log_time=T0 + i * STEP_NS, data=b"{}", publish_time=0)
        w.finish()
    return replay.load_raw(path)


def msgs(n=10):
    return [replay.RawMessage(T0 + i * STEP_NS, ODOM if i % 2 == 0 else LEGS, payload(i), i) for i in range(n)]


def test_plan_follows_log_time_and_speed():
    p1 = replay.plan(msgs(), speed=1.0)
    assert [t for t, _ in p1] == pytest.approx([i * 0.02 for i in range(10)])
    p2 = replay.plan(msgs(), speed=2.0)
    assert [t for t, _ in p2] == pytest.approx([i * 0.01 for i in range(10)])
    fast = replay.plan(msgs(), as_fast_as_possible=True)
    assert [t for t, _ in fast] == [0.0] * 10 and [x.index for _, x in fast] == list(range(10))


def test_delay_moves_one_key_behind_the_other():
    p = replay.plan(msgs(), delays=[(LEGS, 0.1)])
    order = [x.index for _, x in p]
    assert order[:3] == [0, 2, 4] and order != list(range(10))
    assert [t for t, x in p if x.key == LEGS][0] == pytest.approx(0.02 + 0.1)


def test_reorder_is_deterministic_for_a_seed_and_bounded():
    a = replay.plan(msgs(40), reorder=[(LEGS, 0.1)], rng=np.random.default_rng(3))
    b = replay.plan(msgs(40), reorder=[(LEGS, 0.1)], rng=np.random.default_rng(3))
    c = replay.plan(msgs(40), reorder=[(LEGS, 0.1)], rng=np.random.default_rng(4))
    def order(p):
        return [x.index for _, x in p]

    assert order(a) == order(b) and order(a) != order(c)
    assert order(a) != list(range(40))
    for t, x in a:
        base = x.index * 0.02
        assert base <= t <= base + (0.1 if x.key == LEGS else 0.0) + 1e-12


def test_patterns_and_key_ms_arguments():
    assert replay.full_pattern("percept/**", "sim") == "anchorbot/sim/percept/**"
    assert replay.full_pattern("anchorbot/x/sensor/odom", "sim") == "anchorbot/x/sensor/odom"
    assert replay.parse_key_ms(["percept/faces=150"], "sim", "--delay") == [("anchorbot/sim/percept/faces", 0.15)]
    with pytest.raises(ValueError):
        replay.parse_key_ms(["percept/faces"], "sim", "--delay")
    with pytest.raises(ValueError):
        replay.parse_key_ms(["percept/faces=-1"], "sim", "--delay")


def test_restamp_shifts_only_the_stamp():
    p = payload(5)
    out = replay.restamp(p, 1000)
    a, b = msgpack.unpackb(p), msgpack.unpackb(out)
    assert b["d"]["stamp_ns"] == a["d"]["stamp_ns"] + 1000
    b["d"]["stamp_ns"] = a["d"]["stamp_ns"]
    assert a == b
    assert replay.restamp(b"garbage", 5) == b"garbage"


def test_load_raw_skips_foxglove_channels_and_filters_keys(tmp_path):
    raw = write_recording(tmp_path / "r.mcap")
    assert len(raw) == 30 and {r.key for r in raw} == {ODOM, LEGS}
    assert [r.data for r in raw] == [payload(i) for i in range(30)]
    only = replay.load_raw(tmp_path / "r.mcap", ["anchorbot/sim/percept/**"])
    assert {r.key for r in only} == {LEGS} and len(only) == 15
    assert replay.recorded_robot(tmp_path / "r.mcap") == "sim"


def _replay_over_zenoh(schedule) -> list[tuple[int, str, bytes]]:
    with zenoh_hub() as (hub, endpoint):
        sub = peer(endpoint)
        got = Collector()
        sub.subscribe("anchorbot/sim/**", got)
        time.sleep(0.4)
        replay.run(hub, schedule)
        assert got.wait_for(len(schedule), 5), f"{len(got.items)} of {len(schedule)} arrived"
        sub.close()
    return got.items


@pytest.mark.zenoh
def test_replay_preserves_order_payloads_and_approximate_timing(tmp_path):
    raw = write_recording(tmp_path / "r.mcap")
    items = _replay_over_zenoh(replay.plan(raw, speed=1.0))
    assert [p for _, _, p in items] == [r.data for r in raw], "same order, bit-exact"
    span = (items[-1][0] - items[0][0]) / 1e9
    assert 0.58 * 0.8 < span < 0.58 * 1.5, f"29 x 20 ms recorded, replayed in {span:.3f} s"
    items2 = _replay_over_zenoh(replay.plan(raw, speed=2.0))
    span2 = (items2[-1][0] - items2[0][0]) / 1e9
    assert 0.29 * 0.8 < span2 < 0.29 * 1.5, f"--speed 2: {span2:.3f} s"


@pytest.mark.zenoh
def test_delay_and_seeded_reorder_change_the_arrival_order_deterministically(tmp_path):
    raw = write_recording(tmp_path / "r.mcap")
    delayed = _replay_over_zenoh(replay.plan(raw, delays=[(LEGS, 0.05)]))
    stamps = [msgpack.unpackb(p)["d"]["stamp_ns"] - 10_000 for _, _, p in delayed]
    assert stamps != sorted(stamps)
    assert stamps == [x.index for _, x in replay.plan(raw, delays=[(LEGS, 0.05)])]
    runs = []
    for _ in range(2):
        sched = replay.plan(raw, speed=1.0, reorder=[(LEGS, 0.08)], rng=np.random.default_rng(11))
        got = _replay_over_zenoh(sched)
        runs.append([msgpack.unpackb(p)["d"]["stamp_ns"] for _, _, p in got])
    assert runs[0] == runs[1], "same seed, same arrival order"
    assert runs[0] != sorted(runs[0]), "reordered"


@pytest.mark.zenoh
def test_cli_replays_chosen_keys_to_a_subscriber(tmp_path):
    path = tmp_path / "r.mcap"
    write_recording(path)
    with zenoh_hub() as (hub, endpoint):
        got = Collector()
        hub.subscribe("anchorbot/sim/**", got)
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.replay", str(path), "--connect", endpoint,
                              "--keys", "percept/**", "--speed", "4", "--wait-s", "0.3"],
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        assert got.wait_for(15, 5)
    assert {k for _, k, _ in got.items} == {LEGS} and len(got.items) == 15
    assert "published 15 of 15" in out.stderr and "replay [" in out.stderr
