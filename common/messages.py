"""Every message family of anchorbot as a frozen, self-validating pydantic model.

Conventions: SI units in field names; `stamp_ns` is the acquisition time of the sensor data the
message came from (nanoseconds, one clock shared by both computers); the robot frame is ROS REP 103
(x forward, y left, angles counter-clockwise, 0 straight ahead); the odometry frame is "odom".
Float arrays are read-only float32 numpy arrays; the codec sends them as little-endian bytes.
"""
from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.functional_validators import BeforeValidator

SCHEMA_VERSION = 1


def _to_float32_array(value: Any) -> np.ndarray:
    """Accept an ndarray, a sequence of numbers or little-endian float32 bytes; return read-only f4."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        if len(value) % 4:
            raise ValueError(f"float32 array bytes must be a multiple of 4 long, got {len(value)}")
        arr = np.frombuffer(value, dtype="<f4")
    else:
        arr = np.asarray(value, dtype=np.float32)
        if arr.ndim != 1:
            raise ValueError(f"expected a 1-D array, got shape {arr.shape}")
        if not arr.flags.writeable and arr.dtype == np.dtype("<f4"):
            return arr
        arr = arr.astype("<f4", copy=True)
    arr.flags.writeable = False
    return arr


Float32Array = Annotated[np.ndarray, BeforeValidator(_to_float32_array)]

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
    frame_id: str = "laser"
    angle_min_rad: Finite
    angle_increment_rad: float = Field(gt=0.0, le=math.radians(10.0), allow_inf_nan=False)
    range_min_m: NonNegative = 0.0
    range_max_m: float = Field(gt=0.0, le=1000.0, allow_inf_nan=False)
    ranges_m: Float32Array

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
    width_px: int = Field(gt=0, le=8192)
    height_px: int = Field(gt=0, le=8192)
    jpeg: bytes = Field(min_length=4)

    @field_validator("jpeg")
    @classmethod
    def _is_jpeg(cls, v: bytes) -> bytes:
        if v[:2] != b"\xff\xd8":
            raise ValueError("not a JPEG (no SOI marker)")
        return v


# ---------------------------------------------------------------- commands (move hardware)


class VelocityCommand(Message):
    """Differential-drive command in the robot frame."""

    kind: ClassVar[str] = "velocity_command"
    stamp_ns: Stamp
    linear_mps: float = Field(ge=-2.0, le=2.0, allow_inf_nan=False)
    angular_radps: float = Field(ge=-4.0, le=4.0, allow_inf_nan=False)
    source: str = ""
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
    operator: str = ""


class EnrolCommand(Message):
    """Enrol the face of a person (the anchor of interest unless anchor_id is given) under name."""

    kind: ClassVar[str] = "enrol_command"
    stamp_ns: Stamp
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9 _.\-]+$")
    anchor_id: int | None = None
    n_frames: int = Field(default=10, ge=1, le=50)
    operator: str = ""


# ---------------------------------------------------------------- percepts


class LegPercept(Message):
    """A pair of legs or a single leg not in a pair (paper 6.1), relative to the robot.

    `is_pair` means "a person candidate": a leg pair seen in one scan (the detector), or a confirmed
    person track (services/base/leg_tracker.py); the anchoring core's find founds persons only from
    these (paper 6.3). `score`: the detector's leg probability, or the person track's confidence.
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


class LegPercepts(Message):
    """All leg percepts of one scan."""

    kind: ClassVar[str] = "leg_percepts"
    stamp_ns: Stamp
    scan_seq: int = Field(ge=0, default=0)
    percepts: tuple[LegPercept, ...] = ()
    processing_ns: int = Field(ge=0, default=0)


class IdentityScore(BaseModel):
    """Posterior probability of one enrolled name ('unknown' for the rejection class)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str = Field(min_length=1, max_length=64)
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
    identity: tuple[IdentityScore, ...] = ()


class FacePercepts(Message):
    """All face percepts of one image, with the pan-tilt state at the image's acquisition time."""

    kind: ClassVar[str] = "face_percepts"
    stamp_ns: Stamp
    image_seq: int = Field(ge=0, default=0)
    pan_rad: Finite = 0.0
    tilt_rad: Finite = 0.0
    fov_h_rad: float = Field(gt=0.0, lt=math.pi, default=math.radians(48.0))
    percepts: tuple[FacePercept, ...] = ()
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
    name: tuple[IdentityScore, ...] = ()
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
    anchors: tuple[PersonAnchor, ...] = ()
    dropped_late_total: int = Field(ge=0, default=0)


class AnchorOfInterest(Message):
    """The person the robot follows and the camera looks at; anchor_id None: nobody."""

    kind: ClassVar[str] = "anchor_of_interest"
    stamp_ns: Stamp
    anchor_id: int | None = None
    reason: str = ""
    searching: bool = False
    target_name: str | None = None
    x_m: Finite = 0.0
    y_m: Finite = 0.0
    bearing_rad: float = Field(ge=-math.pi, le=math.pi, default=0.0, allow_inf_nan=False)
    distance_m: NonNegative = 0.0
    # when the anchor's legs / face were last seen (acquisition stamps, as in PersonAnchor): how
    # fresh the position is, for the follow controller; None: never, or an older publisher
    legs_last_stamp_ns: int | None = None
    face_last_stamp_ns: int | None = None


# ---------------------------------------------------------------- health and simulation


class Health(Message):
    """A service's periodic status: counters of handled and rejected messages per key."""

    kind: ClassVar[str] = "health"
    stamp_ns: Stamp
    service: str = Field(min_length=1)
    state: Literal["starting", "running", "degraded", "stopping"] = "running"
    handled: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict)
    queued: dict[str, int] = Field(default_factory=dict, description="input queue lengths when sent")
    detail: str = ""


class TruePerson(BaseModel):
    """Ground truth of one simulated person in the world frame (= odom at start)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    person_id: str
    name: str = ""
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
    people: tuple[TruePerson, ...] = ()


class ClockTick(Message):
    """Simulation only: the simulator's time, published on sim/clock at every world step.

    Services started with [runtime].clock = "sim" stamp their outputs with the newest tick
    (common.clock.BusClock); timers, rates and heartbeat safety stay on the monotonic clock.
    """

    kind: ClassVar[str] = "clock_tick"
    stamp_ns: Stamp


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
)

