"""Time that cannot be poisoned (issue 15): a percept stamped outside [now - horizon, now + tolerance]
of the anchoring service's clock is rejected and counted per key, Health turns degraded with the
reason, and tracking recovers by itself within one fusion horizon after a clock step either way.

Each test runs the real anchoring Service on an in-memory bus with a receiving clock the test sets
(and may step back), one person standing 1.5 m in front, leg pairs every 0.1 s of that clock.
"""
from __future__ import annotations

import threading
import time

import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.clock_offset import OffsetFilter
from anchorbot.common.codec import decode, encode
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.anchoring.__main__ import AnchoringSettings
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.service import build
from anchorbot.services.anchoring.stamp_window import StampWindow

NOW = 1_800_000_000 * 10**9  # 2027-01-15, a wall-clock time
S = 10**9
HORIZON_NS = 2 * S  # [anchoring].fusion_horizon_s


class SteppedClock:
    """The receiving computer's clock: set by the test, may jump back (a real clock step)."""

    def __init__(self, t_ns: int):
        self.t = t_ns

    def now_ns(self) -> int:
        return self.t

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()


class Rig:
    def __init__(self, start_ns: int = NOW):
        settings = load_settings(AnchoringSettings, env={})
        self.robot = settings.robot.name
        self.clock = SteppedClock(start_ns)
        bus = MemoryBus()
        self.side, self.feeder = MemoryTransport(bus), MemoryTransport(bus)
        self.service = build(settings, self.side, clock=self.clock)
        self.legs_key = keys.LEG_PERCEPTS.key(self.robot)
        self.anchors: list[m.PersonAnchors] = []
        self.feeder.subscribe(keys.PERSON_ANCHORS.key(self.robot),
                              lambda k, p: self.anchors.append(decode(p, m.PersonAnchors, k)))
        self.thread = threading.Thread(target=self.service.run, kwargs={"install_signals": False}, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10
        while self.service.state != "running" and time.monotonic() < deadline:
            time.sleep(0.005)
        assert self.service.state == "running"

    def send(self, key: str, msg: m.Message) -> None:
        """Publish and wait until the service has handled or rejected it."""
        svc = self.service
        before = svc.handled[key] + svc.rejected[key]
        self.feeder.publish(key, encode(msg))
        deadline = time.monotonic() + 5
        while svc.handled[key] + svc.rejected[key] == before and time.monotonic() < deadline:
            time.sleep(0.0002)
        assert svc.handled[key] + svc.rejected[key] > before, f"{key} not handled"

    def legs(self, stamp_ns: int, x: float = 1.5, y: float = 0.0) -> None:
        leg = m.LegPercept(bearing_rad=0.0, range_m=x, is_pair=True, x_m=x, y_m=y,
                           covariance=m.Covariance2(xx_m2=0.0025, yy_m2=0.0025))
        self.send(self.legs_key, m.LegPercepts(stamp_ns=stamp_ns, percepts=(leg,)))

    def walk(self, seconds: float, period_s: float = 0.1) -> None:
        """Leg scans stamped with the receiving clock as it advances."""
        for _ in range(int(round(seconds / period_s))):
            self.clock.t += int(period_s * S)
            self.legs(self.clock.t)

    def tracked(self) -> list[m.PersonAnchor]:
        return [a for a in self.anchors[-1].anchors if a.grounded] if self.anchors else []

    def close(self) -> None:
        self.service.stop()
        self.thread.join(5)
        self.feeder.close()
        self.side.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def _degraded_with(rig: Rig, word: str) -> None:
    h = rig.service.health()
    assert h.state == "degraded", h
    assert word in h.detail, h.detail


@pytest.mark.parametrize("ahead_ns", [60 * S, 10 * 365 * 86400 * S, None],
                         ids=["+60s", "+10years", "2^64-1"])
def test_a_future_stamp_is_rejected_and_tracking_goes_on(rig, ahead_ns):
    rig.walk(1.0)
    assert rig.tracked(), "the person is tracked before the bad stamp"
    first_id = rig.tracked()[0].anchor_id
    rig.legs(2**64 - 1 if ahead_ns is None else rig.clock.t + ahead_ns)  # None: the codec's largest stamp
    assert rig.service.rejected[rig.legs_key] == 1
    _degraded_with(rig, "ahead")
    rig.walk(0.5)  # well inside one fusion horizon
    assert [a.anchor_id for a in rig.tracked()] == [first_id]
    assert all(a.stamp_ns <= rig.clock.t for a in rig.anchors), "no output stamped in the future"


def test_a_stamp_an_hour_old_is_rejected_without_resetting_the_anchors(rig):
    rig.walk(1.0)
    first_id = rig.tracked()[0].anchor_id
    rig.legs(rig.clock.t - 3600 * S)
    assert rig.service.rejected[rig.legs_key] == 1
    _degraded_with(rig, "behind")
    rig.walk(0.3)
    assert [a.anchor_id for a in rig.tracked()] == [first_id], "the old stamp reset the anchors"


def test_a_decreasing_run_of_stamps_is_rejected_and_the_person_kept(rig):
    rig.walk(1.0)
    first_id = rig.tracked()[0].anchor_id
    t = rig.clock.t
    for k in range(1, 21):  # 1 s, 2 s, ... 20 s behind
        rig.legs(t - k * S)
    outside = sum(1 for k in range(1, 21) if k * S > HORIZON_NS)
    assert rig.service.rejected[rig.legs_key] >= outside
    rig.walk(0.3)
    assert [a.anchor_id for a in rig.tracked()] == [first_id]


@pytest.mark.parametrize("step_ns", [-3600 * S, 3600 * S, -30 * S], ids=["back-1h", "forward+1h", "back-30s"])
def test_tracking_recovers_within_one_horizon_after_a_clock_step(rig, step_ns):
    rig.walk(1.0)
    assert rig.tracked()
    rig.clock.t += step_ns  # the receiving computer's clock steps; the laser's stamps with it
    rig.walk(HORIZON_NS / S)
    assert rig.tracked(), f"no person tracked {HORIZON_NS / S} s after a clock step of {step_ns / S:+.0f} s"
    assert rig.anchors[-1].stamp_ns <= rig.clock.t


def test_health_recovers_after_the_bad_stamps_stop(rig):
    rig.walk(0.5)
    rig.legs(rig.clock.t + 60 * S)
    _degraded_with(rig, "ahead")
    rig.walk(StampWindow().degraded_for_s + 0.5)
    h = rig.service.health()
    assert h.state == "running", h.detail
    assert h.rejected[rig.legs_key] == 1  # the count stays


def test_odometry_from_the_future_does_not_make_every_scan_look_old(rig):
    rig.walk(0.5)
    first_id = rig.tracked()[0].anchor_id
    rig.send(keys.ODOMETRY.key(rig.robot), m.Odometry(stamp_ns=rig.clock.t + 3600 * S, x_m=0, y_m=0, yaw_rad=0))
    assert rig.service.rejected[keys.ODOMETRY.key(rig.robot)] == 1
    rig.walk(0.5)
    assert [a.anchor_id for a in rig.tracked()] == [first_id]


def test_an_interest_command_with_a_far_stamp_does_not_poison_time(rig):
    rig.walk(0.5)
    rig.send(keys.INTEREST_COMMAND.key(rig.robot),
             m.InterestCommand(stamp_ns=2**63, description="nearest", operator="skewed laptop"))
    rig.walk(0.5)
    assert rig.tracked()
    assert rig.anchors[-1].stamp_ns <= rig.clock.t


# ---------------------------------------------------------------- the pure window

def test_window_bounds():
    w = StampWindow(past_s=2.0, future_s=0.5)
    assert w.reason(NOW, NOW) is None
    assert w.reason(NOW - 2 * S, NOW) is None
    assert w.reason(NOW + S // 2, NOW) is None
    assert "behind" in w.reason(NOW - 2 * S - 1, NOW)
    assert "ahead" in w.reason(NOW + S // 2 + 1, NOW)
    assert "ahead" in w.reason(2**64 - 1, NOW)


def test_core_admit_counts_per_source_and_resets_on_a_step_back():
    core = AnchoringCore()
    assert core.admit("legs", NOW, NOW) is None
    assert core.admit("legs", NOW + 60 * S, NOW) is not None
    assert core.admit("faces", NOW - 60 * S, NOW) is not None
    assert core.counts["stamps_rejected_legs"] == 1 and core.counts["stamps_rejected_faces"] == 1
    assert core.newest_ns == NOW
    # the receiving clock steps back an hour: what the core holds is from the future now
    assert core.admit("legs", NOW - 3600 * S, NOW - 3600 * S) is None
    assert core.newest_ns == NOW - 3600 * S
    assert core.counts["clock_steps_back"] == 1


def test_the_offset_estimate_follows_a_clock_step_of_the_other_computer_at_once():
    """pc2's clock steps by +60 s: the next ping's sample replaces the older ones (their round
    trips were shorter, so the filter used to keep the pre-step offset for its whole window)."""
    f = OffsetFilter(window=8)
    for k in range(8):  # 0.2 ms round trips, offset 0
        t0 = k * S
        f.add(t0, t0 + 100_000, t0 + 100_000, t0 + 200_000)
    t0 = 9 * S  # a slower exchange after the step
    e = f.add(t0, t0 + 60 * S + 500_000, t0 + 60 * S + 500_000, t0 + 1_000_000)
    assert abs(e.offset_ns - 60 * S) < 1_000_000 and f.steps == 1
