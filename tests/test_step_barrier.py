"""The lockstep step barrier (issue 13 item 2): services on the sim clock acknowledge every tick through
their runtime (common/runtime.py), and the simulator waits on common/step_barrier.py alone, knowing
nothing of what the services publish. In memory and over a real Zenoh session."""
from __future__ import annotations

import ast
import logging
import threading
import uuid
from pathlib import Path

import pytest

from anchorbot.common import keys, system_graph
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec
from anchorbot.common.step_barrier import StepBarrier
from anchorbot.common.transport import MemoryBus, MemoryTransport, ZenohTransport
from tests.net_support import free_port

ROOT = Path(__file__).resolve().parents[1]
SIM_CLOCK = RuntimeOptions(clock="sim")
EPOCH = 1_000_000_000


class Publisher:
    """The simulator's side in these tests: publishes ticks and scans, counts them per key suffix."""

    def __init__(self, transport, robot: str):
        self.transport, self.robot = transport, robot
        self.counts: dict[str, int] = {}

    def put(self, topic, msg) -> None:
        self.transport.publish(topic.key(self.robot), encode(msg))
        self.counts[topic.suffix] = self.counts.get(topic.suffix, 0) + 1

    def tick(self, stamp_ns: int) -> None:
        self.put(keys.SIM_CLOCK, m.ClockTick(stamp_ns=stamp_ns))

    def scan(self, stamp_ns: int) -> None:
        self.put(keys.LASER_SCAN, m.LaserScan(stamp_ns=stamp_ns, angle_min_rad=-1.0, angle_increment_rad=0.1,
                                              range_max_m=8.0, ranges_m=[1.0] * 21))


def chain(transport, robot: str, gate: threading.Event) -> list[Service]:
    """A base stand-in (scan -> leg percepts) and an anchoring stand-in (leg percepts -> anchors,
    held in its handler until `gate` is set), both on the sim clock."""
    base = Service(ServiceSpec("base", inputs={keys.LASER_SCAN: lambda s, scan: s.publish(
        keys.LEG_PERCEPTS, m.LegPercepts(stamp_ns=scan.stamp_ns))}, outputs=[keys.LEG_PERCEPTS]),
        transport, robot, options=SIM_CLOCK)

    def on_legs(s: Service, legs: m.LegPercepts) -> None:
        gate.wait(10.0)
        s.publish(keys.PERSON_ANCHORS, m.PersonAnchors(stamp_ns=legs.stamp_ns))
    anchoring = Service(ServiceSpec("anchoring", inputs={keys.LEG_PERCEPTS: on_legs},
                                    outputs=[keys.PERSON_ANCHORS]), transport, robot, options=SIM_CLOCK)
    return [base, anchoring]


def run_all(services: list[Service]) -> list[threading.Thread]:
    threads = [threading.Thread(target=s.run, kwargs={"install_signals": False}, daemon=True) for s in services]
    for t in threads:
        t.start()
    return threads


def stop_all(services: list[Service], threads: list[threading.Thread]) -> None:
    for s in services:
        s.stop()
    for t in threads:
        t.join(5.0)


def wait_alive(barrier: StepBarrier, names: set[str]) -> None:
    with barrier.cond:
        assert barrier.cond.wait_for(lambda: names <= barrier.alive, 15.0), barrier.alive


def settles_only_when_the_chain_is_done(sim_side, service_side, robot: str) -> None:
    gate = threading.Event()
    services = chain(service_side, robot, gate)
    sim = Publisher(sim_side, robot)
    barrier = StepBarrier(sim_side, robot, ["base", "anchoring"], lambda: sim.counts)
    threads = run_all(services)
    try:
        wait_alive(barrier, {"base", "anchoring"})
        sim.tick(EPOCH)
        assert barrier.wait(EPOCH, 10.0, lambda: None, lambda: False) == []  # both acknowledged the tick
        sim.scan(EPOCH)
        # the base has handled the scan, anchoring holds its leg percepts in the handler: not settled,
        # and the barrier says who and why (it waits for the acknowledgements, knowing no protocol)
        with barrier.cond:
            assert barrier.cond.wait_for(
                lambda: barrier.latest["base"].published.get("percept/legs") == 1, 10.0), barrier.latest
        assert barrier.wait(EPOCH, 0.3, lambda: None, lambda: False) == ["anchoring (consumed percept/legs 0 of 1)"]
        gate.set()
        assert barrier.wait(EPOCH, 10.0, lambda: None, lambda: False) == []
        assert barrier.latest["anchoring"].published == {"anchor/persons": 1}
        assert barrier.latest["base"].consumed == {"sensor/laser/scan": 1}
        sim.tick(EPOCH + 10)  # a new tick is not settled by the acknowledgements of the last one
        assert barrier.wait(EPOCH + 10, 10.0, lambda: None, lambda: False) == []
        assert {a.stamp_ns for a in barrier.latest.values()} == {EPOCH + 10}
    finally:
        gate.set()
        stop_all(services, threads)
        barrier.close()


