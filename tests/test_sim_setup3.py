"""Setup 3 (beyond the paper, issue 12): P1 approaches, leaves through the door for 10-20 s, comes
back among three others who walk across its way, approaches the robot again and guides it out."""
from __future__ import annotations

import math

from services.sim.world import World, WorldConfig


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

