"""A small fixed scene for the dashboard tests: robot, two persons (one the anchor of interest),
a scan, leg and face percepts, a camera image, ground truth and health, as messages."""
from __future__ import annotations

import math

import cv2
import numpy as np

from anchorbot.common import keys
from anchorbot.common import messages as m

T0 = 1_700_000_000_000_000_000
ROBOT_POSE = (1.0, 0.5, 0.3)  # x_m, y_m, yaw_rad in odom
PERSON_A = (3.0, 0.5)          # 2 m right of the robot in odom: drawn 2 * px_per_m right of it
PERSON_B = (1.0, 2.0)          # 1.5 m above the robot: the anchor of interest


def jpeg(width: int = 320, height: int = 240) -> bytes:
    img = np.full((height, width, 3), 60, np.uint8)
    cv2.rectangle(img, (140, 60), (180, 110), (120, 160, 220), -1)  # a skin-ish patch where the face box is
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def scene(stamp_ns: int = T0) -> list[tuple[keys.Topic | str, m.Message]]:
    """(topic or health key suffix, message) pairs, in publication order."""
    x, y, yaw = ROBOT_POSE
    odom = m.Odometry(stamp_ns=stamp_ns, x_m=x, y_m=y, yaw_rad=yaw)
    n = 361
    ranges = np.full(n, 3.0, np.float32)
    ranges[:10] = np.nan
    scan = m.LaserScan(stamp_ns=stamp_ns, angle_min_rad=-math.pi / 2, angle_increment_rad=math.pi / (n - 1),
                       range_max_m=10.0, ranges_m=ranges)
    cov = m.Covariance2(xx_m2=0.04, xy_m2=0.0, yy_m2=0.01)
    persons = m.PersonAnchors(stamp_ns=stamp_ns, anchors=(
        m.PersonAnchor(anchor_id=1, x_m=PERSON_A[0], y_m=PERSON_A[1], covariance=cov, bearing_rad=-0.3,
                       distance_m=2.0, grounded=True, legs_grounded=True, face_grounded=False,
                       legs_state="track"),
        m.PersonAnchor(anchor_id=2, x_m=PERSON_B[0], y_m=PERSON_B[1], covariance=cov, bearing_rad=1.27,
                       distance_m=1.5, height_m=1.75, grounded=True, legs_grounded=True, face_grounded=True,
                       name=(m.IdentityScore(name="Alice", probability=0.9),), legs_state="track",
                       face_state="track"),
    ))
    interest = m.AnchorOfInterest(stamp_ns=stamp_ns, anchor_id=2, reason="nearest", x_m=PERSON_B[0],
                                  y_m=PERSON_B[1])
    leg_cov = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
    legs = m.LegPercepts(stamp_ns=stamp_ns, percepts=(
        m.LegPercept(bearing_rad=0.0, range_m=1.0, is_pair=True, x_m=1.0, y_m=0.0, covariance=leg_cov),))
    faces = m.FacePercepts(stamp_ns=stamp_ns, image_seq=7, percepts=(
        m.FacePercept(bearing_rad=0.2, distance_m=1.5, height_m=1.7, box_px=(140, 60, 40, 50),
                      identity=(m.IdentityScore(name="Alice", probability=0.8),)),))
    image = m.CameraImage(stamp_ns=stamp_ns, seq=7, width_px=320, height_px=240, jpeg=jpeg())
    truth = m.GroundTruth(stamp_ns=stamp_ns, robot_x_m=x, robot_y_m=y, robot_yaw_rad=yaw, people=(
        m.TruePerson(person_id="p1", name="P1", x_m=3.05, y_m=0.45, yaw_rad=0.0, height_m=1.8),))
    health = m.Health(stamp_ns=stamp_ns, service="anchoring", handled={"percept/legs": 10},
                      rejected={"percept/legs": 1})
    return [(keys.ODOMETRY, odom), (keys.LASER_SCAN, scan), (keys.LEG_PERCEPTS, legs),
            (keys.FACE_PERCEPTS, faces), (keys.CAMERA_IMAGE, image), (keys.PERSON_ANCHORS, persons),
            (keys.ANCHOR_OF_INTEREST, interest), (keys.GROUND_TRUTH, truth),
            ("health/status/anchoring", health)]


def key_of(robot: str, topic: keys.Topic | str) -> str:
    return topic.key(robot) if isinstance(topic, keys.Topic) else f"{keys.robot_prefix(robot)}/{topic}"


def suffix(topic: keys.Topic | str) -> str:
    return topic.suffix if isinstance(topic, keys.Topic) else topic