def test_the_barrier_settles_once_everything_caused_was_consumed_in_memory():
    bus = MemoryBus()
    settles_only_when_the_chain_is_done(MemoryTransport(bus), MemoryTransport(bus), "sb")


@pytest.mark.zenoh
def test_the_barrier_settles_once_everything_caused_was_consumed_over_zenoh():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ZenohTransport(mode="peer", listen=[endpoint]) as sim_side, \
            ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint]) as service_side:
        settles_only_when_the_chain_is_done(sim_side, service_side, f"sb{uuid.uuid4().hex[:6]}")


def test_work_on_another_thread_holds_the_acknowledgement_until_wake():
    bus = MemoryBus()
    sim = Publisher(MemoryTransport(bus), "sb")
    service = Service(ServiceSpec("vision", inputs={}, outputs=[keys.FACE_PERCEPTS]), MemoryTransport(bus), "sb",
                      options=SIM_CLOCK)
    busy = threading.Event()
    busy.set()
    service.busy_while(busy.is_set)
    barrier = StepBarrier(sim.transport, "sb", ["vision"], lambda: sim.counts)
    threads = run_all([service])
    try:
        wait_alive(barrier, {"vision"})
        sim.tick(EPOCH)
        assert barrier.wait(EPOCH, 0.3, lambda: None, lambda: False) == ["vision (no acknowledgement of this tick)"]
        service.publish(keys.FACE_PERCEPTS, m.FacePercepts(stamp_ns=EPOCH))  # the link's thread publishes
        busy.clear()
        service.wake()
        assert barrier.wait(EPOCH, 10.0, lambda: None, lambda: False) == []
        assert barrier.latest["vision"].published == {"percept/faces": 1}
    finally:
        stop_all([service], threads)
        barrier.close()


def test_timers_run_in_simulated_time_before_the_tick_is_acknowledged():
    """On the sim clock a service's timers are on the sim clock: a 50 ms timer runs at the ticks
    50 ms apart, however long the wall-clock gaps, and its publication is in that tick's
    acknowledgement (no timer has to be switched off for a lockstep run)."""
    bus = MemoryBus()
    sim = Publisher(MemoryTransport(bus), "sb")
    service = Service(ServiceSpec("vision", outputs=[keys.FACE_PERCEPTS]), MemoryTransport(bus), "sb",
                      options=SIM_CLOCK)
    fired: list[int] = []

    def timer(s: Service) -> None:
        fired.append(s.now_ns())
        s.publish(keys.FACE_PERCEPTS, m.FacePercepts(stamp_ns=s.now_ns()))
    service.every(0.05, timer)
    barrier = StepBarrier(sim.transport, "sb", ["vision"], lambda: sim.counts)
    threads = run_all([service])
    try:
        wait_alive(barrier, {"vision"})
        for k in range(11):  # ticks every 10 ms of sim time, each settled before the next
            sim.tick(EPOCH + k * 10_000_000)
            assert barrier.wait(EPOCH + k * 10_000_000, 10.0, lambda: None, lambda: False) == []
            assert barrier.latest["vision"].published.get("percept/faces", 0) == len(fired)
    finally:
        stop_all([service], threads)
        barrier.close()
    # set before any tick, the timer counts from the first one (sim time jumps from 0 to the epoch)
    assert fired == [EPOCH + 50_000_000, EPOCH + 100_000_000]
    assert service.timer_ns() == EPOCH + 100_000_000


def test_a_service_not_on_the_sim_clock_and_the_simulator_itself_send_no_acknowledgement():
    bus = MemoryBus()
    heard: list[str] = []
    MemoryTransport(bus).subscribe(keys.STEP_DONE.key("sb"), lambda k, p: heard.append(k))
    services = [Service(ServiceSpec("base"), MemoryTransport(bus), "sb"),
                Service(ServiceSpec("sim", lockstep_ack=False), MemoryTransport(bus), "sb", options=SIM_CLOCK),
                Service(ServiceSpec("anchoring"), MemoryTransport(bus), "sb", options=SIM_CLOCK)]
    done = threading.Event()
    MemoryTransport(bus).subscribe(keys.STEP_DONE.key("sb"), lambda k, p: done.set())
    threads = run_all(services)
    try:
        assert done.wait(10.0)
    finally:
        stop_all(services, threads)
    assert heard and all(k == keys.STEP_DONE.key("sb") for k in heard)
    assert len(heard) == 1  # anchoring's first acknowledgement; base (system clock) and sim send none


