"""The vision service (pc2): camera frames in, face percepts out (paper 6.2), the thin shell around
the pure FacePipeline.

Inputs: CameraImage on CAMERA_IMAGE (source "bus"), or frames grabbed from a V4L2 camera or a video
file (then published on CAMERA_IMAGE as a driver would); PanTiltState (a short history, interpolated
at each image's acquisition time); EnrolCommand; AnchorOfInterest and PersonAnchors (whose face to
enrol). Operator enrol commands come as queries (common/operator_query.py: accepted, refused and
why, done with the samples kept, or failed) or, recorded/replayed, as publications; vision also
answers queries for the enrolled names (keys.enrolled_people). Output: one FacePercepts per usable frame, stamped with the frame's acquisition time, with
processing_ns; optionally a debug image with boxes and names. A corrupt JPEG, a frame of the wrong
size, a black or a saturated frame is skipped and counted (Health.rejected), never a crash.
Enrolled people are loaded from the identities file at start and saved to it (atomically) after
every enrolment.
"""
from __future__ import annotations

import collections
import logging
import math
import threading
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.clock import Clock
from anchorbot.common.keys import Topic
from anchorbot.common.operator_query import Ticket, answer_commands
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec, make_clock
from anchorbot.common.service_main import StartupError
from anchorbot.common.settings import Section, service_settings
from anchorbot.common.transport import Transport
from anchorbot.services.vision.camera_source import (
    CaptureSource,
    Frame,
    FrameError,
    check_exposure,
    decode_camera_image,
    encode_camera_image,
    parse_device,
)
from anchorbot.services.vision.enrolment import (
    EnrolmentSession,
    choose_face,
    enrol_refusal,
    identity_samples,
    samples_per_frame,
)
from anchorbot.services.vision.face_attributes import CameraModel
from anchorbot.services.vision.face_model_file import (
    SHIPPED_MODEL,
    load_face_model,
    load_face_verifier,
    load_skin_prior,
)
from anchorbot.services.vision.face_pipeline import BadFrame, FaceDetection, FacePipeline, PipelineConfig
from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier
from anchorbot.services.vision.identity_model_file import identification_space
from anchorbot.services.vision.identity_store import load_identities, save_identities
from anchorbot.services.vision.pan_tilt_history import PanTiltHistory
from anchorbot.services.vision.skin_model import SkinSegmenter

log = logging.getLogger(__name__)

NAME = "vision"
# The debug image with face boxes and names. TODO(lead): move into common/keys.py.
DEBUG_IMAGE = keys.DEBUG_IMAGE
DEFAULT_IDENTITIES = Path("~/.local/state/anchorbot/identities.npz")  # faces of people: 0600 in a 0700 directory


class VisionSection(Section):
    """[vision] in the settings file."""

    source: Literal["bus", "v4l2", "file"] = Field(
        "bus", description="bus: CameraImage from the simulator/recording; v4l2: a camera; file: a video")
    device: str = Field("0", description="v4l2: device index or /dev/videoN")
    path: Path | None = Field(None, description="file: the video file")
    rate_hz: float = Field(0.0, ge=0.0, le=1000.0,
                           description="file: playback frame rate (0 = the file's own); v4l2: requested fps")
    loop: bool = Field(False, description="file: start again at the end")
    width_px: int | None = Field(None, gt=0, le=8192, description="v4l2: requested frame width")
    height_px: int | None = Field(None, gt=0, le=8192, description="v4l2: requested frame height")
    jpeg_quality: int = Field(90, ge=10, le=100, description="of the CameraImages a capture source publishes")
    camera_hfov_deg: float = Field(48.0, gt=1.0, lt=179.0,
                                   description="horizontal field of view until PanTiltState reports one")
    face_width_m: float = Field(0.115, gt=0.0, le=0.5,
                                description="calibrated width of the central-face window (distance ~ 1/size)")
    preset: Literal["paper", "scan", "verified"] = Field(
        "paper", description="face search: paper (steepest descent from the skin region's centre, "
                                "residual threshold), scan, or verified (paper + a second-stage verifier)")
    skin_gamma: float = Field(0.6, gt=0.0, le=1.0, description="skin model adaptation weight (paper: 0.6)")
    skin_threshold: float = Field(0.2, gt=0.0, lt=1.0, description="skin probability binarisation (paper: 0.2)")
    face_model: Path | None = Field(None, description="face model npz (default: the shipped one)")
    identify: bool = True
    identification: Literal["paper", "lighting_normalised"] = Field(
        "paper", description="identifier: paper (the face model's space) or lighting_normalised "
                             "(Tan-Triggs + HOG, services/vision/identity_model_lighting.npz; issue 11)")
    identities_file: Path = Field(DEFAULT_IDENTITIES, description="enrolled people (created on first enrolment)")
    debug_image: bool = Field(False, description="publish debug/vision/image with boxes and names")
    pan_tilt_history_s: float = Field(2.0, gt=0.0, le=60.0)
    enrol_timeout_s: float = Field(10.0, gt=0.0, le=600.0)
    enrol_max_offset_deg: float = Field(20.0, gt=0.0, le=180.0,
                                        description="a face further than this from the target bearing is not enrolled")
    black_mean_grey: float = Field(6.0, ge=0.0, le=255.0, description="darker frames are rejected")
    saturated_mean_grey: float = Field(249.0, ge=0.0, le=255.0, description="brighter frames are rejected")
    seed: int = Field(0, ge=0, description="random generator seed (enrolment jitter, mixture fitting)")


