"""The laser's full mounting pose on the base (services/base/laser_mount.py): leg percepts, their
covariance and the follow controller's obstacle points in the base frame for an offset, yawed laser;
the [base.laser] settings and the deprecated [base.follow].laser_x_m; the simulator's yawed laser;
the real robot's ranges (people out to 8 m)."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from anchorbot.common.messages import Covariance2, LaserScan, LegPercept
from anchorbot.common.settings import PROJECT_ROOT, SettingsError, load_settings
from anchorbot.services.base.follow import FollowParams, Target, choose_arc, free_paths, scan_points
from anchorbot.services.base.laser_mount import LaserMount
from anchorbot.services.base.leg_detection import PAPER_PARAMS, LegDetector
from anchorbot.services.base.service import BaseSettings, LegPerception, make_leg_detector
from anchorbot.services.sim.robot_model import RobotParams
from anchorbot.services.sim.world import World, WorldConfig
from tests.synthetic_scans import leg_scan

YAWED = LaserMount(x_m=0.20, y_m=-0.15, yaw_rad=0.70)  # a right front corner laser, turned left
ANGLES = -math.pi / 2 + math.radians(0.5) * np.arange(361)


def _laser_frame(mount: LaserMount, bx: float, by: float) -> tuple[float, float]:
    """A base-frame point in the laser's frame (the inverse of the mount)."""
    dx, dy = bx - mount.x_m, by - mount.y_m
    c, s = math.cos(mount.yaw_rad), math.sin(mount.yaw_rad)
    return c * dx + s * dy, -s * dx + c * dy


def _scan(ranges: np.ndarray) -> LaserScan:
    return LaserScan(stamp_ns=1, seq=0, angle_min_rad=float(ANGLES[0]), angle_increment_rad=math.radians(0.5),
                     range_min_m=0.02, range_max_m=8.0, ranges_m=ranges.astype(np.float32))


def test_a_yawed_offset_laser_sees_a_known_point_at_its_base_frame_position():
    for bx, by in [(2.0, 1.0), (1.2, -0.4), (0.5, 2.5)]:
        lx, ly = _laser_frame(YAWED, bx, by)
        p = LegPercept(bearing_rad=math.atan2(ly, lx), range_m=math.hypot(lx, ly), is_pair=True, x_m=lx, y_m=ly,
                       covariance=Covariance2(xx_m2=0.01, yy_m2=0.01))
        q = YAWED.percept_to_base(p)
        assert (q.x_m, q.y_m) == pytest.approx((bx, by), abs=1e-9)
        assert q.bearing_rad == pytest.approx(math.atan2(by, bx)) and q.range_m == pytest.approx(math.hypot(bx, by))
        assert q.is_pair and q.score == p.score and q.width_m == p.width_m


def test_a_person_in_a_scan_of_a_yawed_laser_is_published_at_the_base_frame_position():
    """The whole leg perception: a synthetic pair in the laser's scan comes out at the true base position."""
    person = (2.0, 0.8)  # base frame
    legs = [_laser_frame(YAWED, person[0] + dx, person[1] + dy) for dx, dy in ((0.0, 0.12), (0.0, -0.12))]
    perception = LegPerception(LegDetector(PAPER_PARAMS), YAWED)
    percepts = perception.to_base_frame(perception.detector.detect(_scan(leg_scan(ANGLES, legs, wall_m=6.0))))
    pairs = [p for p in percepts if p.is_pair]
    assert pairs, percepts
    assert min(math.hypot(p.x_m - person[0], p.y_m - person[1]) for p in pairs) < 0.08


def test_the_covariance_rotates_with_the_laser_yaw():
    cov = Covariance2(xx_m2=0.04, xy_m2=0.0, yy_m2=0.01)  # long along the laser's beam
    turned = LaserMount(x_m=0.0, yaw_rad=math.pi / 2).covariance_to_base(cov)
    assert (turned.xx_m2, turned.xy_m2, turned.yy_m2) == pytest.approx((0.01, 0.0, 0.04), abs=1e-12)
    general = Covariance2(xx_m2=0.03, xy_m2=0.006, yy_m2=0.012)
    got = YAWED.covariance_to_base(general).as_array()
    c, s = math.cos(YAWED.yaw_rad), math.sin(YAWED.yaw_rad)
    rot = np.array([[c, -s], [s, c]])
    assert got == pytest.approx(rot @ general.as_array() @ rot.T, abs=1e-12)
    assert np.linalg.eigvalsh(got) == pytest.approx(np.linalg.eigvalsh(general.as_array()), abs=1e-12)
    p = LegPercept(bearing_rad=0.0, range_m=1.0, is_pair=False, x_m=1.0, y_m=0.0, covariance=general)
    assert YAWED.percept_to_base(p).covariance.as_array() == pytest.approx(got)


