"""The leg tracker (services/base/leg_tracker.py) and its occupancy grid on synthetic worlds."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import LegPercept, Pose2D
from anchorbot.services.base.leg_tracker import LegTracker, LegTrackerParams, with_candidate_threshold
from anchorbot.services.base.occupancy_grid import OccupancyGrid, OccupancyGridParams
from tests.leg_world import Walker, World

RATE_HZ = 7.5


def run(world: World, n_scans: int, pose_of=lambda t: (0.0, 0.0, 0.0), params: LegTrackerParams | None = None,
        seed: int = 0, score: float = 0.8, core: AnchoringCore | None = None, views: list | None = None):
    """Scan by scan through the tracker (and the core if given): per scan (t, percepts, estimates, truth)."""
    rng = np.random.default_rng(seed)
    tracker = LegTracker(params)
    out = []
    for i in range(n_scans):
        t = i / RATE_HZ
        pose = pose_of(t)
        pts, legs, _, truth = world.scan(t, pose, rng)
        legs = legs + rng.normal(0.0, 0.01, legs.shape)
        percepts = tracker.update(int(t * 1e9), pose, legs, np.full(len(legs), score), pts)
        if core is not None:
            stamp = int(t * 1e9)
            core.on_legs(stamp, [LegPercept(p.x_m, p.y_m, ((p.covariance.xx_m2, p.covariance.xy_m2),
                                                            (p.covariance.xy_m2, p.covariance.yy_m2)),
                                            p.is_pair, p.score, p.track_id) for p in percepts], Pose2D(*pose))
            persons = core.step(stamp).persons
            if views is not None:  # the anchors whose legs were seen in this scan
                views.append([v for v in persons if v.legs_last_stamp_ns == stamp])
        out.append((t, percepts, tracker.estimates, truth))
    return tracker, out


# ---------------------------------------------------------------------------------------- grid
def test_grid_marks_beams_free_and_returns_occupied():
    g = OccupancyGrid(OccupancyGridParams(resolution_m=0.1, size_m=10.0))
    pts = np.array([[3.0, 0.0], [0.0, 2.0]])
    for _ in range(3):
        g.update((0.0, 0.0, 0.0), pts)
    lo = g.log_odds_at(np.array([[1.5, 0.0], [3.05, 0.05], [0.05, 1.0], [4.0, 0.0], [-2.0, -2.0]]))
    assert lo[0] < -1.0 and lo[2] < -1.0  # along the beams
    assert lo[1] > 1.0  # the return
    assert lo[3] == 0.0 and lo[4] == 0.0  # behind the return, and never seen: unknown


def test_grid_keeps_its_evidence_in_the_odometry_frame_when_recentred():
    g = OccupancyGrid(OccupancyGridParams(resolution_m=0.1, size_m=10.0, recentre_m=1.0))
    for _ in range(3):
        g.update((0.0, 0.0, 0.0), np.array([[3.0, 0.0]]))
    before = g.log_odds_at(np.array([[3.05, 0.05], [1.5, 0.05]]))
    g.update((2.5, 1.2, math.pi / 2), np.zeros((0, 2)))  # moved: the grid shifts by whole cells
    after = g.log_odds_at(np.array([[3.05, 0.05], [1.5, 0.05]]))
    assert np.allclose(before, after)


def test_grid_ignores_points_outside_and_rays_longer_than_the_cap():
    g = OccupancyGrid(OccupancyGridParams(resolution_m=0.1, size_m=4.0, max_ray_m=1.0))
    g.update((0.0, 0.0, 0.0), np.array([[50.0, 0.0], [1.5, 0.0]]))
    lo = g.log_odds_at(np.array([[0.5, 0.05], [1.3, 0.05]]))
    assert lo[0] < 0.0 and lo[1] == 0.0


# ---------------------------------------------------------------------------------------- tracker
def test_static_leg_like_objects_never_found_persons_while_the_robot_moves():
    posts = [(3.0, 0.5), (3.3, 0.55), (4.0, -1.0), (5.0, 1.2), (5.25, 1.2), (2.5, -0.4), (2.7, -0.5)]
    world = World(posts=posts)
    core = AnchoringCore()
    tracker, out = run(world, 150, pose_of=lambda t: (0.15 * t, 0.3 * math.sin(0.3 * t), 0.2 * math.sin(0.5 * t)),
                       core=core)
    assert tracker.counters["persons_created"] == 0
    assert not any(p.is_pair for _, percepts, _, _ in out for p in percepts)
    assert core.supervisor.counters.anchors_created == 0


def test_a_person_walking_in_founds_within_a_few_scans_with_both_legs():
    """Into space the laser saw free: both legs start free, a pair in one scan founds at once."""
    world = World(walkers=[Walker((4.0, -2.0), (2.0, 1.0), 1.0, t0_s=1.0, appears_s=1.0)])
    tracker, out = run(world, 38)
    first = next(i for i, (_, p, _, _) in enumerate(out) if any(q.is_pair for q in p))
    assert first <= 8 + 2
    for _t, percepts, est, truth in out[first:]:
        percepts = [p for p in percepts if p.is_pair]
        assert len(percepts) == 1 and len(est) == 1
        assert math.hypot(est[0].x_m - truth[0][0], est[0].y_m - truth[0][1]) < 0.3
    assert tracker.counters["persons_created"] == 1
    assert 0.5 < max(p.score for p in out[-1][1] if p.is_pair) <= 1.0


def test_a_person_seen_sideways_with_one_leg_walking_is_anchored():
    world = World(walkers=[Walker((3.0, -2.0), (3.0, 2.0), 1.0, sideways_one_leg=True)])
    core = AnchoringCore()
    tracker, out = run(world, 30, core=core)
    assert tracker.counters["persons_created"] == 1
    views = core.step(int(29 / RATE_HZ * 1e9)).persons
    assert len(views) == 1 and views[0].legs_grounded
    assert math.hypot(views[0].x_m - out[-1][3][0][0], views[0].y_m - out[-1][3][0][1]) < 0.4
    assert 0.0 < views[0].confidence < 1.0


def test_the_paper_core_alone_never_anchors_that_person():
    """The baseline the tracker fixes: single-leg percepts never match the core's find (is-pair)."""
    world = World(walkers=[Walker((3.0, -2.0), (3.0, 2.0), 1.0, sideways_one_leg=True)])
    core = AnchoringCore()
    rng = np.random.default_rng(0)
    for i in range(30):
        t = i / RATE_HZ
        _, legs, _, _ = world.scan(t, (0.0, 0.0, 0.0), rng)
        core.on_legs(int(t * 1e9), [LegPercept(x, y, is_pair=False) for x, y in legs.tolist()], Pose2D(0, 0, 0))
    assert not core.step(int(29 / RATE_HZ * 1e9)).persons


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_two_people_crossing_keep_their_ids_in_the_tracker_and_the_core(seed):
    """They pass 0.13 m apart; the core alone (a random walk per anchor) swapped them (seed 0..4)."""
    world = World(walkers=[Walker((3.0, -2.5), (3.0, 2.5), 1.0), Walker((2.0, 2.5), (4.0, -2.5), 1.1)])
    core = AnchoringCore(AnchoringParameters(find_max_range_m=8.0))  # robot-pc1's find range
    stamps = []
    tracker, out = run(world, 45, seed=seed, core=core, views=stamps)
    track_ids: list[set[int]] = [set(), set()]
    anchor_ids: list[set[int]] = [set(), set()]
    for (_, _, est, truth), views in zip(out[3:], stamps[3:]):
        for k, (tx, ty) in enumerate(truth):
            best = min(est, key=lambda e: math.hypot(e.x_m - tx, e.y_m - ty), default=None)
            if best is not None and math.hypot(best.x_m - tx, best.y_m - ty) < 0.5:
                track_ids[k].add(best.person_id)
            near = sorted(views, key=lambda v: math.hypot(v.x_m - tx, v.y_m - ty))[:1]
            anchor_ids[k].update(v.anchor_id for v in near if math.hypot(v.x_m - tx, v.y_m - ty) < 0.1)
    assert len(track_ids[0]) == 1 and len(track_ids[1]) == 1 and track_ids[0] != track_ids[1]
    assert len(anchor_ids[0]) == 1 and len(anchor_ids[1]) == 1 and anchor_ids[0] != anchor_ids[1]
    assert tracker.counters["persons_created"] == 2 and core.supervisor.counters.anchors_created == 2


