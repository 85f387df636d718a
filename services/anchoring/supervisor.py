"""The supervising module (paper, section 5): overall percept selection over all person anchors,
new anchors from left-over percepts, removal of stale anchors, the anchor of interest and the
schedule of the steerable camera (only the anchor of interest may steer it)."""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.active_search import ActiveSearch
from anchorbot.services.anchoring.anchor import Functionality
from anchorbot.services.anchoring.assignment import NO_PERCEPT, Assignment, assign
from anchorbot.services.anchoring.component_anchor import find_matches_fast, in_view, score_matrix
from anchorbot.services.anchoring.composition_model import CompositionModel
from anchorbot.services.anchoring.description import Description, parse_description, resolve_description
from anchorbot.services.anchoring.frame import odom_to_polar, odom_to_polar_many, robot_to_odom_many
from anchorbot.services.anchoring.fusion_list import FACE, LEGS, Signature
from anchorbot.services.anchoring.fusion_model import UNKNOWN, most_likely_name
from anchorbot.services.anchoring.identity_evidence import IdentityEvidence, says
from anchorbot.services.anchoring.motion_model import NS_PER_S, motion_model_named
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.person_anchor import PersonAnchorProcess, PersonView, person_view


@dataclass(frozen=True)
class PanTiltRequest:
    """Where the camera should look, on behalf of the anchor of interest (or its search)."""

    pan_rad: float
    tilt_rad: float
    anchor_id: int | None
    reason: str  # "find" | "keep-in-view" | "search"


@dataclass
class SupervisorCounters:
    leg_scans: int = 0
    face_images: int = 0
    anchors_created: int = 0
    anchors_removed: int = 0
    assignment_fallbacks: int = 0
    last_assignment: Assignment | None = None
    extra: dict[str, int] = field(default_factory=dict)


