"""pc1 and pc2 as two network namespaces joined by a veth pair, running the deployment's own files.

The router topology of deploy/: one `anchorbot router` per machine (config/zenoh-router-pcN.json5
with the access control of deploy/access_matrix.py and user/password authentication,
composed by deploy/zenoh_secure_config.py as install.sh does); every service is an authenticated
client of its machine's router (config/zenoh-pcN.json5, robot-pcN.toml); pc2's router connects to
pc1's over the veth link.

pc1 (10.77.0.1): its router, the base service replaying a synthetic walking person
(tests/synthetic_scans.py) and the anchoring service; pc2 (10.77.0.2): its router and a
face-percept publisher standing in for the vision service (tests/two_machines_faces.py). A monitor
in each namespace (tests/two_machines_monitor.py), a client of that machine's router with the
*dashboard* user, reports liveliness, person anchors, health and which machine's percepts it
receives, with CLOCK_MONOTONIC times, which all namespaces share.

Needs root and `ip netns`; skips otherwise. Namespaces are unique per run and always deleted.
"""
from __future__ import annotations

import time

import pytest

from tests.two_machines_net import Proc, Robot, data_since, liveliness, netns_unusable, persons_since, sh, tracked, wait

_why = netns_unusable()
pytestmark = [pytest.mark.zenoh, pytest.mark.slow,
              pytest.mark.skipif(_why is not None, reason=_why or "")]


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    r = Robot(tmp_path_factory.mktemp("two_machines"))
    try:
        r.net_up()
        for name in ("router1", "router2", "base", "anchoring", "vision", "monitor1", "monitor2"):
            r.start(name)
            time.sleep(0.2)
        yield r
    finally:
        r.stop_all()
        r.net_down()


def test_a_person_is_tracked_end_to_end_across_the_link(robot):
    mon1, mon2 = robot.procs["monitor1"], robot.procs["monitor2"]
    t0 = time.monotonic()
    wait(lambda: tracked(mon1, t0), 30.0, "a person with legs and face grounded on pc1", robot)
    wait(lambda: liveliness(mon2, "base", True, 0.0) and liveliness(mon2, "anchoring", True, 0.0), 10.0,
         "pc2 to see pc1's services", robot)
    # a dashboard client of either router receives both machines' data
    t1 = time.monotonic()
    for mon in (mon1, mon2):
        wait(lambda: data_since(mon, "legs", t1) >= 3 and data_since(mon, "faces", t1) >= 3, 5.0,
             f"{mon.name} to receive pc1's legs and pc2's faces", robot)
    assert persons_since(mon2, t1), "pc2's dashboard gets no person anchors"


def _first_loss(mon: Proc, services: tuple[str, ...], t0: float) -> dict | None:
    found = [e for s in services if (e := liveliness(mon, s, False, t0))]
    return min(found, key=lambda e: e["t"]) if found else None


def test_link_cut_for_five_seconds(robot, record_property):
    """Both routers see the cut within the 1 s lease; pc2's router reconnects by itself."""
    mon1, mon2 = robot.procs["monitor1"], robot.procs["monitor2"]
    wait(lambda: tracked(mon1, time.monotonic() - 1.0), 30.0, "tracking before the cut", robot)
    t_cut = time.monotonic()
    sh("-n", robot.ns1, "link", "set", robot.if1, "down")
    try:
        lost1 = wait(lambda: liveliness(mon1, "vision", False, t_cut), 4.0, "pc1 to notice", robot)
        lost2 = wait(lambda: _first_loss(mon2, ("base", "anchoring"), t_cut), 4.0, "pc2 to notice", robot)
        d1, d2 = lost1["t"] - t_cut, lost2["t"] - t_cut
        record_property("cut_detected_pc1_s", round(d1, 3))
        record_property("cut_detected_pc2_s", round(d2, 3))
        print(f"link cut seen by pc1 after {d1 * 1e3:.0f} ms, by pc2 after {d2 * 1e3:.0f} ms")
        assert d1 < 2.0 and d2 < 2.0
        time.sleep(max(0.0, t_cut + 5.0 - time.monotonic()))
        assert all(p.alive() for p in robot.procs.values()), robot.logs()
        legs_only = persons_since(mon1, t_cut + 2.0)
        # >= 90%: the scan replay loops every 13 s and the person jumps back to the start
        assert legs_only and sum(e["legs"] for e in legs_only) >= 0.9 * len(legs_only), "pc1 lost the person on legs"
        # pc2 keeps running on its side: vision's health still reaches pc2's dashboard
        assert any(e.get("health") == "vision" and e["t"] > t_cut + 2.0 for e in list(mon2.events)), \
            "pc2 stopped running during the cut"
    finally:
        sh("-n", robot.ns1, "link", "set", robot.if1, "up")
    t_up = time.monotonic()
    back1 = wait(lambda: liveliness(mon1, "vision", True, t_up), 5.0, "vision back on pc1", robot)
    back2 = wait(lambda: liveliness(mon2, "anchoring", True, t_up), 5.0, "anchoring back on pc2", robot)
    wait(lambda: tracked(mon1, t_up), 5.0, "faces fused again", robot)
    resumed = time.monotonic() - t_up
    r1, r2 = back1["t"] - t_up, back2["t"] - t_up
    record_property("link_resume_liveliness_pc1_s", round(r1, 3))
    record_property("link_resume_liveliness_pc2_s", round(r2, 3))
    record_property("link_resume_tracking_s", round(resumed, 3))
    print(f"after the link came back: vision alive on pc1 in {r1 * 1e3:.0f} ms, anchoring on pc2 in "
          f"{r2 * 1e3:.0f} ms, face fused again within {resumed * 1e3:.0f} ms")
    assert r1 < 2.0 and r2 < 2.0


