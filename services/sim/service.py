"""The simulator service: runs the World and stands in for the robot's hardware on the real wires.

What it serves: the two CiA 402 wheel drives on the CAN bus (DriveEmulator, stepped with the sim's
dt; the robot moves from the drives' actual wheel velocities, so the base's odometry comes from
encoders as on the robot), the pan-tilt camera over VISCA over IP (ViscaCameraServer polled with
the sim's dt; its head angles are the renderer's), and on Zenoh LASER_SCAN (4.6 Hz), CAMERA_IMAGE
(JPEG, stamped with the exposure's time), GROUND_TRUTH and the sim clock (SIM_CLOCK, every step).
It publishes neither odometry nor pan-tilt state: the base service reads those from the hardware.

Modes ([sim].mode):

- "realtime": world steps of step_s paced by the wall clock; stamps are wall time (epoch = the
  system clock at start + sim time; when the world falls more than 0.5 s behind, the epoch moves
  on by the time not made up), so the other services keep [runtime].clock = "system".
- "lockstep": as fast as the services keep up, the same result on every run (bit-exact for the same
  seed). Sim time starts at lockstep_epoch_ns and advances in fixed steps of step_s; services run
  with [runtime].clock = "sim". Every step publishes a ClockTick before anything else of that step,
  then the ground truth, a scan and an image when due, and after each of them waits at the step
  barrier (common/step_barrier.py): until every lockstep service (the system graph's publishers of
  lockstep/done that hold their liveliness token) has acknowledged the tick and consumed everything
  published so far, transitively (the base's leg percepts of the scan, anchoring's anchors of them,
  the base's velocity command answering the anchor of interest, ...). The sim knows neither who
  publishes what nor how many: the services' runtimes count it (common/runtime.py). A service's
  work on the hardware links is inside its acknowledgement: the base samples odometry (one SYNC,
  answered by the frozen drives) and the pan-tilt camera (its link is busy until the VISCA reply
  came) on the tick, and sends wheel targets and pan-tilt moves (acknowledged by the camera server)
  before it acknowledges. CAN frames carry no acknowledgement, so after a barrier at which a
  service published anything the sim drains its CAN bus: it sends a marker frame on a second
  connection and waits until its own bus has delivered it, i.e. every frame sent before (the
  base's wheel targets) has reached the drive emulators.

  Start: time 0 waits for lockstep_start_services' liveliness tokens (with "base", also for both
  drives enabled). Ordering: the sim and every service on the sim clock receive through ONE Zenoh
  subscription (common/runtime.py), so one publisher's messages keep their order across keys, and
  tools/eval/experiment.py runs every process as a Zenoh client of one hub. Each wait gives up after
  lockstep_timeout_s of wall time, counted per service that held it up in Health.detail ("lockstep
  timeouts") and logged with the reason, so a dead or slow service does not hang the sim. While
  waiting the drives' heartbeats and the VISCA server keep running on wall time (CAN safety is
  wall-clock in both modes). The hash seed does not matter (tests/test_determinism.py: PYTHONHASHSEED
  1, 2 and random give the same bus); the wall-clock CAN heartbeat limits do: lockstep runs use 5 s
  (tools/eval/experiment.py).
"""
from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import replace
from typing import Any, Literal

import can
import canopen
import cv2
from pydantic import Field, model_validator

from anchorbot.common import keys, system_graph, visca
from anchorbot.common import messages as m
from anchorbot.common.cia402 import DriveState
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec
from anchorbot.common.settings import Section, service_settings
from anchorbot.common.step_barrier import StepBarrier
from anchorbot.common.transport import Transport, TransportClosedError
from anchorbot.services.sim import camera_geometry as cg
from anchorbot.services.sim.drive_emulator import DriveEmulator
from anchorbot.services.sim.laser_model import LaserParams
from anchorbot.services.sim.robot_model import RobotParams, WheelCommand
from anchorbot.services.sim.visca_camera import PanTiltDevice, ViscaCameraServer
from anchorbot.services.sim.world import World, WorldConfig

log = logging.getLogger(__name__)
NAME = "sim"
CAN_MARKER_ID = 0x7A0  # the lockstep CAN drain's marker frame: a COB-ID no CANopen service uses