def test_a_restarted_service_starts_from_what_was_published_before_it():
    bus = MemoryBus()
    sim = Publisher(MemoryTransport(bus), "sb")
    barrier = StepBarrier(sim.transport, "sb", ["base"], lambda: sim.counts)
    token = MemoryTransport(bus).declare_liveliness(keys.liveliness("sb", "base"))
    ack = lambda inc, n: sim.transport.publish(keys.STEP_DONE.key("sb"), encode(m.StepDone(  # noqa: E731
        stamp_ns=EPOCH, service="base", incarnation=inc, consumed={"sensor/laser/scan": n})))
    barrier.begin()
    sim.scan(EPOCH)
    sim.scan(EPOCH)
    ack(1, 1)
    with barrier.cond:
        assert barrier.waiting_for(EPOCH) == ["base (consumed sensor/laser/scan 1 of 2)"]
    ack(2, 0)  # a new process: it never received the two scans
    with barrier.cond:
        assert barrier.waiting_for(EPOCH) == []
    sim.scan(EPOCH)
    with barrier.cond:
        assert barrier.waiting_for(EPOCH) == ["base (consumed sensor/laser/scan 0 of 1)"]
    token.close()  # gone: not waited for
    with barrier.cond:
        assert barrier.waiting_for(EPOCH) == []
    barrier.close()


# ---------------------------------------------------------------- the simulator


def sim_settings(tmp_path: Path, robot: str):
    from anchorbot.common.settings import load_settings
    from anchorbot.services.sim.service import SimSettings

    cfg = tmp_path / "sim.toml"
    cfg.write_text(f'[robot]\nname = "{robot}"\n[sim]\nmode = "lockstep"\ncan_interface = "virtual"\n'
                   f'can_channel = "sb-{uuid.uuid4().hex}"\nvisca_port = 0\nduration_s = 0.02\n'
                   f'lockstep_timeout_s = 0.2\nfaces = "placeholder"\ncamera_rate_hz = 40.0\n')
    return load_settings(SimSettings, cfg, env={})


def test_the_simulator_waits_on_the_barrier_only_and_names_the_service_that_never_acknowledges(tmp_path, caplog):
    from anchorbot.services.sim.service import build

    robot = f"sb{uuid.uuid4().hex[:6]}"
    bus = MemoryBus()
    others = MemoryTransport(bus)
    token = others.declare_liveliness(keys.liveliness(robot, "vision"))  # a lockstep service that is mute
    service = build(sim_settings(tmp_path, robot), MemoryTransport(bus))
    # what the sim listens to: the acknowledgements, nothing any service publishes (as the graph says)
    heard = {sub.key_expr for sub in bus.subscribers}
    assert heard == {keys.STEP_DONE.key(robot)}
    assert {keys.STEP_DONE.suffix} == set(system_graph.load().subscribes("sim"))
    with caplog.at_level(logging.WARNING, logger="anchorbot.services.sim.service"):
        thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
        thread.start()
        assert service.simulator.finished.wait(30.0)
        thread.join(10.0)
    token.close()
    sim = service.simulator
    assert sim.steps >= 2 and set(sim.timeouts) == {"vision"}, sim.timeouts
    assert "lockstep timeouts {'vision': " in sim.summary()
    assert any("waiting for vision (no acknowledgement of this tick)" in r.getMessage() for r in caplog.records)


def test_the_simulator_names_no_topic_of_another_service():
    """No per-service knowledge in services/sim/: the only keys it names are the ones it publishes
    and the barrier's (the lockstep gate named the leg and face percepts, the anchors, the velocity
    and pan-tilt commands, the odometry and pan-tilt state, and counted them per stamp)."""
    own = {"SIM_CLOCK", "LASER_SCAN", "CAMERA_IMAGE", "GROUND_TRUTH"}
    named: set[str] = set()
    for path in (ROOT / "services" / "sim").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "keys" \
                    and node.attr.isupper():
                named.add(node.attr)
    assert named - own <= {"STEP_DONE"}, named - own
