"""The experiment's identification diagnosis (issue 12): every face percept is given to the true
person nearest in bearing and counted as identified as that person, someone else or unknown."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common import messages as m
from anchorbot.tools.eval.experiment import face_identity_counts, face_percept_identity, identity_summary


def _face(bearing: float, width: int, *scores: tuple[str, float]) -> m.FacePercept:
    return m.FacePercept(bearing_rad=bearing, distance_m=1.0, height_m=1.6, box_px=(10, 10, width, width),
                         identity=tuple(m.IdentityScore(name=n, probability=p) for n, p in scores))


def test_faces_are_counted_per_true_person_as_self_other_or_unknown():
    truth = [m.GroundTruth(stamp_ns=1_000, robot_x_m=0.0, robot_y_m=0.0, robot_yaw_rad=math.pi / 2, people=(
        m.TruePerson(person_id="P1", name="Anna", x_m=0.0, y_m=2.0, yaw_rad=0.0, height_m=1.7, looking_at_robot=True),
        m.TruePerson(person_id="P2", name="Ben", x_m=2.0, y_m=0.0, yaw_rad=0.0, height_m=1.7)))]
    faces = [m.FacePercepts(stamp_ns=1_010, percepts=(
        _face(0.0, 40, ("Anna", 0.9), ("unknown", 0.1)),          # P1 straight ahead, identified
        _face(0.01, 20, ("unknown", 0.7), ("Anna", 0.3)),         # P1 again, unknown
        _face(-math.pi / 2, 30, ("Anna", 0.8), ("unknown", 0.2)),  # P2 on the right, taken for Anna
        _face(-math.pi / 4, 30, ("Ben", 0.9))))]                  # nobody there: not counted
    c = face_identity_counts(faces, truth, np.array([g.stamp_ns for g in truth]))
    assert c["P1"]["all"] == {"self": 1, "other": 0, "unknown": 1}
    assert c["P1"]["frontal"] == {"self": 1, "other": 0, "unknown": 1}
    assert c["P1"][">=32px"] == {"self": 1, "other": 0, "unknown": 0}
    assert c["P1"]["18-24px"] == {"self": 0, "other": 0, "unknown": 1}
    assert c["P2"]["all"] == {"self": 0, "other": 1, "unknown": 0} and "frontal" not in c["P2"]
    assert c["P2"]["taken_for"] == {"Anna": 1} and "taken_for" not in c["P1"]
    assert identity_summary([{"face_identity": c}], "P1") == "all 1/0/1, frontal 1/0/1, 18-24px 0/0/1, >=32px 1/0/0"


def test_a_best_name_below_the_rejection_threshold_is_unknown():
    assert face_percept_identity(_face(0.0, 20, ("Anna", 0.45), ("unknown", 0.4))) == "unknown"
    assert face_percept_identity(_face(0.0, 20)) == "unknown"
    assert face_percept_identity(_face(0.0, 20, ("Anna", 0.55))) == "Anna"


def test_the_pre_enrolment_keeps_every_distance():
    """The identifier keeps only its newest max_samples: with 4 samples a frame the experiment's
    pre-enrolment kept just the faces at 1.6-2.0 m, and P1 in front of the robot came out unknown."""
    from anchorbot.services.vision.identification import IdentifierConfig
    from anchorbot.tools.eval.experiment import ENROL_DISTANCES_M, ENROL_SAMPLES_PER_FRAME

    places = 5
    assert ENROL_SAMPLES_PER_FRAME * len(ENROL_DISTANCES_M) * places <= IdentifierConfig().max_samples
    assert min(ENROL_DISTANCES_M) <= 0.8  # where P1 stops in front of the robot (GuideParams: 0.65-0.90 m)
