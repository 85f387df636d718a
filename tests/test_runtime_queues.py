"""Service runtime in one process (MemoryTransport): queue policies, rejects, timers, health, outputs."""
from __future__ import annotations

import threading
import time

import pytest

from anchorbot.common import keys
from anchorbot.common.clock import ManualClock
from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import Health, InterestCommand, LaserScan, Odometry
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec, UndeclaredOutputError
from anchorbot.common.transport import MemoryBus, MemoryTransport

ROBOT = "rt"


def scan(seq: int) -> LaserScan:
    return LaserScan(stamp_ns=seq, seq=seq, angle_min_rad=-0.5, angle_increment_rad=0.01,
                     range_max_m=10.0, ranges_m=[1.0] * 50)


def interest(i: int) -> InterestCommand:
    return InterestCommand(stamp_ns=i, description=f"anchor:{i}")


def wait_until(pred, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


class Harness:
    def __init__(self, spec: ServiceSpec, **opts):
        self.bus = MemoryBus()
        self.svc_transport = MemoryTransport(self.bus)
        self.peer = MemoryTransport(self.bus)
        self.clock = ManualClock(1_000)
        self.service = Service(spec, self.svc_transport, ROBOT, clock=self.clock,
                               options=RuntimeOptions(**opts))
        self.thread: threading.Thread | None = None

    def run_in_thread(self) -> None:
        self.thread = threading.Thread(target=self.service.run, kwargs={"install_signals": False}, daemon=True)
        self.thread.start()
        assert wait_until(lambda: self.service.state == "running")

    def stop(self) -> None:
        self.service.stop()
        if self.thread is not None:
            self.thread.join(2)
            assert not self.thread.is_alive()
        self.svc_transport.close()
        self.peer.close()


def test_sensor_stream_drops_oldest_and_counts():
    seen: list[int] = []
    h = Harness(ServiceSpec("svc", inputs={keys.LASER_SCAN: lambda s, m: seen.append(m.seq)}),
                sensor_queue_depth=3)
    h.service.start()  # subscribed, but the loop is not draining yet
    key = keys.LASER_SCAN.key(ROBOT)
    for i in range(10):
        h.peer.publish(key, encode(scan(i)))
    assert h.service.dropped == {key: 7}
    assert h.service.queue_lengths() == {key: 3}
    h.run_in_thread()
    assert wait_until(lambda: len(seen) == 3)
    h.stop()
    assert seen == [7, 8, 9]
    assert h.service.handled[key] == 3


def test_commands_are_fifo_and_a_full_queue_drops_only_after_blocking():
    seen: list[int] = []
    h = Harness(ServiceSpec("svc", inputs={keys.INTEREST_COMMAND: lambda s, m: seen.append(m.stamp_ns)}),
                command_queue_depth=3, command_block_s=0.05)
    h.service.start()
    key = keys.INTEREST_COMMAND.key(ROBOT)
    t0 = time.monotonic()
    for i in range(5):
        h.peer.publish(key, encode(interest(i)))
    blocked = time.monotonic() - t0
    assert h.service.dropped == {key: 2}
    assert blocked >= 0.09  # each of the two extra commands waited command_block_s
    h.run_in_thread()
    assert wait_until(lambda: len(seen) == 3)
    h.stop()
    assert seen == [0, 1, 2]  # the first three, in order: FIFO keeps the oldest


def test_commands_get_backpressure_not_loss_when_the_loop_runs():
    seen: list[int] = []

    def slow(s, m):
        time.sleep(0.001)
        seen.append(m.stamp_ns)

    h = Harness(ServiceSpec("svc", inputs={keys.INTEREST_COMMAND: slow}), command_queue_depth=2,
                command_block_s=2.0)
    h.run_in_thread()
    key = keys.INTEREST_COMMAND.key(ROBOT)
    for i in range(60):
        h.peer.publish(key, encode(interest(i)))
    assert wait_until(lambda: len(seen) == 60)
    h.stop()
    assert seen == list(range(60)) and h.service.dropped == {}


def test_garbage_is_counted_per_key_and_the_service_keeps_running(caplog):
    seen: list[int] = []
    h = Harness(ServiceSpec("svc", inputs={keys.LASER_SCAN: lambda s, m: seen.append(m.seq),
                                           keys.ODOMETRY: lambda s, m: None}),
                sensor_queue_depth=100, health_period_s=0.05)
    health: list[Health] = []
    h.peer.subscribe(keys.health_status(ROBOT, "svc"), lambda k, p: health.append(decode(p, Health, k)))
    h.run_in_thread()
    scan_key, odom_key = keys.LASER_SCAN.key(ROBOT), keys.ODOMETRY.key(ROBOT)
    bad_field = encode(scan(1)).replace(b"range_max_m", b"range_max_x")
    for payload in (b"garbage", b"", encode(Odometry(stamp_ns=1, x_m=0, y_m=0, yaw_rad=0)), bad_field):
        h.peer.publish(scan_key, payload)
    h.peer.publish(odom_key, b"\xc1")
    h.peer.publish(scan_key, encode(scan(42)))
    assert wait_until(lambda: seen == [42])
    assert wait_until(lambda: any(x.rejected.get(scan_key) == 4 for x in health))
    assert h.service.state == "running"
    h.stop()
    assert h.service.rejected == {scan_key: 4, odom_key: 1}
    assert h.service.handled == {scan_key: 1}
    last = health[-1]
    assert last.state == "stopping" and last.rejected == {scan_key: 4, odom_key: 1}
    # rate-limited: one log line per key within the period, not one per message
    lines = [r for r in caplog.records if "rejected message on" in r.getMessage()]
    assert 1 <= len([r for r in lines if scan_key in r.getMessage()]) <= 2


def test_a_raising_handler_is_counted_and_marks_health_degraded():
    def bad(s, m):
        if m.seq == 1:
            raise RuntimeError("bug")

    h = Harness(ServiceSpec("svc", inputs={keys.LASER_SCAN: bad}), sensor_queue_depth=10, health_period_s=10)
    h.run_in_thread()
    key = keys.LASER_SCAN.key(ROBOT)
    h.peer.publish(key, encode(scan(1)))
    h.peer.publish(key, encode(scan(2)))
    assert wait_until(lambda: h.service.handled.get(key) == 1)
    assert h.service.rejected[key] == 1 and h.service.health().state == "degraded"
    h.stop()


def test_publishing_to_an_undeclared_output_raises():
    h = Harness(ServiceSpec("svc", outputs=[keys.LEG_PERCEPTS]))
    with pytest.raises(UndeclaredOutputError, match="cmd/velocity"):
        from anchorbot.common.messages import VelocityCommand
        h.service.publish(keys.VELOCITY_COMMAND, VelocityCommand(stamp_ns=0, linear_mps=0, angular_radps=0))
    with pytest.raises(TypeError):
        h.service.publish(keys.LEG_PERCEPTS, scan(0))
    got = []
    h.peer.subscribe(keys.LEG_PERCEPTS.key(ROBOT), lambda k, p: got.append(k))
    from anchorbot.common.messages import LegPercepts
    h.service.publish(keys.LEG_PERCEPTS, LegPercepts(stamp_ns=1))
    assert got == [keys.LEG_PERCEPTS.key(ROBOT)]
    h.stop()


def test_spec_rejects_bad_declarations():
    with pytest.raises(ValueError):
        ServiceSpec("bad name")
    with pytest.raises(TypeError):
        ServiceSpec("svc", outputs=["percept/legs"])  # type: ignore[list-item]


def test_timers_run_in_the_loop_thread_and_handlers_see_the_given_clock():
    threads: set[int] = set()
    ticks: list[int] = []
    once: list[int] = []
    stamps: list[int] = []

    def on_scan(s, m):
        threads.add(threading.get_ident())
        stamps.append(s.now_ns())

    h = Harness(ServiceSpec("svc", inputs={keys.LASER_SCAN: on_scan}))
    h.service.every(0.01, lambda s: (ticks.append(1), threads.add(threading.get_ident())))
    h.service.after(0.03, lambda s: once.append(1))
    h.run_in_thread()
    h.clock.set_ns(5_000)
    h.peer.publish(keys.LASER_SCAN.key(ROBOT), encode(scan(0)))
    assert wait_until(lambda: len(ticks) >= 5 and once and stamps)
    time.sleep(0.05)
    h.stop()
    assert once == [1] and stamps == [5_000]
    assert threads == {h.thread.ident}


def test_liveliness_token_lives_with_the_service():
    h = Harness(ServiceSpec("svc"))
    alive: list[tuple[str, bool]] = []
    h.peer.subscribe_liveliness(keys.liveliness_all(ROBOT), lambda k, a: alive.append((k, a)))
    h.run_in_thread()
    assert alive == [(keys.liveliness(ROBOT, "svc"), True)]
    h.stop()
    assert alive[-1] == (keys.liveliness(ROBOT, "svc"), False)
    assert h.service.stopped_in_s is not None and h.service.stopped_in_s < 1.0


def test_stop_from_another_thread_is_quick():
    h = Harness(ServiceSpec("svc", inputs={keys.LASER_SCAN: lambda s, m: None}))
    h.run_in_thread()
    t0 = time.monotonic()
    h.service.stop()
    h.thread.join(2)
    assert not h.thread.is_alive() and time.monotonic() - t0 < 0.5
    h.stop()


def test_queued_messages_of_different_inputs_are_handled_in_arrival_order():
    """A loop that fell behind must not reorder inputs (replays must give the same outputs)."""
    order: list[tuple[str, int]] = []
    gate = threading.Event()

    def on_scan(service, msg):
        gate.wait(5)  # hold the loop while the other messages queue up behind this one
        order.append(("scan", msg.seq))

    spec = ServiceSpec("order", inputs={keys.LASER_SCAN: on_scan,
                                        keys.ODOMETRY: lambda s, m: order.append(("odom", m.stamp_ns)),
                                        keys.INTEREST_COMMAND: lambda s, m: order.append(("cmd", m.stamp_ns))})
    h = Harness(spec, sensor_queue_depth=8)
    h.run_in_thread()
    try:
        h.peer.publish(keys.LASER_SCAN.key(ROBOT), encode(scan(0)))
        assert wait_until(lambda: h.service.queue_lengths()[keys.LASER_SCAN.key(ROBOT)] == 0)
        sequence = [(keys.ODOMETRY, Odometry(stamp_ns=1, x_m=0, y_m=0, yaw_rad=0)),
                    (keys.INTEREST_COMMAND, interest(2)), (keys.LASER_SCAN, scan(3)),
                    (keys.ODOMETRY, Odometry(stamp_ns=4, x_m=0, y_m=0, yaw_rad=0)),
                    (keys.INTEREST_COMMAND, interest(5)), (keys.LASER_SCAN, scan(6))]
        for topic, msg in sequence:
            h.peer.publish(topic.key(ROBOT), encode(msg))
        gate.set()
        assert wait_until(lambda: len(order) == 7)
        assert order == [("scan", 0), ("odom", 1), ("cmd", 2), ("scan", 3), ("odom", 4), ("cmd", 5), ("scan", 6)]
    finally:
        gate.set()
        h.stop()
