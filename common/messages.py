"""Every message family of anchorbot as a frozen, self-validating pydantic model.

Conventions: SI units in field names; `stamp_ns` is the acquisition time of the sensor data the
message came from (nanoseconds, one clock shared by both computers); the robot frame is ROS REP 103
(x forward, y left, angles counter-clockwise, 0 straight ahead); the odometry frame is "odom".
Float arrays are read-only float32 numpy arrays; the codec sends them as little-endian bytes.

Bounds (issue 15): every array and string has a maximum, so no payload can make a service allocate
or loop without limit: at most MAX_BEAMS beams per scan, MAX_LEG_PERCEPTS leg percepts,
MAX_FACES faces per image, MAX_NAMES identity scores per face or anchor (the enrolled gallery and
'unknown'), MAX_ANCHORS person anchors, MAX_PEOPLE simulated people, names and ids of MAX_NAME
characters, free text of MAX_TEXT characters, and JPEG bytes of at most width * height * 3 plus
MAX_JPEG_OVERHEAD (camera JPEGs take well under a byte per pixel) within a resolution
of MAX_IMAGE_SIDE pixels and MAX_JPEG_BYTES. The codec also refuses a payload longer than its
kind's maximum before decoding it (anchorbot.common.codec.max_payload_bytes).
"""
from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.functional_validators import AfterValidator, BeforeValidator

SCHEMA_VERSION = 1

MAX_BEAMS = 4096          # laser beams per scan (the robot's scanners have 361-1081)
MAX_LEG_PERCEPTS = 256    # leg percepts per scan
MAX_FACES = 64            # face percepts per image
MAX_NAMES = 256           # identity scores per face / person anchor
MAX_ANCHORS = 64          # person anchors per message
MAX_PEOPLE = 256          # simulated people in a ground-truth message
MAX_NAME = 64             # characters of a name, id, frame or operator
MAX_TEXT = 256            # characters of free text (reasons, sources, descriptions)
MAX_DETAIL = 4096         # characters of Health.detail
MAX_HEALTH_KEYS = 256     # entries of each Health counter map
MAX_IMAGE_SIDE = 4096     # pixels
MAX_JPEG_BYTES = 8 << 20  # bytes of one JPEG
MAX_JPEG_OVERHEAD = 64 << 10  # header bytes beyond width * height * 3 (EXIF, tables, tiny images)


def _to_float32_array(value: Any) -> np.ndarray:
    """Accept an ndarray, a sequence of numbers or little-endian float32 bytes; return read-only f4.
    Anything else (a map, strings, nested lists) is a ValueError, i.e. a validation error."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        if len(value) % 4:
            raise ValueError(f"float32 array bytes must be a multiple of 4 long, got {len(value)}")
        arr = np.frombuffer(value, dtype="<f4")
    else:
        if not isinstance(value, (np.ndarray, list, tuple)):
            raise ValueError(f"expected a float32 array (bytes or a list of numbers), got {type(value).__name__}")
        try:
            arr = np.asarray(value, dtype=np.float32)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"expected a list of numbers: {exc}") from None
        if arr.ndim != 1:
            raise ValueError(f"expected a 1-D array, got shape {arr.shape}")
        if not arr.flags.writeable and arr.dtype == np.dtype("<f4"):
            return arr
        arr = arr.astype("<f4", copy=True)
    arr.flags.writeable = False
    return arr


Float32Array = Annotated[np.ndarray, BeforeValidator(_to_float32_array)]


def _at_most_beams(arr: np.ndarray) -> np.ndarray:
    if len(arr) > MAX_BEAMS:
        raise ValueError(f"{len(arr)} beams, at most {MAX_BEAMS}")
    return arr


Ranges = Annotated[np.ndarray, BeforeValidator(_to_float32_array), AfterValidator(_at_most_beams)]

Stamp = Annotated[int, Field(ge=0, description="acquisition time, ns")]
Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class Message(BaseModel):
    """Base of every wire message: frozen, no extra fields, arrays compared by value."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)
    kind: ClassVar[str] = "message"

    def __eq__(self, other: object) -> bool:  # ndarray fields make the default __eq__ ambiguous
        if type(self) is not type(other):
            return NotImplemented
        for name in type(self).model_fields:
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not np.array_equal(a, b, equal_nan=True):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


