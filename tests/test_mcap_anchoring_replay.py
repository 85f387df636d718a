"""Replaying a recording through the anchoring service gives the same anchors as live.

Live: the scenario's inputs (tests/anchoring_scenario.py) are published over Zenoh into a
`python -m anchorbot.services.anchoring` process while the recorder records everything. Replay: the recorded
inputs only (percepts, odometry, pan-tilt) go through tools/ops/replay at the recorded timing into a
fresh anchoring process, whose person anchors must equal the recorded live ones. The core steps at
percept stamps, so the outputs are deterministic if every message is handled in the same order;
the live feed therefore leaves a guard gap after each message (and waits for the anchors a percept
produces), so the recorded timing never floods the service's drop-oldest sensor queues.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import decode
from anchorbot.tools.ops import launcher, replay
from anchorbot.tools.ops.record import McapRecorder
from tests.mcap_support import Collector, peer, scenario_payloads, zenoh_hub

ROOT = Path(__file__).resolve().parents[1]
SPEED = 4.0            # the live feed runs the 14 s scenario in 3.5 s
GUARD_S = 0.004        # at least this between two published messages
PERCEPT_GUARD_S = 0.010  # and this after the anchors of a percept came back
PERSONS = keys.PERSON_ANCHORS.key("sim")
INTEREST = keys.ANCHOR_OF_INTEREST.key("sim")
PERCEPT_KEYS = {keys.LEG_PERCEPTS.key("sim"), keys.FACE_PERCEPTS.key("sim")}
INPUT_PATTERNS = ["anchorbot/sim/percept/**", keys.ODOMETRY.key("sim"), keys.PAN_TILT_STATE.key("sim")]


def start_anchoring(tmp_path: Path, endpoint: str, tag: str) -> subprocess.Popen:
    cfg = tmp_path / f"anchoring-{tag}.toml"
    cfg.write_text(f'[robot]\nname = "sim"\n[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:0"]\n'
                   f'connect = {json.dumps([endpoint])}\nmulticast_scouting = false\n'
                   f'[runtime]\nhealth_period_s = 0.5\n[log]\nlevel = "WARNING"\n'
                   f'[anchoring]\nstamp_window = false\n')  # the scenario's stamps are from 1970
    return launcher.spawn(launcher.service_argv("anchoring", "--config", str(cfg)), subprocess.DEVNULL,
                          dict(os.environ), ROOT, new_session=False, stdin=None, stderr=subprocess.PIPE, text=True)


def wait_alive(hub, proc: subprocess.Popen, alive: bool = True, timeout: float = 20.0) -> None:
    seen = Collector()
    sub = hub.subscribe_liveliness(keys.liveliness("sim", "anchoring"), lambda k, a: seen(k, bytes([a])))
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            states = [p == b"\x01" for _, _, p in seen.items]
            if (states and states[-1] == alive) or (not alive and proc.poll() is not None and not any(states)):
                return
            assert not alive or proc.poll() is None, f"anchoring exited: {proc.stderr.read()}"
            time.sleep(0.02)
        raise AssertionError(f"anchoring liveliness never became {alive}")
    finally:
        sub.close()


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def persons_in(items, last_stamp: int) -> list[m.PersonAnchors]:
    """Person anchors stepped at percept stamps (idle steps on the wall clock come after, excluded)."""
    out = [decode(p, m.PersonAnchors, PERSONS) for _, k, p in items if k == PERSONS]
    return [x for x in out if x.stamp_ns <= last_stamp]


def feed_live(hub, stream, outputs: Collector) -> None:
    start = time.monotonic()
    first = stream[0][0]
    earliest = start
    for arrival, key, payload in stream:
        target = max(start + (arrival - first) / 1e9 / SPEED, earliest)
        while time.monotonic() < target:
            time.sleep(min(target - time.monotonic(), 0.005))
        before = outputs.count(lambda k: k == PERSONS)
        hub.publish(key, payload)
        earliest = time.monotonic() + GUARD_S
        if key in PERCEPT_KEYS:
            assert _wait(lambda: outputs.count(lambda k: k == PERSONS) > before, 5), f"no anchors after {key}"
            earliest = time.monotonic() + PERCEPT_GUARD_S


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.001)
    return pred()


def summary(a: m.PersonAnchors):
    return a.stamp_ns, [(x.anchor_id, x.grounded, x.legs_grounded, x.face_grounded) for x in a.anchors]


@pytest.mark.zenoh
def test_replayed_recording_gives_the_same_person_anchors_as_live(tmp_path):
    stream = scenario_payloads(14.0)
    last_stamp = max(decode(p, keys.topic_for_key("sim", k).message, k).stamp_ns
                     for _, k, p in stream if k in PERCEPT_KEYS)
    n_percepts = sum(1 for _, k, _ in stream if k in PERCEPT_KEYS)
    path = tmp_path / "live.mcap"
    with zenoh_hub() as (hub, endpoint):
        # ---- live: scenario -> anchoring, everything recorded
        live = start_anchoring(tmp_path, endpoint, "live")
        rec_transport = peer(endpoint)
        recorder = McapRecorder(path, "sim")
        outputs = Collector()
        try:
            wait_alive(hub, live)
            recorder.start()
            rec_transport.subscribe(keys.everything("sim"), recorder.on_sample)
            hub.subscribe("anchorbot/sim/anchor/**", outputs)
            assert _wait(lambda: recorder.counts.get(keys.health_status("sim", "anchoring"), 0) > 0, 10), \
                "the recorder never heard the anchoring service"
            time.sleep(0.3)
            feed_live(hub, stream, outputs)
            time.sleep(0.2)
        finally:
            rec_transport.close()
            recorder.stop()
            stop(live)
        wait_alive(hub, live, alive=False)

        with open(path, "rb") as f:
            recorded = [(msg.log_time, ch.topic, msg.data) for _, ch, msg in make_reader(f).iter_messages()
                        if ch.message_encoding == "msgpack"]
        live_persons = persons_in(recorded, last_stamp)
        assert len(live_persons) == n_percepts, "one person-anchors message per percept, all recorded"
        assert max(len(p.anchors) for p in live_persons) == 2

        # ---- replay: the recorded inputs only, at the recorded timing, into a fresh service
        inputs = replay.load_raw(path, INPUT_PATTERNS)
        assert len(inputs) == len(stream) and {r.key for r in inputs} == {k for _, k, _ in stream}
        fresh = start_anchoring(tmp_path, endpoint, "replay")
        got = Collector()
        try:
            wait_alive(hub, fresh)
            hub.subscribe("anchorbot/sim/anchor/**", got)
            time.sleep(0.5)
            # Flow control only: after each replayed percept, wait for its anchors. On this shared
            # 2-core machine a stalled service would otherwise find two percepts queued together,
            # and the runtime's round-robin over inputs, not their arrival order, would pick one.
            sent = [0]

            def keep_pace(msg):
                if msg.key in PERCEPT_KEYS:
                    sent[0] += 1
                    assert _wait(lambda: got.count(lambda k: k == PERSONS) >= sent[0], 5), \
                        f"no anchors after replayed percept {sent[0]}"

            replay.run(hub, replay.plan(inputs, speed=1.0), on_publish=keep_pace)
            assert _wait(lambda: got.count(lambda k: k == PERSONS) >= n_percepts, 10)
            time.sleep(0.1)
        finally:
            stop(fresh)
        replayed = persons_in(got.items, last_stamp)

    def ms(seq):
        return [(a.stamp_ns - min(x.stamp_ns for x in live_persons)) // 1_000_000 for a in seq]

    assert [summary(a) for a in replayed] == [summary(a) for a in live_persons], \
        f"same sequence of anchor ids and grounded states; stamps (ms) live {ms(live_persons)}, replay {ms(replayed)}"
    for r, l in zip(replayed, live_persons):
        for a, b in zip(r.anchors, l.anchors):
            assert abs(a.x_m - b.x_m) <= 1e-6 and abs(a.y_m - b.y_m) <= 1e-6
            assert abs(a.covariance.xx_m2 - b.covariance.xx_m2) <= 1e-6
    live_interest = [decode(p, m.AnchorOfInterest, k).anchor_id for _, k, p in recorded if k == INTEREST]
    replay_interest = [decode(p, m.AnchorOfInterest, k).anchor_id for _, k, p in got.items if k == INTEREST]
    assert replay_interest[:n_percepts] == live_interest[:n_percepts]
    assert any(a is not None for a in live_interest), "someone became the anchor of interest"
