"""The simulated experiment world (services/sim/world.py, people.py, room.py): determinism, the
office of paper section 7, P1's script (approach < 1 m, route of about 7.5 m, waiting)."""
import math

import numpy as np
import pytest

from anchorbot.services.sim.oracle_follower import OracleFollower
from anchorbot.services.sim.people import cadence_hz, gaze_schedule, in_schedule, stride_amplitude_m
from anchorbot.services.sim.room import WOOD_RGB, office, rg_chromaticity
from anchorbot.services.sim.world import World, WorldConfig


def _run(world: World, seconds: float, follow: bool, dt: float = 0.1, frames_every: int = 0):
    """Step the world; returns per-step robot-P1 distances and the scans/truths taken."""
    f = OracleFollower()
    dists, scans, truths = [], [], []
    for i in range(int(round(seconds / dt))):
        p1 = world.people[0]
        cmd = None
        if follow and world.guide_state not in ("approach", "pause"):
            cmd = f.command((world.robot.x_m, world.robot.y_m), world.robot.yaw_rad, p1.xy)
        world.step(dt, cmd)
        dists.append(math.hypot(p1.xy[0] - world.robot.x_m, p1.xy[1] - world.robot.y_m))
        if i % 2 == 0:
            scans.append(world.scan(world.time_ns).ranges_m)
            truths.append(world.truth(world.time_ns))
        if frames_every and i % frames_every == 0:
            world.render(world.time_ns)
        if world.done:
            break
    return np.array(dists), scans, truths


def test_office_matches_the_paper():
    room = office()
    assert room.x_max_m - room.x_min_m == pytest.approx(4.60)
    assert room.y_max_m - room.y_min_m == pytest.approx(3.40)
    assert 0.8 <= room.door_x_m[1] - room.door_x_m[0] <= 1.0
    assert room.route_length_m() == pytest.approx(7.5, abs=0.5)
    assert room.standing_xy_m["P2"] == pytest.approx((1.7, 0.0), abs=0.3)  # middle of the room
    # the laser at 0.30 m sees table and chair legs, not table tops
    names = {b.name for b in room.boxes if b.spans_height(0.30)}
    assert "desk_window.leg0" in names and "desk_window.top" not in names and "chair_window.leg0" in names


def test_wood_is_inside_the_skin_locus_under_every_light():
    skin_model = pytest.importorskip("anchorbot.services.vision.skin_model")
    locus = skin_model.SkinLocus()
    room = office()
    xs, ys = np.meshgrid(np.linspace(room.x_min_m, room.x_max_m, 12), np.linspace(room.y_min_m, room.y_max_m, 9))
    lit = np.asarray(WOOD_RGB, np.float32) * room.lighting.gain_rgb(xs, ys)
    s = lit.sum(axis=-1)
    assert locus.contains(lit[..., 0] / s, lit[..., 1] / s).all()
    r, g = rg_chromaticity(WOOD_RGB)
    assert 0.42 < r < 0.52 and 0.29 < g < 0.34


def test_lighting_varies_smoothly_across_the_room():
    light = office().lighting
    x = np.linspace(-0.6, 4.0, 200)
    gain = light.gain_rgb(x, np.zeros_like(x)).mean(axis=1)
    assert gain.max() / gain.min() > 1.2  # it does vary
    assert np.abs(np.diff(gain)).max() < 0.02  # and smoothly (no step over 2.3 cm)
    warm = light.gain_rgb(np.array([0.5]), np.array([0.4]))[0]
    cool = light.gain_rgb(np.array([3.9]), np.array([0.0]))[0]
    assert warm[0] / warm[2] > cool[0] / cool[2]


def test_same_seed_same_scans_and_truth_different_seed_differs():
    a, b, c = (World(WorldConfig(setup="setup2"), seed=s) for s in (5, 5, 6))
    _, scans_a, truth_a = _run(a, 20.0, follow=True)
    _, scans_b, truth_b = _run(b, 20.0, follow=True, frames_every=3)  # camera frames use their own stream
    _, scans_c, truth_c = _run(c, 20.0, follow=True)
    assert all(np.array_equal(x, y) for x, y in zip(scans_a, scans_b, strict=True))
    assert truth_a == truth_b
    assert truth_a[-1].people[0] != truth_c[-1].people[0]
    # frames: the same seed renders the same noisy frame
    f1 = World(WorldConfig(), seed=9).render(0, 0.2, 0.0)
    f2 = World(WorldConfig(), seed=9).render(0, 0.2, 0.0)
    assert np.array_equal(f1, f2)


