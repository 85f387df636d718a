"""The one place that builds Zenoh key expressions: anchorbot/<robot>/<family>/...

Each Topic names a key and the message type that travels on it, so a service declares its inputs
and outputs once, as Topics. Only keys under cmd/ move hardware; only the base and anchoring
services may publish them (enforced by Zenoh access control in deploy/).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Generic, TypeVar

from anchorbot.common import messages as m

PREFIX = "anchorbot"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

M = TypeVar("M", bound=m.Message)


@dataclass(frozen=True)
class Topic(Generic[M]):
    """A key suffix below anchorbot/<robot>/ and the message type it carries."""

    suffix: str
    message: type[M]
    sensor_stream: bool = True  # drop-oldest when a consumer lags; False: FIFO, never dropped

    def key(self, robot: str) -> str:
        return f"{robot_prefix(robot)}/{self.suffix}"


def robot_prefix(robot: str) -> str:
    if not _NAME.match(robot):
        raise ValueError(f"robot name {robot!r} must match {_NAME.pattern}")
    return f"{PREFIX}/{robot}"


def everything(robot: str) -> str:
    """What a dashboard or recorder subscribes."""
    return f"{robot_prefix(robot)}/**"


LASER_SCAN = Topic("sensor/laser/scan", m.LaserScan)
ODOMETRY = Topic("sensor/odom", m.Odometry)
PAN_TILT_STATE = Topic("sensor/ptz/state", m.PanTiltState)
CAMERA_IMAGE = Topic("sensor/camera/image", m.CameraImage)
LEG_PERCEPTS = Topic("percept/legs", m.LegPercepts)
FACE_PERCEPTS = Topic("percept/faces", m.FacePercepts)
PERSON_ANCHORS = Topic("anchor/persons", m.PersonAnchors)
ANCHOR_OF_INTEREST = Topic("anchor/interest", m.AnchorOfInterest)
VELOCITY_COMMAND = Topic("cmd/velocity", m.VelocityCommand, sensor_stream=False)
PAN_TILT_COMMAND = Topic("cmd/ptz", m.PanTiltCommand, sensor_stream=False)
INTEREST_COMMAND = Topic("op/interest", m.InterestCommand, sensor_stream=False)
ENROL_COMMAND = Topic("op/enrol", m.EnrolCommand, sensor_stream=False)
GROUND_TRUTH = Topic("sim/truth", m.GroundTruth)
DEBUG_IMAGE = Topic("debug/vision/image", m.CameraImage)  # the vision service's frames with boxes and names
# Simulation only: the simulator's clock (anchorbot.common.clock.BusClock follows it when [runtime].clock = "sim").
SIM_CLOCK = Topic("sim/clock", m.ClockTick)
# Lockstep only: every service on the sim clock acknowledges each tick (common/step_barrier.py).
STEP_DONE = Topic("lockstep/done", m.StepDone)

TOPICS: tuple[Topic, ...] = (
    LASER_SCAN, ODOMETRY, PAN_TILT_STATE, CAMERA_IMAGE, LEG_PERCEPTS, FACE_PERCEPTS,
    PERSON_ANCHORS, ANCHOR_OF_INTEREST, VELOCITY_COMMAND, PAN_TILT_COMMAND, INTEREST_COMMAND,
    ENROL_COMMAND, GROUND_TRUTH, DEBUG_IMAGE, SIM_CLOCK, STEP_DONE,
)


def health_status(robot: str, service: str) -> str:
    """Where a service publishes its Health message."""
    return f"{robot_prefix(robot)}/health/status/{_checked(service)}"


def liveliness(robot: str, service: str) -> str:
    """The liveliness token a running service holds."""
    return f"{robot_prefix(robot)}/health/alive/{_checked(service)}"


def liveliness_all(robot: str) -> str:
    return f"{robot_prefix(robot)}/health/alive/*"


def clock_ping(robot: str) -> str:
    """Where a service measuring clock offsets sends its pings (anchorbot.common.clock_offset)."""
    return f"{robot_prefix(robot)}/health/clock/ping"


def clock_pong(robot: str, service: str) -> str:
    """Where `service` answers clock pings."""
    return f"{robot_prefix(robot)}/health/clock/pong/{_checked(service)}"


def clock_pong_all(robot: str) -> str:
    return f"{robot_prefix(robot)}/health/clock/pong/*"


def enrolled_people(robot: str) -> str:
    """Where vision answers queries for the names it has enrolled (common/operator_query.py)."""
    return f"{robot_prefix(robot)}/health/people/vision"


def _checked(name: str) -> str:
    if not _NAME.match(name):
        raise ValueError(f"name {name!r} must match {_NAME.pattern}")
    return name


def topic_for_key(robot: str, key: str) -> Topic | None:
    """The Topic whose key is `key`, or None (health keys are not Topics)."""
    prefix = robot_prefix(robot) + "/"
    if not key.startswith(prefix):
        return None
    suffix = key[len(prefix):]
    for topic in TOPICS:
        if topic.suffix == suffix:
            return topic
    return None
