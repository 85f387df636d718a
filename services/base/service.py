"""The base service's composition root: settings, transport, leg detector, runtime.

Inputs: LaserScan on LASER_SCAN (from the laser driver or the simulator), or a recorded scan
folder / CARMEN log replayed at the recorded rate and published on LASER_SCAN as a laser driver
would. Output: one LegPercepts per scan, with processing_ns. A scan the detector refuses
(ScanError) is skipped and counted in Health.rejected; it never stops the service.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

from pydantic import Field, ValidationError

from common import keys
from common.clock import Clock, SystemClock
from common.messages import LaserScan, LegPercepts
from common.runtime import RuntimeOptions, Service, ServiceSpec
from common.settings import Section, service_settings
from common.transport import Transport
from services.base.leg_detection import LegDetector, LegParams, ScanError
from services.base.scan_file import ScanSet, read_scans

log = logging.getLogger(__name__)
SERVICE_NAME = "base"


class BaseSection(Section):
    """[base] in the settings file."""

    legs: LegParams = Field(default_factory=LegParams, description="leg detector thresholds (paper 6.1)")
    replay_scans: Path | None = Field(None, description="scan folder or CARMEN .log to replay instead of a laser")
    replay_rate: float = Field(1.0, gt=0.0, le=1000.0, description="replay speed; 1.0 = as recorded")
    replay_loop: bool = False
    replay_restamp: bool = Field(True, description="stamp replayed scans with the current time, as a driver")


BaseSettings = service_settings(SERVICE_NAME, BaseSection)


class LegPerception:
    """LASER_SCAN handler: leg percepts of each scan, published on LEG_PERCEPTS."""

    def __init__(self, detector: LegDetector):
        self.detector = detector

    def on_scan(self, service: Service, scan: LaserScan) -> None:
        t0 = service.clock.monotonic_ns()
        try:
            percepts = self.detector.detect(scan)
        except ScanError as exc:
            service.reject(keys.LASER_SCAN.key(service.robot), f"scan {scan.seq} skipped: {exc}")
            return
        service.publish(keys.LEG_PERCEPTS, LegPercepts(
            stamp_ns=scan.stamp_ns, scan_seq=scan.seq, percepts=percepts,
            processing_ns=max(service.clock.monotonic_ns() - t0, 0)))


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


def build_service(settings: BaseSettings, transport: Transport, clock: Clock | None = None,  # type: ignore[valid-type]
                  replay: ScanReplay | None = None) -> Service:
    """The base service's ServiceSpec on `transport` (leg perception; replay publishes scans too)."""
    perception = LegPerception(LegDetector(settings.base.legs))  # type: ignore[attr-defined]
    outputs = [keys.LEG_PERCEPTS] + ([keys.LASER_SCAN] if replay is not None else [])
    spec = ServiceSpec(SERVICE_NAME, inputs={keys.LASER_SCAN: perception.on_scan}, outputs=outputs)
    service = Service(spec, transport, settings.robot.name, clock=clock or SystemClock(),  # type: ignore[attr-defined]
                      options=RuntimeOptions.from_settings(settings))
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
