"""Issue 12: identity as evidence, the anchor of interest's leg track that may not jump onto a
bystander, the search that re-binds by face, and re-identification of a lost person."""
from __future__ import annotations

import math

from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.identity_evidence import IdentityEvidence
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.person_anchor import PersonView

MS = 1_000_000
S = 1_000_000_000
SCAN = 220 * MS


def _core(**kw) -> AnchoringCore:
    core = AnchoringCore(AnchoringParameters(**kw))
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(0.0))
    return core


def _face(x: float, y: float, who: str, p: float = 0.9) -> FacePercept:
    return FacePercept(math.atan2(y, x), math.hypot(x, y), 1.7, identity=((who, p), ("unknown", 1.0 - p)))


def _follow_anna(core: AnchoringCore):
    """Anna approaches to 0.8 m over six scans, her faces saying anna: (last time, last output)."""
    anna = (0.8, 0.0)
    t, out = 0, None
    for k in range(6):
        t = k * SCAN
        core.on_legs(t, [LegPercept(*anna)])
        core.on_faces(t + MS, [_face(*anna, "anna")], pan_tilt=PanTilt(0.0))
        out = core.step(t + MS)
    return t, out


def _lose_anna(core: AnchoringCore, t: int):
    """Anna is gone for 8 s and twelve empty scans: her anchor is removed, the search gives up, she
    is wanted. (last time, last output)"""
    t += 8 * S
    out = None
    for _ in range(12):
        t += SCAN
        core.on_legs(t, [])
        out = core.step(t)
    assert out.interest.anchor_id is None and core.supervisor.wanted_name == "anna"
    return t, out


def test_evidence_is_a_running_mean_that_the_newest_faces_dominate_and_a_reset_forgets():
    e = IdentityEvidence(0, min_weight=0.3)
    e.add(1, (("anna", 0.9), ("unknown", 0.1)))
    e.add(2, (("anna", 0.7), ("unknown", 0.3)))
    assert math.isclose(e.p("anna"), 0.8) and e.faces == 2 and e.last_face_ns == 2
    for k in range(6):  # someone else's faces now
        e.add(3 + k, (("eva", 0.9), ("unknown", 0.1)))
    name, p = e.best_enrolled()
    assert name == "eva" and p > 0.75 and e.p("anna") < 0.1
    e.reset(10)
    assert e.faces == 0 and e.best_enrolled() == (None, 0.0) and e.since_ns == 10


def _follow_walker(core: AnchoringCore, steps: int, x0: float = 0.8) -> tuple[int, float]:
    """A person approaches to 0.8 m (anchor of interest by approach), then walks away along +x."""
    t, x = 0, x0
    for k in range(steps):
        t = k * SCAN
        core.on_legs(t, [LegPercept(x, 0.0)])
        core.step(t)
        if k >= 3:
            x += 0.04  # 0.18 m/s
    return t, x


def test_the_followed_track_does_not_jump_onto_a_bystander_it_passes():
    """The walker's legs are missed for a scan right next to a standing person 0.55 m to the side:
    with the paper's random walk the anchor of interest took the bystander's legs and followed them
    for good (seed 7 and 9 of setup 2); the jump limit keeps it, and the walker is taken again."""
    for search, jumps in ((False, True), (True, False)):
        core = _core(active_search=search)
        t, x = _follow_walker(core, 10)
        aoi = core.supervisor.aoi_id
        assert aoi is not None
        t += SCAN
        bystander = LegPercept(x, 0.55)
        core.on_legs(t, [bystander])  # only the bystander's legs are seen
        core.step(t)
        for _ in range(5):
            t += SCAN
            x += 0.04
            core.on_legs(t, [LegPercept(x, 0.0), bystander])
            out = core.step(t)
        v = next(p for p in out.persons if p.anchor_id == aoi)
        on_bystander = v.y_m > 0.3
        assert on_bystander == jumps, (search, v)
        if search:
            assert core.supervisor.counters.extra.get("jumps_refused", 0) >= 1


