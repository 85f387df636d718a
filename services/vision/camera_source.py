"""Camera frames of the vision service (Frames: stamp_ns, BGR image, seq): the CameraImage codec
(JPEG in a bus message; the service's CAMERA_IMAGE handler decodes what the simulator, a recording or
a camera driver elsewhere publishes) and the capture source, a V4L2 camera or a video file through
cv2.VideoCapture.

The capture source runs a reader thread that grabs, stamps with the clock at grab time (the
acquisition time), publishes a CameraImage as a camera driver would (so recorders and dashboards see
the frames) and calls the sink on that thread; the service moves the frame into its own loop.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from anchorbot.common.clock import Clock
from anchorbot.common.messages import CameraImage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frame:
    """One camera frame: acquisition time, BGR uint8 image (H x W x 3) and sequence number."""

    stamp_ns: int
    bgr: np.ndarray
    seq: int


class FrameError(ValueError):
    """A frame that cannot be used (corrupt JPEG, wrong size, black, saturated): skip and count it."""


Sink = Callable[[Frame], None]


# ---------------------------------------------------------------- frames <-> messages


def decode_camera_image(msg: CameraImage) -> np.ndarray:
    """The BGR image of a CameraImage; FrameError if the JPEG is corrupt or not width_px x height_px."""
    buf = np.frombuffer(msg.jpeg, np.uint8)
    try:
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise FrameError(f"image {msg.seq}: corrupt JPEG ({exc})") from None
    if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3:
        raise FrameError(f"image {msg.seq}: corrupt JPEG ({len(msg.jpeg)} bytes do not decode)")
    h, w = bgr.shape[:2]
    if (w, h) != (msg.width_px, msg.height_px):
        raise FrameError(f"image {msg.seq}: JPEG is {w}x{h} but the message says "
                         f"{msg.width_px}x{msg.height_px}")
    return bgr


def check_exposure(bgr: np.ndarray, black_below: float, saturated_above: float) -> None:
    """FrameError for a black (lens cap, dark room) or saturated (blinded) frame, by mean grey level."""
    grey = float(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).mean())
    if grey < black_below:
        raise FrameError(f"black frame (mean grey {grey:.1f} < {black_below})")
    if grey > saturated_above:
        raise FrameError(f"saturated frame (mean grey {grey:.1f} > {saturated_above})")


def encode_camera_image(bgr: np.ndarray, stamp_ns: int, seq: int, quality: int = 90) -> CameraImage:
    """A CameraImage (JPEG) of a BGR frame."""
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FrameError(f"frame {seq}: JPEG encoding failed")
    h, w = bgr.shape[:2]
    return CameraImage(stamp_ns=stamp_ns, seq=seq, width_px=w, height_px=h, jpeg=jpg.tobytes())


# ---------------------------------------------------------------- cv2.VideoCapture


def parse_device(device: str | int) -> int | str:
    """'0' or 0 -> 0 (index); '/dev/video2' stays a path."""
    if isinstance(device, int):
        return device
    s = str(device).strip()
    return int(s) if s.isdigit() else s


class CaptureSource:
    """A V4L2 camera or a video file read by cv2.VideoCapture in a reader thread.

    Files play at their frame rate (or rate_hz), optionally looping; cameras run at their own rate
    (rate_hz is requested from the driver). Every frame is stamped with clock.now_ns() right after
    grab(), published through `publish` (a CameraImage, as a driver would) and given to the sink.
    """

    def __init__(self, target: int | str, clock: Clock, *, is_file: bool, rate_hz: float | None = None,
                 loop: bool = False, publish: Callable[[CameraImage], None] | None = None,
                 jpeg_quality: int = 90, size: tuple[int, int] | None = None,
                 on_problem: Callable[[str], None] | None = None,
                 on_end: Callable[[int], None] | None = None,
                 keep_running: Callable[[], bool] | None = None,
                 open_capture: Callable[[int | str], Any] | None = None):
        self.target = target
        self.clock = clock
        self.is_file = is_file
        self.rate_hz = rate_hz if rate_hz and rate_hz > 0 else None
        self.loop = loop
        self.publish = publish
        self.jpeg_quality = jpeg_quality
        self.size = size
        self.on_problem = on_problem or (lambda reason: log.warning("camera: %s", reason))
        self.on_end = on_end
        self._keep_running = keep_running or (lambda: True)
        self._open = open_capture or self._open_cv2
        self.description = f"{'file' if is_file else 'v4l2'} {target}"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.failed_reads = 0
        self.period_s: float | None = None

    def _open_cv2(self, target: int | str) -> Any:
        if self.is_file:
            if not Path(str(target)).is_file():
                raise FileNotFoundError(f"video file {target} not found")
            return cv2.VideoCapture(str(target))
        if isinstance(target, str) and target.startswith("/dev/"):
            return cv2.VideoCapture(target, cv2.CAP_V4L2)
        return cv2.VideoCapture(target)

    def open(self) -> Any:
        """Open the capture (raise OSError if it cannot be opened) and work out the pacing."""
        cap = self._open(self.target)
        if cap is None or not cap.isOpened():
            raise OSError(f"cannot open {self.description} with cv2.VideoCapture")
        if not self.is_file:
            if self.size:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
            if self.rate_hz:
                cap.set(cv2.CAP_PROP_FPS, self.rate_hz)
            self.period_s = None  # the camera paces itself
        else:
            fps = self.rate_hz or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            self.period_s = 1.0 / fps if 0 < fps <= 1000 else 1.0 / 15.0
        return cap

    def start(self, sink: Sink) -> None:
        cap = self.open()  # in the caller: a missing file or camera is a startup error
        self._thread = threading.Thread(target=self._run, args=(cap, sink), name="camera-reader",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _run(self, cap: Any, sink: Sink) -> None:
        seq = 0
        due = time.monotonic()
        failures = 0
        try:
            while not self._stop.is_set() and self._keep_running():
                if self.period_s is not None:
                    wait = due - time.monotonic()
                    if wait > 0 and self._stop.wait(wait):
                        break
                    due = max(due + self.period_s, time.monotonic() - self.period_s)
                if not cap.grab():
                    if self.is_file:
                        if self.loop and seq > 0 and cap.set(cv2.CAP_PROP_POS_FRAMES, 0) and cap.grab():
                            pass
                        else:
                            log.info("%s: end of file after %d frames", self.description, seq)
                            if self.on_end is not None:
                                self.on_end(seq)
                            return
                    else:
                        failures += 1
                        self.failed_reads += 1
                        if failures in (1, 10) or failures % 100 == 0:
                            self.on_problem(f"{self.description}: grab failed ({failures} in a row)")
                        self._stop.wait(min(0.01 * failures, 1.0))
                        continue
                stamp = self.clock.now_ns()
                ok, bgr = cap.retrieve()
                if not ok or bgr is None:
                    self.failed_reads += 1
                    self.on_problem(f"{self.description}: frame {seq} could not be decoded")
                    seq += 1
                    continue
                failures = 0
                if bgr.ndim == 2:
                    bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
                if self.publish is not None:
                    try:
                        self.publish(encode_camera_image(bgr, stamp, seq, self.jpeg_quality))
                    except Exception as exc:  # a closing transport must not kill the reader
                        if self._stop.is_set() or not self._keep_running():
                            break
                        self.on_problem(f"{self.description}: publishing frame {seq} failed: {exc}")
                sink(Frame(stamp, bgr, seq))
                self.frames += 1
                seq += 1
        finally:
            cap.release()