def test_a_person_among_static_objects_while_the_robot_drives():
    posts = [(3.0, 0.8), (3.3, 0.8), (4.5, -1.0)]
    world = World(posts=posts, walkers=[Walker((4.5, 2.5), (3.5, -2.5), 0.8, t0_s=1.0)])
    tracker, out = run(world, 80, pose_of=lambda t: (0.2 * t, 0.0, 0.1 * math.sin(0.4 * t)))
    assert tracker.counters["persons_created"] == 1
    for _, _, est, truth in out:
        for e in est:  # whatever is emitted is the walker
            assert math.hypot(e.x_m - truth[0][0], e.y_m - truth[0][1]) < 0.5


def test_only_persons_seen_in_this_scan_are_emitted():
    world = World(walkers=[Walker((3.0, -1.5), (3.0, 1.5), 1.0)])
    tracker = LegTracker()
    rng = np.random.default_rng(0)
    for i in range(10):
        t = i / RATE_HZ
        pts, legs, _, _ = world.scan(t, (0.0, 0.0, 0.0), rng)
        out = tracker.update(int(t * 1e9), (0.0, 0.0, 0.0), legs, np.full(len(legs), 0.9), pts)
    assert len([p for p in out if p.is_pair]) == 1
    out = tracker.update(int(10 / RATE_HZ * 1e9), (0.0, 0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
    assert out == () and len(tracker.persons) == 1  # coasting, not emitted


def test_candidates_below_the_score_floor_and_nan_legs_are_ignored_and_time_back_resets():
    world = World(walkers=[Walker((3.0, -1.5), (3.0, 1.5), 1.0)])
    tracker = LegTracker(LegTrackerParams(candidate_score_min=0.3))
    rng = np.random.default_rng(0)
    for i in range(10):
        t = i / RATE_HZ
        pts, legs, _, _ = world.scan(t, (0.0, 0.0, 0.0), rng)
        tracker.update(int(t * 1e9), (0.0, 0.0, 0.0), legs, np.full(len(legs), 0.2), pts)
    assert not tracker.legs
    tracker.update(int(2e9), (0.0, 0.0, 0.0), np.array([[np.nan, 1.0], [1.0, 0.0]]), np.array([0.9, 0.9]),
                   np.array([[np.inf, 0.0], [1.0, 0.0]]))
    assert len(tracker.legs) == 1
    tracker.update(int(0.5e9), (0.0, 0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
    assert tracker.counters["resets"] == 1 and not tracker.legs


def test_percepts_are_in_the_base_frame_of_the_pose_given():
    world = World(walkers=[Walker((4.0, -1.5), (4.0, 1.5), 1.0)])
    pose = (1.0, 0.5, 0.4)
    _, out = run(world, 12, pose_of=lambda t: pose)
    (p,), (e,) = [p for p in out[-1][1] if p.is_pair], out[-1][2]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    assert math.isclose(p.x_m, c * (e.x_m - pose[0]) + s * (e.y_m - pose[1]), abs_tol=1e-9)
    assert math.isclose(p.y_m, -s * (e.x_m - pose[0]) + c * (e.y_m - pose[1]), abs_tol=1e-9)
    assert math.isclose(p.bearing_rad, math.atan2(p.y_m, p.x_m)) and p.covariance.xx_m2 > 0


# ---------------------------------------------------------------------------------------- base service
class _Service:
    """What LegPerception.on_scan uses of a Service: a clock, publish and reject."""

    class clock:  # noqa: N801
        @staticmethod
        def monotonic_ns() -> int:
            return 0

    robot = "r"

    def __init__(self):
        self.published, self.rejected = [], []

    def publish(self, key, msg):
        self.published.append(msg)

    def reject(self, key, reason):
        self.rejected.append(reason)


def test_base_perception_runs_the_tracker_at_the_odometry_pose_with_the_laser_mount():
    from anchorbot.common.messages import LaserScan
    from anchorbot.services.base.laser_mount import LaserMount
    from anchorbot.services.base.leg_detection import LegDetector
    from anchorbot.services.base.service import BaseSection, LegPerception

    section = BaseSection(tracker={"enabled": True, "gate_chi2": 12.0})
    assert section.tracker.params().gate_chi2 == 12.0 and not BaseSection().tracker.enabled
    mount = LaserMount(x_m=0.2, y_m=0.1, yaw_rad=0.3)
    perception = LegPerception(LegDetector(), mount, LegTracker(section.tracker.params()))
    pose = (1.0, -0.5, 0.2)
    perception.pose_at = lambda stamp_ns: pose
    world = World(walkers=[Walker((3.5, -1.5), (3.5, 1.5), 1.0)], posts=[(2.5, 1.0)])
    service = _Service()
    c, s = math.cos(pose[2] + mount.yaw_rad), math.sin(pose[2] + mount.yaw_rad)
    lx, ly = pose[0] + math.cos(pose[2]) * 0.2 - math.sin(pose[2]) * 0.1, pose[1] + math.sin(pose[2]) * 0.2 + math.cos(pose[2]) * 0.1
    for i in range(15):  # the world seen from the laser: ranges to the circles from (lx, ly) at heading
        t = i / RATE_HZ
        _, _, _, truth = world.scan(t, (lx, ly, pose[2] + mount.yaw_rad))
        a = -math.pi / 2 + math.radians(0.5) * np.arange(361)
        ranges = np.full(361, np.inf)
        for cx, cy in world.posts + world.walkers[0].legs(t):
            ox, oy = c * (cx - lx) + s * (cy - ly), -s * (cx - lx) + c * (cy - ly)
            b = np.cos(a) * ox + np.sin(a) * oy
            disc = b * b - (ox * ox + oy * oy - 0.06 ** 2)
            hit = (disc >= 0) & (b > 0)
            ranges = np.where(hit, np.minimum(ranges, b - np.sqrt(np.where(hit, disc, 0.0))), ranges)
        perception.on_scan(service, LaserScan(stamp_ns=int(t * 1e9) + 1, seq=i, angle_min_rad=-math.pi / 2,
                                              angle_increment_rad=math.radians(0.5), range_max_m=20.0,
                                              ranges_m=np.where(np.isfinite(ranges), ranges, 0.0)))
    persons = [p for p in service.published[-1].percepts if p.is_pair]
    assert len(persons) == 1 and not service.rejected
    tx, ty = truth[0]  # the walker's centre in odom, into the base frame at the pose
    bx = math.cos(pose[2]) * (tx - pose[0]) + math.sin(pose[2]) * (ty - pose[1])
    by = -math.sin(pose[2]) * (tx - pose[0]) + math.cos(pose[2]) * (ty - pose[1])
    assert math.hypot(persons[0].x_m - bx, persons[0].y_m - by) < 0.25


def test_base_service_with_the_tracker_enabled_replays_a_walker(tmp_path):
    from anchorbot.common import keys
    from anchorbot.common.codec import decode
    from anchorbot.common.messages import LegPercepts
    from anchorbot.common.settings import load_settings
    from anchorbot.common.transport import MemoryBus, MemoryTransport
    from anchorbot.services.base.service import BaseSettings, build_service, make_replay
    from tests.synthetic_scans import write_scan_folder

    folder = write_scan_folder(tmp_path / "scans", n_scans=40)
    config = tmp_path / "base.toml"
    # the recorded stamps, not the replay's wall-clock ones: the tracker's founding depends on the time
    # between scans, which a loaded machine stretched (13 instead of 15 person percepts in a CI run)
    config.write_text('[robot]\nname = "tk"\n[base]\nleg_preset = "paper"\nreplay_restamp = false\n'
                      '[base.can]\nenabled = false\n[base.ptz]\nenabled = false\n[base.tracker]\nenabled = true\n')
    settings = load_settings(BaseSettings, config, env={})
    got = []
    with MemoryTransport(MemoryBus()) as t:
        t.subscribe(keys.LEG_PERCEPTS.key("tk"), lambda k, p: got.append(decode(p, LegPercepts, k)))
        service = build_service(settings, t, replay=make_replay(settings, folder, rate=50.0, stop_when_done=True))
        assert service.run(install_signals=False) == 0
    assert [m.scan_seq for m in got] == list(range(40))
    persons = [p for m in got[20:] for p in m.percepts if p.is_pair]
    assert len(persons) >= 15 and all(0.0 < p.score <= 1.0 for p in persons)  # the walker
    scores = [p.score for m in got for p in m.percepts if p.is_pair]
    assert scores[0] < 0.5 and scores == sorted(scores)   # confidence from the scores, rising as it is seen


# ---------------------------------------------------------------------------------------- properties
_xy = st.tuples(st.floats(-12, 12), st.floats(-12, 12))


@settings(max_examples=40, deadline=None)
@example([[]], [(0.0, 0.6)], (0.0, 0.0, 0.0))
@given(st.lists(st.lists(_xy, max_size=6), min_size=1, max_size=12), st.lists(_xy, max_size=40),
       st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.1, 3.1)))
def test_any_input_gives_valid_percepts_and_a_bounded_grid(scans, points, pose):
    """(Found: a return at (0, 0.6) looked freed: the lookup divided, the ray kernel multiplied by 1/res.)"""
    tracker = LegTracker()
    pts = np.array(points, float).reshape(-1, 2)
    for k, legs in enumerate(scans):
        xy = np.array(legs, float).reshape(-1, 2)
        out = tracker.update(k * 100_000_000, pose, xy, np.full(len(xy), 0.9), pts)
        for p in out:  # validate as the wire would
            type(p).model_validate(p.model_dump())
            assert 0.0 <= p.score <= 1.0
    g = tracker.grid
    assert g.log_odds.min() >= g.params.min_log_odds - 1e-6 and g.log_odds.max() <= g.params.max_log_odds + 1e-6
    if len(pts):  # a return that hit is never freed in the same scan
        c, s = math.cos(pose[2]), math.sin(pose[2])
        odom = np.column_stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]])
        before = g.log_odds_at(odom)
        g.update(pose, pts)
        after = g.log_odds_at(odom)
        inside = np.abs(odom - (g.origin + 0.5 * g.n * g.params.resolution_m)).max(axis=1) < 0.45 * g.n * g.params.resolution_m
        assert np.all(after[inside] >= before[inside] - 1e-6)