def test_without_yaw_the_transform_is_the_former_x_shift_bit_for_bit():
    """The simulator's laser (x only): exactly what the x-only code computed, so runs stay identical."""
    p = LegPercept(bearing_rad=0.3, range_m=1.5, is_pair=True, x_m=1.433, y_m=0.443,
                   covariance=Covariance2(xx_m2=0.02, xy_m2=0.001, yy_m2=0.01))
    q = LaserMount(x_m=0.10).percept_to_base(p)
    x = p.x_m + 0.10
    assert (q.x_m, q.y_m, q.bearing_rad, q.range_m) == (x, p.y_m, math.atan2(p.y_m, x), math.hypot(x, p.y_m))
    assert q.covariance == p.covariance
    r = np.array([1.0, 2.0, np.nan, 3.0])
    a = np.array([-0.5, 0.0, 0.1, 0.5])
    old = np.stack([r[[0, 1, 3]] * np.cos(a[[0, 1, 3]]) + 0.10, r[[0, 1, 3]] * np.sin(a[[0, 1, 3]])], axis=1)
    assert np.array_equal(scan_points(r, a, 0.02, 8.0, laser_x_m=0.10), old)
    assert np.array_equal(scan_points(r, a, 0.02, 8.0, mount=LaserMount(x_m=0.10)), old)


def test_follow_obstacles_with_a_yawed_laser_are_where_they_are():
    # a right-corner laser turned 40 deg left: its beam at -40 deg looks straight ahead of the robot
    mount = LaserMount(x_m=0.10, y_m=-0.15, yaw_rad=math.radians(40.0))
    ranges = np.full(361, np.inf)
    ahead = ANGLES + mount.yaw_rad  # beam directions in the base frame
    hit = np.abs(ahead) < math.radians(50.0)
    ranges[hit] = 0.55 / np.cos(ahead[hit])  # a wall across the way, 0.55 m ahead of the laser
    pts = scan_points(ranges, ANGLES, 0.02, 8.0, mount=mount)
    assert np.allclose(pts[:, 0], 0.65, atol=1e-9), "the wall is 0.65 m ahead of the axle"
    assert pts[:, 1].min() < -0.7 and pts[:, 1].max() > 0.4
    p = FollowParams()
    straight = free_paths(pts, np.array([0.0]), p.corridor_radius_m, p.lookahead_m, p.robot_radius_m)[0]
    assert straight == pytest.approx(0.65 - p.corridor_radius_m, abs=0.01)
    assert choose_arc(Target(0.0, 3.0), pts, p).free_path_m < p.slow_distance_m
    # read as an x-only laser (the former transform), the same beams are a slanted wall elsewhere
    naive = scan_points(ranges, ANGLES, 0.02, 8.0, laser_x_m=0.10)
    assert np.hypot(*(naive - pts).T).max() > 0.5


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "base.toml"
    path.write_text(text)
    return path


def test_base_laser_settings_and_the_deprecated_alias(tmp_path):
    default = load_settings(BaseSettings, _write(tmp_path, ""), env={}).base
    assert default.laser_mount == LaserMount(x_m=0.10, y_m=0.0, yaw_rad=0.0)  # as before: 0.10 m ahead
    full = load_settings(BaseSettings, _write(tmp_path, "[base.laser]\nx_m = 0.25\ny_m = -0.2\nyaw_rad = -0.7\n"),
                         env={}).base
    assert full.laser_mount == LaserMount(x_m=0.25, y_m=-0.2, yaw_rad=-0.7)
    alias = load_settings(BaseSettings, _write(tmp_path, "[base.follow]\nlaser_x_m = 0.3\n[base.laser]\nyaw_rad = 0.5\n"),
                          env={}).base
    assert alias.laser_mount == LaserMount(x_m=0.3, y_m=0.0, yaw_rad=0.5)
    env = load_settings(BaseSettings, _write(tmp_path, ""), env={"ANCHORBOT_BASE__LASER__YAW_RAD": "0.4"}).base
    assert env.laser_mount.yaw_rad == 0.4


def test_contradicting_laser_x_settings_are_one_clear_error(tmp_path):
    path = _write(tmp_path, "[base.follow]\nlaser_x_m = 0.3\n[base.laser]\nx_m = 0.1\n")
    with pytest.raises(SettingsError) as err:
        load_settings(BaseSettings, path, env={})
    text = str(err.value)
    assert "laser_x_m" in text and "[base.laser]" in text and "\n" not in text
    with pytest.raises(SettingsError, match="yaw_rad"):
        load_settings(BaseSettings, _write(tmp_path, "[base.laser]\nyaw_rad = 7.0\n"), env={})


