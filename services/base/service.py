"""The base service of pc1: laser -> leg percepts, wheel drives over CAN, odometry, pan-tilt, following.

Inputs: LaserScan on LASER_SCAN (laser driver or simulator; or a recorded scan folder / CARMEN log
replayed at the recorded rate and published on LASER_SCAN as a driver would), AnchorOfInterest
(what to follow), PanTiltCommand (where to look). Outputs: LegPercepts per scan (processing_ns;
the detector's pairs and single legs, or with [base.tracker] enabled one percept per person track of
services/base/leg_tracker.py, fed the odometry pose at the scan's stamp);
Odometry from the wheel encoders at the SYNC rate, stamped with the SYNC; PanTiltState polled over
VISCA (stamp: midpoint of inquiry and reply); VelocityCommand, the follow controller's output as
sent to the drives. A scan the detector refuses (ScanError) is skipped and counted in
Health.rejected; it never stops the service. Health.detail reports drives, camera and follow state;
Health.state is "degraded" while the drives are faulted or not enabled, or the camera is silent.

Lockstep ([runtime].clock = "sim"): sampling follows the simulated time, not wall timers. The
base reads SIM_CLOCK as an input (LockstepSampler) and, on the first tick of every
lockstep_sample_period_s of sim time, sends one SYNC and publishes the odometry of its answer
stamped with that tick, and has the camera inquired and publishes the PanTiltState stamped with
that tick; it also samples the odometry at each scan's stamp before the leg percepts. The sim
holds its time at the step barrier until the base has acknowledged the tick (common/runtime.py,
common/step_barrier.py): the pan-tilt link's work on its own thread (an inquiry, a move) keeps the
base busy until the camera answered, so a sample is the world at its stamp on every run.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterator, Literal

from pydantic import Field, ValidationError, model_validator

from anchorbot.common import keys
from anchorbot.common.clock import Clock
from anchorbot.common.clock_offset import ClockProbe
from anchorbot.common.laser_mount import LaserMount
from anchorbot.common.messages import LaserScan, LegPercept, LegPercepts
from anchorbot.common.robot_geometry import PAPER_ROBOT
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec, make_clock
from anchorbot.common.settings import PROJECT_ROOT, Section, service_settings
from anchorbot.common.transport import Transport
from anchorbot.services.base.drive_link import CanSection, DriveLink
from anchorbot.services.base.follow import FollowParams
from anchorbot.services.base.leg_detection import DEFAULT_PRESET, PRESET_NAMES, LegDetector, LegParams, ScanError
from anchorbot.services.base.leg_model_file import MODEL_PATH, make_detector
from anchorbot.services.base.leg_tracker import LegTracker, LegTrackerParams, scan_points, with_candidate_threshold
from anchorbot.services.base.motion_control import MotionControl
from anchorbot.services.base.pan_tilt_link import PanTiltLink, PtzSection
from anchorbot.services.base.scan_file import ScanSet, read_scans

log = logging.getLogger(__name__)
SERVICE_NAME = "base"


class TrackerSection(LegTrackerParams):
    """[base.tracker]: the leg tracker between the detector and the published percepts."""

    enabled: bool = Field(False, description=(
        "publish a percept per person track (services/base/leg_tracker.py) instead of the detector's "
        "pairs and single legs; off: the paper's percepts (the simulator's experiment)"))

    def params(self) -> LegTrackerParams:
        return LegTrackerParams.model_validate(self.model_dump(exclude={"enabled"}))


class BaseSection(Section):
    """[base] in the settings file."""

    legs: LegParams = Field(default_factory=LegParams,
                            description="leg detector thresholds (paper 6.1); keys set here override the preset's")
    leg_preset: Literal[PRESET_NAMES] = Field(  # type: ignore[valid-type]
        DEFAULT_PRESET, description="leg detector: 'paper' (the paper's rule) or 'learned' (shipped classifier)")
    leg_model: Path = Field(MODEL_PATH, description="learned preset's model file (relative: to the project root)")
    replay_scans: Path | None = Field(None, description="scan folder or CARMEN .log to replay instead of a laser")
    replay_rate: float = Field(1.0, gt=0.0, le=1000.0, description="replay speed; 1.0 = as recorded")
    replay_loop: bool = False
    replay_restamp: bool = Field(True, description="stamp replayed scans with the current time, as a driver")
    can: CanSection = Field(default_factory=CanSection, description="wheel drives (CANopen over python-can)")
    ptz: PtzSection = Field(default_factory=PtzSection, description="pan-tilt camera (VISCA)")
    follow: FollowParams = Field(default_factory=FollowParams, description="follow controller, obstacle avoidance")
    tracker: TrackerSection = Field(default_factory=TrackerSection, description="leg tracker (off by default)")
    laser: LaserMount = Field(default_factory=LaserMount, description=(
        "deprecated alias of [robot.geometry.laser] (the keys set here override it); [base.follow].laser_x_m "
        "is a deprecated alias of x_m"))
    follow_enabled: bool = Field(True, description="false: drives and odometry only, the robot never moves")
    compensate_motion: bool = Field(True, description="move the target from its stamp to now by odometry")
    interest_timeout_s: float = Field(0.5, gt=0.0, le=10.0, description="no anchor of interest this long: stop")
    scan_timeout_s: float = Field(1.0, gt=0.0, le=10.0, description="no laser scan this long: stop")
    watchdog_period_s: float = Field(0.05, gt=0.0, le=1.0, description="how often staleness is checked")
    lockstep_sample_period_s: float = Field(0.05, gt=0.0, le=1.0, description=(
        "lockstep ([runtime].clock = 'sim'): odometry and pan-tilt state every this much sim time (and "
        "the odometry at every scan)"))

    @model_validator(mode="after")
    def _one_laser_x(self) -> "BaseSection":
        if ("laser_x_m" in self.follow.model_fields_set and "x_m" in self.laser.model_fields_set
                and self.follow.laser_x_m != self.laser.x_m):
            raise ValueError(f"[base.follow].laser_x_m = {self.follow.laser_x_m} contradicts [base.laser].x_m = "
                             f"{self.laser.x_m}; set the laser's pose in [base.laser] only (laser_x_m is deprecated)")
        return self

    @property
    def laser_mount(self) -> LaserMount:
        """The laser's pose on the paper's robot with this section's deprecated keys applied (laser_mount_on)."""
        return self.laser_mount_on(PAPER_ROBOT.laser)

    def laser_mount_on(self, laser: LaserMount) -> LaserMount:
        """The laser's pose: `laser` ([robot.geometry.laser]) with the keys the deprecated [base.laser] sets,
        its x from the deprecated [base.follow].laser_x_m when only that is set."""
        update = {k: getattr(self.laser, k) for k in self.laser.model_fields_set}
        if "laser_x_m" in self.follow.model_fields_set and "x_m" not in self.laser.model_fields_set:
            update["x_m"] = self.follow.laser_x_m
        return laser.model_copy(update=update) if update else laser