def test_candidate_floor_goes_to_the_detectors_candidate_field_or_its_threshold():
    from pydantic import BaseModel

    class WithField(BaseModel):
        score_threshold: float = 0.5
        candidate_min_score: float = 1.0

    class Without(BaseModel):
        score_threshold: float = 0.5

    class Detector:
        def __init__(self, params, classifier=object(), name="learned"):  # noqa: B008 (a stand-in)
            self.params, self.classifier, self.name = params, classifier, name

    params = LegTrackerParams(candidate_score_min=0.2)
    a = with_candidate_threshold(Detector(WithField()), params).params
    assert a.candidate_min_score == 0.2 and a.score_threshold == 0.5  # the decision stays
    assert with_candidate_threshold(Detector(Without()), params).params.score_threshold == 0.2
    assert with_candidate_threshold(Detector(Without(), None), params).params.score_threshold == 0.5  # paper rule


def test_the_learned_detector_lists_candidates_below_its_threshold_for_the_tracker():
    from anchorbot.services.base.leg_model_file import make_detector

    detector = make_detector("learned")
    if "candidate_min_score" not in type(detector.params).model_fields:
        pytest.skip("this detector has no candidate_min_score")
    lowered = with_candidate_threshold(detector, LegTrackerParams(candidate_score_min=0.05))
    rng = np.random.default_rng(0)
    world = World(walkers=[Walker((3.0, -1.5), (3.0, 1.5), 1.0)], posts=[(2.0, 0.5), (4.0, -1.0)])
    a = -math.pi / 2 + math.radians(0.5) * np.arange(361)
    n_before = n_after = 0
    for i in range(20):
        pts, _, _, _ = world.scan(i / RATE_HZ, (0.0, 0.0, 0.0), rng)
        r = np.full(361, np.inf)
        ang = np.arctan2(pts[:, 1], pts[:, 0])
        r[np.clip(np.round((ang + math.pi / 2) / math.radians(0.5)).astype(int), 0, 360)] = np.hypot(pts[:, 0], pts[:, 1])
        n_before += len(detector.detect_detail(r, a, 0.02, 20.0).leg_xy)
        n_after += len(lowered.detect_detail(r, a, 0.02, 20.0).leg_xy)
    assert lowered.params.score_threshold == detector.params.score_threshold
    assert n_after > n_before  # measured: 4 legs in 20 scans at its threshold, 61 candidates down to 0.05


