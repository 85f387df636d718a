"""anchorbot.common.clock_offset: the NTP offset formula, the minimum-delay filter, and probe/responder over a bus."""
from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from anchorbot.common.clock import ManualClock, SystemClock
from anchorbot.common.clock_offset import ClockProbe, ClockResponder, OffsetFilter, ntp_offset
from anchorbot.common.transport import MemoryBus, MemoryTransport
from tests.clock_doubles import OffsetClock

ns = st.integers(min_value=0, max_value=10**9)


@given(t0=st.integers(0, 10**15), offset=st.integers(-10**9, 10**9), leg=ns, proc=ns)
def test_symmetric_round_trip_gives_the_exact_offset(t0, offset, leg, proc):
    t1 = t0 + leg + offset
    t2 = t1 + proc
    t3 = t2 - offset + leg
    got, delay = ntp_offset(t0, t1, t2, t3)
    assert got == offset and delay == 2 * leg


@given(t0=st.integers(0, 10**15), offset=st.integers(-10**9, 10**9), out_leg=ns, back_leg=ns)
def test_error_is_half_the_asymmetry(t0, offset, out_leg, back_leg):
    t1 = t0 + out_leg + offset
    t3 = t1 - offset + back_leg
    got, delay = ntp_offset(t0, t1, t1, t3)
    assert abs(got - offset) == abs(out_leg - back_leg) / 2 and delay == out_leg + back_leg


def test_filter_keeps_the_sample_with_the_smallest_round_trip():
    f = OffsetFilter(window=3)
    f.add(0, 100 + 5_000, 100 + 5_000, 10_000)   # rtt 10 us, offset -... asymmetric
    f.add(0, 150 + 1_000, 150 + 1_000, 2_000)    # rtt 2 us
    e = f.add(0, 400 + 3_000, 400 + 3_000, 6_000)
    assert (e.delay_ns, e.offset_ns, e.samples) == (2_000, 150, 3)
    assert f.add(10, 0, 0, 5) is not None and f.total == 3  # negative delay: ignored


def test_probe_measures_a_skewed_responder_over_a_bus():
    bus = MemoryBus()
    skew = 150_000_000
    probe = ClockProbe(MemoryTransport(bus), "r", "anchoring", SystemClock())
    responder = ClockResponder(MemoryTransport(bus), "r", "vision", OffsetClock(SystemClock(), skew))
    for _ in range(5):
        probe.ping()
    est = probe.estimates()["vision"]
    assert abs(est.offset_ns - skew) < 2_000_000 and est.samples == 5 and responder.answered == 5
    assert "vision=+150" in probe.summary()
    assert probe.offset_ns("nobody") == 0.0


def test_malformed_pings_and_foreign_pongs_are_ignored():
    bus = MemoryBus()
    t = MemoryTransport(bus)
    probe = ClockProbe(t, "r", "anchoring", ManualClock(10))
    responder = ClockResponder(MemoryTransport(bus), "r", "vision", ManualClock(20))
    t.publish("anchorbot/r/health/clock/ping", b"\xc1garbage")
    t.publish("anchorbot/r/health/clock/pong/vision", b"\x93\x01")
    assert responder.answered == 0 and probe.estimates() == {}
    other = ClockProbe(MemoryTransport(bus), "r", "dashboard", ManualClock(10))
    other.ping()
    assert probe.estimates() == {} and "vision" in other.estimates()
