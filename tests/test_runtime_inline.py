"""Inline handling (common/runtime.py, issue 15 latency): a message arriving while the loop is idle is
handled on the transport thread; handlers still run one at a time and in arrival order; not on the
sim clock. MemoryTransport delivers on the publisher's thread, so "the transport thread" is the
thread that publishes here."""
from __future__ import annotations

import threading

from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.common.messages import LaserScan, Odometry
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec
from anchorbot.common.transport import MemoryBus, MemoryTransport

ROBOT = "inl"


def scan(seq: int) -> bytes:
    return encode(LaserScan(stamp_ns=seq + 1, seq=seq, angle_min_rad=-0.5, angle_increment_rad=0.01,
                            range_max_m=10.0, ranges_m=[1.0] * 10))


class Recorder:
    """Handler that records (seq, thread) and how many handlers ran at once; seq 0 blocks until released."""

    def __init__(self) -> None:
        self.seen: list[tuple[int, threading.Thread]] = []
        self.concurrent = self.max_concurrent = 0
        self.lock = threading.Lock()
        self.first_started, self.release_first = threading.Event(), threading.Event()
        self.count = threading.Semaphore(0)

    def __call__(self, service: Service, msg: LaserScan | Odometry) -> None:
        seq = msg.seq if isinstance(msg, LaserScan) else msg.stamp_ns - 1
        with self.lock:
            self.concurrent += 1
            self.max_concurrent = max(self.max_concurrent, self.concurrent)
        if seq == 0:
            self.first_started.set()
            assert self.release_first.wait(5)
        with self.lock:
            self.concurrent -= 1
            self.seen.append((seq, threading.current_thread()))
        self.count.release()


def _running(inline: bool, clock: str = "system"):
    bus = MemoryBus()
    rec = Recorder()
    svc = Service(ServiceSpec("base", inputs={keys.LASER_SCAN: rec, keys.ODOMETRY: rec}, inline=inline),
                  MemoryTransport(bus), ROBOT,
                  options=RuntimeOptions(sensor_queue_depth=16, clock=clock))
    if clock == "sim":
        svc.clock.set_ns(1)  # type: ignore[attr-defined]
    started = threading.Event()
    svc.every(1000.0, lambda s: started.set(), first_in_s=0.0)  # the loop runs its timers: it loops
    loop = threading.Thread(target=svc.run, kwargs={"install_signals": False}, daemon=True)
    loop.start()
    assert started.wait(5)
    return svc, rec, MemoryTransport(bus), loop


def _stop(svc: Service, loop: threading.Thread) -> None:
    svc.stop()
    loop.join(5)
    assert not loop.is_alive()


def _publish_each(peer: MemoryTransport, rec: Recorder, n: int) -> list[threading.Thread]:
    """Publish seq 1..n one at a time, each after the previous was handled; the handling threads."""
    for seq in range(1, n + 1):
        peer.publish(keys.LASER_SCAN.key(ROBOT), scan(seq))
        assert rec.count.acquire(timeout=5)
    assert [s for s, _ in rec.seen] == list(range(1, n + 1))
    return [t for _, t in rec.seen]


def test_idle_loop_handles_on_the_transport_thread():
    svc, rec, peer, loop = _running(inline=True)
    rec.release_first.set()
    # the loop holds the run lock for a moment at each wake-up (timers): a message arriving then
    # is the loop's, so of several one after another nearly all are handled here, before publish returns
    threads = _publish_each(peer, rec, 5)
    assert threads.count(threading.current_thread()) >= 1 and set(threads) <= {threading.current_thread(), loop}
    _stop(svc, loop)


def test_without_inline_the_loop_thread_handles():
    svc, rec, peer, loop = _running(inline=False)
    rec.release_first.set()
    assert set(_publish_each(peer, rec, 3)) == {loop}
    _stop(svc, loop)


def test_busy_handler_queues_the_rest_in_order_one_at_a_time():
    svc, rec, peer, loop = _running(inline=True)
    first = threading.Thread(target=peer.publish, args=(keys.LASER_SCAN.key(ROBOT), scan(0)))
    first.start()
    assert rec.first_started.wait(5)  # seq 0 runs (inline on `first`, or on the loop) and blocks
    # arrive on another key while it runs: queued, this thread does not wait for them (a message on
    # the same key would: a subscription delivers one message at a time)
    for seq in (1, 2, 3):
        peer.publish(keys.ODOMETRY.key(ROBOT), encode(Odometry(stamp_ns=seq + 1, x_m=0.0, y_m=0.0, yaw_rad=0.0)))
    rec.release_first.set()
    for _ in range(4):
        assert rec.count.acquire(timeout=5)
    first.join(5)
    assert [s for s, _ in rec.seen] == [0, 1, 2, 3]
    assert rec.max_concurrent == 1
    _stop(svc, loop)


def test_sim_clock_keeps_the_loop_thread():
    svc, rec, peer, loop = _running(inline=True, clock="sim")
    rec.release_first.set()
    assert set(_publish_each(peer, rec, 3)) == {loop}
    _stop(svc, loop)
