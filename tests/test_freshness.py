"""Person anchors say how fresh they are: the anchor of interest carries its legs/face stamps, the
follow controller slows and then stops when the legs are stale ([base.follow].stale_legs_slowdown),
and the dashboard and `anchorbot up` show "legs 0.2 s ago, face 3.1 s ago"."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.clock import ManualClock
from anchorbot.common.codec import decode, encode
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.anchoring import message_mapping as mm
from anchorbot.services.base.follow import FollowParams, Target, follow_step, freshness_scale
from anchorbot.services.base.motion_control import MotionControl
from anchorbot.tools.ops.dashboard_state import DashboardView, build_snapshot, freshness_text
from anchorbot.tools.ops.up import Watch

MS = 1_000_000
ON = FollowParams(stale_legs_slowdown=True)  # slow after 0.5 s, stop at 1.5 s
NONE = np.zeros((0, 2))
FAR = Target(0.0, 3.0)
FULL = (ON.max_linear_mps, 0.0)  # already at full speed: no acceleration limit in the way


def _step(age, p=ON, target=FAR, prev=FULL):
    return follow_step(target, NONE, prev[0], prev[1], 0.2, p, legs_age_s=age)


def test_freshness_scale_is_full_then_linear_then_zero():
    assert [freshness_scale(a, ON) for a in (None, 0.0, 0.3, 0.5)] == [1.0, 1.0, 1.0, 1.0]
    assert freshness_scale(1.0, ON) == pytest.approx(0.5)
    assert freshness_scale(1.25, ON) == pytest.approx(0.25)
    assert freshness_scale(1.5, ON) == 0.0 and freshness_scale(60.0, ON) == 0.0
    assert freshness_scale(60.0, FollowParams()) == 1.0, "off by default (the simulator's experiment)"


def test_the_controller_slows_along_the_same_arc_and_then_stops():
    fresh = _step(0.2)
    assert fresh == _step(None) and fresh.reason == "follow" and fresh.linear_mps == pytest.approx(0.5)
    half = _step(1.0)
    assert half.reason == "stale" and half.linear_mps == pytest.approx(0.5 * fresh.linear_mps)
    turning = _step(1.0, target=Target(0.4, 3.0), prev=(0.5, 0.6))  # the same arc: v and w scaled together
    same = _step(0.2, target=Target(0.4, 3.0), prev=(0.5, 0.6))
    assert turning.angular_radps / turning.linear_mps == pytest.approx(same.angular_radps / same.linear_mps)
    stopped = _step(1.6)
    assert stopped.linear_mps == 0.0 and stopped.reason == "stale"
    assert abs(stopped.angular_radps) <= ON.max_angular_accel_radps2 * 0.2
    assert _step(1.6, prev=(0.0, 0.0)).angular_radps == 0.0


def test_disabled_slowdown_follows_a_stale_anchor_as_before():
    off = FollowParams()
    assert _step(5.0, p=off) == _step(None, p=off) == _step(0.1, p=off)


def test_slowdown_settings_must_be_ordered():
    with pytest.raises(ValueError, match="legs_slow_after_s"):
        FollowParams(legs_slow_after_s=2.0, legs_stop_after_s=1.0)


# ------------------------------------------------------------------ the base's motion control


class FakeDrives:
    enabled, status = True, "enabled"

    def __init__(self):
        self.sent: list[tuple[float, float]] = []

    def send(self, v, w):
        self.sent.append((v, w))
        return True


def _motion(params: FollowParams):
    clock = ManualClock(10_000 * MS)
    bus = MemoryBus()
    records: list[m.VelocityCommand] = []
    watcher = MemoryTransport(bus)
    watcher.subscribe(keys.VELOCITY_COMMAND.key("w"), lambda k, p: records.append(decode(p, m.VelocityCommand, k)))
    service = Service(ServiceSpec("base", outputs=[keys.VELOCITY_COMMAND]), MemoryTransport(bus), "w", clock=clock)
    drives = FakeDrives()
    return clock, service, drives, MotionControl(params, drives, interest_timeout_s=0.5, scan_timeout_s=1.0), records


def _scan(clock):
    return m.LaserScan(stamp_ns=clock.now_ns(), angle_min_rad=-math.pi / 2, angle_increment_rad=math.radians(1),
                       range_max_m=8.0, ranges_m=np.full(181, 6.0))


def _run(params: FollowParams, legs_seen_until_s: float, duration_s: float = 2.5):
    """10 Hz anchors of interest 3 m ahead whose legs were last seen at legs_seen_until_s (then never
    again), 5 Hz scans; the linear speed sent after each anchor, by time."""
    clock, service, drives, motion, records = _motion(params)
    t0 = clock.now_ns()
    legs = None
    speeds = []
    for k in range(int(duration_s * 10)):
        clock.advance_ns(100 * MS)
        t = clock.now_ns()
        if (t - t0) <= legs_seen_until_s * 1e9:
            legs = t
        if k % 2:
            motion.on_scan(service, _scan(clock))
        motion.on_interest(service, m.AnchorOfInterest(stamp_ns=t, anchor_id=1, distance_m=3.0,
                                                       legs_last_stamp_ns=legs, face_last_stamp_ns=None))
        speeds.append(((t - t0) / 1e9, drives.sent[-1][0]))
    return speeds, records, motion


def test_the_robot_slows_and_then_stops_when_the_followed_legs_go_stale():
    speeds, records, motion = _run(ON, legs_seen_until_s=1.0)
    by_t = dict((round(t, 1), v) for t, v in speeds)
    assert by_t[1.0] == pytest.approx(ON.max_linear_mps)  # accelerated while the legs were fresh
    assert by_t[1.5] == pytest.approx(ON.max_linear_mps)  # 0.5 s unseen: still full speed
    assert 0.0 < by_t[2.0] < 0.6 * ON.max_linear_mps  # 1.0 s unseen: half speed
    assert by_t[2.5] == 0.0  # 1.5 s: stopped, though the anchor of interest keeps coming
    assert records[-1].linear_mps == 0.0 and "follow:stale" in records[-1].source
    assert "stale" in motion.describe()


def test_fresh_legs_again_drive_again_and_without_the_setting_nothing_changes():
    clock, service, drives, motion, _ = _motion(ON)
    motion.on_scan(service, _scan(clock))
    stale = clock.now_ns() - 2_000 * MS
    motion.on_interest(service, m.AnchorOfInterest(stamp_ns=clock.now_ns(), anchor_id=1, distance_m=3.0,
                                                   legs_last_stamp_ns=stale))
    assert drives.sent[-1] == (0.0, 0.0)
    clock.advance_ns(100 * MS)
    motion.on_interest(service, m.AnchorOfInterest(stamp_ns=clock.now_ns(), anchor_id=1, distance_m=3.0,
                                                   legs_last_stamp_ns=clock.now_ns()))
    assert drives.sent[-1][0] > 0.0
    off_speeds, _, _ = _run(FollowParams(), legs_seen_until_s=0.1)
    assert off_speeds[-1][1] == pytest.approx(FollowParams().max_linear_mps)


def test_the_legs_age_is_taken_on_the_stamp_clock_never_before_the_answered_input():
    service = SimpleNamespace(now_ns=lambda: 5_000 * MS)
    aoi = m.AnchorOfInterest(stamp_ns=6_000 * MS, anchor_id=1, legs_last_stamp_ns=5_800 * MS)
    assert MotionControl.legs_age_s(service, aoi, 6_000 * MS) == pytest.approx(0.2)  # lockstep: sim time held
    assert MotionControl.legs_age_s(service, aoi.model_copy(update={"legs_last_stamp_ns": None}), 0) is None


# ------------------------------------------------------------------ anchoring, dashboard, up


def test_the_anchor_of_interest_carries_the_legs_and_face_stamps():
    person = SimpleNamespace(anchor_id=3, x_m=2.0, y_m=0.5, bearing_rad=0.24, distance_m=2.06,
                             legs_last_stamp_ns=900 * MS, face_last_stamp_ns=700 * MS)
    out = SimpleNamespace(stamp_ns=1_000 * MS, persons=(person,), interest=SimpleNamespace(
        anchor_id=3, reason="approach", searching=False, target_name=None))
    msg = mm.interest_message(out)
    assert (msg.legs_last_stamp_ns, msg.face_last_stamp_ns) == (900 * MS, 700 * MS)
    assert decode(encode(msg), m.AnchorOfInterest, "k") == msg
    nobody = mm.interest_message(SimpleNamespace(stamp_ns=1, persons=(), interest=SimpleNamespace(
        anchor_id=None, reason="", searching=True, target_name="Alice")))
    assert nobody.legs_last_stamp_ns is None and nobody.face_last_stamp_ns is None
    old = m.AnchorOfInterest.model_validate({"stamp_ns": 1, "anchor_id": 2})  # an older publisher
    assert old.legs_last_stamp_ns is None


T = 50_000 * MS


def _anchor(anchor_id, legs_ns, face_ns):
    return m.PersonAnchor(anchor_id=anchor_id, x_m=1.0, y_m=0.0, covariance=m.Covariance2(xx_m2=0.01, yy_m2=0.01),
                          bearing_rad=0.0, distance_m=1.0, grounded=True, legs_grounded=legs_ns is not None,
                          face_grounded=False, legs_last_stamp_ns=legs_ns, face_last_stamp_ns=face_ns)


def _persons():
    return m.PersonAnchors(stamp_ns=T, anchors=(_anchor(1, T - 200 * MS, T - 3_100 * MS), _anchor(2, T, None)))


def test_the_dashboard_shows_how_long_ago_legs_and_face_were_seen():
    view = DashboardView("sim")
    view.ingest("anchor/persons", _persons(), T + 40 * MS)
    view.ingest("anchor/interest", m.AnchorOfInterest(stamp_ns=T, anchor_id=1, legs_last_stamp_ns=T - 200 * MS,
                                                      face_last_stamp_ns=T - 3_100 * MS), T + 40 * MS)
    snap = build_snapshot(view, T + 10_000 * MS)  # the ages are at the anchors' stamp, not the page's clock
    a, b = snap["persons"]
    assert (a["legs_age_s"], a["face_age_s"], a["seen"]) == (0.2, 3.1, "legs 0.2 s ago, face 3.1 s ago")
    assert (b["legs_age_s"], b["face_age_s"], b["seen"]) == (0.0, None, "legs 0.0 s ago, face never")
    assert (snap["interest"]["legs_age_s"], snap["interest"]["face_age_s"]) == (0.2, 3.1)
    assert freshness_text(None, None) == "legs never, face never"


def test_the_up_summary_shows_the_ages():
    watch = Watch("sim")
    watch.persons = _persons()
    watch.interest = m.AnchorOfInterest(stamp_ns=T, anchor_id=1, reason="approach", legs_last_stamp_ns=T - 200 * MS)
    lines = watch.lines({}, [])
    person1 = next(ln for ln in lines if ln.startswith("person *1"))
    assert person1.endswith("legs 0.2 s ago, face 3.1 s ago"), person1
    assert any(ln.endswith("face never") for ln in lines if ln.startswith("person  2"))
    assert "interest  1 (approach), legs 0.2 s ago" in lines