def test_a_person_who_walked_in_then_stands_sideways_keeps_its_track_and_id():
    walker = Walker((4.0, -2.0), (3.0, 0.0), 1.0, t0_s=1.0, appears_s=1.0, sideways_from_s=4.0)
    world = World(walkers=[walker], posts=[(3.0, 1.0)])
    tracker, out = run(world, 110)  # arrives at 3.2 s, one leg from 4 s to the end (14.5 s)
    late = [est for t, _, est, _ in out if t > 5.0]
    assert all(len(est) == 1 for est in late) and {e.person_id for est in late for e in est} == {0}
    assert all(math.hypot(est[0].x_m - 3.0, est[0].y_m) < 0.25 for est in late)
    assert tracker.counters["persons_created"] == 1  # the post never founds


@pytest.mark.parametrize("drift_per_m, founds", [(0.0, True), (0.02, False)])
def test_odometry_drift_while_driving_past_static_posts_is_not_motion(drift_per_m, founds):
    """The robot drives 6 m; its odometry reads 8 % long, so a pair of posts creeps 0.48 m in odom."""
    world = World(posts=[(7.5, 0.3), (7.5, 0.0)], wall_x_m=12.0)
    rng = np.random.default_rng(0)
    tracker = LegTracker(LegTrackerParams(odom_drift_per_m=drift_per_m))
    for i in range(150):
        t = i / RATE_HZ
        true_pose = (0.04 * i, 0.0, 0.0)  # 0.04 m per scan
        pts, legs, _, _ = world.scan(t, true_pose, rng)
        tracker.update(int(t * 1e9), (1.08 * true_pose[0], 0.0, 0.0), legs, np.full(len(legs), 0.9), pts)
    assert (tracker.counters["persons_created"] > 0) == founds


