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
  with [runtime].clock = "sim". Every step publishes a ClockTick before anything else of that step.
  The gate (each wait only while its producer holds its liveliness token, keys.liveliness):

  1. Sampling (the base's state reaches everyone at sim times, never at wall times). On the first
     step of every lockstep_sample_period_s (= [base].lockstep_sample_period_s; the grid index
     stamp // period changes; services/base/service.py LockstepSampler uses the same rule) the sim
     holds until the base's ODOMETRY and PAN_TILT_STATE stamped with this tick have arrived: the
     base, on that tick, sends one SYNC (the drives, frozen, answer) and has the camera inquired
     over VISCA (the camera server's thread answers with the head at this tick). The base also
     samples the odometry at every scan's stamp before its leg percepts (the sim waits for those
     anyway), so poses at scan times are exact, not held from the last tick. (No odometry wait
     while a drive is not enabled, no pan-tilt wait before a VISCA client has talked to the
     camera; time 0 waits for the camera.)
  2. After publishing a scan or an image stamped t (a scan and an image may share a step; the sim
     counts messages per stamp): legs: one LEG_PERCEPTS stamped t; faces: one FACE_PERCEPTS stamped
     t; then (anchoring alive) as many PERSON_ANCHORS and ANCHOR_OF_INTEREST stamped t as percept
     messages of t so far.
  3. The base's answers (services/base/motion_control.py): the base answers every scan (lockstep,
     lockstep_velocity_per_scan) and every anchor of interest with exactly one VelocityCommand,
     follow or stop, with responds_to_ns = that input's stamp. The sim waits for (scans at t) +
     (anchors of interest at t) answers with responds_to_ns == t, then for both drive emulators to
     hold the last one's wheel targets exactly (v, omega -> wheel speeds clipped together to
     max_wheel_speed_mps -> counts/s: common/differential_drive.py, the master's own conversion). Policy lockstep_velocity: "auto" (once the base
     has published any VelocityCommand), "always" (the experiment), "never". No drive wait while
     a drive is not in OPERATION ENABLED.
  4. If a PAN_TILT_COMMAND stamped >= t has arrived (anchoring publishes it before the anchors, so
     it is here once the anchor of interest is) and a VISCA client has talked to the camera: until
     the camera's target is exactly that command.

  Ordering: the sim and every service on the sim clock receive through ONE Zenoh subscription
  (common/runtime.py), so one publisher's messages keep their order across keys (odometry before
  the leg percepts after it, a tick before the scan after it); and across processes the order of
  cause and effect holds only if all traffic goes through one path: tools/eval/experiment.py runs every
  process as a Zenoh client of one hub (in a peer mesh, the base's odometry could reach anchoring
  after the faces of an image the sim took once it had that odometry). Each wait gives up after
  lockstep_timeout_s of wall time (counted per kind in Health.detail, "lockstep timeouts", and
  logged), so a dead or slow service does not hang the sim. While waiting the drives' heartbeats
  and the VISCA server keep running on wall time (CAN safety is wall-clock in both modes).
  The hash seed does not matter (tests/test_determinism.py: PYTHONHASHSEED 1, 2 and random give the
  same bus); the wall-clock CAN heartbeat limits do: lockstep runs use 5 s (tools/eval/experiment.py).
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

from anchorbot.common import keys, visca
from anchorbot.common import messages as m
from anchorbot.common.cia402 import DriveState
from anchorbot.common.codec import CodecError, decode
from anchorbot.common.differential_drive import wheel_targets_cps
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec
from anchorbot.common.settings import Section, service_settings
from anchorbot.common.transport import Transport, TransportClosedError
from anchorbot.services.sim import camera_geometry as cg
from anchorbot.services.sim.drive_emulator import DriveEmulator
from anchorbot.services.sim.laser_model import LaserParams
from anchorbot.services.sim.robot_model import RobotParams, WheelCommand
from anchorbot.services.sim.visca_camera import PanTiltDevice, ViscaCameraServer
from anchorbot.services.sim.world import World, WorldConfig

log = logging.getLogger(__name__)
NAME = "sim"
WAIT_KINDS = ("odometry", "pan_tilt_state", "legs", "faces", "anchors", "interest", "velocity", "drives",
              "pan_tilt")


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
    lockstep_velocity: Literal["auto", "always", "never"] = "auto"
    lockstep_velocity_per_scan: bool = Field(True, description="the base also answers every scan with a command "
                                                               "(services/base/motion_control.py)")
    lockstep_sample_period_s: float = Field(0.05, ge=0.0, le=1.0, description=(
        "lockstep: hold the first step of every period until the base's odometry and pan-tilt state of "
        "it arrived; must be [base].lockstep_sample_period_s; 0 = do not wait (a base stand-in)"))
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