class Supervisor:
    """All person anchors of the robot and their coordination."""

    def __init__(self, params: AnchoringParameters | None = None) -> None:
        self.p = params or AnchoringParameters()
        q = self.p.motion_q_m2_per_s
        self.model = (motion_model_named("random_walk", q_m2_per_s=q) if self.p.motion_model == "random_walk"
                      else motion_model_named(self.p.motion_model))
        self.composition = CompositionModel(self.p)
        self.persons: dict[int, PersonAnchorProcess] = {}
        self.next_id = 0
        self.aoi_id: int | None = None
        self.aoi_reason = ""
        self.target_name: str | None = None  # the identity the anchor of interest must have
        self.wanted_name: str | None = None  # a lost anchor of interest's identity, to re-identify (issue 12)
        self._wanted_since_ns = 0
        self._lost_unnamed = False  # the anchor of interest was lost before its identity was learned
        self._in_front: dict[int, tuple[int, float, float]] = {}  # anchor -> (since, x, y) standing in front
        self._jump_ns: int | None = None  # a scan where the anchor of interest's track would have jumped
        # (anchor of interest, rows x, y (odometry), stamp) of the leg percepts seen beside its legs lately
        self._aoi_beside: tuple[int | None, np.ndarray] = (None, np.zeros((0, 3)))
        # (anchor of interest, rows stamp, x, y (odometry)) of its own leg percepts lately: its motion
        self._aoi_path: tuple[int | None, np.ndarray] = (None, np.zeros((0, 3)))
        # (anchor of interest, anchor -> the last stamp its tracked legs were apart from the followed legs)
        self._aoi_apart: tuple[int | None, dict[int, int]] = (None, {})
        self._legs_tracked_since: dict[int, int] = {}  # anchor -> the first scan of its legs' unbroken track
        self.pending: Description | None = None
        self.search = ActiveSearch(self.p)
        self.counters = SupervisorCounters()
        self._horizon_ns = int(self.p.fusion_horizon_s * NS_PER_S)
        # composition model's offset variance per component (its offset_cov is this times I)
        self._offset_var = {c: float(self.composition.offset_cov(c)[0, 0]) for c in (LEGS, FACE)}

    # ------------------------------------------------------------------ selection
    def _new_person(self, stamp_ns: int) -> PersonAnchorProcess:
        person = PersonAnchorProcess(self.next_id, self.model, self._horizon_ns, self.p.name_floor)
        person.created_ns = stamp_ns
        person.evidence = IdentityEvidence(stamp_ns, self.p.identity_evidence_weight, self.p.identity_decay,
                                           self.p.identity_confident_p, self.p.identity_fade_s)
        self.persons[self.next_id] = person
        self.next_id += 1
        self.counters.anchors_created += 1
        return person

    def _anchor(self, person: PersonAnchorProcess, component: str, stamp_ns: int, key: int, percept: object,
                mean: np.ndarray, cov: np.ndarray, face: FacePercept | None,
                flat: tuple[float, float, float, float, float, float] | None = None) -> None:
        """Update the component with its percept and insert the person's signature: the
        percept's Gaussian widened by the composition model's offset (isotropic, std^2 I)."""
        comp = person.component(component)
        comp.update(stamp_ns, percept, mean, cov, flat)
        if component == LEGS:
            person.confidence = getattr(percept, "score", 1.0)
            person.legs_track_id = getattr(percept, "track_id", None)
        x, y, a, b, c, d = comp.last_flat  # type: ignore[misc]  # set by update
        o = self._offset_var[component]
        sig = Signature(stamp_ns, component, key, (x, y), ((a + o, b + 0.0), (c + 0.0, d + o)),
                        face.height_m if face else None, face.height_var_m2 if face else None,
                        tuple(sorted(face.identity)) if face and face.identity else None)
        person.fusion.insert(sig)
        person.last_update_ns = max(person.last_update_ns, stamp_ns)
        if face is not None and face.identity:  # identity as evidence: every face bound counts (issue 12)
            person.evidence.add(stamp_ns, face.identity)

    def _process(self, component: str, stamp_ns: int, percepts: Sequence, pose: Pose2D,
                 pan_tilt: PanTilt | None) -> Assignment:
        """Score every percept for every person's component, select globally, update, found.

        Per person the maths is closed-form on plain floats (predictions, states); the scores of
        all persons x percepts are one array operation (paper, section 5)."""
        persons = list(self.persons.values())
        m = len(percepts)
        if component == LEGS:
            xy = [(pc.x_m, pc.y_m) for pc in percepts]
            covs = [pc.cov_m2 for pc in percepts]
            bearing_l = [math.atan2(y_, x_) for x_, y_ in xy]
            range_l = [math.hypot(x_, y_) for x_, y_ in xy]
            findable_l = find_matches_fast(LEGS, bearing_l, range_l, [pc.is_pair for pc in percepts], self.p)
            heights = None
        else:
            xy = [pc.xy_m() for pc in percepts]
            covs = [pc.cov_m2() for pc in percepts]
            bearing_l = [pc.bearing_rad for pc in percepts]
            range_l = [pc.distance_m for pc in percepts]
            findable_l = find_matches_fast(FACE, bearing_l, range_l, None, self.p)
            heights = np.array([pc.height_m for pc in percepts])
        if m:
            z, r = robot_to_odom_many(xy, covs, pose)
            zr_flat = np.hstack([z, r.reshape(m, 4)]).tolist()
        else:
            z, r, zr_flat = np.zeros((0, 2)), np.zeros((0, 2, 2)), []
        findable = np.array(findable_l, dtype=bool)

        n = len(persons)
        states = [pp.fusion.state_at(stamp_ns) for pp in persons]
        q = self.p.motion_q_m2_per_s
        offset_var = self._offset_var[component]
        rows: list[int] = []
        pred_flat: list[tuple[float, ...]] = []
        finding: list[bool] = []
        if m:
            for i, (pp, st) in enumerate(zip(persons, states)):
                comp = pp.component(component)
                pred = comp.prediction_flat(stamp_ns, st, offset_var, q)
                if pred is None:
                    continue
                if component == FACE and comp.functionality == Functionality.FIND:
                    # face find (paper 6.3): only if the camera's field of view covers the person
                    b, _ = odom_to_polar(st.position_flat(), pose) if st is not None else (0.0, 0.0)
                    if not bool(in_view(np.array([b]), pan_tilt)[0]):
                        continue
                rows.append(i)
                pred_flat.append(pred[1])
                finding.append(pred[0] == Functionality.FIND)
        if rows:
            nan2 = (np.nan, np.nan)
            pm_flat = [st.position_flat()[:2] if st is not None else nan2 for st in states]
            pb, pd = odom_to_polar_many(np.array(pm_flat), pose)
            ph = np.array([st.height_m if st is not None and st.height_m is not None else np.nan for st in states])
            pcb, pcr = np.array(bearing_l), np.array(range_l)

            def consistent(i: np.ndarray, j: np.ndarray) -> np.ndarray:
                return self.composition.consistent_pairs(component, pb[i], pd[i], ph[i], pcb[j], pcr[j],
                                                         None if heights is None else heights[j])

            bonus = (self._identity_bonus(states, percepts) if component == FACE
                     else self._track_bonus(persons, percepts))
            scores = score_matrix(n, rows, np.array(pred_flat), np.array(finding), z, r, consistent,
                                  findable, self.p.gate_chi2, bonus)
        else:
            scores = np.full((n, m), -np.inf)
        aoi_row = next((i for i, pp in enumerate(persons) if pp.anchor_id == self.aoi_id), None)
        refused = (component == LEGS and aoi_row is not None and m > 0 and self.p.active_search
                   and self._refuse_jumps(persons[aoi_row], stamp_ns, z, scores[aoi_row], pose,
                                          np.array(bearing_l), np.array(range_l),
                                          [getattr(pc, "track_id", None) for pc in percepts]))
        if component == LEGS and aoi_row is not None and m > 0 and self.p.active_search:
            tids = [getattr(pc, "track_id", None) for pc in percepts]
            refused = self._refuse_contested(persons, aoi_row, scores, z, stamp_ns, tids) | refused
            refused = self._refuse_off_course(persons[aoi_row], stamp_ns, z, scores[aoi_row], tids) | refused
        if component == FACE and aoi_row is not None and m > 0 and self.p.active_search \
                and self.target_name is not None and not persons[aoi_row].legs.grounded:
            self._refuse_faces_without_legs(percepts, scores[aoi_row])
        result = assign(scores, self.p.assignment_node_budget)
        if refused and aoi_row is not None and result.percept_of_anchor[aoi_row] == NO_PERCEPT:
            self._jump_ns = stamp_ns  # the track would have jumped: the step verifies who we follow
        if component == LEGS and aoi_row is not None and result.percept_of_anchor[aoi_row] != NO_PERCEPT:
            self._remember_beside(stamp_ns, z, result.percept_of_anchor[aoi_row])
            self._remember_path(stamp_ns, z[result.percept_of_anchor[aoi_row]])
        self.counters.assignment_fallbacks += result.fallback_clusters
        self.counters.last_assignment = result
        taken = set()
        for pp, j in zip(persons, result.percept_of_anchor):
            if component == LEGS:  # since when each person's legs have been tracked scan after scan
                if j == NO_PERCEPT:
                    self._legs_tracked_since.pop(pp.anchor_id, None)
                elif pp.legs.functionality != Functionality.TRACK or pp.anchor_id not in self._legs_tracked_since:
                    self._legs_tracked_since[pp.anchor_id] = stamp_ns
            if j == NO_PERCEPT:
                pp.component(component).miss(stamp_ns)
            else:
                taken.add(j)
                self._anchor(pp, component, stamp_ns, j, percepts[j], z[j], r[j],
                             percepts[j] if component == FACE else None, tuple(zr_flat[j]))
        if component == LEGS and aoi_row is not None and self.p.active_search:
            self._remember_apart(stamp_ns, persons, aoi_row)
        # left-over percepts found new anchors (paper 5) if they match the find description
        # (paper 6.3) and lie near no existing person (a second percept of someone known)
        left = [j for j in range(m) if j not in taken and findable_l[j]]
        if left:
            near_known = np.zeros(m, dtype=bool)
            if n:
                pm = np.array([st.position_flat()[:2] for st in states if st is not None]).reshape(-1, 2)
                if len(pm):
                    dist = np.hypot(z[None, :, 0] - pm[:, None, 0], z[None, :, 1] - pm[:, None, 1])
                    near_known = (dist < self.p.legs_lateral_tol_m).any(axis=0)
            for j in left:
                if near_known[j]:
                    continue
                if component == FACE and (not self.p.face_founds_person
                                          or not self.composition.plausible_face_height(percepts[j].height_m)):
                    continue
                person = self._new_person(stamp_ns)
                self._anchor(person, component, stamp_ns, j, percepts[j], z[j], r[j],
                             percepts[j] if component == FACE else None, tuple(zr_flat[j]))
        return result

    def _refuse_jumps(self, person: PersonAnchorProcess, stamp_ns: int, z: np.ndarray, row: np.ndarray,
                      pose: Pose2D | None = None, bearing: np.ndarray | None = None,
                      rng: np.ndarray | None = None, track_ids: Sequence[int | None] = ()) -> bool:
        """The anchor of interest's legs may not take a percept farther from their last position than a
        person walks in the time since (jump_speed_mps, plus jump_slack_m for the percepts' noise), nor
        one where another percept was seen beside them (jump_beside_m away) in the last
        jump_beside_for_s, unless it is within jump_beside_near_m of them: the paper's random walk lets the gate grow around a standing bystander P1 passes close
        to, and the track hops to them (the experiment's failed runs). A percept of the person track
        the anchor took last (`track_ids`, from the leg tracker of a real robot) is never refused: the
        tracker already followed those legs through the gap with its own filters and assignment, and
        refusing it breaks the anchor of a walker seen again after a short occlusion. Sets such scores
        in `row` to -inf; True if any."""
        comp = person.legs
        if comp.last_flat is None or comp.last_stamp_ns is None:
            return False
        dt_s = abs(stamp_ns - comp.last_stamp_ns) / NS_PER_S
        # at most jump_max_m however long they were not seen: an anchor of interest kept while unseen
        # must not take whatever turns up (setup 3 seed 5: 1.9 s after P1 left through the door, its
        # track took a desk's legs 0.85 m away, within the 2.4 m walking allows, and went with P2 from there)
        # (the cap is for untracked percepts: a person track of the leg tracker was founded from legs
        # that moved through free space, not from a desk's legs, and a walker seen again after an
        # occlusion is often farther: only walking speed limits those)
        walk = self.p.jump_slack_m + self.p.jump_speed_mps * dt_s
        tracked = np.array([t is not None for t in track_ids], bool) if len(track_ids) else np.zeros(len(z), bool)
        limit = np.where(tracked, walk, min(walk, self.p.jump_max_m))
        d = np.hypot(z[:, 0] - comp.last_flat[0], z[:, 1] - comp.last_flat[1])
        bad = np.isfinite(row) & (d > limit)
        aid, beside = self._aoi_beside
        if aid == person.anchor_id and len(beside):
            # a percept where someone else stood while the followed legs were seen apart from it (a
            # bystander the walker passes while its own legs are hidden or merged with theirs)
            recent = beside[(stamp_ns - beside[:, 2]) <= self.p.jump_beside_for_s * NS_PER_S]
            if len(recent):
                db = np.hypot(z[:, None, 0] - recent[None, :, 0], z[:, None, 1] - recent[None, :, 1]).min(axis=1)
                bad |= np.isfinite(row) & (db < self.p.jump_slack_m) & (d > self.p.jump_beside_near_m)
        if pose is not None and bearing is not None and rng is not None and dt_s <= self.p.occluder_for_s:
            bad |= np.isfinite(row) & self._occluders(comp.last_flat[:2], pose, bearing, rng)
        if person.legs_track_id is not None and len(track_ids):
            bad &= np.array([t != person.legs_track_id for t in track_ids], bool)
        if not bad.any():
            return False
        row[bad] = -np.inf
        self.counters.extra["jumps_refused"] = self.counters.extra.get("jumps_refused", 0) + 1
        return True

    def _refuse_contested(self, persons: Sequence[PersonAnchorProcess], aoi_row: int, scores: np.ndarray,
                          z: np.ndarray, stamp_ns: int, track_ids: Sequence[int | None] = ()) -> bool:
        """The anchor of interest's legs yield a percept that is the best one of another person whose
        legs were tracked in their previous scan and apart from the followed legs (jump_beside_m or
        more) in the last jump_beside_for_s, unless it is clearly theirs (contest_near_ratio times as
        far from where they were last as from the other's): when two people meet and one percept is
        left of the two, it was a separate track a moment ago and is not taken over (setup 3 seed 9:
        a crosser walked past P1, who stood still with their legs hidden; the one percept was 0.19 m
        from P1's legs and 0.25 m from the crosser's, both scored 8.9 and 8.7 of 9.2, the followed
        legs took it and went with the crosser). The other person's legs must have been tracked scan
        after scan for contest_tracked_s: a bystander's anchor that has just taken the followed legs'
        percept after missing its own is no track of its own (setup 2 seed 18: P5's anchor took P1's
        percept once, then the followed legs yielded P1's to it scan after scan and took P5's). The followed legs miss meanwhile and stay where they
        were. A percept of the person track the anchor took last (leg tracker) is never refused. Sets
        those scores in scores[aoi_row] to -inf; True if any."""
        me = persons[aoi_row].legs
        if me.last_flat is None:
            return False
        row = scores[aoi_row]
        aid, apart = self._aoi_apart
        apart = apart if aid == persons[aoi_row].anchor_id else {}
        recent_ns = self.p.jump_beside_for_s * NS_PER_S
        refused = False
        for k, pp in enumerate(persons):
            other = scores[k]
            if k == aoi_row or pp.legs.functionality != Functionality.TRACK or pp.legs.last_flat is None \
                    or not np.isfinite(other).any():
                continue
            if stamp_ns - self._legs_tracked_since.get(pp.anchor_id, stamp_ns) < self.p.contest_tracked_s * NS_PER_S:
                continue  # only just (re)found: not a track of its own yet (it may have taken the followed legs)
            dk = math.hypot(pp.legs.last_flat[0] - me.last_flat[0], pp.legs.last_flat[1] - me.last_flat[1])
            if dk < self.p.jump_beside_m and stamp_ns - apart.get(pp.anchor_id, -recent_ns - 1) > recent_ns:
                continue  # never apart from the followed legs lately: nothing to tell
            j = int(np.argmax(other))
            if not np.isfinite(row[j]):
                continue
            mine = persons[aoi_row].legs_track_id
            if mine is not None and j < len(track_ids) and track_ids[j] == mine:
                continue
            d_me = math.hypot(z[j, 0] - me.last_flat[0], z[j, 1] - me.last_flat[1])
            d_other = math.hypot(z[j, 0] - pp.legs.last_flat[0], z[j, 1] - pp.legs.last_flat[1])
            if d_me < self.p.contest_near_ratio * d_other:
                continue  # clearly the followed legs' own
            row[j] = -np.inf
            refused = True
        if refused:
            self.counters.extra["contested_refused"] = self.counters.extra.get("contested_refused", 0) + 1
        return refused

    def _remember_apart(self, stamp_ns: int, persons: Sequence[PersonAnchorProcess], aoi_row: int) -> None:
        """The last stamp at which each other person's tracked legs were jump_beside_m or more from the
        followed legs (both tracked): two separate tracks, for _refuse_contested."""
        aid, apart = self._aoi_apart
        if aid != self.aoi_id:
            apart = {}
        me = persons[aoi_row].legs
        if me.functionality == Functionality.TRACK and me.last_flat is not None:
            for pp in persons:
                if pp is persons[aoi_row] or pp.legs.functionality != Functionality.TRACK or pp.legs.last_flat is None:
                    continue
                if math.hypot(pp.legs.last_flat[0] - me.last_flat[0], pp.legs.last_flat[1] - me.last_flat[1]) \
                        >= self.p.jump_beside_m:
                    apart[pp.anchor_id] = stamp_ns
        live = {pp.anchor_id for pp in persons}
        self._aoi_apart = (self.aoi_id, {k: v for k, v in apart.items() if k in live})

    def _remember_path(self, stamp_ns: int, xy: np.ndarray) -> None:
        """The followed legs' percepts of the last course_fit_s (odometry frame), for their motion."""
        aid, path = self._aoi_path
        if aid != self.aoi_id:
            path = np.zeros((0, 3))
        path = path[(stamp_ns - path[:, 0]) <= self.p.course_fit_s * NS_PER_S]
        self._aoi_path = (self.aoi_id, np.vstack([path, [[float(stamp_ns), float(xy[0]), float(xy[1])]]])[-64:])

    def course_prediction(self, stamp_ns: int) -> tuple[float, float] | None:
        """Where the followed legs are at stamp_ns on a straight line through their percepts of the last
        course_fit_s: the median of their steps' velocities, from the median of the percepts moved on
        with it (robust: one step onto someone else does not bend it). None with fewer than 4 percepts."""
        aid, path = self._aoi_path
        if aid != self.aoi_id or len(path) < 4 or (stamp_ns - path[-1, 0]) > self.p.course_fit_s * NS_PER_S:
            return None
        dt = np.diff(path[:, 0]) / NS_PER_S
        ok = dt > 0
        if not ok.any():
            return None
        v = np.median(np.diff(path[:, 1:], axis=0)[ok] / dt[ok, None], axis=0)
        ahead = (stamp_ns - path[:, 0]) / NS_PER_S
        at = np.median(path[:, 1:] + ahead[:, None] * v[None, :], axis=0)
        return float(at[0]), float(at[1])

    def _refuse_off_course(self, person: PersonAnchorProcess, stamp_ns: int, z: np.ndarray, row: np.ndarray,
                           track_ids: Sequence[int | None] = ()) -> bool:
        """When the followed legs' gate holds percepts of two people (jump_beside_m or more apart), only
        the one nearest their course (a straight line through their recent percepts) stays: the nearest
        to their last percept may be someone they walk past (setup 3 seed 15: P1 walked past P2, whose
        legs were new; a merged percept took P1's track 0.27 m aside, and then P1's and P2's percepts
        were 0.31 m from it each; the course, 0.23 m from P1's and 0.37 m from P2's). A percept of the
        person track the anchor took last (leg tracker) decides alone. Sets the others to -inf."""
        cand = np.flatnonzero(np.isfinite(row))
        if len(cand) < 2:
            return False
        mine = person.legs_track_id
        if mine is not None and any(j < len(track_ids) and track_ids[int(j)] == mine for j in cand):
            return False
        pred = self.course_prediction(stamp_ns)
        if pred is None:
            return False
        dc = np.hypot(z[cand, 0] - pred[0], z[cand, 1] - pred[1])
        keep = cand[int(np.argmin(dc))]
        apart = cand[np.hypot(z[cand, 0] - z[keep, 0], z[cand, 1] - z[keep, 1]) >= self.p.jump_beside_m]
        if not len(apart):
            return False
        row[apart] = -np.inf
        self.counters.extra["off_course_refused"] = self.counters.extra.get("off_course_refused", 0) + 1
        return True

    def _occluders(self, last_xy, pose: Pose2D, bearing: np.ndarray, rng: np.ndarray) -> np.ndarray:
        """Percepts (robot frame: bearing, range) in front of where the followed legs were last seen, on
        the laser's line of sight to them (within occluder_half_width_m of it) and occluder_m or more
        nearer: someone passing in front hides the followed person, who has not moved there (setup 3
        seed 9: a crosser walked between the robot and P1, who stood still, and P1's track went with
        the crosser; the walking-speed gate allows 0.41 m per scan)."""
        b0, r0 = odom_to_polar(last_xy, pose)
        lateral = np.abs(np.sin(wrap_angle(bearing - b0))) * rng  # from the line of sight
        return (r0 - rng >= self.p.occluder_m) & (lateral <= self.p.occluder_half_width_m) \
            & (np.abs(wrap_angle(bearing - b0)) < math.pi / 2)

    def _refuse_faces_without_legs(self, percepts: Sequence[FacePercept], row: np.ndarray) -> None:
        """While the followed person's legs are not seen, only a face that identifies them (the target,
        identity_confident_p) may ground them: a face alone founds no person (face_founds_person), and
        an unknown face near where the person was is as likely someone else's (setup 3 seed 4: P1 left
        through the door, the face of P2 standing by it took the anchor of interest, whose legs then
        followed P2 and the crossers for 40 s). Sets the others' scores in `row` to -inf."""
        for j, f in enumerate(percepts):
            named = [(p, k) for k, p in f.identity if k != UNKNOWN]
            if not named or max(named)[1] != self.target_name or max(named)[0] < self.p.identity_confident_p:
                row[j] = -np.inf

    def _remember_beside(self, stamp_ns: int, z: np.ndarray, mine_j: int) -> None:
        """The leg percepts seen beside the followed legs (farther than jump_beside_m) in this scan are
        someone or something else: kept with their stamp for jump_beside_for_s (at most 256 places),
        except where the followed legs are now."""
        aid, beside = self._aoi_beside
        if aid != self.aoi_id:
            beside = np.zeros((0, 3))
        mine = z[mine_j]
        far = np.hypot(z[:, 0] - mine[0], z[:, 1] - mine[1]) > self.p.jump_beside_m
        new = np.hstack([z[far], np.full((int(far.sum()), 1), float(stamp_ns))])
        keep = ((stamp_ns - beside[:, 2]) <= self.p.jump_beside_for_s * NS_PER_S) & (
            np.hypot(beside[:, 0] - mine[0], beside[:, 1] - mine[1]) >= self.p.jump_slack_m)
        self._aoi_beside = (self.aoi_id, np.vstack([beside[keep], new])[-256:])

    def _track_bonus(self, persons: Sequence[PersonAnchorProcess], percepts: Sequence[LegPercept]
                     ) -> np.ndarray | None:
        """A leg percept of the person track an anchor took last scores higher (inside the gate only):
        the leg tracker's identities survive two people crossing. None without track ids (the paper)."""
        ids = [getattr(pc, "track_id", None) for pc in percepts]
        if all(i is None for i in ids):
            return None
        out = np.zeros((len(persons), len(percepts)))
        for a, pp in enumerate(persons):
            if pp.legs_track_id is not None:
                for j, tid in enumerate(ids):
                    if tid == pp.legs_track_id:
                        out[a, j] = self.p.track_id_bonus
        return out

    def _identity_bonus(self, states, percepts: Sequence[FacePercept]) -> np.ndarray:
        """A face whose identification agrees with the person's name scores higher."""
        out = np.zeros((len(states), len(percepts)))
        for i, st in enumerate(states):
            if st is None or not st.names:
                continue
            for j, f in enumerate(percepts):
                agree = sum(st.names.get(k, 0.0) * p for k, p in f.identity if k != UNKNOWN)
                out[i, j] = self.p.identity_weight * agree
        return out

    def process_legs(self, stamp_ns: int, percepts: Sequence[LegPercept], pose: Pose2D) -> Assignment:
        self.counters.leg_scans += 1
        return self._process(LEGS, stamp_ns, percepts, pose, None)

    def process_faces(self, stamp_ns: int, percepts: Sequence[FacePercept], pose: Pose2D,
                      pan_tilt: PanTilt | None) -> Assignment:
        self.counters.face_images += 1
        return self._process(FACE, stamp_ns, percepts, pose, pan_tilt)

    # ------------------------------------------------------------------ per-step decisions
    def views(self, now_ns: int, pose: Pose2D) -> list[PersonView]:
        out = []
        for pp in self.persons.values():
            st = pp.fusion.state_at(now_ns)
            if st is not None:
                out.append(person_view(pp, st, pose))
        return out

    def command(self, stamp_ns: int, text: str, names: Sequence[str] = ()) -> None:
        """An interest command: a description resolved now or, if nobody matches yet, later. A name is
        matched to the enrolled `names` regardless of case ('follow anna' is Anna: the faces say 'Anna')."""
        desc = parse_description(text)
        canon = next((n for n in sorted(names) if desc.name is not None and n.lower() == desc.name), None)
        if canon is not None and canon != desc.name:
            desc = dataclasses.replace(desc, name=canon, predicates=desc.predicates - {f"named:{desc.name}"}
                                       | {f"named:{canon}"})
        self.search.stop()
        self.pending = None
        self.wanted_name = None
        self._lost_unnamed = False
        if desc.clear:
            self.aoi_id, self.aoi_reason, self.target_name = None, "command: none", None
            return
        self.target_name = desc.name
        self.pending = desc
        self.aoi_id, self.aoi_reason = None, ""

    def remove_stale(self, now_ns: int) -> list[int]:
        """Paper, section 5: an anchor not updated for a certain time is removed."""
        limit = int(self.p.remove_after_s * NS_PER_S)
        gone = [i for i, pp in self.persons.items() if now_ns - pp.last_update_ns > limit]
        for i in gone:
            del self.persons[i]
        self.counters.anchors_removed += len(gone)
        return gone

    def step(self, now_ns: int, pose: Pose2D, pan_tilt: PanTilt | None
             ) -> tuple[list[PersonView], PanTiltRequest | None]:
        """Remove stale anchors, choose or keep the anchor of interest, schedule the camera.

        Beyond the paper (issue 12): the anchor of interest carries the identity it follows (named
        by a command or learned from its faces); when its faces' evidence turns against that
        identity, or its leg track would have jumped, a search lets the camera visit the candidates
        (nearest first) and re-binds to the one whose faces identify the person; a lost anchor of
        interest's identity stays wanted, and a person whose faces identify as it is bound again."""
        self.remove_stale(now_ns)
        views = self.views(now_ns, pose)
        by_id = {v.anchor_id: v for v in views}
        request: PanTiltRequest | None = None
        jumped, self._jump_ns = self._jump_ns, None

        if self.pending is not None:
            chosen = resolve_description(self.pending, views, self.p)
            if chosen is not None:
                self._bind(chosen, f"command: {self.pending.text}")
                self.pending = None
            elif self.pending.name and not self.search.active:
                self.search.start(now_ns, self.pending.name, "command")
                self.pending = None

        if self.aoi_id is not None:
            v = by_id.get(self.aoi_id)
            unseen = v is not None and not v.grounded and now_ns - self.persons[self.aoi_id].last_update_ns \
                > self.p.aoi_lost_after_s * NS_PER_S
            # with active search, an anchor of interest that is not seen for a while stays followed until
            # it is removed (the robot goes on towards where it was, its track may not jump) while a search
            # looks for the person elsewhere: setup 2 seeds 4 and 15, P1 hidden by the door frame for 1.5 s
            # was dropped, and the robot stood still while P1 waited for it behind the frame
            lost = v is None or (unseen and not self.p.active_search)
            if v is not None and self.target_name is None:
                self.target_name = self._learned_name(v)  # learn who we follow, to notice a swap later
            wrong = confirmed = False
            if v is not None and self.target_name is not None and self.p.active_search:
                self.search.target_name = self.target_name
                wrong = self.search.contradicts(v)  # (without active search: the paper's supervisor)
                # as sure that it is someone else as we were of whom we follow: stop following it
                # even when a contradiction alone keeps the robot going (never follow the wrong person)
                confirmed = wrong and self.search.contradicts(v, self.p.identity_learn_faces)
            if lost or (wrong and (confirmed or not self.p.keep_following_on_contradiction)):
                old = self.aoi_id
                self.aoi_id = None
                if self.target_name is not None and self.p.active_search:
                    # a confirmed contradiction may still be a misidentified target: its anchor stays a
                    # candidate, bound again only when its faces identify the target once more
                    self.search.start(now_ns, self.target_name, "contradiction" if wrong else "lost",
                                      exclude=[old] if wrong and not self.p.keep_following_on_contradiction else [],
                                      near_xy=(v.x_m, v.y_m) if v else None)
                    self.aoi_reason = "search"
                    self._want(now_ns, self.target_name)
                else:
                    self.aoi_reason = "lost"
                    self._lost_unnamed = self.p.active_search  # whoever comes next must stop in front first
            elif (wrong or jumped is not None or unseen) and self.p.active_search and not self.search.active \
                    and self.target_name is not None:
                # the face says someone else, the track would have jumped or is not seen: search for the
                # target among everyone (this anchor included, a misidentified face may recover) but keep
                # following the tracked person meanwhile; a flaky identification must not stop the robot
                why = "contradiction" if wrong else "jump" if jumped is not None else "unseen"
                self.search.start(now_ns, self.target_name, why, near_xy=(v.x_m, v.y_m) if v else None)
            elif v is not None and v.grounded and self.search.active and self.search.reason == "unseen":
                self.search.stop()  # seen again

        if self.search.active:
            status = self.search.step(now_ns, views)
            if status.found_id is not None:
                if status.found_id != self.aoi_id:
                    self._bind(status.found_id, f"re-identified: {status.target_name}" if status.reason == "wanted"
                               else f"search: {status.reason}")
                else:
                    self.search.stop()
            elif status.gave_up and self.aoi_id is None and self.target_name is not None \
                    and (self.wanted_name is None or now_ns - self._wanted_since_ns < self.p.wanted_for_s * NS_PER_S):
                # re-identification after leaving view: the lost person stays wanted, the camera
                # keeps visiting whoever comes (item 2 of issue 12)
                self._want(now_ns, self.target_name)
                self.search.start(now_ns, self.target_name, "wanted", near_xy=status.near_xy)
                self.aoi_reason = f"wanted: {self.target_name}"
            elif status.gave_up:
                self.aoi_reason = "search failed"
                self.target_name = None if self.aoi_id is None else self.target_name
                self.wanted_name = None if self.aoi_id is None else self.wanted_name
            elif status.candidate_id is not None and status.candidate_id in by_id:
                c = by_id[status.candidate_id]
                request = PanTiltRequest(c.bearing_rad, self._tilt_for(c), None, "search")

        if self.wanted_name is not None and now_ns - self._wanted_since_ns > self.p.wanted_for_s * NS_PER_S:
            self.wanted_name = None  # given up on (the search ends at its next timeout)
        if self.aoi_id is None and not self.search.active and self.pending is None and self.wanted_name:
            # re-identification after leaving view: whoever's faces identify as the wanted person
            found = [v for v in views if self.search.identifies(v, self.wanted_name, self.p.identity_learn_faces,
                                                         self.p.identity_rebind_ratio)]
            if found:
                best = max(found, key=lambda v: (v.identity_p(self.wanted_name), -v.anchor_id))
                self._bind(best.anchor_id, f"re-identified: {self.wanted_name}")

        if self.aoi_id is None and not self.search.active and self.pending is None:
            near = [v for v in views if v.grounded and v.distance_m < self.p.interest_approach_m
                    and abs(v.bearing_rad) <= self.p.interest_front_half_angle_rad
                    and (v.legs_grounded or not self.p.interest_needs_legs)
                    and (self.wanted_name is None
                         or self.search.identifies(v, self.wanted_name, self.p.identity_learn_faces,
                                                   self.p.identity_rebind_ratio))]
            near = self._stopped_in_front(now_ns, near) if self._lost_unnamed else near
            if near:
                self._bind(min(near, key=lambda v: (v.distance_m, v.anchor_id)).anchor_id, "approach")

        if self.aoi_id is not None and self.aoi_id in by_id:
            request = self._keep_in_view(by_id[self.aoi_id], pan_tilt)
        return views, request

    def _stopped_in_front(self, now_ns: int, near: list[PersonView]) -> list[PersonView]:
        """After losing someone whose identity was never learned (active search), approach binds only a
        person who has stood in front (within interest_stand_m of one place) for interest_stand_s, as
        one who comes to the robot does: not someone walking by in front (setup 3 seeds 17 and 19:
        1.5 s after the unidentified P1 left through the door, P2 crossing within 1 m was followed)."""
        since = {}
        for v in near:
            t0, x0, y0 = self._in_front.get(v.anchor_id, (now_ns, v.x_m, v.y_m))
            if math.hypot(v.x_m - x0, v.y_m - y0) > self.p.interest_stand_m:
                t0, x0, y0 = now_ns, v.x_m, v.y_m
            since[v.anchor_id] = (t0, x0, y0)
        self._in_front = since
        return [v for v in near if now_ns - since[v.anchor_id][0] >= self.p.interest_stand_s * NS_PER_S]

    def _learned_name(self, v: PersonView) -> str | None:
        """The enrolled identity the anchor of interest's faces show (identity_learn_faces confident
        identifications, twice as many as of anyone else; or the fused name as before), or None."""
        for name, _ in v.identity_counts:
            if says(v.identity_counts, name, self.p.identity_learn_faces, 2.0):
                return name
        fused, q = most_likely_name(dict(v.names))
        return fused if fused != UNKNOWN and q >= self.p.identity_confident_p else None

    def _want(self, now_ns: int, name: str) -> None:
        if self.wanted_name != name:
            self.wanted_name, self._wanted_since_ns = name, now_ns

    def _bind(self, anchor_id: int, reason: str) -> None:
        self.aoi_id, self.aoi_reason = anchor_id, reason
        self._lost_unnamed, self._in_front = False, {}
        self.search.stop()
        if self.wanted_name is not None:  # found again: the identity is the one followed now
            self.target_name = self.target_name or self.wanted_name
            self.wanted_name = None

    def _tilt_for(self, v: PersonView) -> float:
        h = v.height_m if v.height_m is not None else self.p.default_head_height_m
        return math.atan2(h - self.p.camera_height_m, max(v.distance_m, 0.1))

    def _keep_in_view(self, v: PersonView, pan_tilt: PanTilt | None) -> PanTiltRequest | None:
        """Paper, 6.3: the face find of the anchor of interest points the camera at the person if
        the field of view does not cover it; track/reacquire keep the prediction in view."""
        tilt = self._tilt_for(v)
        if pan_tilt is None:
            return PanTiltRequest(v.bearing_rad, tilt, v.anchor_id, "find")
        off = abs(wrap_angle(v.bearing_rad - pan_tilt.pan_rad))
        if off > pan_tilt.fov_h_rad / 2:
            return PanTiltRequest(v.bearing_rad, tilt, v.anchor_id, "find")
        if off > pan_tilt.fov_h_rad / 2 * self.p.keep_in_view_fraction:
            return PanTiltRequest(v.bearing_rad, tilt, v.anchor_id, "keep-in-view")
        return None