BaseSettings = service_settings(SERVICE_NAME, BaseSection)
CLOCK_PROBE_PERIOD_S = 1.0  # how often the base pings anchoring's clock
CLOCK_DEADBAND_NS = 2_000_000  # offsets below this are measurement noise on one computer


def make_leg_detector(section: BaseSection) -> LegDetector:
    """The configured preset, with the [base.legs] keys the file sets as overrides."""
    overrides = {k: getattr(section.legs, k) for k in section.legs.model_fields_set}
    model = section.leg_model if section.leg_model.is_absolute() else PROJECT_ROOT / section.leg_model
    return make_detector(section.leg_preset, model, **overrides)


class LegPerception:
    """LASER_SCAN handler: leg percepts of each scan, published on LEG_PERCEPTS.

    The detector works in the laser's frame; percepts are published in the robot frame (axle
    centre, REP 103), moved by the laser's mounting pose `mount` on the base (a float: an x offset
    straight ahead, as before [base.laser]).
    """

    def __init__(self, detector: LegDetector, mount: LaserMount | float = 0.0, tracker: LegTracker | None = None):
        self.detector = detector
        self.mount = mount if isinstance(mount, LaserMount) else LaserMount(x_m=float(mount))
        self.tracker = tracker  # with a tracker: one percept per person track seen in the scan
        self.pose_at = None  # stamp_ns -> base pose (x, y, yaw) in odom or None; None: a standing robot
        self._last_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def to_base_frame(self, percepts: tuple[LegPercept, ...]) -> tuple[LegPercept, ...]:
        """Laser-frame percepts in the base frame: position, bearing, range, covariance rotated by yaw."""
        if self.mount.is_identity:
            return tuple(percepts)
        return tuple(self.mount.percept_to_base(p) for p in percepts)

    def on_scan(self, service: Service, scan: LaserScan) -> None:
        t0 = service.clock.monotonic_ns()
        try:
            percepts = self.detector.detect(scan, self._laser_pose(scan.stamp_ns)) if self.tracker is None \
                else self._track(scan)
        except ScanError as exc:
            service.reject(keys.LASER_SCAN.key(service.robot), f"scan {scan.seq} skipped: {exc}")
            return
        if self.tracker is None:
            percepts = self.to_base_frame(percepts)
        service.publish(keys.LEG_PERCEPTS, LegPercepts(
            stamp_ns=scan.stamp_ns, scan_seq=scan.seq, percepts=percepts,
            processing_ns=max(service.clock.monotonic_ns() - t0, 0)))


    def _base_pose(self, stamp_ns: int) -> tuple[float, float, float]:
        """The base's odometry pose at the stamp; without odometry (yet, or older than the history) the
        last pose known, else a standing robot."""
        pose = self.pose_at(stamp_ns) if self.pose_at is not None else None
        if pose is not None:
            self._last_pose = tuple(pose)
        return self._last_pose

    def _laser_pose(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """The laser's odometry pose at the stamp, for a detector with motion columns (else None)."""
        if getattr(self.detector, "motion", None) is None:
            return None
        return self.mount.pose_in_odom(self._base_pose(stamp_ns))

    def _track(self, scan: LaserScan) -> tuple[LegPercept, ...]:
        """Detector -> legs and returns in the base frame -> the tracker at the base pose of the scan's stamp."""
        base = self._base_pose(scan.stamp_ns)
        motion = getattr(self.detector, "motion", None) is not None
        det = self.detector.detect_scan(scan, self.mount.pose_in_odom(base) if motion else None)
        pts = scan_points(scan.ranges_m, scan.angles_rad(), scan.range_min_m, scan.range_max_m)
        return self.tracker.update(scan.stamp_ns, base,
                                   self.mount.scan_points_to_base(det.leg_xy), det.leg_score,
                                   self.mount.scan_points_to_base(pts), (self.mount.x_m, self.mount.y_m))


class ScanReplay:
    """Publishes recorded scans on LASER_SCAN at the recorded intervals divided by `rate`."""

    def __init__(self, sets: list[ScanSet], rate: float = 1.0, loop: bool = False, restamp: bool = True,
                 stop_when_done: bool = False, source: str = ""):
        self.sets, self.rate, self.loop, self.restamp = sets, rate, loop, restamp
        self.stop_when_done = stop_when_done
        self.source = source or (sets[0].path if sets else "?")
        self.published = 0
        self.skipped = 0
        self._iter: Iterator[tuple[int, ScanSet]] = self._rows()
        self._seq = 0

    def _rows(self) -> Iterator[tuple[int, ScanSet]]:
        while True:
            for s in self.sets:
                for i in range(s.n_scans):
                    yield i, s
            if not self.loop:
                return

    def start(self, service: Service) -> None:
        service.after(0.0, self._tick, name="scan-replay")

    def _scan(self, i: int, s: ScanSet, now_ns: int) -> LaserScan:
        stamp = now_ns if self.restamp else max(int(round(float(s.stamps_s[i]) * 1e9)), 0)
        return LaserScan(stamp_ns=stamp, seq=self._seq, frame_id=s.frame_id, angle_min_rad=s.angle_min_rad,
                         angle_increment_rad=s.angle_increment_rad, range_min_m=s.range_min_m,
                         range_max_m=s.range_max_m, ranges_m=s.ranges_m[i])

    def _tick(self, service: Service) -> None:
        item = next(self._iter, None)
        if item is None:
            log.info("replay of %s done: %d scans published, %d skipped", self.source, self.published,
                     self.skipped)
            service.detail = f"replay done: {self.published} scans"
            if self.stop_when_done:
                service.after(0.3, lambda s: s.stop(), name="stop-after-replay")  # let the last scan through
            return
        i, s = item
        try:
            service.publish(keys.LASER_SCAN, self._scan(i, s, service.clock.now_ns()))
            self.published += 1
        except ValidationError as exc:  # a recorded row whose geometry the message refuses
            self.skipped += 1
            service.reject(f"replay:{self.source}", f"scan {i} of {s.name}: {exc.errors()[0]['msg']}")
        self._seq += 1
        nxt = self._peek_dt(i, s)
        service.after(nxt / self.rate, self._tick, name="scan-replay")

    @staticmethod
    def _peek_dt(i: int, s: ScanSet) -> float:
        """Recorded interval to the next scan of the same set (the set's mean where unusable)."""
        st = s.stamps_s
        if i + 1 < len(st):
            dt = float(st[i + 1] - st[i])
            if 0.0 < dt < 5.0:
                return dt
        if len(st) > 1 and float(st[-1] - st[0]) > 0:
            return float(st[-1] - st[0]) / (len(st) - 1)
        return 0.1


def grid_index(stamp_ns: int, period_ns: int) -> int:
    """Which sample period of sim time a tick falls in (the sim's gate uses the same rule)."""
    return stamp_ns // period_ns


class LockstepSampler:
    """SIM_CLOCK handler (lockstep): encoder SYNC + odometry and the pan-tilt inquiry on the first
    tick of every sampling period of sim time, stamped with that tick."""

    def __init__(self, drives: DriveLink | None, motion: MotionControl | None, pan_tilt: PanTiltLink | None,
                 odometry_period_s: float, pan_tilt_period_s: float):
        self.drives, self.motion, self.pan_tilt = drives, motion, pan_tilt
        self.odometry_period_ns = int(round(odometry_period_s * 1e9))
        self.pan_tilt_period_ns = int(round(pan_tilt_period_s * 1e9))
        self._last: dict[str, int | None] = {"odometry": None, "pan_tilt": None}
        self.samples = {"odometry": 0, "pan_tilt": 0}

    def _due(self, what: str, stamp_ns: int, period_ns: int) -> bool:
        last = self._last[what]
        if last is not None and grid_index(stamp_ns, period_ns) <= grid_index(last, period_ns):
            return False
        self._last[what] = stamp_ns
        self.samples[what] += 1
        return True

    def on_tick(self, service: Service, tick) -> None:
        t = tick.stamp_ns
        if self.pan_tilt is not None and self._due("pan_tilt", t, self.pan_tilt_period_ns):
            self.pan_tilt.sample(t)  # the VISCA thread inquires while the SYNC goes out
        if self.drives is not None and self._due("odometry", t, self.odometry_period_ns):
            self.sample_odometry(service, t)

    def sample_odometry(self, service: Service, stamp_ns: int) -> None:
        """One encoder sample now, stamped stamp_ns, to the follow controller and ODOMETRY."""
        if self.drives is None:
            return
        odom = self.drives.sample_odometry(stamp_ns)
        if odom is not None:
            if self.motion is not None:
                self.motion.on_odometry(odom)
            service.publish(keys.ODOMETRY, odom)


class BaseService(Service):
    """The runtime Service plus the hardware links it starts with and closes after its loop."""

    motion: MotionControl | None = None
    drives: DriveLink | None = None
    pan_tilt: PanTiltLink | None = None

    def start(self) -> None:
        super().start()
        for link in (self.drives, self.pan_tilt):
            if link is not None:
                link.start()

    def run(self, install_signals: bool = True) -> int:
        try:
            return super().run(install_signals)
        finally:
            if self.motion is not None:
                self.motion.shutdown(self)
            for link in (self.pan_tilt, self.drives):
                if link is not None:
                    link.close()

    def refresh_health(self) -> None:
        """Health.detail and state from the links (called by the watchdog tick)."""
        parts = []
        degraded = False
        if self.drives is not None:
            parts.append(f"drives {self.drives.status}")
            if self.drives.last_fault:
                parts.append(f"last drive fault: {self.drives.last_fault}")
            degraded |= not self.drives.enabled
        if self.pan_tilt is not None:
            parts.append(f"ptz {self.pan_tilt.status}")
            degraded |= self.pan_tilt.status != "ok"
        if self.motion is not None:
            parts.append(f"follow {self.motion.describe()}")
        if parts:
            self.detail = "; ".join(parts)
        if self.state in ("running", "degraded"):
            self.state = "degraded" if degraded else "running"


def build_service(settings: BaseSettings, transport: Transport, clock: Clock | None = None,  # type: ignore[valid-type]
                  replay: ScanReplay | None = None) -> BaseService:
    """The base service on `transport`: leg perception, and (per settings) drives, pan-tilt, following."""
    b: BaseSection = settings.base  # type: ignore[attr-defined]
    options = RuntimeOptions.from_settings(settings)
    clock = clock or make_clock(options)
    lockstep = options.clock == "sim"
    geometry = settings.robot.geometry
    mount = b.laser_mount_on(geometry.laser)
    if "laser_x_m" in b.follow.model_fields_set or b.laser.model_fields_set:
        log.warning("[base.laser] and [base.follow].laser_x_m are deprecated: set the laser's pose as "
                    "[robot.geometry.laser] x_m, y_m, yaw_rad")
    tracker = LegTracker(b.tracker.params()) if b.tracker.enabled else None
    detector = make_leg_detector(b)
    perception = LegPerception(with_candidate_threshold(detector, b.tracker) if tracker else detector, mount, tracker)
    inputs: dict[Any, Any] = {}
    outputs = [keys.LEG_PERCEPTS] + ([keys.LASER_SCAN] if replay is not None else [])
    holder: dict[str, BaseService] = {}
    drives = motion = pan_tilt = None
    if b.can.enabled:
        motion_ref: list[MotionControl] = []
        drives = DriveLink(b.can, clock, on_fault=lambda n, r: motion_ref[0].on_fault(n, r),
                           sync_on_request=lockstep, geometry=geometry)
        motion = MotionControl(b.follow, drives, b.interest_timeout_s, b.scan_timeout_s, b.follow_enabled,
                               b.compensate_motion, mount)
        motion_ref.append(motion)
        perception.pose_at = motion.history.at  # the tracker's pose at each scan's stamp (odometry)
        inputs[keys.ANCHOR_OF_INTEREST] = motion.on_interest
        outputs += [keys.ODOMETRY, keys.VELOCITY_COMMAND]
    else:
        log.warning("[base.can] enabled = false: no wheel drives, no odometry, no velocity output; the "
                    "robot will not move (leg percepts only)")

    sampler: LockstepSampler | None = None

    def on_scan(service: Service, scan: LaserScan) -> None:
        if sampler is not None:  # the pose at the scan's time, before the percepts that need it
            sampler.sample_odometry(service, scan.stamp_ns)
        perception.on_scan(service, scan)
        if motion is not None:
            motion.on_scan(service, scan)

    inputs[keys.LASER_SCAN] = on_scan
    if b.ptz.enabled:
        pan_tilt = PanTiltLink(b.ptz, clock, lambda st: holder["s"].publish(keys.PAN_TILT_STATE, st),
                               triggered=lockstep)
        inputs[keys.PAN_TILT_COMMAND] = lambda service, cmd: pan_tilt.command(cmd)
        outputs.append(keys.PAN_TILT_STATE)
    else:
        log.warning("[base.ptz] enabled = false: no pan-tilt camera; PanTiltCommands are not received")
    if lockstep and (drives is not None or pan_tilt is not None):
        sampler = LockstepSampler(drives, motion, pan_tilt, b.lockstep_sample_period_s, b.lockstep_sample_period_s)
        inputs[keys.SIM_CLOCK] = sampler.on_tick
    spec = ServiceSpec(SERVICE_NAME, inputs=inputs, outputs=outputs, inline=True)  # short handlers (issue 15)
    service = BaseService(spec, transport, settings.robot.name, clock=clock,  # type: ignore[attr-defined]
                          options=RuntimeOptions.from_settings(settings))
    holder["s"] = service
    service.drives, service.motion, service.pan_tilt = drives, motion, pan_tilt
    if lockstep and pan_tilt is not None:  # the step barrier waits for the link's thread too
        service.busy_while(lambda: pan_tilt.busy)
        pan_tilt.on_idle = service.wake
    if drives is not None and motion is not None and sampler is None:
        def poll_odometry(s: Service) -> None:
            odom = drives.poll_odometry()
            if odom is not None:
                motion.on_odometry(odom)
                s.publish(keys.ODOMETRY, odom)
        service.every(b.can.sync_period_s, poll_odometry, name="odometry")

    # anchoring may run on the other computer: the anchor of interest's stamp is checked on the base's
    # clock after anchoring's measured offset (NTP-style pings, beyond a 2 ms dead-band as anchoring
    # corrects faces); on the sim clock both share one clock
    probe = ClockProbe.attach(service, CLOCK_PROBE_PERIOD_S) if motion is not None and not lockstep else None

    def watchdog(s: Service) -> None:
        if motion is not None:
            if probe is not None:
                off = probe.offset_ns("anchoring")
                motion.interest_clock_offset_ns = int(off) if abs(off) > CLOCK_DEADBAND_NS else 0
            motion.tick(s)
        service.refresh_health()
    service.every(b.watchdog_period_s, watchdog, name="motion-watchdog")
    if replay is not None:
        replay.start(service)
    return service


def make_replay(settings: BaseSettings, path: str | Path | None = None, rate: float | None = None,  # type: ignore[valid-type]
                loop: bool | None = None, stop_when_done: bool = False) -> ScanReplay | None:
    """The replay of --scans PATH (or [base].replay_scans), or None to listen to the bus."""
    b = settings.base  # type: ignore[attr-defined]
    source = path if path is not None else b.replay_scans
    if source is None:
        return None
    sets = read_scans(source)
    return ScanReplay(sets, rate=rate if rate is not None else b.replay_rate,
                      loop=b.replay_loop if loop is None else loop, restamp=b.replay_restamp,
                      stop_when_done=stop_when_done, source=str(source))