def test_the_followed_track_does_not_take_the_place_of_someone_seen_beside_it():
    """Setup 2 seed 19: the walker passes 0.5 m from a standing person whose legs were seen beside
    the walker's, then is hidden for 1.3 s: by then even a walking speed allows the distance, but
    the place was someone else's, so the anchor of interest waits and takes the walker again."""
    for search, jumps in ((False, True), (True, False)):
        core = _core(active_search=search)
        t, x = _follow_walker(core, 8)
        aoi = core.supervisor.aoi_id
        bystander = LegPercept(x + 0.1, 0.5, is_pair=False)
        for _ in range(3):
            t += SCAN
            x += 0.04
            core.on_legs(t, [LegPercept(x, 0.0), bystander])
            core.step(t)
        for _ in range(6):  # the walker's legs are hidden
            t += SCAN
            x += 0.04
            core.on_legs(t, [bystander])
            core.step(t)
        t += SCAN
        core.on_legs(t, [LegPercept(x, 0.0), bystander])
        out = core.step(t)
        v = next(p for p in out.persons if p.anchor_id == aoi)
        assert (v.y_m > 0.3) == jumps, (search, v)


def test_faces_against_the_followed_identity_start_a_search_that_rebinds_to_the_face_that_identifies():
    """The robot follows anna (learned from her faces); the track ends up on eva, whose faces now
    say eva: the anchor of interest is dropped, the camera visits the others and binds to anna."""
    core = _core(search_dwell_s=0.5)
    anna = (0.8, 0.0)
    t, out = _follow_anna(core)
    assert out.interest.anchor_id is not None and core.supervisor.target_name == "anna"
    followed = out.interest.anchor_id
    # now the followed anchor's faces say eva (its track went to eva); anna stands elsewhere
    anna = (1.6, -0.9)
    saw_search = False
    for k in range(6, 60):
        t = k * SCAN
        ps = [LegPercept(0.8, 0.0), LegPercept(*anna)]
        core.on_legs(t, ps)
        pt = core.pan_tilts.latest()
        faces = [_face(0.8, 0.0, "eva")] if abs(0.0 - pt.pan_rad) < pt.fov_h_rad / 2 else []
        if abs(math.atan2(anna[1], anna[0]) - pt.pan_rad) < pt.fov_h_rad / 2:
            faces.append(_face(*anna, "anna"))
        core.on_faces(t + MS, faces, pan_tilt=pt)
        out = core.step(t + MS)
        saw_search |= out.interest.searching
        if out.pan_tilt_request is not None:
            core.on_pan_tilt(t + MS, PanTilt(out.pan_tilt_request.pan_rad))
        if out.interest.anchor_id not in (None, followed):
            break
    assert saw_search
    new = next(v for v in out.persons if v.anchor_id == out.interest.anchor_id)
    assert new.y_m < -0.5 and out.interest.reason.startswith("search")
    assert new.identity_p("anna") > 0.6


def test_a_lost_person_stays_wanted_and_is_followed_again_when_a_face_identifies_them():
    """Anna leaves (her anchor is removed); a stranger then stands in front at 0.7 m and is not
    taken by approach; anna comes back and her face identifies her: she is followed again."""
    core = _core(search_timeout_s=2.0)
    t, out = _follow_anna(core)
    assert core.supervisor.target_name == "anna"
    t, out = _lose_anna(core, t)  # she is gone: her anchor is removed, she is wanted
    for _ in range(20):  # a stranger in front, looking at the camera
        t += SCAN
        core.on_legs(t, [LegPercept(0.7, 0.05)])
        core.on_faces(t + MS, [_face(0.7, 0.05, "ben")], pan_tilt=PanTilt(0.0))
        out = core.step(t + MS)
        assert out.interest.anchor_id is None
    t += 5 * S  # the stranger leaves; anna comes back
    for _ in range(10):
        t += SCAN
        core.on_legs(t, [LegPercept(1.2, -0.3)])
        core.on_faces(t + MS, [_face(1.2, -0.3, "anna")], pan_tilt=PanTilt(math.atan2(-0.3, 1.2)))
        out = core.step(t + MS)
    assert out.interest.anchor_id is not None and out.interest.reason == "re-identified: anna"
    assert core.supervisor.wanted_name is None and core.supervisor.target_name == "anna"


