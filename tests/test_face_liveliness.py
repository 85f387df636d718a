"""A face is ungrounded when vision goes away (issue 11 item 4, issue 15): over real Zenoh sessions,
a stand-in vision process holds vision's liveliness token; after it is killed (SIGKILL, no goodbye)
the anchoring service ungrounds the person's face at once, without another percept, and keeps the
person tracked on legs."""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import decode, encode
from anchorbot.common.settings import load_settings
from anchorbot.services.anchoring.__main__ import AnchoringSettings
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.service import build
from tests.mcap_support import peer, zenoh_hub

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "sim"

VISION_STANDIN = """
import sys, time
from anchorbot.common.transport import ZenohTransport
t = ZenohTransport(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(sys.argv[1],))
t.declare_liveliness(sys.argv[2])
print("ready", flush=True)
time.sleep(120)
"""


def _wait(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


class Anchors:
    def __init__(self) -> None:
        self.items: list[tuple[float, m.PersonAnchors]] = []
        self.lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.items.append((time.monotonic(), decode(payload, m.PersonAnchors, key)))

    def since(self, t: float) -> list[m.PersonAnchors]:
        with self.lock:
            return [a for at, a in self.items if at >= t]

    def last(self) -> m.PersonAnchors | None:
        with self.lock:
            return self.items[-1][1] if self.items else None


def _legs(stamp: int) -> m.LegPercepts:
    leg = m.LegPercept(bearing_rad=0.0, range_m=1.5, is_pair=True, x_m=1.5, y_m=0.0,
                       covariance=m.Covariance2(xx_m2=0.0025, yy_m2=0.0025))
    return m.LegPercepts(stamp_ns=stamp, percepts=(leg,))


def _faces(stamp: int) -> m.FacePercepts:
    face = m.FacePercept(bearing_rad=0.0, distance_m=1.5, height_m=1.7, box_px=(80, 40, 24, 28))
    return m.FacePercepts(stamp_ns=stamp, percepts=(face,))


@pytest.mark.zenoh
def test_killing_vision_ungrounds_faces_at_once_and_legs_keep_the_person():
    settings = load_settings(AnchoringSettings, env={"ANCHORBOT_ROBOT__NAME": ROBOT})
    with zenoh_hub() as (hub, endpoint):
        side = peer(endpoint)
        service = build(settings, side)
        shell = service.shell
        thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
        vision = subprocess.Popen([sys.executable, "-c", VISION_STANDIN, endpoint, keys.liveliness(ROBOT, "vision")],
                                  cwd=ROOT, stdout=subprocess.PIPE, text=True)
        anchors = Anchors()
        hub.subscribe(keys.PERSON_ANCHORS.key(ROBOT), anchors)
        try:
            assert vision.stdout.readline().strip() == "ready"
            thread.start()
            assert _wait(lambda: shell.alive.get("vision") is True, 10), "anchoring never saw vision's token"
            legs_key, faces_key = keys.LEG_PERCEPTS.key(ROBOT), keys.FACE_PERCEPTS.key(ROBOT)

            def face_grounded() -> bool:
                last = anchors.last()
                return bool(last and any(a.face_grounded and a.legs_grounded for a in last.anchors))

            deadline = time.monotonic() + 10
            while not face_grounded() and time.monotonic() < deadline:
                now = time.time_ns()
                hub.publish(legs_key, encode(_legs(now)))
                hub.publish(faces_key, encode(_faces(now)))
                _wait(lambda: service.handled[faces_key] > 0, 0.05)
            assert face_grounded(), f"the person never got a grounded face: {anchors.last()}"
            person = next(a.anchor_id for a in anchors.last().anchors if a.face_grounded)

            killed = time.monotonic()
            vision.kill()  # SIGKILL: the token goes with the session, nobody says goodbye
            vision.wait(5)

            def ungrounded() -> m.PersonAnchors | None:
                for msg in anchors.since(killed):
                    mine = [a for a in msg.anchors if a.anchor_id == person]
                    if mine and not mine[0].face_grounded:
                        return msg
                return None

            assert _wait(lambda: ungrounded() is not None, 5.0), "the face stayed grounded after vision died"
            took = next(at for at, a in anchors.items if at >= killed and a is ungrounded()) - killed
            print(f"face ungrounded {took * 1000:.0f} ms after SIGKILL of vision")
            assert shell.alive["vision"] is False
            mine = next(a for a in ungrounded().anchors if a.anchor_id == person)
            assert mine.grounded and mine.legs_grounded, "the person must stay tracked on legs"

            # legs alone keep the same person
            before = len(anchors.since(0))
            hub.publish(legs_key, encode(_legs(time.time_ns())))
            assert _wait(lambda: len(anchors.since(0)) > before, 5)
            mine = [a for a in anchors.last().anchors if a.anchor_id == person]
            assert mine and mine[0].legs_grounded and not mine[0].face_grounded
        finally:
            if vision.poll() is None:
                vision.kill()
                vision.wait(5)
            service.stop()
            thread.join(5)
            side.close()


def test_core_on_source_lost_ungrounds_faces_only():
    core = AnchoringCore()
    t = 10**18
    for k in range(5):
        s = t + k * 100_000_000
        core.on_legs(s, [LegPercept(1.5, 0.0, ((0.0025, 0.0), (0.0, 0.0025)), True)], Pose2D(0, 0, 0))
        core.on_faces(s, [FacePercept(0.0, 1.5, 1.7)], Pose2D(0, 0, 0), PanTilt(0.0))
    (v,) = core.step(s).persons
    assert v.face_grounded and v.legs_grounded
    core.on_source_lost("faces", s)
    (v,) = core.step(s).persons
    assert not v.face_grounded and v.legs_grounded and v.grounded
    assert core.counts["faces_lost"] == 1
    assert math.isfinite(v.x_m)


@pytest.mark.parametrize("source, component", [("vision", "faces"), ("base", "legs")])
def test_percepts_arriving_after_their_source_is_gone_do_not_ground_it_again(source, component):
    """The race the Zenoh test above lost once at load 8: a percept published before its source
    died but handled after the token's loss re-grounded the component the loss had ungrounded.
    It counts again once the token is back. (Fails before the fix: the late percept grounds it.)"""
    from anchorbot.common.transport import MemoryTransport
    settings = load_settings(AnchoringSettings, env={"ANCHORBOT_ROBOT__NAME": ROBOT})
    service = build(settings, MemoryTransport())
    shell = service.shell
    token = keys.liveliness(ROBOT, source)
    for src in ("vision", "base"):
        shell.on_liveliness(service, keys.liveliness(ROBOT, src), True)
    late = shell.on_faces if component == "faces" else shell.on_legs
    late_msg = _faces if component == "faces" else _legs
    other = shell.on_legs if component == "faces" else shell.on_faces
    other_msg = _legs if component == "faces" else _faces
    key = (keys.FACE_PERCEPTS if component == "faces" else keys.LEG_PERCEPTS).key(ROBOT)

    def grounded(v) -> bool:
        return v.face_grounded if component == "faces" else v.legs_grounded

    now = time.time_ns() - 1_000_000_000   # every stamp below in the past of the receiving clock
    for k in range(5):
        shell.on_legs(service, _legs(now + k * 100_000_000))
        shell.on_faces(service, _faces(now + k * 100_000_000))
    s = now + 4 * 100_000_000
    (v,) = shell.core.step(s).persons
    assert grounded(v)
    shell.on_liveliness(service, token, False)
    (v,) = shell.core.step(s).persons
    assert not grounded(v) and v.grounded
    late(service, late_msg(s))                      # in flight when the source died
    other(service, other_msg(s + 100_000_000))
    (v,) = shell.core.step(s + 100_000_000).persons
    assert not grounded(v) and v.grounded
    assert service.rejected[key] == 1
    shell.on_liveliness(service, token, True)        # the source is back: its percepts count again
    late(service, late_msg(s + 200_000_000))
    other(service, other_msg(s + 200_000_000))
    (v,) = shell.core.step(s + 200_000_000).persons
    assert grounded(v)