VisionSettings = service_settings(NAME, VisionSection)


def identities_path(section: VisionSection) -> Path:
    return Path(section.identities_file).expanduser()


def build_pipeline(section: VisionSection, geometry: RobotGeometry = PAPER_ROBOT) -> tuple[FacePipeline, FaceIdentifier]:
    """The face pipeline and identifier from the settings on the robot `geometry` ([robot.geometry]: the
    camera's height); model files are read here, in the shell."""
    model = Path(section.face_model).expanduser() if section.face_model else SHIPPED_MODEL
    try:
        spaces = load_face_model(model)
    except (OSError, KeyError, ValueError) as exc:
        raise StartupError(f"cannot read the face model {model}: {exc}") from None
    if "detect" not in spaces or "identify" not in spaces:
        raise StartupError(f"face model {model} needs 'detect' and 'identify' spaces, has {sorted(spaces)}")
    locus, glob = load_skin_prior()
    segmenter = SkinSegmenter(locus, glob, threshold=section.skin_threshold, gamma=section.skin_gamma)
    camera = CameraModel(math.radians(section.camera_hfov_deg), geometry.camera_height_m, section.face_width_m)
    try:
        spaces["identify"] = identification_space(section.identification, spaces["identify"])
    except (OSError, KeyError, ValueError) as exc:
        raise StartupError(f"cannot read the {section.identification} identification model: {exc}") from None
    identifier = FaceIdentifier(spaces["identify"].eigenvalues)
    verifier = load_face_verifier(model) if section.preset == "verified" else None
    if section.preset == "verified" and verifier is None:
        raise StartupError(f"face model {model} has no verifier; use preset = \"paper\" or retrain (train-faces)")
    pipeline = FacePipeline(spaces["detect"], segmenter, camera=camera, identify_space=spaces["identify"],
                            identifier=identifier, verifier=verifier,
                            config=PipelineConfig(preset=section.preset, identify=section.identify))
    return pipeline, identifier


def face_percept(d: FaceDetection) -> m.FacePercept:
    a = d.attributes
    scores: tuple[m.IdentityScore, ...] = ()
    if d.identity is not None:
        scores = tuple(m.IdentityScore(name=n, probability=min(max(float(p), 0.0), 1.0))
                       for n, p in sorted(d.identity.posteriors.items(), key=lambda kv: -kv[1]))
    left, top, w, h = d.box
    return m.FacePercept(bearing_rad=max(-math.pi, min(math.pi, a.bearing_rad)), elevation_rad=a.elevation_rad,
                         distance_m=max(a.distance_m, 0.0), height_m=a.height_m,
                         box_px=(int(round(left)), int(round(top)), int(round(w)), int(round(h))),
                         residual=max(float(d.residual), 0.0), identity=scores)