class Covariance2(BaseModel):
    """Symmetric 2x2 position covariance (m^2), positive semi-definite."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    xx_m2: NonNegative
    xy_m2: Finite = 0.0
    yy_m2: NonNegative

    @model_validator(mode="after")
    def _psd(self) -> "Covariance2":
        if self.xy_m2 * self.xy_m2 > self.xx_m2 * self.yy_m2 * (1 + 1e-6) + 1e-12:
            raise ValueError("covariance is not positive semi-definite (xy^2 > xx*yy)")
        return self

    def as_array(self) -> np.ndarray:
        return np.array([[self.xx_m2, self.xy_m2], [self.xy_m2, self.yy_m2]])


# ---------------------------------------------------------------- raw sensor data


class LaserScan(Message):
    """One planar laser scan: beam i at angle_min_rad + i * angle_increment_rad (robot frame).

    A range of NaN, inf or 0 means "no return", as scanner drivers write it.
    """

    kind: ClassVar[str] = "laser_scan"
    stamp_ns: Stamp
    seq: int = Field(ge=0, default=0)
    frame_id: str = Field("laser", max_length=MAX_NAME)
    angle_min_rad: Finite
    angle_increment_rad: float = Field(gt=0.0, le=math.radians(10.0), allow_inf_nan=False)
    range_min_m: NonNegative = 0.0
    range_max_m: float = Field(gt=0.0, le=1000.0, allow_inf_nan=False)
    ranges_m: Ranges  # at most MAX_BEAMS

    @model_validator(mode="after")
    def _span(self) -> "LaserScan":
        if abs(self.angle_min_rad) > 2 * math.pi:
            raise ValueError(f"angle_min_rad {self.angle_min_rad} outside [-2pi, 2pi]")
        span = self.angle_increment_rad * max(len(self.ranges_m) - 1, 0)
        if span > 2 * math.pi + 1e-6:
            raise ValueError(f"scan spans {math.degrees(span):.1f} deg > 360 deg")
        if self.range_min_m >= self.range_max_m:
            raise ValueError("range_min_m must be below range_max_m")
        return self

    def angles_rad(self) -> np.ndarray:
        return (self.angle_min_rad + self.angle_increment_rad * np.arange(len(self.ranges_m))).astype(
            np.float64
        )


class Odometry(Message):
    """Robot pose in the odometry frame and its velocity in the robot frame."""

    kind: ClassVar[str] = "odometry"
    stamp_ns: Stamp
    x_m: Finite
    y_m: Finite
    yaw_rad: Finite
    linear_mps: Finite = 0.0
    angular_radps: Finite = 0.0


class PanTiltState(Message):
    """Pan-tilt-zoom camera state at stamp_ns: pan positive to the left, tilt positive up."""

    kind: ClassVar[str] = "pan_tilt_state"
    stamp_ns: Stamp
    pan_rad: Finite
    tilt_rad: Finite
    fov_h_rad: float = Field(gt=0.0, lt=math.pi, default=math.radians(48.0))
    fov_v_rad: float = Field(gt=0.0, lt=math.pi, default=math.radians(37.0))
    moving: bool = False


class CameraImage(Message):
    """One colour camera frame as JPEG bytes, with the acquisition time of its exposure."""

    kind: ClassVar[str] = "camera_image"
    stamp_ns: Stamp
    seq: int = Field(ge=0, default=0)
    width_px: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    height_px: int = Field(gt=0, le=MAX_IMAGE_SIDE)
    jpeg: bytes = Field(min_length=4, max_length=MAX_JPEG_BYTES)  # and <= width * height * 3 + overhead

    @field_validator("jpeg")
    @classmethod
    def _is_jpeg(cls, v: bytes) -> bytes:
        if v[:2] != b"\xff\xd8":
            raise ValueError("not a JPEG (no SOI marker)")
        return v

    @model_validator(mode="after")
    def _jpeg_fits(self) -> "CameraImage":
        most = self.width_px * self.height_px * 3 + MAX_JPEG_OVERHEAD
        if len(self.jpeg) > most:
            raise ValueError(f"{len(self.jpeg)} JPEG bytes for {self.width_px}x{self.height_px} pixels "
                             f"(at most {most})")
        return self


# ---------------------------------------------------------------- commands (move hardware)


class VelocityCommand(Message):
    """Differential-drive command in the robot frame."""

    kind: ClassVar[str] = "velocity_command"
    stamp_ns: Stamp
    linear_mps: float = Field(ge=-2.0, le=2.0, allow_inf_nan=False)
    angular_radps: float = Field(ge=-4.0, le=4.0, allow_inf_nan=False)
    source: str = Field("", max_length=MAX_TEXT)
    #: stamp of the input this command answers (the AnchorOfInterest or LaserScan it was computed
    #: for); None for commands of the base's own (watchdog stops). The lockstep sim waits on it.
    responds_to_ns: Stamp | None = None


class PanTiltCommand(Message):
    """Absolute pan-tilt target; only the anchor of interest's process may send it."""

    kind: ClassVar[str] = "pan_tilt_command"
    stamp_ns: Stamp
    pan_rad: float = Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)
    tilt_rad: float = Field(ge=-math.pi / 2, le=math.pi / 2, allow_inf_nan=False)
    anchor_id: int | None = None
    searching: bool = False