def _turn_around(t: float) -> tuple[float, float, float]:
    """Drive 1.5 m ahead in 2 s, then turn round in place in 3 s and stand."""
    if t < 2.0:
        return (0.75 * t, 0.0, 0.0)
    return (1.5, 0.0, math.pi * min((t - 2.0) / 3.0, 1.0))


@pytest.mark.parametrize("max_travel_m, founds", [(math.inf, True), (1.0, False)])
def test_unknown_cells_found_only_at_start_up(max_travel_m, founds):
    """A leg-like pair behind the robot comes into view after it drove 1.5 m and turned: cells never
    hit near the robot found only while the robot has not travelled (start-up)."""
    world = World(posts=[(-0.5, 0.15), (-0.5, -0.15)], wall_x_m=20.0)
    params = LegTrackerParams(unknown_founds_within_m=5.0, unknown_founds_max_travel_m=max_travel_m)
    tracker, _ = run(world, 60, pose_of=_turn_around, params=params)
    assert (tracker.counters["persons_created"] > 0) == founds


def test_unknown_cells_still_found_at_start_up():
    """A person standing in front of the robot when it starts (no free space seen yet) is founded."""
    world = World(posts=[(2.5, 0.15), (2.5, -0.15)])
    params = LegTrackerParams(unknown_founds_within_m=5.0, unknown_founds_max_travel_m=1.0)
    tracker, _ = run(world, 10, params=params)
    assert tracker.counters["persons_created"] == 1