def test_the_summary_says_why_the_robot_follows_whom():
    from anchorbot.common import messages as m
    from anchorbot.services.anchoring import message_mapping as mm
    from anchorbot.tools.ops.dashboard_state import interest_why

    core = _core()
    for k in range(6):
        t = k * SCAN
        core.on_legs(t, [LegPercept(0.8, 0.0)])
        core.on_faces(t + MS, [_face(0.8, 0.0, "anna", 0.97)], pan_tilt=PanTilt(0.0))
        core.step(t + MS)
    out = core.step(8 * SCAN)
    msg = mm.interest_message(out)
    assert msg.identity_name == "anna" and msg.identity_p > 0.9 and msg.identity_face_ns == 5 * SCAN + MS
    assert interest_why(msg) == f"following anna: face {msg.identity_p:.2f}, {(3 * SCAN - MS) / 1e9:.1f} s ago"
    lost = m.AnchorOfInterest(stamp_ns=1, anchor_id=None, wanted_name="anna")
    assert interest_why(lost) == "waiting for anna (lost)"
    assert interest_why(m.AnchorOfInterest(stamp_ns=1, anchor_id=2, reason="approach")) == ""


def test_a_confirmed_contradiction_stops_following_even_when_contradictions_keep_the_robot_going():
    """keep_following_on_contradiction (the simulator's setting): a face or two against anna keeps
    the robot on the tracked person while it searches, but once the followed anchor's faces say eva
    as surely as they once said anna (identity_learn_faces), the robot stops following it."""
    def run(eva_faces: int) -> tuple[list, int | None]:
        core = _core(keep_following_on_contradiction=True)
        anna = (0.8, 0.0)
        t, out = _follow_anna(core)
        followed = out.interest.anchor_id
        assert followed is not None and core.supervisor.target_name == "anna"
        seen = []
        for k in range(6, 6 + 12):
            t = k * SCAN
            core.on_legs(t, [LegPercept(*anna)])
            who = "eva" if k < 6 + eva_faces else "anna"
            core.on_faces(t + MS, [_face(*anna, who)], pan_tilt=PanTilt(0.0))
            seen.append(core.step(t + MS).interest.anchor_id)
        return seen, followed

    seen, followed = run(eva_faces=2)  # a flaky identification: followed throughout
    assert all(a == followed for a in seen), seen
    seen, followed = run(eva_faces=12)  # it is eva: no longer followed
    assert seen[-1] is None and seen[0] == followed, seen


def test_a_lost_person_is_bound_again_only_on_evidence_as_strong_as_the_identity_was_learned_on():
    """Setup 3's failure: a crosser whose face came out as the wanted anna twice was followed. Two
    confident faces (enough beside a followed track) do not re-bind a lost person; four do."""
    def run(anna_faces: int) -> int | None:
        core = _core(search_timeout_s=2.0)
        t, out = _follow_anna(core)
        t, out = _lose_anna(core, t)  # she is gone: her anchor is removed, she is wanted
        bearing = math.atan2(-0.3, 1.2)
        for k in range(12):  # someone at 1.2 m: `anna_faces` faces say anna, then they look away
            t += SCAN
            core.on_legs(t, [LegPercept(1.2, -0.3)])
            faces = [_face(1.2, -0.3, "anna" if k < anna_faces else "unknown", 0.9 if k < anna_faces else 1.0)]
            core.on_faces(t + MS, faces, pan_tilt=PanTilt(bearing))
            out = core.step(t + MS)
        return out.interest.anchor_id

    assert run(anna_faces=2) is None
    assert run(anna_faces=4) is not None


def test_identifications_fade_with_the_time_between_faces():
    """An anchor's old identifications (anna's faces bound to it 10 s ago) do not name anna once
    its next face, an unknown one, arrives; within a second they still do."""
    from anchorbot.services.anchoring.identity_evidence import says

    def counts(gap_s: float, fade_s: float) -> tuple:
        e = IdentityEvidence(0, fade_s=fade_s)
        for k in range(3):
            e.add(k * 300 * MS, (("anna", 0.9), ("unknown", 0.1)))
        e.add(int(600 * MS + gap_s * S), (("unknown", 1.0),))
        return e.counts_tuple()

    assert says(counts(0.3, 5.0), "anna", 1.5, 2.0)
    assert not says(counts(10.0, 5.0), "anna", 1.5, 2.0)
    assert says(counts(10.0, 0.0), "anna", 1.5, 2.0)  # per face only (fade_s 0): they did