def expected_wheel_targets(cmd: m.VelocityCommand, g: RobotGeometry) -> tuple[int, int]:
    """The counts/s the base's master sends for cmd on the robot `g` (common/differential_drive.py, the
    master's own conversion)."""
    return wheel_targets_cps(cmd.linear_mps, cmd.angular_radps, wheel_radius_m=g.wheel_radius_m,
                             wheel_base_m=g.wheel_base_m, counts_per_rev=g.counts_per_rev,
                             max_wheel_speed_mps=g.max_wheel_speed_mps)


class Downstream:
    """What the lockstep gate hears from the services (transport threads): newest output stamps,
    the last velocity and pan-tilt commands, and who holds a liveliness token."""

    def __init__(self, transport: Transport, robot: str):
        self.cond = threading.Condition()
        self.alive: set[str] = set()
        self.stamps: dict[str, int] = {"legs": -1, "faces": -1, "anchors": -1, "interest": -1, "velocity": -1,
                                       "odometry": -1, "pan_tilt_state": -1}
        #: messages per stamp (legs, faces, anchors, interest): one per percept message of a step
        self.counts: dict[str, collections.Counter] = {k: collections.Counter()
                                                       for k in ("legs", "faces", "anchors", "interest")}
        self.velocity: m.VelocityCommand | None = None
        #: the base's answers by the stamp of the input they answer (responds_to_ns), in arrival order
        self.answers: dict[int, list[m.VelocityCommand]] = collections.defaultdict(list)
        self.interest: m.AnchorOfInterest | None = None
        self.pan_tilt: m.PanTiltCommand | None = None
        self.rejected = 0
        self._subs = [transport.subscribe_liveliness(keys.liveliness_all(robot), self._on_alive)]
        # one subscription for all: each Zenoh subscriber has a callback thread of its own, so
        # only one keeps a publisher's order across keys (anchoring's pan-tilt command, then its
        # anchor of interest; the base's answers in the order it sent them)
        self._topics = {topic.key(robot): (name, topic) for name, topic in (
            ("legs", keys.LEG_PERCEPTS), ("faces", keys.FACE_PERCEPTS), ("anchors", keys.PERSON_ANCHORS),
            ("interest", keys.ANCHOR_OF_INTEREST), ("velocity", keys.VELOCITY_COMMAND),
            ("pan_tilt", keys.PAN_TILT_COMMAND), ("odometry", keys.ODOMETRY),
            ("pan_tilt_state", keys.PAN_TILT_STATE))}
        self._subs.append(transport.subscribe(keys.robot_prefix(robot) + "/**", self._on_any))

    def _on_alive(self, key: str, alive: bool) -> None:
        with self.cond:
            (self.alive.add if alive else self.alive.discard)(key.rsplit("/", 1)[-1])
            self.cond.notify_all()

    def _on_any(self, key: str, payload: bytes) -> None:
        entry = self._topics.get(key)
        if entry is not None:
            self._on(entry[0], entry[1], key, payload)

    def _on(self, name: str, topic: keys.Topic, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload, topic.message, key=key)
        except CodecError:
            with self.cond:
                self.rejected += 1
            return
        with self.cond:
            if name == "pan_tilt":
                self.pan_tilt = msg
            else:
                if name == "velocity":
                    self.velocity = msg
                    if msg.responds_to_ns is not None:
                        self.answers[msg.responds_to_ns].append(msg)
                elif name == "interest":
                    self.interest = msg
                if name in self.counts:
                    self.counts[name][msg.stamp_ns] += 1
                self.stamps[name] = max(self.stamps[name], msg.stamp_ns)
            self.cond.notify_all()

    def forget_before(self, stamp_ns: int) -> None:
        """Drop the per-stamp records older than stamp_ns (the gate is done with them)."""
        with self.cond:
            for c in self.counts.values():
                for k in [k for k in c if k < stamp_ns]:
                    del c[k]
            for k in [k for k in self.answers if k < stamp_ns]:
                del self.answers[k]

    def close(self) -> None:
        for sub in self._subs:
            sub.close()


