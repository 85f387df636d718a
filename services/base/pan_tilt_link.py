"""The base service's link to the pan-tilt camera: VISCA commands out, polled position in.

One thread owns the VISCA client (services/base/visca.py ViscaCamera; VISCA over IP on UDP for the
simulated camera, serial on the robot) so a command and an inquiry never share the socket at the
same time. Each cycle (`poll_hz`) it sends the newest pending PanTiltCommand (if it differs from the
last target sent) as an AbsolutePosition, then asks Pan-tiltPosInq and hands a PanTiltState to
`publish`. Its stamp_ns is the midpoint of the inquiry's request and reply on the service clock
(the camera reports no time of its own; the error is at most half the round trip, ~0.1 ms on
loopback). A silent camera is retried with back-off and reported in `status`.

Triggered mode (lockstep, `triggered=True`): no periodic cycle; a command is sent as soon as it
arrives, and an inquiry is made only on `sample(stamp_ns)` (the base calls it at the simulator's
sample times, while the sim holds its time), published with that stamp. `busy` is true while a
command or a sample is pending or being served, and `on_idle` is called when that work is done: the
base's runtime acknowledges a lockstep tick only once the link is idle (common/runtime.py busy_while).
"""
from __future__ import annotations

import logging
import math
import threading
from typing import Callable

from pydantic import Field

from anchorbot.common.clock import Clock
from anchorbot.common.messages import PanTiltCommand, PanTiltState
from anchorbot.common.settings import Section
from anchorbot.services.base import visca

log = logging.getLogger(__name__)


class PtzSection(Section):
    """[base.ptz]: the VISCA pan-tilt camera."""

    enabled: bool = Field(True, description="false: no camera (PanTiltCommands are counted and ignored)")
    host: str = Field("127.0.0.1", description="VISCA over IP camera (the simulator's server)")
    port: int = Field(visca.VISCA_IP_PORT, ge=1, le=65535)
    serial_device: str | None = Field(None, description="raw VISCA on this tty instead of UDP (needs pyserial)")
    address: int = Field(1, ge=1, le=7, description="VISCA camera address")
    poll_hz: float = Field(20.0, gt=0.0, le=60.0, description="position inquiry rate (PanTiltState rate)")
    reply_timeout_s: float = Field(0.2, gt=0.0, le=5.0)
    retry_period_s: float = Field(1.0, gt=0.0, le=60.0, description="wait after the camera did not answer")
    moving_tolerance_rad: float = Field(0.005, gt=0.0, description="farther than this from the target: moving")
    fov_h_deg: float = Field(48.0, gt=0.0, lt=180.0, description="horizontal field of view (EVI-D31 wide)")
    fov_v_deg: float = Field(37.0, gt=0.0, lt=180.0)