def test_an_anchor_of_interest_hidden_for_a_while_stays_followed_until_it_is_removed():
    """Setup 2 seeds 4 and 15: P1 waits at the door, hidden from the laser by the frame for 2 s and
    looking away; the robot must keep following her anchor (towards where she was) and not drop her
    after aoi_lost_after_s, then wait for faces that do not come. Her anchor removed, she is lost."""
    core = _core()
    t, out = _follow_anna(core)
    followed = out.interest.anchor_id
    assert followed is not None and core.supervisor.target_name == "anna"
    seen = []
    for k in range(6):  # she steps back to 1.6 m (beyond approach), no faces
        t += SCAN
        core.on_legs(t, [LegPercept(0.8 + 0.15 * (k + 1), 0.0)])
        core.on_faces(t + MS, [], pan_tilt=PanTilt(0.0))
        seen.append(core.step(t + MS).interest.anchor_id)
    for _ in range(10):  # hidden for 2.2 s, the camera sees no face
        t += SCAN
        core.on_legs(t, [])
        core.on_faces(t + MS, [], pan_tilt=PanTilt(0.0))
        seen.append(core.step(t + MS).interest.anchor_id)
    for _ in range(3):  # seen again where she was
        t += SCAN
        core.on_legs(t, [LegPercept(1.7, 0.0)])
        core.on_faces(t + MS, [], pan_tilt=PanTilt(0.0))
        seen.append(core.step(t + MS).interest.anchor_id)
    assert seen == [followed] * len(seen), seen
    for _ in range(25):  # gone for good: her anchor is removed, she is wanted
        t += SCAN
        core.on_legs(t, [])
        core.on_faces(t + MS, [], pan_tilt=PanTilt(0.0))
        out = core.step(t + MS)
    assert out.interest.anchor_id is None and core.supervisor.wanted_name == "anna"


def _view(anchor_id: int, x: float, counts: tuple = ()) -> PersonView:
    from anchorbot.services.anchoring.anchor import Functionality

    return PersonView(anchor_id, 0, x, 0.0, ((0.01, 0.0), (0.0, 0.01)), 0.0, x, 1.7, (), True, True, True, 0, 0,
                      Functionality.TRACK, Functionality.TRACK, identity_counts=counts)