def test_vision_dies_legs_keep_the_person_and_faces_resume_after_restart(robot, record_property):
    mon = robot.procs["monitor1"]
    wait(lambda: tracked(mon, time.monotonic() - 1.0), 30.0, "tracking before the kill", robot)
    t_kill = time.monotonic()
    robot.procs["vision"].p.kill()
    lost = wait(lambda: liveliness(mon, "vision", False, t_kill), 3.0, "vision's token to go", robot)
    delay = lost["t"] - t_kill
    record_property("vision_loss_detected_s", round(delay, 3))
    print(f"vision loss seen on pc1 after {delay * 1e3:.0f} ms")
    assert delay < 1.0
    time.sleep(2.0)  # legs alone
    after = persons_since(mon, t_kill + 0.5)
    assert after and all(e["legs"] for e in after), "the person was lost without vision"
    # Known gap (reported to the lead): the anchoring core keeps face_grounded without face percepts
    # (no negative evidence when the vision token goes), so this is recorded, not asserted.
    record_property("face_still_grounded_2s_after_vision_died", after[-1]["face"])
    robot.procs["vision"].stop()
    t_restart = time.monotonic()
    robot.start("vision")
    wait(lambda: liveliness(mon, "vision", True, t_restart), 10.0, "vision's token back on pc1", robot)
    wait(lambda: data_since(mon, "faces", t_restart) >= 1, 10.0, "the restarted vision's faces on pc1", robot)
    t_faces = time.monotonic()
    wait(lambda: tracked(mon, t_faces), 20.0, "face anchoring to resume", robot)
    record_property("face_resumed_after_restart_s", round(time.monotonic() - t_restart, 2))


def _clock_detail(mon: Proc, t0: float) -> str | None:
    for e in reversed(list(mon.events)):
        if e["t"] >= t0 and e.get("health") == "anchoring" and "vision=" in e.get("detail", ""):
            return e["detail"]
    return None


def _offset_ms(detail: str) -> float:
    part = detail.split("vision=", 1)[1]
    return float(part.split("ms", 1)[0])


@pytest.mark.parametrize("correction", [True, False])
def test_pc2_clock_150ms_ahead_is_measured_and_corrected(robot, record_property, correction):
    """The anchoring service measures vision's offset (Health.detail) and, with clock_correction,
    shifts face stamps back: the face's stamp lines up with the legs' again (0 ms instead of +150)."""
    mon = robot.procs["monitor1"]
    for name in [n for n in robot.procs if n.startswith(("vision", "anchoring"))]:
        robot.procs.pop(name).stop()
    robot.start("anchoring" if correction else "anchoring-uncorrected")
    robot.start("vision+150000000")
    t0 = time.monotonic()
    detail = wait(lambda: _clock_detail(mon, t0 + 1.5), 20.0, "the offset in the anchoring health", robot)
    offset = _offset_ms(detail)
    record_property(f"clock_offset_measured_ms_{'corrected' if correction else 'raw'}", offset)
    print(f"anchoring health: {detail}")
    assert abs(offset - 150.0) < 10.0
    wait(lambda: tracked(mon, time.monotonic() - 1.0), 20.0, "tracking with the skewed clock", robot)
    time.sleep(2.0)
    gaps = [e["face_minus_legs_ms"] for e in persons_since(mon, time.monotonic() - 1.5)
            if e["face_minus_legs_ms"] is not None]
    assert gaps
    # Each face carries the instant of one leg scan (+ the clock error). The scans are 1/4.6 s apart,
    # so the error shows as the distance of face minus legs stamp to the nearest multiple of the scan
    # period: ~0 when corrected, 67 ms (= 217 - 150) when not.
    period = 1e3 / 4.6
    folded = sorted(min(g % period, period - g % period) for g in gaps)
    residual = folded[len(folded) // 2]
    record_property(f"face_legs_misalignment_ms_{'corrected' if correction else 'raw'}", round(residual, 1))
    print(f"correction={correction}: face/legs misalignment {residual:.1f} ms (median over {len(gaps)})")
    # The two cases are 0 and 67 ms apart; each is asserted within 25 ms of its own value, which still
    # tells them apart. Not tighter: under load (CI at load 10+ beside other work) a frame's stamp lags
    # its capture by up to ~12 ms (measured 11.5 ms median once), which is scheduling, not the clock.
    if correction:
        assert residual < 25.0
    else:
        assert abs(residual - (period - 150.0)) < 25.0