# ---------------------------------------------------------------- operator commands


class InterestCommand(Message):
    """An operator's choice of the person to follow: 'nearest', 'tallest', a name, 'anchor:<id>', 'none'."""

    kind: ClassVar[str] = "interest_command"
    stamp_ns: Stamp
    description: str = Field(min_length=1, max_length=200)
    operator: str = Field("", max_length=MAX_NAME)


class EnrolCommand(Message):
    """Enrol the face of a person (the anchor of interest unless anchor_id is given) under name."""

    kind: ClassVar[str] = "enrol_command"
    stamp_ns: Stamp
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9 _.\-]+$")
    anchor_id: int | None = None
    n_frames: int = Field(default=10, ge=1, le=50)
    operator: str = Field("", max_length=MAX_NAME)


# ---------------------------------------------------------------- percepts


class LegPercept(Message):
    """A pair of legs or a single leg not in a pair (paper 6.1), relative to the robot.

    `is_pair` means "a person candidate": a leg pair seen in one scan (the detector), or a confirmed
    person track (services/base/leg_tracker.py); the anchoring core's find founds persons only from
    these (paper 6.3). `score`: the detector's leg probability, or the person track's confidence.
    `track_id`: the leg tracker's person track (None from the detector); the anchoring core keeps an
    anchor on the same track when two people cross (JSON dumps leave out None).
    """

    kind: ClassVar[str] = "leg_percept"
    bearing_rad: float = Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)
    range_m: NonNegative
    is_pair: bool
    x_m: Finite
    y_m: Finite
    covariance: Covariance2
    width_m: NonNegative = 0.0
    score: Probability = 1.0
    track_id: int | None = Field(None, ge=0, exclude_if=lambda v: v is None)


class LegPercepts(Message):
    """All leg percepts of one scan."""

    kind: ClassVar[str] = "leg_percepts"
    stamp_ns: Stamp
    scan_seq: int = Field(ge=0, default=0)
    percepts: tuple[LegPercept, ...] = Field((), max_length=MAX_LEG_PERCEPTS)
    processing_ns: int = Field(ge=0, default=0)


