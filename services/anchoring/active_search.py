"""Active search for the person of interest (beyond the paper: its section 7 lists two failed runs
where face identification showed the mistake but no search existed). The camera visits the
candidates in turn, nearest first, until an anchor's face evidence (identity_evidence.py)
identifies the wanted person, then the supervisor re-binds."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from anchorbot.services.anchoring.identity_evidence import says
from anchorbot.services.anchoring.motion_model import NS_PER_S
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.person_anchor import PersonView


@dataclass(frozen=True)
class SearchStatus:
    active: bool
    target_name: str | None
    candidate_id: int | None
    found_id: int | None
    gave_up: bool
    reason: str
    near_xy: tuple[float, float] | None = None  # where the candidates are sorted from


class ActiveSearch:
    """State of one search for the person named `target_name`."""

    def __init__(self, params: AnchoringParameters) -> None:
        self.p = params
        self.target_name: str | None = None
        self.active = False
        self.excluded: set[int] = set()
        self.reason = ""
        self._started_ns = 0
        self._candidate: int | None = None
        self._candidate_since_ns = 0
        self._candidate_count = 0.0  # the candidate's confident faces of the target when the camera got to it
        self._visited: list[int] = []
        self._near_xy: tuple[float, float] | None = None

    def start(self, now_ns: int, target_name: str, reason: str, exclude: Sequence[int] = (),
              near_xy: tuple[float, float] | None = None) -> None:
        """Search for target_name; candidates nearest to near_xy (odometry frame: where the person
        was last) first, or nearest to the robot without it."""
        self.active, self.target_name, self.reason = True, target_name, reason
        self.excluded = set(exclude)
        self._started_ns = now_ns
        self._candidate = None
        self._visited = []
        self._near_xy = near_xy

    def stop(self) -> None:
        self.active = False
        self._candidate = None

    def identifies(self, view: PersonView, name: str | None = None, min_faces: float | None = None,
                   ratio: float = 2.0) -> bool:
        """The anchor's face evidence says it is `name` (default the target): min_faces (default
        identity_min_faces) confident identifications as that person (decaying), `ratio` times as
        many as for anyone else."""
        n = self.p.identity_min_faces if min_faces is None else min_faces
        return says(view.identity_counts, name or self.target_name, n, ratio)

    def rebind_faces(self) -> float:
        """Confident faces a search needs to bind: the person followed is bound again (after being
        lost, leaving, or a contradiction or jump of the followed track) only on evidence as strong as
        the identity was learned on (identity_learn_faces): someone else taken for them now and then
        must not be followed (setup 3: crossers' faces came out as the wanted person 4-16 times a run;
        setup 2 seed 2: a contradiction search bound P3 on 1.5); a search for a command's name binds
        on identity_min_faces."""
        return self.p.identity_min_faces if self.reason == "command" else self.p.identity_learn_faces

    def rebind_ratio(self) -> float:
        """How many times the confident faces of anyone else the target's must be to bind: 2 for a
        command's name, identity_rebind_ratio (3) for the person followed before (setup 3 seed 4: a
        crosser whose track had carried Ben's faces, Anna 2.6 / Ben 1.2, was bound as the lost Anna;
        P1's own anchors had Anna 2.5-2.9 and at most 0.1 of anyone else in 16 re-binds)."""
        return 2.0 if self.reason == "command" else self.p.identity_rebind_ratio

    def says_target_most(self, view: PersonView) -> bool:
        """Of the enrolled people, the anchor's faces say the target most: some confident faces of
        it and twice as many as of anyone else (says() without a minimum)."""
        return says(view.identity_counts, self.target_name, 1e-9, 2.0)

    def contradicts(self, view: PersonView, min_faces: float | None = None) -> bool:
        """The anchor's face evidence says it is another enrolled person (as `identifies` says a name;
        min_faces confident identifications, default identity_min_faces)."""
        others = {k for k, _ in view.identity_counts if k != self.target_name}
        n = self.p.identity_min_faces if min_faces is None else min_faces
        return any(says(view.identity_counts, k, n, 2.0) for k in sorted(others))

    def _distance(self, v: PersonView) -> float:
        if self._near_xy is None:
            return v.distance_m
        return math.hypot(v.x_m - self._near_xy[0], v.y_m - self._near_xy[1])

    def step(self, now_ns: int, persons: Sequence[PersonView]) -> SearchStatus:
        """Bind if some person's face says it is the target; else look at the next candidate
        (persons whose faces do not contradict the target, nearest first) for a dwell time."""
        if not self.active:
            return SearchStatus(False, self.target_name, None, None, False, "")
        fresh_ns = self._started_ns - int(self.p.identity_fresh_s * NS_PER_S)
        need = self.rebind_faces()
        found = [v for v in persons if v.anchor_id not in self.excluded and v.grounded
                 and self.identifies(v, min_faces=need, ratio=self.rebind_ratio())
                 and v.identity_last_face_ns is not None and v.identity_last_face_ns >= fresh_ns]
        if found:
            best = max(found, key=lambda v: (dict(v.identity_counts).get(self.target_name or "", 0.0), -v.anchor_id))
            self.stop()
            return SearchStatus(False, self.target_name, None, best.anchor_id, False, self.reason, self._near_xy)
        if (now_ns - self._started_ns) / NS_PER_S > self.p.search_timeout_s:
            self.stop()
            return SearchStatus(False, self.target_name, None, None, True, self.reason, self._near_xy)
        cands = sorted((v for v in persons if v.anchor_id not in self.excluded and not self.contradicts(v)),
                       key=lambda v: (self._distance(v), v.anchor_id))
        ids = [v.anchor_id for v in cands]
        dwell_ns = int(self.p.search_dwell_s * NS_PER_S)
        here = next((v for v in cands if v.anchor_id == self._candidate), None)
        count = dict(here.identity_counts).get(self.target_name or "", 0.0) if here is not None else 0.0
        if here is not None and now_ns - self._candidate_since_ns >= dwell_ns and count > self._candidate_count \
                and self.says_target_most(here):
            # its faces are saying the target more and more: look on (setup 3 seed 3: the camera left P1,
            # who stood in the door looking at it, every second for a crosser and P1's evidence
            # hovered below what a re-bind needs)
            self._candidate_since_ns, self._candidate_count = now_ns, count
        if self._candidate not in ids or now_ns - self._candidate_since_ns >= dwell_ns or now_ns < self._candidate_since_ns:
            if self._candidate is not None and self._candidate not in self._visited:
                self._visited.append(self._candidate)
            fresh = [i for i in ids if i not in self._visited]
            if not fresh and ids:  # every candidate seen once: start another round
                self._visited = []
                fresh = ids
            self._candidate = fresh[0] if fresh else None
            self._candidate_since_ns = now_ns
            nxt = next((v for v in cands if v.anchor_id == self._candidate), None)
            self._candidate_count = dict(nxt.identity_counts).get(self.target_name or "", 0.0) if nxt is not None else 0.0
        return SearchStatus(True, self.target_name, self._candidate, None, False, self.reason, self._near_xy)