class SimSection(Section):
    """[sim] in the settings file. The CAN bus must match the base service's [base.can]; the robot's body
    (wheels, encoders, node ids, laser, camera) is [robot.geometry], shared with the base."""

    setup: Literal["setup1", "setup2", "setup3"] = "setup1"
    seed: int = Field(0, ge=0, description="draws P1's speed, gaze and route variation")
    mode: Literal["realtime", "lockstep"] = "realtime"
    step_s: float = Field(0.01, gt=0.0, le=0.05, description="world step (drives, robot, people, head)")
    duration_s: float = Field(0.0, ge=0.0, description="simulated seconds to run; 0 = until stopped")
    stop_when_done: bool = Field(False, description="stop once P1 has left through the door")
    camera_width_px: int = 189
    camera_height_px: int = 139
    camera_rate_hz: float = Field(10.0, gt=0.0, le=40.0, description="up to 40 (load tests: 10x the paper's 3.1)")
    jpeg_quality: int = Field(90, ge=10, le=100)
    laser_rate_hz: float = Field(4.6, gt=0.0, le=50.0)
    truth_rate_hz: float = Field(10.0, gt=0.0, le=100.0)
    extra_people: int = Field(0, ge=0, le=40, description="a crowded scene: this many more people standing or "
                                                          "wandering at seeded places (setups unchanged)")
    can_interface: str = Field("udp_multicast", description="python-can interface (udp_multicast, virtual, socketcan)")
    can_channel: str = Field("239.74.163.2", description="multicast group for udp_multicast")
    can_port: int = Field(43113, ge=1, le=65535, description="UDP port (udp_multicast only)")
    visca_host: str = "127.0.0.1"
    visca_port: int = Field(visca.VISCA_IP_PORT, ge=0, le=65535, description="VISCA over IP UDP port; 0 = free")
    lockstep_epoch_ns: int = Field(1_000_000_000_000_000_000, ge=0, description="sim time 0 in lockstep stamps")
    lockstep_timeout_s: float = Field(10.0, gt=0.0, le=60.0, description="wall-clock limit of each wait")
    lockstep_start_services: list[str] = Field(
        default_factory=list, description="lockstep: services whose liveliness token the sim waits for "
                                          "before time 0 (with 'base', also for both drives enabled)")
    lockstep_start_timeout_s: float = Field(30.0, gt=0.0)
    faces: Literal["photo", "eigenface", "placeholder"] = Field(
        "photo", description="face textures: real photos of people the face model never saw "
                             "(common/face_split.py; eigenface when the photos are absent), the shipped "
                             "eigenface model's reconstructions (services/sim/face_texture.py) or the "
                             "procedural placeholder")

    @model_validator(mode="after")
    def _resolution(self) -> "SimSection":
        if (self.camera_width_px, self.camera_height_px) not in cg.RESOLUTIONS.values():
            raise ValueError(f"camera {self.camera_width_px}x{self.camera_height_px} is not one of "
                             f"{', '.join(cg.RESOLUTIONS)}")
        return self


SimSettings = service_settings(NAME, SimSection)


def world_config(s: SimSection, g: RobotGeometry = PAPER_ROBOT) -> WorldConfig:
    """The world of the settings on the robot `g` ([robot.geometry]). The drives ramp the wheels, so the
    robot model's own acceleration limits are lifted: the robot moves at the drives' mean wheel speed
    of each step."""
    robot = replace(RobotParams(), wheel_radius_m=g.wheel_radius_m, wheel_base_m=g.wheel_base_m,
                    max_wheel_mps=g.max_wheel_speed_mps, max_linear_mps=g.max_wheel_speed_mps,
                    max_angular_radps=2.0 * g.max_wheel_speed_mps / g.wheel_base_m,
                    max_linear_accel_mps2=1e6, max_angular_accel_radps2=1e6,
                    laser_x_m=g.laser.x_m, laser_y_m=g.laser.y_m, laser_yaw_rad=g.laser.yaw_rad,
                    laser_z_m=g.laser_height_m, camera_x_m=g.camera_x_m, camera_z_m=g.camera_height_m)
    return WorldConfig(setup=s.setup, laser=replace(LaserParams(), rate_hz=s.laser_rate_hz),
                       camera=cg.CameraParams(s.camera_width_px, s.camera_height_px), robot=robot,
                       extra_people=s.extra_people)