def test_setups_have_the_paper_people():
    w1 = World(WorldConfig(setup="setup1"), seed=0)
    w2 = World(WorldConfig(setup="setup2"), seed=0)
    assert [p.person_id for p in w1.people] == ["P1", "P2"]
    assert [p.person_id for p in w2.people] == ["P1", "P2", "P3", "P4", "P5"]
    assert len({p.name for p in w2.people}) == 5
    truth = w2.truth(42)
    assert truth.stamp_ns == 42 and len(truth.people) == 5
    with pytest.raises(ValueError):
        World(WorldConfig(setup="setup4"), seed=0)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [0, 3])
def test_p1_approaches_then_walks_the_route_to_the_door(seed):
    world = World(WorldConfig(setup="setup2"), seed=seed)
    d, _, truths = _run(world, 200.0, follow=True)
    g = world.crowd.guide
    assert world.done, f"P1 did not finish: {g.state} at waypoint {g.waypoint}"
    assert d.min() < 1.0  # became the person of interest by coming closer than 1 m
    assert g.guided_m == pytest.approx(7.5, abs=1.5)
    assert world.people[0].xy[1] < world.room.door_y_m  # left through the door
    # bystanders stay at their places (small sway only)
    for t in truths:
        for p in t.people[1:]:
            home = world.room.standing_xy_m[p.person_id]
            assert math.hypot(p.x_m - home[0], p.y_m - home[1]) < 0.05
    # mean speed of the run in the paper's range (0.08..0.23 m/s)
    run_s = world.time_ns / 1e9
    assert 0.06 < g.guided_m / run_s < 0.25
    # P1 looked at the robot part of the time, not all of it
    looking = np.mean([t.people[0].looking_at_robot for t in truths])
    assert 0.15 < looking < 0.95


def test_p1_waits_when_the_robot_falls_behind_and_resumes():
    world = World(WorldConfig(setup="setup1"), seed=1)
    # stationary robot: P1 approaches, pauses, starts guiding, then stops at about 1.8 m
    d, _, _ = _run(world, 60.0, follow=False)
    g = world.crowd.guide
    assert g.state == "wait" and g.waits == 1
    assert d.min() < 1.0
    assert d[-1] == pytest.approx(g.params.wait_far_m, abs=0.1)
    held = world.people[0].xy.copy()
    _run(world, 10.0, follow=False)
    assert np.allclose(world.people[0].xy, held)  # still waiting
    assert world.people[0].looking_at_robot  # facing the robot while waiting
    _run(world, 30.0, follow=True)  # the robot catches up: P1 walks on
    assert g.state in ("guide", "done") and g.guided_m > 2.0


def test_gait_swings_the_legs_with_speed():
    assert cadence_hz(0.2) > cadence_hz(0.05)
    assert stride_amplitude_m(0.0) == 0.0 < stride_amplitude_m(0.1) < stride_amplitude_m(0.3) <= 0.25
    world = World(WorldConfig(), seed=2)
    p1 = world.people[0]
    seps, along = [], []
    for _ in range(100):
        world.step(0.05)
        legs = p1.legs_xy()
        seps.append(np.linalg.norm(legs[0] - legs[1]))
        fwd = np.array([math.cos(p1.move_dir_rad), math.sin(p1.move_dir_rad)])
        along.append(float((legs[0] - legs[1]) @ fwd))
    assert 0.10 < min(seps) and max(seps) < 0.40  # legs 0.1..0.2 m apart plus the stride
    assert min(along) < -0.05 and max(along) > 0.05  # they swing in antiphase


def test_gaze_schedule_fraction():
    rng = np.random.default_rng(0)
    sched = gaze_schedule(rng, 0.3, duration_s=3000.0)
    t = np.arange(0, 3000, 0.5)
    frac = np.mean([in_schedule(sched, x) for x in t])
    assert 0.22 < frac < 0.42