def test_grid_around_a_point_leaves_out_the_other_leg():
    g = OccupancyGrid(OccupancyGridParams(resolution_m=0.1, size_m=10.0))
    for _ in range(3):
        g.update((0.0, 0.0, 0.0), np.array([[3.0, 0.0], [2.0, 1.0]]))
    most, free = g.around(np.array([[3.0, 0.3], [1.0, -1.0], [2.0, 0.75], [1.5, 0.0]]), 0.3, np.zeros((0, 2)), 0.2,
                          -1.0)
    assert most[0] > 1.0  # the return at (3, 0) is on its circle
    assert most[1] <= 0.0 and free[1] == 0.0  # nothing occupied around, nothing seen free either
    assert 0.0 < free[3] < 0.5  # across the beam to (3, 0): seen free where the circle crosses it
    excl, _ = g.around(np.array([[2.0, 0.75]]), 0.3, np.array([[2.0, 1.0]]), 0.15)
    assert most[2] > 1.0 and excl[0] <= 0.0  # (2, 1) hit, unless it is the other leg's place


@pytest.mark.parametrize("ring_max, founds", [(math.inf, True), (1.0, False)])
def test_a_pair_appearing_against_a_wall_does_not_found(ring_max, founds):
    """Two legs appear 0.25 m in front of a wall in space seen free (as leg-like clutter the robot
    comes to see does): with found_ring_occupied_max the occupied wall cells next to them veto."""
    walker = Walker((7.75, 0.0), (7.7501, 0.0), 1.0, appears_s=2.0)  # standing, legs side by side
    tracker, _ = run(World(walkers=[walker]), 40, params=LegTrackerParams(found_ring_occupied_max=ring_max))
    assert (tracker.counters["persons_created"] > 0) == founds