class IdentityScore(BaseModel):
    """Posterior probability of one enrolled name ('unknown' for the rejection class)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str = Field(min_length=1, max_length=MAX_NAME)
    probability: Probability


class FacePercept(Message):
    """A skin region verified as a face (paper 6.2), with attributes relative to the robot."""

    kind: ClassVar[str] = "face_percept"
    bearing_rad: float = Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)
    elevation_rad: Finite = 0.0
    distance_m: NonNegative
    height_m: Finite
    bearing_var_rad2: NonNegative = 0.0025
    distance_var_m2: NonNegative = 0.09
    box_px: tuple[int, int, int, int] = Field(description="left, top, width, height")
    residual: NonNegative = 0.0
    identity: tuple[IdentityScore, ...] = Field((), max_length=MAX_NAMES)


class FacePercepts(Message):
    """All face percepts of one image, with the pan-tilt state at the image's acquisition time."""

    kind: ClassVar[str] = "face_percepts"
    stamp_ns: Stamp
    image_seq: int = Field(ge=0, default=0)
    pan_rad: Finite = 0.0
    tilt_rad: Finite = 0.0
    fov_h_rad: float = Field(gt=0.0, lt=math.pi, default=math.radians(48.0))
    percepts: tuple[FacePercept, ...] = Field((), max_length=MAX_FACES)
    processing_ns: int = Field(ge=0, default=0)


# ---------------------------------------------------------------- anchors


class PersonAnchor(Message):
    """A composite person anchor (paper 4, 6.4): position in odom and relative to the robot."""

    kind: ClassVar[str] = "person_anchor"
    anchor_id: int = Field(ge=0)
    x_m: Finite
    y_m: Finite
    covariance: Covariance2
    bearing_rad: float = Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)
    distance_m: NonNegative
    height_m: float | None = None
    name: tuple[IdentityScore, ...] = Field((), max_length=MAX_NAMES)
    grounded: bool
    legs_grounded: bool
    face_grounded: bool
    legs_last_stamp_ns: int | None = None
    face_last_stamp_ns: int | None = None
    legs_state: Literal["find", "track", "reacquire"] = "find"
    face_state: Literal["find", "track", "reacquire"] = "find"
    #: how sure the laser pipeline is that this is a person: the score of the newest leg percept
    #: anchored (the leg tracker's person confidence; 1.0 with the paper's rule, or without legs yet).
    #: Always on the wire; JSON dumps leave out the default 1.0 (records of the paper's pipeline stay as they were)
    confidence: Probability = Field(1.0, exclude_if=lambda v: v == 1.0)


class PersonAnchors(Message):
    """All person anchors at stamp_ns (the newest signature time fused)."""

    kind: ClassVar[str] = "person_anchors"
    stamp_ns: Stamp
    anchors: tuple[PersonAnchor, ...] = Field((), max_length=MAX_ANCHORS)
    dropped_late_total: int = Field(ge=0, default=0)


class AnchorOfInterest(Message):
    """The person the robot follows and the camera looks at; anchor_id None: nobody."""

    kind: ClassVar[str] = "anchor_of_interest"
    stamp_ns: Stamp
    anchor_id: int | None = None
    reason: str = Field("", max_length=MAX_TEXT)
    searching: bool = False
    target_name: str | None = Field(None, max_length=MAX_TEXT)  # from a description (<= 200 chars)
    x_m: Finite = 0.0
    y_m: Finite = 0.0
    bearing_rad: float = Field(ge=-math.pi, le=math.pi, default=0.0, allow_inf_nan=False)
    distance_m: NonNegative = 0.0
    # when the anchor's legs / face were last seen (acquisition stamps, as in PersonAnchor): how
    # fresh the position is, for the follow controller; None: never, or an older publisher
    legs_last_stamp_ns: int | None = None
    face_last_stamp_ns: int | None = None
    # why the robot follows whom (issue 12): the enrolled identity followed, the mean identification
    # of this anchor's faces as that person and the newest of those faces' stamp; wanted_name: a lost
    # person's identity a face may re-identify. Left out of JSON dumps when None (older records)
    identity_name: str | None = Field(None, max_length=MAX_NAME, exclude_if=lambda v: v is None)
    identity_p: Probability | None = Field(None, exclude_if=lambda v: v is None)
    identity_face_ns: int | None = Field(None, ge=0, exclude_if=lambda v: v is None)
    wanted_name: str | None = Field(None, max_length=MAX_NAME, exclude_if=lambda v: v is None)


