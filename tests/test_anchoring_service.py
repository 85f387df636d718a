"""The anchoring service over a transport: a recorded input stream gives the stored outputs."""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common import keys
from anchorbot.common.clock import ManualClock
from anchorbot.common.codec import decode, encode
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.anchoring.__main__ import AnchoringSettings
from anchorbot.services.anchoring.service import build
from tests import anchoring_scenario as scenario

EXPECTED = Path(__file__).parent / "data" / "anchoring_replay_expected.json"


def run_stream(stream) -> list[dict]:
    """Feed `stream` one message at a time through a real Service and collect what it publishes."""
    settings = load_settings(AnchoringSettings, env={})
    bus = MemoryBus()
    clock = ManualClock(scenario.T0)
    service_side, feeder = MemoryTransport(bus), MemoryTransport(bus)
    service = build(settings, service_side, clock=clock)
    got: list[dict] = []
    cond = threading.Condition()

    def on_out(key, payload):
        topic = keys.topic_for_key("sim", key)
        msg = decode(payload, topic.message, key)
        with cond:
            got.append({"key": topic.suffix, **json.loads(msg.model_dump_json())})
            cond.notify_all()

    feeder.subscribe("anchorbot/sim/anchor/**", on_out)
    feeder.subscribe("anchorbot/sim/cmd/ptz", on_out)
    thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while service.state != "running" and time.monotonic() < deadline:
        time.sleep(0.01)
    for arrival, topic, msg in stream:
        clock.set_ns(arrival)
        key = topic.key("sim")
        before = service.handled[key] + service.rejected[key]
        feeder.publish(key, encode(msg))
        end = time.monotonic() + 5
        while service.handled[key] + service.rejected[key] == before and time.monotonic() < end:
            time.sleep(0.0005)
        assert service.handled[key] + service.rejected[key] > before, f"{key} not handled"
    time.sleep(0.05)
    service.stop()
    thread.join(5)
    feeder.close()
    service_side.close()
    return got


def _round(obj):
    if isinstance(obj, float):
        return round(obj, 6)
    if isinstance(obj, list):
        return [_round(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _round(v) for k, v in obj.items()}
    return obj


@pytest.fixture(scope="module")
def outputs():
    return _round(run_stream(scenario.inputs()))


def test_replay_matches_stored_expected_outputs(outputs):
    if os.environ.get("ANCHORBOT_REGENERATE") == "1":  # after an intended behaviour change
        EXPECTED.write_text(json.dumps(outputs, indent=0, sort_keys=True))
        pytest.skip(f"wrote {EXPECTED}; review the diff and commit it")
    expected = json.loads(EXPECTED.read_text())
    assert len(outputs) == len(expected)
    for i, (a, b) in enumerate(zip(outputs, expected)):
        assert a == b, f"output {i} differs"


def test_replay_twice_is_identical(outputs):
    assert _round(run_stream(scenario.inputs())) == outputs


def test_the_approaching_person_becomes_the_anchor_of_interest_and_is_tracked(outputs):
    persons = [o for o in outputs if o["key"] == "anchor/persons"]
    interest = [o for o in outputs if o["key"] == "anchor/interest"]
    assert persons and interest
    final = persons[-1]
    assert len(final["anchors"]) == 2, "one anchor per person, no duplicates"
    chosen = [o["anchor_id"] for o in interest if o["anchor_id"] is not None]
    assert chosen, "nobody became the anchor of interest"
    aoi = chosen[-1]
    # at the end of the approach (t = 6..8 s) the person of interest is at (0.8, 0.0)
    t_pause = scenario.T0 + int(7.5e9)
    near = [p for p in persons if abs(p["stamp_ns"] - t_pause) < 0.25e9]
    person = next(a for a in near[-1]["anchors"] if a["anchor_id"] == aoi)
    assert abs(person["x_m"] - 0.8) < 0.15 and abs(person["y_m"]) < 0.15
    assert person["face_grounded"] or person["face_last_stamp_ns"] is not None
    assert person["height_m"] is not None and abs(person["height_m"] - 1.72) < 0.1
    assert max(person["name"], key=lambda s: s["probability"])["name"] == "alice"
    stander = next(a for a in near[-1]["anchors"] if a["anchor_id"] != aoi)
    assert abs(stander["x_m"] - 2.0) < 0.15 and abs(stander["y_m"] + 1.2) < 0.15
    assert stander["height_m"] is None, "height comes only from faces"


def test_garbage_on_every_input_is_counted_and_the_service_keeps_running():
    settings = load_settings(AnchoringSettings, env={})
    bus = MemoryBus()
    service = build(settings, MemoryTransport(bus))
    feeder = MemoryTransport(bus)
    thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    time.sleep(0.1)
    inputs = [keys.LEG_PERCEPTS, keys.FACE_PERCEPTS, keys.ODOMETRY, keys.PAN_TILT_STATE, keys.INTEREST_COMMAND]
    for topic in inputs:
        feeder.publish(topic.key("sim"), b"\x00garbage")
    time.sleep(0.3)
    assert thread.is_alive()
    for topic in inputs:
        assert service.rejected[topic.key("sim")] == 1
    service.stop()
    thread.join(5)
