"""`anchorbot bench supervisor`: time of the supervisor's overall selection (A* with gating and
clusters) beside scipy's linear_sum_assignment on the same score matrices, the full leg step of
the supervisor, and the cost of late inserts into a person's fusion list."""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np

from anchorbot.services.anchoring.assignment import assign, lsa_assignment
from anchorbot.services.anchoring.fusion_list import FACE, LEGS, FusionList, Signature
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import LegPercept, Pose2D
from anchorbot.services.anchoring.supervisor import Supervisor

SIZES = [(2, 3, None), (5, 10, None), (10, 20, None), (30, 60, None), (30, 60, 4.0)]  # last: crowded
MS = 1_000_000


def _scene(rng: np.random.Generator, n: int, m: int, k: int, side_m: float | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """n people (at about one per 2 m^2, the paper's office for small n) and their legs at scan k,
    plus m - n clutter percepts (robot at the origin, everything in front)."""
    side = side_m or max(math.sqrt(2.0 * n), 3.0)
    base = np.random.default_rng(1000 + n).uniform([0.5, -side / 2], [0.5 + side, side / 2], (n, 2))
    walk = np.stack([np.cos(np.arange(n)), np.sin(np.arange(n))], axis=1) * 0.05 * k
    people = base + walk
    legs = people + rng.normal(0.0, 0.05, people.shape)
    clutter = rng.uniform([0.5, -side / 2], [0.5 + side, side / 2], (m - n, 2))
    return people, np.vstack([legs, clutter])


def _median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_sizes(repeat: int, scans: int) -> list[dict]:
    rows = []
    params = AnchoringParameters(find_max_range_m=100.0, find_half_angle_rad=math.pi)
    for n, m, side in SIZES:
        print(f"bench supervisor: {n}x{m}", file=sys.stderr)
        rng = np.random.default_rng(n * 100 + m)
        sup = Supervisor(params)
        people, _ = _scene(rng, n, n, 0, side)
        sup.process_legs(0, [LegPercept(float(x), float(y)) for x, y in people], Pose2D(0.0, 0.0, 0.0))
        step_times, sel_times, lsa_times, exact, clusters, fallbacks = [], [], [], True, [], 0
        for k in range(1, scans + 1):
            _, pts = _scene(rng, n, m, k, side)
            # clutter is single legs (no is-pair), so it cannot found anchors and n stays fixed
            percepts = [LegPercept(float(x), float(y), is_pair=i < n) for i, (x, y) in enumerate(pts)]
            stamp = k * 200 * MS
            t0 = time.perf_counter()
            sup.process_legs(stamp, percepts, Pose2D(0.0, 0.0, 0.0))
            step_times.append(time.perf_counter() - t0)
            # the score matrix of this step, re-solved by both solvers
            scores = _last_scores(sup, stamp, percepts)
            sel_times.append(_median_s(lambda: assign(scores), repeat))
            lsa_times.append(_median_s(lambda: lsa_assignment(scores), repeat))
            a, b = assign(scores), lsa_assignment(scores)
            exact &= bool(np.isclose(a.total_score, b.total_score))
            clusters.append(a.clusters)
            fallbacks += a.fallback_clusters
        sel, lsa = statistics.median(sel_times), statistics.median(lsa_times)
        rows.append({"anchors": len(sup.persons), "percepts": m, "size": f"{n}x{m}" + ("c" if side else ""),
                     "astar_ms": sel * 1e3, "lsa_ms": lsa * 1e3, "astar_over_lsa": sel / lsa,
                     "step_ms": statistics.median(step_times) * 1e3, "exact": exact,
                     "clusters": statistics.median(clusters), "fallback_clusters": fallbacks})
    return rows


def _last_scores(sup: Supervisor, stamp: int, percepts: list[LegPercept]) -> np.ndarray:
    """Recompute the score matrix the last step used (same code path, no state change)."""
    from anchorbot.services.anchoring.component_anchor import find_matches, grounding_relation, score_percepts
    from anchorbot.services.anchoring.frame import odom_to_polar_many, robot_to_odom
    pose = Pose2D(0.0, 0.0, 0.0)
    persons = list(sup.persons.values())
    zr = [robot_to_odom((p.x_m, p.y_m), p.cov_m2, pose) for p in percepts]
    z = np.array([a for a, _ in zr])
    r = np.array([b for _, b in zr])
    states = [pp.fusion.state_at(stamp - 1) for pp in persons]
    preds = [pp.legs.prediction(stamp, st, sup.composition, sup.p.motion_q_m2_per_s)
             for pp, st in zip(persons, states)]
    pb, pd = odom_to_polar_many(np.array([st.mean[:2] for st in states]), pose)
    cons = sup.composition.consistent(LEGS, pb, pd, np.full(len(states), np.nan),
                                      np.array([p.bearing_rad for p in percepts]),
                                      np.array([p.range_m for p in percepts]))
    return score_percepts(preds, z, r, cons, find_matches(percepts, LEGS, grounding_relation(sup.p)), sup.p.gate_chi2)


def bench_late_inserts(repeat: int) -> list[dict]:
    """A 2 s list of legs at 7.5 Hz and faces; insert a face signature `delay` late."""
    print("bench supervisor: fusion list late inserts", file=sys.stderr)
    rows = []
    period = int(1e9 / 7.5)
    for delay_ms in (0, 300, 1000, 1900):
        times, recomputed = [], 0
        for rep in range(repeat):
            fl = FusionList()
            for k in range(16):
                fl.insert(Signature(k * period, LEGS, 0, (1.0 + 0.01 * k, 0.0), ((0.01, 0.0), (0.0, 0.01))))
            newest = 15 * period
            sig = Signature(newest - delay_ms * MS + 1, FACE, rep, (1.1, 0.0), ((0.05, 0.0), (0.0, 0.05)),
                            1.7, 0.01, (("alice", 0.9), ("unknown", 0.1)))
            before = fl.recomputed_count
            t0 = time.perf_counter()
            fl.insert(sig)
            times.append(time.perf_counter() - t0)
            recomputed = fl.recomputed_count - before
        rows.append({"delay_ms": delay_ms, "entries_in_list": 16, "recomputed": recomputed,
                     "insert_us": statistics.median(times) * 1e6})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot bench supervisor", description=__doc__)
    ap.add_argument("--repeat", type=int, default=30, help="timings per measurement (median taken)")
    ap.add_argument("--scans", type=int, default=10, help="leg scans per size")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args(argv)
    sizes = bench_sizes(args.repeat, args.scans)
    late = bench_late_inserts(max(args.repeat, 50))
    if args.json:
        print(json.dumps({"selection": sizes, "late_inserts": late}, indent=2))
        return 0
    print("selection (anchors x percepts; A* with gating + clusters vs linear_sum_assignment, same matrices)")
    print(f"{'size':>7} {'anchors':>7} {'A* ms':>8} {'LSA ms':>8} {'A*/LSA':>7} {'step ms':>8} {'exact':>6} {'clusters':>8} {'fallback':>8}")
    for r in sizes:
        print(f"{r['size']:>7} {r['anchors']:7d} {r['astar_ms']:8.3f} {r['lsa_ms']:8.3f} {r['astar_over_lsa']:7.2f} "
              f"{r['step_ms']:8.3f} {str(r['exact']):>6} {r['clusters']:8.1f} {r['fallback_clusters']:8d}")
    print("(30x60c: crowded, 30 people in 4 m x 4 m)")
    print("\nfusion list: a face signature inserted late into 16 leg entries")
    print(f"{'delay ms':>8} {'recomputed':>10} {'insert us':>10}")
    for r in late:
        print(f"{r['delay_ms']:8d} {r['recomputed']:10d} {r['insert_us']:10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