# ---------------------------------------------------------------- health and simulation


HealthKey = Annotated[str, Field(max_length=MAX_TEXT)]


class Health(Message):
    """A service's periodic status: counters of handled and rejected messages per key."""

    kind: ClassVar[str] = "health"
    stamp_ns: Stamp
    service: str = Field(min_length=1, max_length=MAX_NAME)
    state: Literal["starting", "running", "degraded", "stopping"] = "running"
    handled: dict[HealthKey, int] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS)
    rejected: dict[HealthKey, int] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS)
    dropped: dict[HealthKey, int] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS)
    queued: dict[HealthKey, int] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS,
                                         description="input queue lengths when sent")
    detail: str = Field("", max_length=MAX_DETAIL)


class TruePerson(BaseModel):
    """Ground truth of one simulated person in the world frame (= odom at start)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    person_id: str = Field(max_length=MAX_NAME)
    name: str = Field("", max_length=MAX_NAME)
    x_m: Finite
    y_m: Finite
    yaw_rad: Finite
    height_m: NonNegative
    looking_at_robot: bool = False


class GroundTruth(Message):
    """Simulation only: robot pose and people at stamp_ns."""

    kind: ClassVar[str] = "ground_truth"
    stamp_ns: Stamp
    robot_x_m: Finite
    robot_y_m: Finite
    robot_yaw_rad: Finite
    people: tuple[TruePerson, ...] = Field((), max_length=MAX_PEOPLE)


class ClockTick(Message):
    """Simulation only: the simulator's time, published on sim/clock at every world step.

    Services started with [runtime].clock = "sim" stamp their outputs with the newest tick
    (anchorbot.common.clock.BusClock); timers, rates and heartbeat safety stay on the monotonic clock.
    """

    kind: ClassVar[str] = "clock_tick"
    stamp_ns: Stamp


MessageCount = Annotated[int, Field(ge=0)]


class StepDone(Message):
    """Lockstep only: a service's acknowledgement "done with tick stamp_ns" (the step barrier,
    common/step_barrier.py). Sent by the runtime on the sim clock whenever the service has drained
    every queued input and no handler, timer or link of it is busy; the counts are cumulative since
    the service started, per key suffix: messages taken from its input queues (handled, rejected or
    dropped) and messages it published, so the simulator can tell that everything caused by its last
    publication has been consumed without knowing what any service publishes."""

    kind: ClassVar[str] = "step_done"
    stamp_ns: Stamp  # the newest sim clock tick the service has seen
    service: str = Field(min_length=1, max_length=MAX_NAME)
    incarnation: int = Field(0, ge=0, description="tells a restarted process from its predecessor")
    consumed: dict[HealthKey, MessageCount] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS)
    published: dict[HealthKey, MessageCount] = Field(default_factory=dict, max_length=MAX_HEALTH_KEYS)


MESSAGE_TYPES: tuple[type[Message], ...] = (
    LaserScan,
    Odometry,
    PanTiltState,
    CameraImage,
    VelocityCommand,
    PanTiltCommand,
    InterestCommand,
    EnrolCommand,
    LegPercepts,
    FacePercepts,
    PersonAnchors,
    AnchorOfInterest,
    Health,
    GroundTruth,
    ClockTick,
    StepDone,
)


def construct_trusted(cls, values: dict, defaults: dict | None = None):
    """A message from values that already satisfy its fields' constraints (+ the other fields'
    plain `defaults`), without pydantic's validation: what model_construct does, without its
    per-field work (6x faster). For values a core computed itself; received data goes through the
    codec's validation. defaults None: the message has fields this cannot fill, so model_construct."""
    if defaults is None:
        return cls.model_construct(**values)
    if defaults:
        values = {**values, **defaults}
    obj = cls.__new__(cls)
    object.__setattr__(obj, "__dict__", values)
    object.__setattr__(obj, "__pydantic_fields_set__", set(values) - set(defaults))
    object.__setattr__(obj, "__pydantic_extra__", None)
    object.__setattr__(obj, "__pydantic_private__", None)
    return obj
