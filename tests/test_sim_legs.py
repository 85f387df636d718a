"""A person in front of the simulated laser is found as a leg pair at the true position by the base
service's leg detector (services/base/leg_detection.py), with the paper preset and the default one."""
import math

import numpy as np
import pytest

from anchorbot.services.sim.world import World, WorldConfig

leg_model_file = pytest.importorskip("anchorbot.services.base.leg_model_file")


def _detector(preset):
    try:
        return leg_model_file.make_detector(preset)
    except leg_model_file.LegModelError as exc:
        pytest.skip(f"leg preset {preset!r} not available: {exc}")


def _in_laser_frame(world, xy):
    lx, ly, yaw = world.laser_pose()
    dx, dy = xy[0] - lx, xy[1] - ly
    return np.array([math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy])


def _pairs_near(percepts, truth_xy, tol):
    return [p for p in percepts if p.is_pair and math.hypot(p.x_m - truth_xy[0], p.y_m - truth_xy[1]) < tol]


# Both presets must find the simulator's legs (the learned model was once trained on real scans only
# and scored the sim's clean 0.06 m leg circles below its threshold; it now sees scanner-independent
# features and simulated scans in training).
PRESETS = ["paper"] + ([leg_model_file.DEFAULT_PRESET] if leg_model_file.DEFAULT_PRESET != "paper" else [])


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("xy", [(1.0, 0.0), (1.6, 0.5), (2.2, -0.4), (1.3, -0.9)])
def test_standing_person_is_a_leg_pair_at_the_true_position(preset, xy):
    det = _detector(preset)
    world = World(WorldConfig(setup="setup1"), seed=4)
    world.crowd.bystanders.clear()
    p = world.people[0]
    p.x_m, p.y_m = xy
    p.yaw_rad = math.atan2(-xy[1], -xy[0])
    p.speed_mps = 0.0
    p.phase_rad = 0.0
    truth = _in_laser_frame(world, p.xy)
    hits = 0
    for _ in range(10):
        scan = world.scan(world.time_ns)
        near = _pairs_near(det.detect(scan), truth, 0.10)
        hits += bool(near)
        world.time_ns += 217_000_000
    assert hits >= 9, f"{preset}: pair found in {hits}/10 scans at {xy}"


@pytest.mark.parametrize("preset", PRESETS)
def test_walking_guide_is_tracked_as_legs(preset):
    """P1 walking towards the stationary robot (the approach): a pair or a single leg near the
    truth in most scans (one leg hides the other now and then, as in the paper)."""
    det = _detector(preset)
    world = World(WorldConfig(setup="setup1"), seed=2)
    world.crowd.bystanders.clear()
    found_pair = found_any = n = 0
    errors = []
    while world.guide_state == "approach" and n < 60:
        for _ in range(4):
            world.step(0.0543)  # 4.6 Hz scans
        truth = _in_laser_frame(world, world.people[0].xy)
        if not (0.6 < truth[0] < 3.0):
            continue
        percepts = det.detect(world.scan(world.time_ns))
        pairs = _pairs_near(percepts, truth, 0.15)
        found_pair += bool(pairs)
        found_any += bool(pairs) or any(math.hypot(q.x_m - truth[0], q.y_m - truth[1]) < 0.25 for q in percepts)
        if pairs:
            errors.append(min(math.hypot(q.x_m - truth[0], q.y_m - truth[1]) for q in pairs))
        n += 1
    assert n >= 15
    assert found_pair / n > 0.6 and found_any / n > 0.85, (found_pair, found_any, n)
    assert np.median(errors) < 0.06