class PanTiltLink:
    """The VISCA thread: newest command in, PanTiltState out through `publish` (called on this thread)."""

    def __init__(self, section: PtzSection, clock: Clock, publish: Callable[[PanTiltState], None],
                 camera_factory: Callable[[], visca.ViscaCamera] | None = None, triggered: bool = False):
        self.section = section
        self.clock = clock
        self.publish = publish
        self._camera_factory = camera_factory or self._default_camera
        self.camera: visca.ViscaCamera | None = None
        self.status = "connecting"
        self.commands_sent = 0
        self.states_published = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self.triggered = triggered
        self._samples: list[int] = []
        self._pending: PanTiltCommand | None = None
        self._target: tuple[float, float] | None = None
        self._sent_units: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._working = False  # a command or sample taken by the thread and not yet served
        self.on_idle: Callable[[], None] | None = None  # called (on this thread) when no longer busy

    @property
    def busy(self) -> bool:
        """Triggered mode: a command or sample is pending or being served."""
        with self._lock:
            return self._pending is not None or bool(self._samples) or self._working

    def _default_camera(self) -> visca.ViscaCamera:
        s = self.section
        transport = (visca.SerialTransport.open(s.serial_device) if s.serial_device
                     else visca.UdpTransport(s.host, s.port))
        return visca.ViscaCamera(transport, address=s.address, reply_timeout_s=s.reply_timeout_s,
                                 clock_ns=self.clock.now_ns)

    def command(self, cmd: PanTiltCommand) -> None:
        """From the loop: the newest target wins (older pending ones are superseded)."""
        with self._lock:
            self._pending = cmd
            self._wake.notify_all()

    def sample(self, stamp_ns: int) -> None:
        """Triggered mode: inquire the position now and publish it stamped `stamp_ns`."""
        with self._lock:
            self._samples.append(int(stamp_ns))
            self._wake.notify_all()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="pan-tilt", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.camera is not None:
            try:
                self.camera.close()
            except OSError:
                pass

    def _run(self) -> None:
        period = 1.0 / self.section.poll_hz
        last_error = ""
        while not self._stop.is_set():
            t0 = self.clock.monotonic_ns()
            try:
                if self.camera is None:
                    self.camera = self._camera_factory()
                    reset = getattr(self.camera.transport, "reset_sequence", None)
                    if reset is not None:
                        reset(self.section.reply_timeout_s)
                    log.info("VISCA camera %s", self.section.serial_device or f"{self.section.host}:{self.section.port}")
                if self.triggered:
                    self._triggered_cycle(self.camera)
                else:
                    self._cycle(self.camera)
                if self.status != "ok":
                    log.info("pan-tilt camera answering")
                self.status, last_error = "ok", ""
            except (visca.ViscaError, OSError) as exc:
                self.errors += 1
                self.status = f"no camera: {exc}"
                if str(exc) != last_error:
                    log.warning("pan-tilt: %s (retrying every %.1f s)", exc, self.section.retry_period_s)
                    last_error = str(exc)
                self._sent_units = None  # resend the target once it answers again
                self._stop.wait(self.section.retry_period_s)
                continue
            if not self.triggered:
                elapsed = (self.clock.monotonic_ns() - t0) * 1e-9
                self._stop.wait(max(period - elapsed, 0.0))

    def _triggered_cycle(self, camera: visca.ViscaCamera) -> None:
        """Wait for a command or a sample request; serve the command first, then the inquiry."""
        with self._lock:
            self._wake.wait_for(lambda: self._pending is not None or self._samples or self._stop.is_set(), 0.1)
            cmd, self._pending = self._pending, None
            samples, self._samples = self._samples, []
            self._working = cmd is not None or bool(samples)
        try:
            self._send(camera, cmd)
            if samples:
                try:
                    self._inquire(camera, samples[-1])
                except visca.ViscaError:
                    with self._lock:  # ask again once the camera answers
                        self._samples = samples[-1:] + self._samples
                    raise
        finally:
            with self._lock:
                was, self._working = self._working, False
                idle = was and self._pending is None and not self._samples
            if idle and self.on_idle is not None:
                self.on_idle()

    def _cycle(self, camera: visca.ViscaCamera) -> None:
        with self._lock:
            cmd, self._pending = self._pending, None
        self._send(camera, cmd)
        self._inquire(camera, None)

    def _send(self, camera: visca.ViscaCamera, cmd: PanTiltCommand | None) -> None:
        if cmd is not None:
            units = (camera.units.pan_to_units(cmd.pan_rad), camera.units.tilt_to_units(cmd.tilt_rad))
            self._target = (camera.units.units_to_pan(units[0]), camera.units.units_to_tilt(units[1]))
            if units != self._sent_units:
                try:
                    camera.move_to(cmd.pan_rad, cmd.tilt_rad)
                except visca.ViscaError:
                    with self._lock:  # keep it for the next cycle unless a newer one came
                        self._pending = self._pending or cmd
                    raise
                self._sent_units = units
                self.commands_sent += 1

    def _inquire(self, camera: visca.ViscaCamera, stamp_ns: int | None) -> None:
        """Pan-tiltPosInq -> PanTiltState (stamp: the inquiry's midpoint, or the given sample time)."""
        pan, tilt, mid_ns = camera.position()
        stamp_ns = mid_ns if stamp_ns is None else stamp_ns
        moving = self._target is not None and (abs(pan - self._target[0]) > self.section.moving_tolerance_rad
                                               or abs(tilt - self._target[1]) > self.section.moving_tolerance_rad)
        self.publish(PanTiltState(stamp_ns=stamp_ns, pan_rad=pan, tilt_rad=tilt,
                                  fov_h_rad=math.radians(self.section.fov_h_deg),
                                  fov_v_rad=math.radians(self.section.fov_v_deg), moving=moving))
        self.states_published += 1