class Simulator:
    """World + drives + camera server + the stepping loop (its own thread) of one run."""

    def __init__(self, section: SimSection, service: Service, barrier: StepBarrier | None,
                 face_texture=None, geometry: RobotGeometry = PAPER_ROBOT):
        self.s = section
        self.geometry = geometry
        self.service = service
        self.barrier = barrier
        self.world = World(world_config(section, geometry), seed=section.seed,
                           **({"face_texture": face_texture} if face_texture is not None else {}))
        kwargs: dict[str, Any] = {"port": section.can_port} if section.can_interface == "udp_multicast" else {}
        self.bus = can.Bus(interface=section.can_interface, channel=section.can_channel, **kwargs)
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.1
        self.network.connect()
        self._marker = threading.Condition()
        self._marker_sent = self._marker_seen = 0
        self._marker_bus = None  # a second connection to the bus, for the drain's marker (lockstep)
        if section.mode == "lockstep":
            self._marker_bus = can.Bus(interface=section.can_interface, channel=section.can_channel, **kwargs)
            self.network.subscribe(CAN_MARKER_ID, self._on_marker)
        self._drained_at = -1  # services' publications counted at the last CAN drain
        self.drives = [DriveEmulator(self.network, n, start_thread=False) for n in geometry.node_ids]
        self.camera = ViscaCameraServer(PanTiltDevice(), host=section.visca_host, port=section.visca_port,
                                        start_thread=False, serve_thread=section.mode == "lockstep")
        self.metres_per_count = 2.0 * math.pi * geometry.wheel_radius_m / geometry.counts_per_rev
        self.step_ns = int(round(section.step_s * 1e9))
        self.epoch_ns = section.lockstep_epoch_ns if section.mode == "lockstep" else 0
        self.timeouts: dict[str, int] = collections.Counter()  # per service that held a barrier up
        self.steps = 0
        self.published = {"scan": 0, "image": 0, "truth": 0}
        self.wall_s = 0.0
        self._wall_last = time.monotonic()
        self._last_timeout_log = 0.0
        self._next = {"scan": 0, "image": 0, "truth": 0}
        self._periods = {"scan": 1e9 / section.laser_rate_hz, "image": 1e9 / section.camera_rate_hz,
                         "truth": 1e9 / section.truth_rate_hz}
        self._counts = {"scan": 0, "image": 0, "truth": 0}
        self._image_seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-loop")
        self.finished = threading.Event()
        log.info("sim %s, %s, seed %d: CAN %s %s:%s nodes %s, VISCA udp %s:%d, camera %dx%d at %.1f Hz",
                 section.mode, section.setup, section.seed, section.can_interface, section.can_channel,
                 section.can_port, geometry.node_ids, self.camera.host, self.camera.port,
                 section.camera_width_px, section.camera_height_px, section.camera_rate_hz)

    # ------------------------------------------------------------------ time
    def stamp(self) -> int:
        return self.epoch_ns + self.world.time_ns

    def _wall_dt(self) -> float:
        now = time.monotonic()
        dt, self._wall_last = now - self._wall_last, now
        return dt

    def keepalive(self) -> None:
        """Heartbeats and VISCA on wall time without moving the world (lockstep waits)."""
        wall = self._wall_dt()
        for d in self.drives:
            d.step(0.0, wall)
        self.camera.poll(0.0)

    def step(self) -> None:
        """One world step: drives ramp and count, the robot moves at their mean wheel speeds, the
        head moves at its VISCA speed, people walk."""
        dt = self.s.step_s
        wall = self._wall_dt() if self.s.mode == "lockstep" else dt
        p0 = [d.model.position_counts for d in self.drives]
        for d in self.drives:
            d.step(dt, wall)
        left, right = ((d.model.position_counts - p) * self.metres_per_count / dt for d, p in zip(self.drives, p0))
        self.camera.poll(dt)
        dev, lim = self.camera.device, self.world.config.pan_tilt
        pan = min(max(dev.pan_rad, lim.pan_min_rad), lim.pan_max_rad)
        tilt = min(max(dev.tilt_rad, lim.tilt_min_rad), lim.tilt_max_rad)
        self.world.pan_tilt = cg.PanTilt(pan, tilt, pan, tilt)
        self.world.step(dt, WheelCommand(left, right))
        self.steps += 1

    # ------------------------------------------------------------------ sensors
    def _due(self, what: str) -> bool:
        if self.world.time_ns + self.step_ns // 2 < self._next[what]:
            return False
        self._counts[what] += 1
        self._next[what] = int(round(self._counts[what] * self._periods[what]))
        return True

    def events(self) -> None:
        svc, stamp = self.service, self.stamp()
        svc.publish(keys.SIM_CLOCK, m.ClockTick(stamp_ns=stamp))
        self.settle(stamp)
        if self._due("truth"):
            svc.publish(keys.GROUND_TRUTH, self.world.truth(stamp))
            self.published["truth"] += 1
            self.settle(stamp)
        if self._due("scan"):
            svc.publish(keys.LASER_SCAN, self.world.scan(stamp))
            self.published["scan"] += 1
            self.settle(stamp)
        if self._due("image"):
            frame = self.world.render(stamp)
            ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.s.jpeg_quality])
            if ok:
                svc.publish(keys.CAMERA_IMAGE, m.CameraImage(
                    stamp_ns=stamp, seq=self._image_seq, width_px=frame.shape[1], height_px=frame.shape[0],
                    jpeg=jpeg.tobytes()))
                self._image_seq += 1
                self.published["image"] += 1
                self.settle(stamp)

    # ------------------------------------------------------------------ lockstep
    def settle(self, stamp: int) -> None:
        """Lockstep: wait at the step barrier (module docstring), then drain the CAN bus if any
        service published something since the last drain."""
        if self.s.mode != "lockstep" or self.barrier is None:
            return
        holding = self.barrier.wait(stamp, self.s.lockstep_timeout_s, self.keepalive,
                                    lambda: self._stop.is_set() or self.service.stopping)
        if holding and not (self._stop.is_set() or self.service.stopping):
            self._timed_out(holding)
        activity = self.barrier.service_publications()
        if activity != self._drained_at:
            self._drained_at = activity
            if not self.drain_can():
                self._timed_out(["the CAN bus (its marker frame did not come back)"])

    def _timed_out(self, holding: list[str]) -> None:
        for what in holding:
            self.timeouts[what.split(" ", 1)[0]] += 1
        now = time.monotonic()
        if now - self._last_timeout_log > 5.0:
            self._last_timeout_log = now
            log.warning("lockstep: sim %.3f s not settled within %.1f s, waiting for %s (timeouts so far %s)",
                        self.world.time_ns / 1e9, self.s.lockstep_timeout_s, "; ".join(holding),
                        dict(self.timeouts))

    def drain_can(self) -> bool:
        """Every CAN frame sent before now has reached the drive emulators: a marker frame sent on a
        second connection comes back through the emulators' bus after them (one socket, in order)."""
        if self._marker_bus is None:
            return True
        self._marker_sent += 1
        want = self._marker_sent
        self._marker_bus.send(can.Message(arbitration_id=CAN_MARKER_ID, data=want.to_bytes(8, "little"),
                                          is_extended_id=False))
        deadline = time.monotonic() + self.s.lockstep_timeout_s
        with self._marker:
            while self._marker_seen < want:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set() or self.service.stopping:
                    return self._marker_seen >= want
                self._marker.wait(min(left, 0.002))
        return True

    def _on_marker(self, can_id, data, timestamp) -> None:  # the CAN notifier thread
        with self._marker:
            self._marker_seen = max(self._marker_seen, int.from_bytes(bytes(data), "little"))
            self._marker.notify_all()

    def camera_clients(self) -> int:
        return getattr(self.camera, "datagrams", 0)

    def wait_for_start(self) -> None:
        """Lockstep: hold time 0 until the listed services are alive (and, with base, the drives enabled
        and, if pan-tilt states are sampled, the camera contacted over VISCA)."""
        wanted = set(self.s.lockstep_start_services)
        if self.s.mode != "lockstep" or not wanted or self.barrier is None:
            return
        barrier = self.barrier
        deadline = time.monotonic() + self.s.lockstep_start_timeout_s
        log.info("lockstep: waiting for %s before time 0", sorted(wanted))
        while time.monotonic() < deadline and not self.service.stopping:
            with barrier.cond:
                ready = wanted <= barrier.alive
            if ready and ("base" not in wanted or
                          all(d.model.state is DriveState.OPERATION_ENABLED for d in self.drives)):
                log.info("lockstep: %s alive, starting", sorted(wanted))
                return
            self.keepalive()
            time.sleep(0.002)
        with barrier.cond:
            alive = sorted(barrier.alive)
        log.warning("lockstep: %s not all alive after %.0f s; starting anyway (alive: %s)", sorted(wanted),
                    self.s.lockstep_start_timeout_s, alive)

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        s = self.s
        try:
            self.wait_for_start()
            if self.barrier is not None:
                self.barrier.begin()
            if s.mode == "realtime":
                self.epoch_ns = time.time_ns()
            t0 = time.monotonic()
            self._wall_last = t0
            next_report = t0 + 1.0
            pace0, k = t0, 0
            while not (self._stop.is_set() or self.service.stopping):
                self.events()
                if s.duration_s and self.world.time_ns >= s.duration_s * 1e9:
                    log.info("sim: duration %.1f s reached", s.duration_s)
                    break
                if s.stop_when_done and self.world.done:
                    log.info("sim: P1 has left through the door")
                    break
                self.step()
                now = time.monotonic()
                if s.mode == "realtime":
                    k += 1
                    delay = pace0 + k * s.step_s - now
                    if delay > 0:
                        time.sleep(delay)
                    elif delay < -0.5:  # far behind (machine loaded): do not burst to catch up, and
                        # move the epoch by the time not made up, so stamps stay wall time (a sim
                        # falling ever further behind had every percept outside anchoring's stamp
                        # window after a minute of a loaded machine)
                        self.epoch_ns += int(-delay * 1e9)
                        pace0, k = now, 0
                if now >= next_report:
                    next_report = now + 1.0
                    self.wall_s = now - t0
                    self.service.detail = self.summary()
            self.wall_s = time.monotonic() - t0
            self.service.detail = self.summary()
            log.info("sim finished: %s", self.summary())
        except TransportClosedError:
            pass
        except Exception:
            log.exception("sim loop failed")
            self.service.errors += 1
        finally:
            self.finished.set()
            self.service.stop()

    def summary(self) -> str:
        rate = self.steps / self.wall_s if self.wall_s > 0 else 0.0
        t = {k: v for k, v in self.timeouts.items() if v}
        return (f"sim {self.world.time_ns / 1e9:.2f} s, {self.steps} steps in {self.wall_s:.2f} s wall "
                f"({rate:.0f} steps/s), scans {self.published['scan']}, images {self.published['image']}, "
                f"P1 {self.world.guide_state}, lockstep timeouts {t or 0}")

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        if self.barrier is not None:
            self.barrier.close()
        for d in self.drives:
            d.close()
        self.camera.close()
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
        self.bus.shutdown()
        if self._marker_bus is not None:
            self._marker_bus.shutdown()