def test_walkers_in_open_space_found_with_the_surroundings_rule():
    """The rule leaves people in open space alone: walking in, and seen sideways with one leg."""
    params = LegTrackerParams(found_ring_occupied_max=1.0, unknown_founds_within_m=5.0, unknown_founds_max_travel_m=1.0)
    world = World(walkers=[Walker((4.0, -2.0), (2.0, 1.0), 1.0, t0_s=1.0, appears_s=1.0)])
    tracker, out = run(world, 38, params=params)
    assert tracker.counters["persons_created"] == 1
    assert next(i for i, (_, p, _, _) in enumerate(out) if any(q.is_pair for q in p)) <= 10
    world = World(walkers=[Walker((3.0, -2.0), (3.0, 2.0), 1.0, sideways_one_leg=True)])
    tracker, _ = run(world, 30, params=params)
    assert tracker.counters["persons_created"] == 1


@pytest.mark.parametrize("static_founds", [False, True])
def test_a_person_standing_since_start_is_founded_once_the_robot_drove_past(static_founds):
    """Two legs standing from the first scan in open space (never seen free, never moving) while the
    robot drives 3 m past them: founded only by static founding; posts against the wall never."""
    person = [(3.0, 1.5), (3.0, 1.75)]  # legs 0.25 m apart, 1.5 m left of the robot's path
    wall_posts = [(7.8, -1.0), (7.8, -0.75)]  # 0.2 m in front of the wall at x = 8
    world = World(posts=person + wall_posts)
    params = LegTrackerParams(static_founds=static_founds, found_ring_occupied_max=1.0)
    tracker, out = run(world, 75, pose_of=lambda t: (0.3 * t, 0.0, 0.0), params=params, score=0.35)
    est = [e for _, _, es, _ in out for e in es]
    assert all(math.hypot(e.x_m - 3.0, e.y_m - 1.625) < 0.2 for e in est)  # the person, never the posts
    assert bool(est) == static_founds and tracker.counters["persons_created"] == (1 if static_founds else 0)


def test_static_founding_ignores_weak_leg_like_tracks_near_the_robot():
    """The same pair 1.2 m from the path scoring 0.15: below static_near_confidence_min within 2.5 m."""
    world = World(posts=[(3.0, 1.0), (3.0, 1.25)])
    params = LegTrackerParams(static_founds=True, found_ring_occupied_max=1.0)
    tracker, _ = run(world, 75, pose_of=lambda t: (0.3 * t, 0.0, 0.0), params=params, score=0.15)
    assert tracker.counters["persons_created"] == 0