def test_a_simulated_robot_with_a_yawed_laser_detects_a_person_at_the_true_position():
    mount = LaserMount(x_m=0.12, y_m=0.18, yaw_rad=0.6)
    robot = replace(RobotParams(), laser_x_m=mount.x_m, laser_y_m=mount.y_m, laser_yaw_rad=mount.yaw_rad)
    world = World(WorldConfig(setup="setup1", robot=robot), seed=4)
    world.crowd.bystanders.clear()
    r = world.robot
    c, s = math.cos(r.yaw_rad), math.sin(r.yaw_rad)
    perception = LegPerception(LegDetector(PAPER_PARAMS), mount)  # the simulator's preset
    for bx, by in [(1.6, 0.9), (2.0, 1.5), (1.2, -0.2)]:  # base frame; the laser looks 34 deg left
        p = world.people[0]
        p.x_m, p.y_m = r.x_m + c * bx - s * by, r.y_m + s * bx + c * by
        p.yaw_rad = math.atan2(r.y_m - p.y_m, r.x_m - p.x_m)
        p.speed_mps, p.phase_rad = 0.0, 0.0
        hits = 0
        for _ in range(5):
            percepts = perception.to_base_frame(perception.detector.detect(world.scan(world.time_ns)))
            hits += any(q.is_pair and math.hypot(q.x_m - bx, q.y_m - by) < 0.10 for q in percepts)
            world.time_ns += 217_000_000
        assert hits >= 4, f"pair at the true base position in {hits}/5 scans at {(bx, by)}"


def test_the_default_simulated_laser_pose_is_unchanged():
    world = World(WorldConfig(setup="setup1"), seed=0)
    r, p = world.robot, world.config.robot
    assert world.laser_pose() == (r.x_m + p.laser_x_m * math.cos(r.yaw_rad),
                                  r.y_m + p.laser_x_m * math.sin(r.yaw_rad), r.yaw_rad)


def test_the_real_robot_finds_people_out_to_8_m_and_the_simulator_keeps_the_paper_3_m():
    from anchorbot.services.anchoring.__main__ import AnchoringSettings
    from anchorbot.services.anchoring.service import parameters_from_section
    pc1, sim = PROJECT_ROOT / "config" / "robot-pc1.toml", PROJECT_ROOT / "config" / "sim.toml"
    base = load_settings(BaseSettings, pc1, env={}).base
    assert "max_mean_range_m" in base.legs.model_fields_set and base.legs.max_mean_range_m >= 8.0  # any preset
    try:
        detector = make_leg_detector(base)
    except ValueError:  # the learned preset's model file not loadable here: the override above is what counts
        detector = None
    assert detector is None or detector.params.max_mean_range_m >= 8.0
    assert parameters_from_section(load_settings(AnchoringSettings, pc1, env={}).anchoring).find_max_range_m >= 8.0
    assert base.follow.stale_legs_slowdown
    sim_base = load_settings(BaseSettings, sim, env={}).base
    assert make_leg_detector(sim_base).params.max_mean_range_m == 3.0
    assert parameters_from_section(load_settings(AnchoringSettings, sim, env={}).anchoring).find_max_range_m == 3.0


def test_the_dashboard_draws_the_scan_from_the_laser_mount(tmp_path):
    from anchorbot.tools.ops.dashboard import laser_mount
    from anchorbot.tools.ops.dashboard_state import Pose, laser_points
    bx, by = 1.5, 0.6  # a return at this base-frame point, the robot at (2, 1) facing +y
    lx, ly = _laser_frame(YAWED, bx, by)
    bearing = math.atan2(ly, lx)
    ranges = np.full(361, np.inf)
    i = int(round((bearing - ANGLES[0]) / math.radians(0.5)))
    ranges[i] = math.hypot(lx, ly)  # on the beam nearest the point
    scan = _scan(ranges)
    ((x, y),) = laser_points(scan, Pose(2.0, 1.0, math.pi / 2), mount=YAWED)
    assert (x, y) == pytest.approx((2.0 - by, 1.0 + bx), abs=0.02)
    path = _write(tmp_path, "[base.laser]\nx_m = 0.2\ny_m = -0.15\nyaw_rad = 0.7\n")
    assert laser_mount(str(path)) == YAWED
    assert laser_mount(str(_write(tmp_path, "[base.laser]\nyaw_rad = 9.0\n"))) == LaserMount()  # still runs
