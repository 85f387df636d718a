"""Tunable figures of the anchoring core, with the paper's values as defaults where it gives them."""
from __future__ import annotations

import math
from dataclasses import dataclass

from anchorbot.common.robot_geometry import PAPER_ROBOT


@dataclass(frozen=True)
class AnchoringParameters:
    # find (paper 6.3): only in front of the robot and closer than 3 m
    find_max_range_m: float = 3.0
    find_half_angle_rad: float = math.pi / 2
    # motion model (paper 6.4): "random_walk" (paper) or "constant_velocity" (alternative)
    motion_model: str = "random_walk"
    motion_q_m2_per_s: float = 0.5
    # fusion list (paper 4)
    fusion_horizon_s: float = 2.0
    name_floor: float = 0.05
    # composition model (paper 6.4, Fig. 7): legs on the floor at the person, face at head height
    legs_offset_std_m: float = 0.15
    face_offset_std_m: float = 0.25
    legs_distance_tol_m: float = 0.6
    legs_lateral_tol_m: float = 0.6
    face_bearing_tol_rad: float = math.radians(15.0)
    face_distance_tol_m: float = 0.8
    face_height_min_m: float = 1.0
    face_height_max_m: float = 2.1
    face_height_tol_m: float = 0.25
    # scoring (paper 5): score = gate - Mahalanobis^2, positive inside the gate
    gate_chi2: float = 9.21  # 99 % for 2 degrees of freedom
    identity_weight: float = 2.0
    track_id_bonus: float = 20.0  # a leg percept of the person track an anchor took last (leg tracker)
    assignment_node_budget: int = 50_000
    # supervisor (paper 5)
    remove_after_s: float = 4.0
    interest_approach_m: float = 1.0  # paper, section 7: "approaching the robot (<1 m)"
    interest_front_half_angle_rad: float = math.radians(30.0)
    interest_stand_s: float = 1.0  # after losing someone unidentified (active search), approach = standing in front this long
    interest_stand_m: float = 0.15  # ... within this of one place
    interest_needs_legs: bool = True  # approach counts only with legs grounded (a real person in front)
    face_founds_person: bool = False  # a face alone does not start a person (skin-coloured wood, posters)
    # camera
    camera_height_m: float = PAPER_ROBOT.camera_height_m  # paper, section 6; the service passes [robot.geometry]
    default_head_height_m: float = 1.60
    keep_in_view_fraction: float = 0.5  # re-point when the target leaves this part of the half FOV
    # active search and descriptions (beyond the paper)
    active_search: bool = True  # search for the named person of interest when lost or contradicted
    # on a contradicting face: False drops the anchor of interest and searches (camera visits the
    # candidates); True keeps following the tracked person while faces in view are checked
    keep_following_on_contradiction: bool = False
    aoi_lost_after_s: float = 1.5
    identity_confident_p: float = 0.6
    identity_contradiction_p: float = 0.2
    search_dwell_s: float = 1.0
    search_timeout_s: float = 20.0
    # identity as evidence (issue 12): faces per anchor, a running mean of their identifications
    identity_evidence_weight: float = 0.3  # the newest face's weight at least (about the last 3 faces)
    identity_decay: float = 0.85  # each face decays the counts of confident identifications by this
    identity_fade_s: float = 5.0  # ... and the time since the anchor's previous face by exp(-dt / this)
    identity_min_faces: float = 1.5  # confident identifications (decayed) before an anchor's evidence says someone
    identity_learn_faces: float = 2.5  # ... before the identity the anchor of interest follows is learned
    identity_rebind_ratio: float = 3.0  # ... and that many times anyone else's, to bind the person followed again
    identity_fresh_s: float = 3.0  # a search binds on faces from at most this long before it started
    # the anchor of interest's leg track may not move faster than a person walks (with active search)
    jump_speed_mps: float = 1.2
    jump_slack_m: float = 0.15
    jump_max_m: float = 0.6  # ... and never farther than this (after a while unseen)
    jump_beside_m: float = 0.35  # a percept this far from the followed legs in the same scan is someone else's
    jump_beside_for_s: float = 3.0  # ... and its place stays refused to them this long after
    jump_beside_near_m: float = 0.2  # ... unless it is this close to where they were last
    # ... nor a percept on the line of sight to them, occluder_m nearer (within occluder_half_width_m of
    # it), for occluder_for_s after they were last seen: someone passing in front hides them
    occluder_m: float = 0.2
    occluder_half_width_m: float = 0.3
    occluder_for_s: float = 1.5
    # ... and, of percepts of two people in their gate, only the one nearest their course (a straight
    # line fitted to their own percepts of the last course_fit_s)
    course_fit_s: float = 1.0
    # ... nor a percept that is the best one of another person tracked apart from them lately, unless it
    # is this many times nearer to them than to the other (a crosser's legs met theirs)
    contest_near_ratio: float = 0.5
    contest_tracked_s: float = 0.6  # ... and whose legs were tracked scan after scan this long
    wanted_for_s: float = 300.0  # a lost anchor of interest's identity stays wanted this long
    small_person_max_m: float = 1.65
    tall_person_min_m: float = 1.80
    # time
    pose_history_s: float = 5.0
    reset_after_backwards_s: float = 5.0