class SimService(Service):
    """The runtime Service of the sim: starts the loop thread once running, closes the hardware after."""

    simulator: Simulator

    def run(self, install_signals: bool = True) -> int:
        self.after(0.0, lambda s: self.simulator.start(), name="sim-start")
        try:
            return super().run(install_signals)
        finally:
            self.simulator.close()


def load_face_texture(section: SimSection):
    """The renderer's face textures per [sim].faces (the model file is read here, in the shell)."""
    from anchorbot.services.sim.face_photos import load_face_texture as load
    return load(section.faces)


def build(settings, transport: Transport, args=None) -> SimService:
    """Composition: settings (with --setup/--seed/--mode/--duration overrides) -> world, drives, camera."""
    section: SimSection = settings.sim
    overrides = {k: v for k, v in (vars(args) if args is not None else {}).items()
                 if k in ("setup", "seed", "mode", "duration_s", "stop_when_done") and v is not None}
    if overrides:
        section = SimSection(**{**section.model_dump(), **overrides})
    spec = ServiceSpec(NAME, inputs={}, outputs=[keys.SIM_CLOCK, keys.LASER_SCAN, keys.CAMERA_IMAGE,
                                                 keys.GROUND_TRUTH], lockstep_ack=False)
    service = SimService(spec, transport, settings.robot.name, options=RuntimeOptions.from_settings(settings))
    service.simulator = Simulator(section, service, step_barrier(service) if section.mode == "lockstep" else None,
                                  face_texture=load_face_texture(section), geometry=settings.robot.geometry)
    return service


def step_barrier(service: Service) -> StepBarrier:
    """The lockstep barrier over the services the system graph declares as acknowledging ticks,
    counting the sim's own publications from its runtime."""
    graph = system_graph.load()
    acknowledging = [n for n in graph.services() if keys.STEP_DONE.suffix in graph.publishes(n)]
    prefix = keys.robot_prefix(service.robot) + "/"

    def own() -> dict[str, int]:  # dict(): one atomic copy (the sim's thread adds keys)
        return {k[len(prefix):]: n for k, n in dict(service.published).items()}
    return StepBarrier(service.transport, service.robot, acknowledging, own)
