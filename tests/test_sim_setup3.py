"""Setup 3 (beyond the paper, issue 12): P1 approaches, leaves through the door for 10-20 s, comes
back among three others who walk across its way, approaches the robot again and guides it out."""
from __future__ import annotations

import math

from anchorbot.services.sim.world import World, WorldConfig


def test_p1_leaves_stays_away_and_comes_back_among_crossers():
    w = World(WorldConfig(setup="setup3"), seed=4)
    assert [p.person_id for p in w.people] == ["P1", "P2", "P3", "P4"]
    assert 10.0 <= w.crowd.guide.away_s <= 20.0
    states, crossed, start = [], set(), {p.person_id: (p.x_m, p.y_m) for p in w.people[1:]}
    out_y = None
    for _ in range(1200):  # 120 s; the robot stands still (P1 ends up waiting for it)
        w.step(0.1)
        if not states or states[-1] != w.guide_state:
            states.append(w.guide_state)
        p1 = w.people[0]
        if w.guide_state == "away":
            out_y = p1.y_m
            for p in w.people[1:]:  # the others walk while P1 is out
                if math.hypot(p.x_m - start[p.person_id][0], p.y_m - start[p.person_id][1]) > 0.5:
                    crossed.add(p.person_id)
    assert states[:6] == ["approach", "pause", "leave", "away", "return", "approach"], states
    assert "guide" in states and w.crowd.guide.returned
    assert out_y is not None and out_y < -2.3  # in the corridor, behind the wall
    assert crossed == {"P2", "P3", "P4"}



def test_the_experiment_measures_the_time_from_p1s_return_to_following_p1_again():
    from types import SimpleNamespace as NS

    from anchorbot.tools.eval.experiment import _reidentified_after_s, table

    def g(t_s: float, x: float, y: float) -> NS:
        return NS(stamp_ns=int(t_s * 1e9), people=(NS(person_id="P1", x_m=x, y_m=y),))

    # out in the corridor's west end, back at the door at 25 s
    truth = [g(0, 0.9, 0.5), g(8, 0.9, -2.3), g(10, -1.2, -2.5), g(20, -1.2, -2.5), g(25, 0.9, -2.2), g(30, 0.9, -1.8)]
    aoi = [(int(5e9), 0, "P1", "approach"), (int(26e9), 3, "P2", "approach"), (int(28e9), 4, "P1", "re-identified: Anna")]
    assert _reidentified_after_s(truth, aoi) == 3.0
    assert _reidentified_after_s(truth, aoi[:2]) is None  # never P1 again
    assert _reidentified_after_s(truth[:3], aoi) is None  # P1 never came back
    assert table(3, [{"seed": 0, "ok": True, "failure": None}]).startswith("Setup 3 (beyond the paper)")


def test_p1_coming_back_stops_in_front_of_a_robot_on_its_way_and_does_not_walk_through_it():
    """The robot follows P1 to the door and waits there, on P1's way back: P1 used to walk on through
    the robot (0.06-0.36 m from its centre in 6 of 6 runs, its face cut off at the top of the image);
    a returning person stops approach_stop_m in front of it and guides from there."""
    from anchorbot.services.sim.robot_model import RobotState

    w = World(WorldConfig(setup="setup3"), seed=4)
    while w.guide_state != "away":
        w.step(0.1)
    w.robot = RobotState(0.95, -1.20, -math.pi / 2)  # in the way back, facing the door
    closest = math.inf
    for _ in range(600):
        w.step(0.1)
        p1 = w.people[0]
        closest = min(closest, math.hypot(p1.x_m - w.robot.x_m, p1.y_m - w.robot.y_m))
    assert w.crowd.guide.returned and w.guide_state in ("guide", "wait", "done")
    assert closest >= 0.7, closest
