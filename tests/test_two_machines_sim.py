"""The simulated robot split over two network namespaces, with the real vision service on pc2.

pc1 (10.77.0.1): its router, the simulator (office, people, laser, camera, drives over CAN,
pan-tilt), the base and the anchoring service; pc2 (10.77.0.2): its router and the real vision
service (anchorbot.services.vision) working on the simulator's camera frames, which cross the link. The
harness (tests/two_machines_net.py) runs the deployment's router topology with access control.
A person is tracked end to end (legs from pc1, face from pc2's vision); killing vision shows in
pc1's liveliness within 1 s, the person stays on legs, and faces come back after a restart.

Needs root and `ip netns`; skips otherwise.
"""
from __future__ import annotations

import time

import pytest

from tests.two_machines_net import Robot, data_since, liveliness, netns_unusable, persons_since, wait

_why = netns_unusable()
pytestmark = [pytest.mark.zenoh, pytest.mark.slow,
              pytest.mark.skipif(_why is not None, reason=_why or "")]


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    r = Robot(tmp_path_factory.mktemp("two_machines_sim"), world="sim")
    try:
        r.net_up()
        for name in ("router1", "router2", "monitor1", "sim", "base", "anchoring", "vision"):
            r.start(name)
            time.sleep(0.2)
        yield r
    finally:
        r.stop_all()
        r.net_down()


def face_and_legs(mon, t0: float, n: int = 3) -> bool:
    """A person with legs and face grounded in the last n PersonAnchors (the same person)."""
    recent = persons_since(mon, t0)
    return len(recent) >= n and all(e["both"] for e in recent[-n:])


def first_face(mon, t0: float) -> float | None:
    """When the first detected face (not just an empty FacePercepts) arrived after t0."""
    return next((e["t"] for e in list(mon.events) if e.get("data") == "faces" and e.get("n") and e["t"] >= t0), None)


def test_sim_person_tracked_with_the_real_vision_across_the_link_and_vision_kill(robot, record_property):
    mon = robot.procs["monitor1"]
    t0 = time.monotonic()
    wait(lambda: data_since(mon, "faces", t0) >= 5, 30.0, "face percepts from pc2's vision on pc1", robot)
    wait(lambda: face_and_legs(mon, t0), 30.0, "a person grounded on legs and face (pc2's vision) on pc1", robot)
    record_property("face_grounded_after_start_s", round(time.monotonic() - t0, 2))

    # The token's loss can only be seen by a monitor that saw it declared: wait for that first
    # (a kill <1 s after vision started once raced the declaration on a loaded machine).
    seen_up = wait(lambda: liveliness(mon, "vision", True, 0.0), 10.0, "vision's token on pc1's monitor", robot)
    record_property("vision_token_seen_before_kill_s", round(seen_up["t"] - t0, 3))
    t_kill = time.monotonic()
    robot.procs["vision"].p.kill()
    lost = wait(lambda: liveliness(mon, "vision", False, t_kill), 3.0, "vision's token to go", robot)
    delay = lost["t"] - t_kill
    record_property("vision_loss_detected_s", round(delay, 3))
    print(f"real vision killed: loss seen on pc1 after {delay * 1e3:.0f} ms")
    assert delay < 1.0
    time.sleep(1.5)
    after = persons_since(mon, t_kill + 0.3)
    assert after and all(e["legs"] for e in after), "the persons were lost without vision"
    assert data_since(mon, "faces", t_kill + 0.3) == 0
    # Known gap (reported): the anchoring core keeps face_grounded without face percepts
    record_property("face_still_grounded_1_5s_after_vision_died", after[-1]["both"])

    robot.procs["vision"].stop()
    t_restart = time.monotonic()
    robot.start("vision")
    wait(lambda: liveliness(mon, "vision", True, t_restart), 20.0, "vision back on pc1", robot)
    t_face = wait(lambda: first_face(mon, t_restart), 30.0, "a face detected by the restarted vision", robot)
    wait(lambda: face_and_legs(mon, t_face), 30.0, "face anchoring to resume", robot)
    resumed = time.monotonic() - t_restart
    record_property("face_resumed_after_restart_s", round(resumed, 2))
    print(f"faces fused again {resumed:.1f} s after the restart")
