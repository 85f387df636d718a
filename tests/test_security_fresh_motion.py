"""Issue 14: an anchor of interest moves the robot only when it is fresh on the base's clock.

A real base service with its emulated drives (tests/test_base_hardware_loop.py's rig): forged
anchors of interest stamped in 1970 (in the issue they turned the simulated robot by 95 degrees)
or 10 s in the future are refused and counted in Health, the wheels stay still; the same anchor
stamped now drives them.
"""
from __future__ import annotations

import time

import pytest

from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.common.messages import AnchorOfInterest
from tests.test_base_hardware_loop import Rig, _wait_for

pytestmark = [pytest.mark.timeout(60), pytest.mark.zenoh]


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


def _forged(stamp_ns: int) -> bytes:
    return encode(AnchorOfInterest(stamp_ns=stamp_ns, anchor_id=3, reason="forged", bearing_rad=1.5, distance_m=3.0))


@pytest.mark.parametrize("when", ["1970", "future"])
def test_stale_or_future_anchors_of_interest_never_turn_the_wheels(rig, when):
    assert _wait_for(lambda: rig.service.drives.enabled, 10), rig.service.drives.status
    key = keys.ANCHOR_OF_INTEREST.key(rig.robot)
    sent = 0

    def rejected() -> int:
        return rig.service.rejected.get(key, 0)

    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not rig.health.wait(
            lambda xs: any(h.rejected.get(key, 0) >= 20 for h in xs), timeout=0.05):
        stamp = 1_000_000_000 if when == "1970" else time.time_ns() + 10_000_000_000
        rig.t.publish(key, _forged(stamp))
        sent += 1
        assert rig.targets_cps() == [0, 0], f"a forged anchor of interest moved the wheels ({sent} sent)"
    assert rig.health.wait(lambda xs: any(h.rejected.get(key, 0) >= 20 for h in xs), timeout=0.1), \
        f"the base did not refuse the forged anchors of interest (rejected {rejected()} of {sent})"
    assert rig.targets_cps() == [0, 0] and max(abs(v) for v in rig.wheels_cps()) == 0
    follows = [v for _, v in rig.vel.items if v.source.startswith("follow")]
    assert not follows, follows[:3]
    # the same anchor, stamped now, is acted on: the refusal is about the stamp, nothing else
    rig.feed_interest.set()
    assert _wait_for(lambda: min(rig.wheels_cps()) > 1000, 5), rig.service.detail


def test_the_window_is_the_watchdogs_on_the_stamp_clock_less_a_measured_offset():
    """On the stamp clock (the sim clock in lockstep): within +-interest_timeout_s acted on, beyond refused."""
    from types import SimpleNamespace

    from anchorbot.services.base.follow import FollowParams
    from anchorbot.services.base.motion_control import MotionControl

    motion = MotionControl(FollowParams(), drives=None, interest_timeout_s=0.5)
    now = 7_000_000_000
    service = SimpleNamespace(now_ns=lambda: now)

    def ok(stamp_ns: int) -> bool:
        return motion.interest_refusal(service, AnchorOfInterest(stamp_ns=stamp_ns, anchor_id=1)) is None

    assert ok(now) and ok(now - 500_000_000) and ok(now + 500_000_000)
    assert not ok(now - 500_000_001) and not ok(now + 500_000_001) and not ok(1)
    motion.interest_clock_offset_ns = 2_000_000_000  # anchoring's clock 2 s ahead of the base's
    assert ok(now + 2_000_000_000) and not ok(now)
    assert "old" in motion.interest_refusal(service, AnchorOfInterest(stamp_ns=1, anchor_id=1))


def test_the_base_measures_anchorings_clock_offset(rig):
    """Anchoring may run on the other computer: the base pings its clock (NTP-style) and checks the
    anchor of interest's stamp after the measured offset (a skewed anchoring 3 s ahead)."""
    from anchorbot.common.clock import SystemClock
    from anchorbot.common.clock_offset import ClockResponder
    from tests.clock_doubles import OffsetClock

    responder = ClockResponder(rig.t, rig.robot, "anchoring", OffsetClock(SystemClock(), 3_000_000_000))
    try:
        motion = rig.service.motion
        assert _wait_for(lambda: abs(motion.interest_clock_offset_ns - 3_000_000_000) < 20_000_000, 15), \
            motion.interest_clock_offset_ns
        # an anchor stamped on anchoring's clock is fresh; one stamped on the base's is 3 s old
        fresh = AnchorOfInterest(stamp_ns=time.time_ns() + 3_000_000_000, anchor_id=1)
        assert motion.interest_refusal(rig.service, fresh) is None
        assert "old" in motion.interest_refusal(rig.service, AnchorOfInterest(stamp_ns=time.time_ns(), anchor_id=1))
    finally:
        responder.close()
