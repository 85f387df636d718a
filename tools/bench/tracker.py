"""`anchorbot bench tracker`: microseconds per scan of the leg tracker (services/base/leg_tracker.py)
and of its occupancy-grid update alone, beside the leg detector on the same scans in the same run
(the baseline: the tracker should cost about what detection does).

Scans: Leigh et al.'s positive sets from ../shared/data (768 beams; the 361-beam case is the central
361 beams), with the robot driving 0.3 m/s through them so the grid re-centres; synthetic scans of a
wall and two legs when the data folder is absent.
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from anchorbot.services.base.leg_detection import LegDetector
from anchorbot.services.base.leg_tracker import LegTracker, LegTrackerParams, scan_points
from anchorbot.services.base.occupancy_grid import OccupancyGrid
from anchorbot.tools.bench.legs import real_scans, synthetic_scans
from anchorbot.tools.tool_shell import ToolError, run_tool


def _scans(n_beams: int, n_scans: int):
    got = real_scans(n_beams, limit=n_scans)
    if got is not None:
        ranges, amin, inc = got[0], got[1], got[2]
        return ranges[:n_scans], amin, inc, "real"
    ranges, amin, inc = synthetic_scans(n_beams, n_scans, np.random.default_rng(0))
    return ranges, amin, inc, "synthetic"


def run(n_beams: int, n_scans: int) -> dict:
    ranges, amin, inc, source = _scans(n_beams, n_scans)
    angles = amin + inc * np.arange(ranges.shape[1])
    detector = LegDetector(LegDetector().params.model_copy(update={"max_mean_range_m": 8.0}))
    dets = [detector.detect_detail(r, angles, 0.02, 20.0) for r in ranges]  # warm
    t0 = time.process_time()
    dets = [detector.detect_detail(r, angles, 0.02, 20.0) for r in ranges]
    t_det = (time.process_time() - t0) / len(ranges)
    pts = [scan_points(r, angles, 0.02, 20.0) for r in ranges]
    poses = [(0.3 * k / 7.5, 0.0, 0.0) for k in range(len(ranges))]
    tracker = LegTracker(LegTrackerParams())
    t0 = time.process_time()
    for k, (d, p) in enumerate(zip(dets, pts)):
        tracker.update(int(k * 1e9 / 7.5), poses[k], d.leg_xy, d.leg_score, p)
    t_trk = (time.process_time() - t0) / len(ranges)
    grid = OccupancyGrid()
    grid.update(poses[0], pts[0])
    t0 = time.process_time()
    for k, p in enumerate(pts):
        grid.update(poses[k], p)
    t_grid = (time.process_time() - t0) / len(ranges)
    return {"beams": int(ranges.shape[1]), "scans": len(ranges), "source": source,
            "detector_us": 1e6 * t_det, "tracker_us": 1e6 * t_trk, "grid_us": 1e6 * t_grid,
            "tracker_over_detector": t_trk / t_det if t_det > 0 else None,
            "legs_per_scan": float(np.mean([len(d.leg_xy) for d in dets]))}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot bench tracker", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scans", type=int, default=400, help="scans per case (default 400)")
    ap.add_argument("--json", action="store_true")
    return run_tool(ap, bench, argv, name="bench tracker", memory_gb=4)


def bench(args: argparse.Namespace) -> int:
    if args.scans < 2:
        raise ToolError("--scans must be at least 2")
    rows = [run(n, args.scans) for n in (361, 768)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'beams':>5} {'scans':>5} {'source':>9} {'detector us':>11} {'tracker us':>10} {'grid us':>8} "
          f"{'tracker/detector':>16} {'legs/scan':>9}")
    for r in rows:
        ratio = r["tracker_over_detector"]
        print(f"{r['beams']:>5} {r['scans']:>5} {r['source']:>9} {r['detector_us']:>11.0f} {r['tracker_us']:>10.0f} "
              f"{r['grid_us']:>8.0f} {('-' if ratio is None or math.isnan(ratio) else f'{ratio:.1f}'):>16} "
              f"{r['legs_per_scan']:>9.1f}")
    return 0