def draw_debug(bgr: np.ndarray, detections: list[FaceDetection], enrolling: str | None) -> np.ndarray:
    out = bgr.copy()
    for d in detections:
        l, t, w, h = (int(round(v)) for v in d.box)
        name = d.identity.name if d.identity is not None else "face"
        conf = f" {d.identity.confidence:.2f}" if d.identity is not None else ""
        colour = (0, 200, 0) if name not in ("face", "unknown") else (0, 200, 255)
        cv2.rectangle(out, (l, t), (l + w, t + h), colour, 1)
        cv2.putText(out, f"{name}{conf}", (l, max(t - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1,
                    cv2.LINE_AA)
    if enrolling:
        cv2.putText(out, f"enrolling {enrolling}", (3, out.shape[0] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (255, 0, 255), 1, cv2.LINE_AA)
    return out


class VisionService:
    """Frames -> FacePipeline -> FacePercepts; pan-tilt history; enrolment and its persistence."""

    def __init__(self, section: VisionSection, pipeline: FacePipeline, identifier: FaceIdentifier,
                 store: Path | None):
        self.section = section
        self.pipeline = pipeline
        self.identifier = identifier
        self.store = store
        self.pan_tilt = PanTiltHistory(int(section.pan_tilt_history_s * 1e9), math.radians(section.camera_hfov_deg))
        self.rng = np.random.default_rng(section.seed)
        self.enrolment: EnrolmentSession | None = None
        self.enrol_ticket: Ticket | None = None  # who to tell when the enrolment is done or failed
        self.interest: m.AnchorOfInterest | None = None
        self.anchor_bearings: dict[int, float] = {}
        self.anchors_seen = False  # a PersonAnchors arrived: anchor ids of enrol commands can be checked
        self.frames = 0
        self.percepts = 0
        self.no_pan_tilt = 0         # frames processed with pan = tilt = 0 (no PanTiltState known)
        self.off_history = 0         # frames outside the pan-tilt history (nearest state used)
        self.dropped_frames = 0      # capture frames replaced before the loop took them
        self.enrolled: list[str] = []
        self.processing_ms: collections.deque[float] = collections.deque(maxlen=200)
        self._slot: tuple[Frame, str] | None = None
        self._slot_lock = threading.Lock()
        self._store_unreadable = False
        self.camera_key = ""

    # ------------------------------------------------------------------ identities file
    def load_people(self) -> None:
        if self.store is None or not self.store.exists():
            log.info("no identities file %s yet: nobody enrolled (created on the first enrolment)", self.store)
            return
        try:
            load_identities(self.store, self.identifier)
        except Exception as exc:  # a corrupt or foreign file must not stop face detection
            self._store_unreadable = True
            log.error("identities file %s unreadable (%s): starting with nobody enrolled; it will be kept "
                      "as %s.unreadable at the next enrolment", self.store, exc, self.store.name)
            return
        log.info("loaded %d enrolled people from %s: %s", len(self.identifier.names), self.store,
                 ", ".join(self.identifier.names))

    def save_people(self) -> None:
        if self.store is None:
            return
        if self._store_unreadable and self.store.exists():
            self.store.replace(self.store.with_name(self.store.name + ".unreadable"))
            self._store_unreadable = False
        save_identities(self.store, self.identifier)

    # ------------------------------------------------------------------ inputs
    def on_pan_tilt(self, service: Service, msg: m.PanTiltState) -> None:
        self.pan_tilt.add(msg.stamp_ns, msg.pan_rad, msg.tilt_rad, msg.fov_h_rad)

    def on_interest(self, service: Service, msg: m.AnchorOfInterest) -> None:
        self.interest = msg

    def on_anchors(self, service: Service, msg: m.PersonAnchors) -> None:
        self.anchor_bearings = {a.anchor_id: a.bearing_rad for a in msg.anchors}
        self.anchors_seen = True

    def on_enrol(self, service: Service, msg: m.EnrolCommand, ticket: Ticket | None = None) -> None:
        """Refused with the reason (a bad name, an anchor that does not exist) or started: the
        ticket (common/operator_query.py) is told `accepted` now and `done` (samples kept) or
        `failed` (timed out, superseded) when the enrolment ends."""
        ticket = ticket or Ticket(service, keys.ENROL_COMMAND.key(service.robot))
        refusal = enrol_refusal(msg.name, msg.anchor_id, self.anchor_bearings.keys() if self.anchors_seen else None,
                                reserved=(UNKNOWN,))
        if refusal is not None:
            ticket.refuse(refusal)
            return
        same = next((n for n in self.identifier.names if n.lower() == msg.name.lower()), msg.name)
        if same != msg.name:  # 'enrol anna' adds to Anna: one person, one name
            msg = msg.model_copy(update={"name": same})
        if self.enrolment is not None:
            log.warning("enrolment of %r abandoned: a new enrol command for %r arrived", self.enrolment.name,
                        msg.name)
            if self.enrol_ticket is not None:
                self.enrol_ticket.fail(f"enrolment of {self.enrolment.name!r} abandoned: a new enrol command for "
                                       f"{msg.name!r} arrived; nothing enrolled")
        who = f"anchor {msg.anchor_id}" if msg.anchor_id is not None else "the anchor of interest"
        log.info("enrolling %r (%s) from the next %d frames, operator %r", msg.name, who, msg.n_frames,
                 msg.operator)
        self.enrolment = EnrolmentSession(msg.name, msg.anchor_id, msg.n_frames, service.clock.monotonic_ns(),
                                          int(self.section.enrol_timeout_s * 1e9))
        self.enrol_ticket = ticket
        ticket.accept(f"enrolling {msg.name!r} ({who}) from the next {msg.n_frames} frames with a face, "
                      f"within {self.section.enrol_timeout_s:g} s", frames=msg.n_frames)

    def on_people_query(self, query) -> None:
        """Transport thread: the enrolled names, for anchoring to refuse 'follow <nobody>'."""
        import msgpack
        try:
            query.reply(msgpack.packb({"names": [str(n) for n in tuple(self.identifier.names)]}, use_bin_type=True))
        finally:
            query.finish()  # the asking service must not wait for its timeout

    def on_image(self, service: Service, msg: m.CameraImage) -> None:
        """Bus source: decode (counting bad frames) and process in the loop."""
        t0 = service.clock.monotonic_ns()
        try:
            bgr = decode_camera_image(msg)
        except FrameError as exc:
            service.reject(self.camera_key, str(exc))
            return
        self.process(service, Frame(msg.stamp_ns, bgr, msg.seq), self.camera_key, t0)

    def submit(self, service: Service, frame: Frame) -> None:
        """Capture source (reader thread): keep the newest frame, let the loop process it."""
        with self._slot_lock:
            if self._slot is not None:
                self.dropped_frames += 1
            self._slot = (frame, self.camera_key)
        service.after(0.0, self._drain, name="frame")

    def _drain(self, service: Service) -> None:
        with self._slot_lock:
            item, self._slot = self._slot, None
        if item is not None:
            self.process(service, item[0], item[1], service.clock.monotonic_ns())
            service.handled[item[1]] += 1

    # ------------------------------------------------------------------ a frame
    def process(self, service: Service, frame: Frame, reject_key: str, t0_ns: int) -> None:
        s = self.section
        try:
            check_exposure(frame.bgr, s.black_mean_grey, s.saturated_mean_grey)
        except FrameError as exc:
            service.reject(reject_key, f"image {frame.seq}: {exc}")
            return
        pt = self.pan_tilt.at(frame.stamp_ns)
        if not pt.known:
            self.no_pan_tilt += 1
        elif not pt.exact:
            self.off_history += 1
        if abs(self.pipeline.camera.hfov_rad - pt.fov_h_rad) > 1e-9:
            cam = self.pipeline.camera
            self.pipeline.camera = CameraModel(pt.fov_h_rad, cam.camera_height_m, cam.face_width_m)
        try:
            detections = self.pipeline.process(frame.bgr, pt.pan_rad, pt.tilt_rad, frame.stamp_ns)
        except BadFrame as exc:
            service.reject(reject_key, f"image {frame.seq}: {exc}")
            return
        if self.enrolment is not None:
            self._enrol_step(service, frame, detections)
        msg = m.FacePercepts(stamp_ns=frame.stamp_ns, image_seq=frame.seq, pan_rad=pt.pan_rad,
                             tilt_rad=pt.tilt_rad, fov_h_rad=pt.fov_h_rad,
                             percepts=tuple(face_percept(d) for d in detections),
                             processing_ns=max(service.clock.monotonic_ns() - t0_ns, 0))
        service.publish(keys.FACE_PERCEPTS, msg)
        self.frames += 1
        self.percepts += len(detections)
        self.processing_ms.append(msg.processing_ns / 1e6)
        if s.debug_image:
            img = draw_debug(frame.bgr, detections, self.enrolment.name if self.enrolment else None)
            service.publish(DEBUG_IMAGE, encode_camera_image(img, frame.stamp_ns, frame.seq, 80))
        self._update_detail(service)

    def _update_detail(self, service: Service) -> None:
        ms = sorted(self.processing_ms)
        med = ms[len(ms) // 2] if ms else 0.0
        parts = [f"frames={self.frames}", f"faces={self.percepts}", f"median_ms={med:.1f}",
                 f"enrolled={len(self.identifier.names)}"]
        if self.no_pan_tilt:
            parts.append(f"no_pan_tilt={self.no_pan_tilt}")
        if self.off_history:
            parts.append(f"pan_tilt_off_history={self.off_history}")
        if self.dropped_frames:
            parts.append(f"dropped_frames={self.dropped_frames}")
        service.detail = ", ".join(parts)

    # ------------------------------------------------------------------ enrolment
    def _target_bearing(self, anchor_id: int | None) -> float | None:
        if anchor_id is not None:
            return self.anchor_bearings.get(anchor_id)
        if self.interest is not None and self.interest.anchor_id is not None:
            return self.interest.bearing_rad
        return None

    def _enrol_step(self, service: Service, frame: Frame, detections: list[FaceDetection]) -> None:
        e = self.enrolment
        assert e is not None
        if self.check_enrolment_timeout(service):
            return
        e.frames_seen += 1
        if not detections:
            return
        target = self._target_bearing(e.anchor_id)
        if target is None and e.anchor_id is not None:
            return  # that anchor is not (yet) known: wait for PersonAnchors
        i = choose_face([d.attributes.bearing_rad for d in detections], [d.window_w_px for d in detections],
                        target, math.radians(self.section.enrol_max_offset_deg))
        if i is None:
            return
        d = detections[i]
        grey = cv2.cvtColor(frame.bgr, cv2.COLOR_BGR2GRAY)
        space = self.pipeline.identify_space
        assert space is not None
        e.add(identity_samples(grey, d.centre_px, d.window_w_px, space, samples_per_frame(e.n_frames),
                               self.rng, preset=self.pipeline.preset))
        if e.done:
            self._finish_enrolment(service)

    def check_enrolment_timeout(self, service: Service) -> bool:
        e = self.enrolment
        if e is None or not e.expired(service.clock.monotonic_ns()):
            return False
        log.warning("enrolment of %r timed out after %.1f s: a face in %d of %d frames needed (%d frames "
                    "seen); nothing enrolled", e.name, self.section.enrol_timeout_s, e.frames_used,
                    e.n_frames, e.frames_seen)
        service.reject(f"enrol:{e.name}", "enrolment timed out")
        self.enrolment = None
        if self.enrol_ticket is not None:
            self.enrol_ticket.fail(f"enrolment of {e.name!r} timed out after {self.section.enrol_timeout_s:g} s: "
                                   f"a face in {e.frames_used} of the {e.n_frames} frames needed ({e.frames_seen} "
                                   f"frames seen); nothing enrolled. Is the person facing the camera?")
            self.enrol_ticket = None
        return True

    def _finish_enrolment(self, service: Service) -> None:
        e = self.enrolment
        assert e is not None
        self.enrolment = None
        coeffs = e.coefficients()
        self.identifier.enrol(e.name, coeffs, self.rng)
        self.enrolled.append(e.name)
        try:
            self.save_people()
            where = f"saved to {self.store}"
        except OSError as exc:
            where = f"NOT saved ({exc}); enrolled until the service stops"
            log.error("cannot write identities file %s: %s", self.store, exc)
        kept = len(self.identifier.samples[e.name])
        log.info("enrolled %r from %d frames (%d samples, %d kept); %d people enrolled, %s", e.name,
                 e.frames_used, len(coeffs), kept, len(self.identifier.names), where)
        if self.enrol_ticket is not None:
            self.enrol_ticket.done(f"enrolled {e.name!r} from {e.frames_used} frames: {len(coeffs)} samples, "
                                   f"{kept} kept; {len(self.identifier.names)} people enrolled, {where}",
                                   frames=e.frames_used, samples=len(coeffs), samples_kept=kept,
                                   people=len(self.identifier.names))
            self.enrol_ticket = None
        self._update_detail(service)


def build_service(settings, transport: Transport, clock: Clock | None = None, *,
                  source: str | None = None, device: str | None = None, path: str | Path | None = None,
                  rate_hz: float | None = None, loop: bool | None = None,
                  exit_when_done: bool = False) -> Service:
    """Composition: settings -> pipeline, identities, camera source -> runtime Service (not running).
    Keyword arguments override the [vision] settings (the CLI's --source, --device, ...)."""
    s: VisionSection = settings.vision
    updates = {k: v for k, v in dict(source=source, device=device, path=path, rate_hz=rate_hz, loop=loop).items()
               if v is not None}
    if updates:
        s = VisionSection.model_validate({**s.model_dump(), **updates})
    options = RuntimeOptions.from_settings(settings)
    clock = clock or make_clock(options)  # one clock for the service and its camera reader, from the start
    pipeline, identifier = build_pipeline(s, settings.robot.geometry)
    shell = VisionService(s, pipeline, identifier, identities_path(s))
    shell.load_people()
    capture: CaptureSource | None = None
    inputs = {keys.PAN_TILT_STATE: shell.on_pan_tilt, keys.ENROL_COMMAND: shell.on_enrol,
              keys.ANCHOR_OF_INTEREST: shell.on_interest, keys.PERSON_ANCHORS: shell.on_anchors}
    outputs: list[Topic] = [keys.FACE_PERCEPTS] + ([DEBUG_IMAGE] if s.debug_image else [])
    if s.source == "bus":
        inputs[keys.CAMERA_IMAGE] = shell.on_image
        shell.camera_key = keys.CAMERA_IMAGE.key(settings.robot.name)
    else:
        outputs.append(keys.CAMERA_IMAGE)
        if s.source == "file":
            if s.path is None:
                raise StartupError("[vision] source = \"file\" needs path (or --file PATH)")
            target: int | str = str(Path(s.path).expanduser())
            if not Path(target).is_file():
                raise StartupError(f"video file {target} not found")
        else:
            target = parse_device(s.device)
        shell.camera_key = f"camera:{target}"
    service = Service(ServiceSpec(NAME, inputs=inputs, outputs=outputs), transport, settings.robot.name,
                      clock=clock, options=options)
    service.every(1.0, shell.check_enrolment_timeout, name="enrol-timeout")
    answer_commands(service, keys.ENROL_COMMAND, shell.on_enrol)  # the operator's queries
    transport.declare_queryable(keys.enrolled_people(settings.robot.name), shell.on_people_query)
    if s.source != "bus":
        def on_end(n: int) -> None:
            service.detail = f"end of {target} after {n} frames; " + service.detail
            if exit_when_done:
                service.after(0.5, lambda sv: sv.stop(), name="stop-at-end")

        capture = CaptureSource(
            target, clock, is_file=s.source == "file", rate_hz=s.rate_hz or None, loop=s.loop,
            publish=lambda msg: service.publish(keys.CAMERA_IMAGE, msg), jpeg_quality=s.jpeg_quality,
            size=(s.width_px, s.height_px) if s.width_px and s.height_px else None,
            on_problem=lambda reason: service.reject(shell.camera_key, reason), on_end=on_end,
            keep_running=lambda: not service.stopping)
        try:
            capture.open().release()  # fail at startup, not in the thread
        except (OSError, FileNotFoundError) as exc:
            raise StartupError(str(exc)) from None
        service.after(0.0, lambda sv: capture.start(lambda f: shell.submit(sv, f)), name="camera-start")
    service.shell = shell  # type: ignore[attr-defined]
    service.capture = capture  # type: ignore[attr-defined]
    return service