def test_the_search_camera_stays_on_a_candidate_whose_faces_say_the_target_more_and_more():
    """Setup 3 seed 3: P1 stood in the door looking at the robot, but the camera went back to a
    crosser every search_dwell_s, and P1's confident faces (fading in between) hovered below what a
    re-bind needs. While the candidate's faces say the target more and more, the camera stays."""
    from anchorbot.services.anchoring.active_search import ActiveSearch

    def looked_at(anna_counts: list[float]) -> list[int | None]:
        search = ActiveSearch(AnchoringParameters(search_dwell_s=1.0))
        search.start(0, "anna", "wanted")
        out = []
        for k, c in enumerate(anna_counts):  # a step every 0.5 s; anchor 1 nearer, anchor 2 farther
            views = [_view(1, 1.0, (("anna", c),)), _view(2, 2.0)]
            out.append(search.step(k * S // 2, views).candidate_id)
        return out

    assert looked_at([0.0, 0.5, 0.9, 1.2, 1.4, 1.6]) == [1] * 6  # saying anna more and more
    assert looked_at([0.0, 0.5, 0.9, 0.9, 0.9, 0.9])[-2:] == [2, 2]  # stopped growing: next candidate
    assert looked_at([0.0] * 6)[2:4] == [2, 2]  # nothing: dwell_s, then the next


def test_the_followed_person_whose_legs_are_not_seen_is_grounded_only_by_a_face_that_identifies_them():
    """Setup 3 seed 4: P1 left through the door, and the unknown face of someone standing by it took
    the anchor of interest (its legs then followed them). While the legs are not seen, an unknown face
    does not ground the followed person; anna's own face does."""
    def face_grounded_after(who: str, p: float) -> bool:
        core = _core()
        t, out = _follow_anna(core)
        followed = out.interest.anchor_id
        for _ in range(2):  # she walks off out of the laser's sight
            t += SCAN
            core.on_legs(t, [])
            core.on_faces(t + MS, [], pan_tilt=PanTilt(0.0))
            core.step(t + MS)
        t += SCAN
        core.on_legs(t, [])
        core.on_faces(t + MS, [_face(1.1, 0.2, who, p)], pan_tilt=PanTilt(0.0))  # a face 0.35 m from her
        out = core.step(t + MS)
        v = next(v for v in out.persons if v.anchor_id == followed)
        return v.face_grounded

    assert not face_grounded_after("unknown", 1.0)
    assert not face_grounded_after("ben", 0.9)
    assert face_grounded_after("anna", 0.9)


def test_the_followed_track_does_not_go_with_someone_who_passes_in_front_and_hides_it():
    """Setup 3 seed 9: P1 stood still 1.2 m in front; a crosser walked between her and the robot, 0.35 m
    nearer, hiding her legs; the only percept near her was the crosser's (0.38 m away, within what
    walking allows per scan), and her track went with the crosser. It stays where she is."""
    core = _core()
    t, out = _follow_anna(core)
    followed = out.interest.anchor_id
    for k in range(4):  # she steps back to 1.2 m
        t += SCAN
        core.on_legs(t, [LegPercept(0.8 + 0.1 * (k + 1), 0.0)])
        core.step(t)
    places = []
    for k in range(9):  # the crosser walks from y 0.35 to -0.35 at 0.85 m; she is hidden while |y| < 0.2
        t += SCAN
        y = 0.35 - 0.0875 * k
        legs = [LegPercept(0.85, y)] + ([LegPercept(1.2, 0.0)] if abs(y) >= 0.2 else [])
        core.on_legs(t, legs)
        out = core.step(t)
        v = next(v for v in out.persons if v.anchor_id == followed)
        places.append((round(v.x_m, 2), round(v.y_m, 2)))
        assert out.interest.anchor_id == followed
    assert all(math.hypot(x - 1.2, y) < 0.12 for x, y in places), places


def test_a_lost_person_is_not_bound_again_to_an_anchor_whose_faces_also_said_someone_else():
    """Setup 3 seed 4: a crosser's track that had carried ben's faces got three faces taken for the
    lost anna (anna 2.6, ben 1.2: twice as many) and was followed. A re-bind of the person followed
    before needs identity_rebind_ratio (3) times anyone else's; anna's own faces alone still do."""
    def run(faces: list[str]) -> int | None:
        core = _core(search_timeout_s=2.0)
        t, out = _follow_anna(core)
        t, out = _lose_anna(core, t)
        bearing = math.atan2(-0.3, 1.2)
        for who in faces + ["unknown"] * 4:
            t += SCAN
            core.on_legs(t, [LegPercept(1.2, -0.3)])
            core.on_faces(t + MS, [_face(1.2, -0.3, who, 0.9 if who != "unknown" else 1.0)], pan_tilt=PanTilt(bearing))
            out = core.step(t + MS)
        return out.interest.anchor_id

    assert run(["ben"] * 3 + ["anna"] * 4) is None  # anna 3.0, ben 1.1
    assert run(["unknown"] * 3 + ["anna"] * 4) is not None


def test_the_followed_track_unseen_for_a_while_does_not_take_legs_far_from_where_it_was():
    """Setup 3 seed 5: 1.9 s after P1 left, her anchor of interest (kept while unseen) took a desk's
    legs 0.85 m away (walking allows 2.4 m in that time) and went with a passer-by from there. However
    long unseen, the followed legs' gate refuses percepts farther than jump_max_m from where they were."""
    import numpy as np

    core = _core()
    t, out = _follow_anna(core)
    sup = core.supervisor
    person = sup.persons[out.interest.anchor_id]
    x0, y0 = person.legs.last_flat[0], person.legs.last_flat[1]
    z = np.array([[x0 + 0.85, y0], [x0 + 0.4, y0]])  # a desk 0.85 m away; she, walked on 0.4 m
    row = np.zeros(2)
    assert sup._refuse_jumps(person, person.legs.last_stamp_ns + int(1.9 * S), z, row)
    assert row[0] == -math.inf and row[1] == 0.0


def test_after_losing_someone_unidentified_approach_binds_who_stops_in_front_not_who_walks_by():
    """Setup 3 seeds 17 and 19: P1's faces never identified her; she left through the door and 1.5 s
    later P2, crossing within 1 m in front, was followed by approach. After such a loss approach binds
    only someone who stands in front for interest_stand_s, as one who comes to the robot does."""
    core = _core()
    t = 0
    for k in range(6):  # someone approaches to 0.8 m, no faces: followed, identity unknown
        t = k * SCAN
        core.on_legs(t, [LegPercept(0.8, 0.0)])
        out = core.step(t)
    assert out.interest.anchor_id is not None and core.supervisor.target_name is None
    for _ in range(25):  # gone: lost
        t += SCAN
        core.on_legs(t, [])
        out = core.step(t)
    assert out.interest.anchor_id is None
    for k in range(12):  # a walker crosses 0.8 m in front at 0.35 m/s
        t += SCAN
        core.on_legs(t, [LegPercept(0.8, 0.5 - 0.077 * k)])
        out = core.step(t)
        assert out.interest.anchor_id is None, k
    for _ in range(25):  # the walker has gone
        t += SCAN
        core.on_legs(t, [])
        core.step(t)
    bound = []
    for _ in range(8):  # someone comes and stands 0.8 m in front
        t += SCAN
        core.on_legs(t, [LegPercept(0.8, 0.05)])
        bound.append(core.step(t).interest.anchor_id is not None)
    assert bound[:3] == [False] * 3 and bound[-1], bound


def _standing_anna(core: AnchoringCore) -> tuple[int, int]:
    """Anna approaches to 0.8 m (anchor of interest by approach) and steps back to 1.2 m, straight ahead."""
    t, out = _follow_anna(core)
    for k in range(4):
        t += SCAN
        core.on_legs(t, [LegPercept(0.8 + 0.1 * (k + 1), 0.0)])
        core.step(t)
    return t, out.interest.anchor_id


def test_the_followed_legs_do_not_take_over_a_crosser_tracked_apart_from_them_a_moment_ago():
    """Setup 3 seed 9: a crosser, tracked on their own anchor, walked past P1, who stood still; their
    legs merged into one percept 0.19 m from P1's and 0.25 m from the crosser's last, and the followed
    legs took it and went with the crosser. They yield it: the crosser's anchor keeps the crosser,
    the followed anchor waits where Anna is and takes her legs again when the crosser has passed."""
    for search, taken in ((False, True), (True, False)):
        core = _core(active_search=search)
        t, followed = _standing_anna(core)
        for x in (0.5, 0.65, 0.8, 0.95):  # the crosser walks away beside her, 0.3 m to the side
            t += SCAN
            core.on_legs(t, [LegPercept(1.2, 0.0), LegPercept(x, 0.3)])
            out = core.step(t)
        crosser = next(v.anchor_id for v in out.persons if v.y_m > 0.2)
        places = []
        for x, y in ((1.15, 0.17), (1.3, 0.22), (1.45, 0.27)):  # one percept: Anna hidden beside the crosser
            t += SCAN
            core.on_legs(t, [LegPercept(x, y)])
            out = core.step(t)
            places.append(next((round(v.x_m, 2), round(v.y_m, 2)) for v in out.persons if v.anchor_id == followed))
        for x in (1.6, 1.75, 1.9):  # the crosser walks on, Anna is seen again
            t += SCAN
            core.on_legs(t, [LegPercept(1.2, 0.0), LegPercept(x, 0.3)])
            out = core.step(t)
        v = next(v for v in out.persons if v.anchor_id == followed)
        assert out.interest.anchor_id == followed
        assert (v.x_m > 1.5) == taken, (search, places, v)
        if search:
            assert all(math.hypot(x - 1.2, y) < 0.05 for x, y in places), places
            assert next(p for p in out.persons if p.anchor_id == crosser).x_m > 1.7
            assert core.supervisor.counters.extra.get("contested_refused", 0) >= 1


def test_of_two_people_in_the_followed_gate_the_legs_keep_the_one_on_their_course():
    """Setup 3 seed 15: P1 walked past P2, who stood and whose legs were new; one merged percept took
    P1's track 0.27 m aside, and then P1's and P2's legs were about equally far from it: the track went
    with P2. Of two people in the gate, the one nearest the course of the followed legs (a straight line
    through their recent percepts) is kept: P1 walking on, not the one they passed."""
    for search, on_bystander in ((False, True), (True, False)):
        core = _core(active_search=search)
        t, x = _follow_walker(core, 12)  # ... walking along +x at 0.04 m a scan
        aoi = core.supervisor.aoi_id
        for _ in range(4):  # 0.08 m a scan now (0.36 m/s)
            t += SCAN
            x += 0.08
            core.on_legs(t, [LegPercept(x, 0.0)])
            core.step(t)
        t += SCAN
        x += 0.08
        core.on_legs(t, [LegPercept(x, 0.27)])  # the walker merged with a standing person at (x, 0.55)
        core.step(t)
        by = x
        for _ in range(5):
            t += SCAN
            x += 0.08
            core.on_legs(t, [LegPercept(x + 0.08, 0.0), LegPercept(by, 0.55)])
            out = core.step(t)
        v = next(p for p in out.persons if p.anchor_id == aoi)
        assert out.interest.anchor_id == aoi
        assert (v.y_m > 0.4) == on_bystander, (search, v)
        if search:
            assert core.supervisor.counters.extra.get("off_course_refused", 0) >= 1


def test_the_course_of_the_followed_legs_is_not_bent_by_one_step_aside():
    """The course (median velocity of the followed legs' recent percepts, from the median of them moved
    on) predicts a walker's next place on their line even when their last percept was 0.27 m aside
    (a least-squares line through the same five percepts points 0.22 m aside)."""
    import numpy as np

    sup = _core().supervisor
    sup.aoi_id = 7
    for k in range(5):
        sup._remember_path(k * SCAN, np.array([1.0 + 0.08 * k, 0.27 if k == 4 else 0.0]))
    x, y = sup.course_prediction(5 * SCAN)
    assert abs(x - 1.4) < 0.05 and abs(y) < 0.05, (x, y)
    sup.aoi_id = 8  # another anchor of interest: no course of its own yet
    assert sup.course_prediction(5 * SCAN) is None


def test_the_followed_legs_yield_only_to_a_track_of_its_own_not_to_one_just_found_again():
    """Setup 2 seed 18: P5's anchor, unseen for a while, took P1's percept once in the assignment; from
    then on the followed legs yielded P1's percepts to it as to a crosser's track, stayed behind and took
    P5's (1.5 s on P5). Only legs tracked scan after scan for contest_tracked_s have a track of their own."""
    import numpy as np

    core = _core()
    t, followed = _standing_anna(core)
    for x in (0.5, 0.65, 0.8, 0.95):  # a crosser walks beside her, tracked on their own anchor
        t += SCAN
        core.on_legs(t, [LegPercept(1.2, 0.0), LegPercept(x, 0.3)])
        out = core.step(t)
    sup = core.supervisor
    crosser = next(v.anchor_id for v in out.persons if v.y_m > 0.2)
    persons = list(sup.persons.values())
    me = next(k for k, pp in enumerate(persons) if pp.anchor_id == followed)
    other = next(k for k, pp in enumerate(persons) if pp.anchor_id == crosser)
    z = np.array([[1.15, 0.17]])  # one percept between them, nearer to her
    t += SCAN

    def yielded() -> bool:
        scores = np.full((len(persons), 1), -np.inf)
        scores[me, 0], scores[other, 0] = 8.9, 8.7
        return sup._refuse_contested(persons, me, scores, z, t) and scores[me, 0] == -np.inf

    assert yielded()  # tracked for 0.66 s: a track of its own
    sup._legs_tracked_since[crosser] = t - SCAN  # found again one scan ago
    assert not yielded()