class Simulator:
    """World + drives + camera server + the stepping loop (its own thread) of one run."""

    def __init__(self, section: SimSection, service: Service, downstream: Downstream | None,
                 face_texture=None, geometry: RobotGeometry = PAPER_ROBOT):
        self.s = section
        self.geometry = geometry
        self.service = service
        self.downstream = downstream
        self.world = World(world_config(section, geometry), seed=section.seed,
                           **({"face_texture": face_texture} if face_texture is not None else {}))
        kwargs: dict[str, Any] = {"port": section.can_port} if section.can_interface == "udp_multicast" else {}
        self.bus = can.Bus(interface=section.can_interface, channel=section.can_channel, **kwargs)
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.1
        self.network.connect()
        self.drives = [DriveEmulator(self.network, n, start_thread=False) for n in geometry.node_ids]
        self.camera = ViscaCameraServer(PanTiltDevice(), host=section.visca_host, port=section.visca_port,
                                        start_thread=False, serve_thread=section.mode == "lockstep")
        self.metres_per_count = 2.0 * math.pi * geometry.wheel_radius_m / geometry.counts_per_rev
        self.step_ns = int(round(section.step_s * 1e9))
        self.epoch_ns = section.lockstep_epoch_ns if section.mode == "lockstep" else 0
        self.timeouts = {k: 0 for k in WAIT_KINDS}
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
        period_ns = int(round(section.lockstep_sample_period_s * 1e9))
        self._sample_ns = {"odometry": period_ns, "pan_tilt_state": period_ns}
        self._last_sample: dict[str, int | None] = {"odometry": None, "pan_tilt_state": None}
        self._at: dict[int, list[int]] = {}  # stamp -> [scans, percept messages] published at it (lockstep)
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
        self.sample_gate(stamp)
        if self._due("truth"):
            svc.publish(keys.GROUND_TRUTH, self.world.truth(stamp))
            self.published["truth"] += 1
        if self._due("scan"):
            svc.publish(keys.LASER_SCAN, self.world.scan(stamp))
            self.published["scan"] += 1
            self.gate("scan", stamp)
        if self._due("image"):
            frame = self.world.render(stamp)
            ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.s.jpeg_quality])
            if ok:
                svc.publish(keys.CAMERA_IMAGE, m.CameraImage(
                    stamp_ns=stamp, seq=self._image_seq, width_px=frame.shape[1], height_px=frame.shape[0],
                    jpeg=jpeg.tobytes()))
                self._image_seq += 1
                self.published["image"] += 1
                self.gate("image", stamp)

    # ------------------------------------------------------------------ lockstep
    def _wait(self, kind: str, pred) -> bool:
        """Wait (keeping heartbeats alive) until pred() or lockstep_timeout_s of wall time."""
        ds = self.downstream
        deadline = time.monotonic() + self.s.lockstep_timeout_s
        while True:
            with ds.cond:
                if pred():
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set() or self.service.stopping:
                    break
                ds.cond.wait(min(left, 0.002))
            self.keepalive()
        if not (self._stop.is_set() or self.service.stopping):
            self.timeouts[kind] += 1
            now = time.monotonic()
            if now - self._last_timeout_log > 5.0:
                self._last_timeout_log = now
                log.warning("lockstep: no %s output at sim %.3f s within %.1f s (timeouts so far %s)", kind,
                            self.world.time_ns / 1e9, self.s.lockstep_timeout_s,
                            {k: v for k, v in self.timeouts.items() if v})
        return False

    def sample_gate(self, stamp: int) -> None:
        """Lockstep: on the first step of every sampling period, hold until the base's odometry and
        pan-tilt state sampled at this step's time have arrived (module docstring)."""
        if self.s.mode != "lockstep" or self.downstream is None:
            return
        ds = self.downstream
        with ds.cond:
            base_alive = "base" in ds.alive
        for kind, period_ns in self._sample_ns.items():
            if not period_ns:
                continue
            last = self._last_sample[kind]
            if last is not None and stamp // period_ns <= last // period_ns:
                continue
            self._last_sample[kind] = stamp
            if not base_alive:
                continue
            if kind == "odometry" and any(d.model.state is not DriveState.OPERATION_ENABLED for d in self.drives):
                continue  # the base samples only enabled drives
            if kind == "pan_tilt_state" and self.camera_clients() == 0:
                continue  # no VISCA client: nobody samples the camera
            self._wait(kind, lambda k=kind: ds.stamps[k] >= stamp)

    def gate(self, event: str, stamp: int) -> None:
        """The lockstep protocol of the module docstring for one scan or image stamped `stamp`."""
        if self.s.mode != "lockstep" or self.downstream is None:
            return
        ds = self.downstream
        with ds.cond:
            alive = set(ds.alive)
        producer = "base" if event == "scan" else "vision"
        kind = "legs" if event == "scan" else "faces"
        if producer not in alive:
            return
        if len(self._at) > 64:  # forget the stamps the gate is done with
            old = sorted(self._at)[:-8]
            for k in old:
                del self._at[k]
            ds.forget_before(old[-1] + 1)
        at = self._at.setdefault(stamp, [0, 0])
        at[0] += event == "scan"
        at[1] += 1  # percept messages of this stamp (a scan and an image may share a step)
        self._wait(kind, lambda: ds.counts[kind][stamp] >= 1)
        policy = self.s.lockstep_velocity
        wait_velocity = "base" in alive and (policy == "always" or (policy == "auto" and ds.velocity is not None))
        answers = at[0] if self.s.lockstep_velocity_per_scan else 0
        if "anchoring" in alive:
            n = at[1]
            self._wait("anchors", lambda: ds.counts["anchors"][stamp] >= n)
            self._wait("interest", lambda: ds.counts["interest"][stamp] >= n)
            answers += n
        if wait_velocity and answers:
            self._wait_velocity(stamp, answers)
        cmd = ds.pan_tilt
        if cmd is not None and cmd.stamp_ns >= stamp and self.camera_clients() > 0:
            u = self.camera.device.units
            want = (u.pan_to_units(cmd.pan_rad), u.tilt_to_units(cmd.tilt_rad))
            self._wait("pan_tilt", lambda: self._camera_target_is(want))

    def _wait_velocity(self, stamp: int, n: int) -> None:
        """n VelocityCommands answering inputs stamped `stamp` (responds_to_ns), then the drives
        holding the last one's targets (the base sends on CAN before it publishes the command)."""
        ds = self.downstream
        if self._wait("velocity", lambda: len(ds.answers.get(stamp, ())) >= n):
            self._wait("drives", lambda: self._drives_hold(expected_wheel_targets(ds.answers[stamp][-1], self.geometry)))

    def _drives_hold(self, want: tuple[int, int]) -> bool:
        """Exactly: a +-1 count tolerance would pass before a command one count off the last arrived."""
        if any(d.model.state is not DriveState.OPERATION_ENABLED for d in self.drives):
            return True
        return all(d.model.target_velocity_cps == w for d, w in zip(self.drives, want))

    def _camera_target_is(self, want: tuple[int, int]) -> bool:
        self.camera.poll(0.0)  # serve the base's VISCA datagram if it is there
        dev = self.camera.device
        target = dev._target if dev._target is not None else (dev.pan_units, dev.tilt_units)
        return target[0] == want[0] and target[1] == want[1]  # exactly, as the drives

    def camera_clients(self) -> int:
        return getattr(self.camera, "datagrams", 0)

    def wait_for_start(self) -> None:
        """Lockstep: hold time 0 until the listed services are alive (and, with base, the drives enabled
        and, if pan-tilt states are sampled, the camera contacted over VISCA)."""
        wanted = set(self.s.lockstep_start_services)
        if self.s.mode != "lockstep" or not wanted or self.downstream is None:
            return
        ds = self.downstream
        deadline = time.monotonic() + self.s.lockstep_start_timeout_s
        log.info("lockstep: waiting for %s before time 0", sorted(wanted))
        while time.monotonic() < deadline and not self.service.stopping:
            with ds.cond:
                ready = wanted <= ds.alive
            if ready and ("base" not in wanted or (
                    all(d.model.state is DriveState.OPERATION_ENABLED for d in self.drives)
                    and (not self._sample_ns["pan_tilt_state"] or self.camera_clients() > 0))):
                log.info("lockstep: %s alive, starting", sorted(wanted))
                return
            self.keepalive()
            time.sleep(0.002)
        log.warning("lockstep: %s not all alive after %.0f s; starting anyway (alive: %s)", sorted(wanted),
                    self.s.lockstep_start_timeout_s, sorted(ds.alive))

    # ------------------------------------------------------------------ loop
    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        s = self.s
        try:
            self.wait_for_start()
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
        if self.downstream is not None:
            self.downstream.close()
        for d in self.drives:
            d.close()
        self.camera.close()
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
        self.bus.shutdown()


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
                                                 keys.GROUND_TRUTH])
    service = SimService(spec, transport, settings.robot.name, options=RuntimeOptions.from_settings(settings))
    downstream = Downstream(transport, settings.robot.name) if section.mode == "lockstep" else None
    service.simulator = Simulator(section, service, downstream, face_texture=load_face_texture(section),
                                  geometry=settings.robot.geometry)
    return service
