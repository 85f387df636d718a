"""Export a labelled laser sequence from the simulator, in the format `anchorbot eval track` reads.

The folder gets scans.csv + meta.json (../shared/data format), gt_people.csv
(scan_idx,bag_time,person_id,x,y: every labelled person's body centre in the laser frame at that
scan), odom.csv (stamp,x,y,yaw: the robot base in the odometry frame, perfect odometry) and
meta.json's "target": "P1" and "laser_x_m" (the laser's mounting offset ahead of the base).

The robot either follows P1 with the ground-truth oracle follower (services/sim/oracle_follower.py,
a stand-in for the base's follow behaviour) or stands still. By default a person is labelled only
in scans where the laser sees them (at least --min-points scan points on their legs), as a human
labeller would; --labels all labels everyone in every scan.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from anchorbot.tools.progress_line import ProgressLine
from anchorbot.tools.tool_shell import ToolError, run_tool

GT_HEADER = "scan_idx,bag_time,person_id,x,y"
ODOM_HEADER = "stamp,x,y,yaw"


def _progress(line: ProgressLine, done: float, total: float, label: str, final: bool = False) -> None:
    n = 30
    k = int(n * min(done / total, 1.0)) if total > 0 else n
    text = f"{label} [{'#' * k}{'.' * (n - k)}] {done:6.1f}/{total:.0f} s"
    if final:
        line.close(text)
    else:
        line.update(text)


def seen_points(ranges_m: np.ndarray, angles_rad: np.ndarray, legs_laser_xy: np.ndarray, radius_m: float) -> int:
    """Scan points within radius_m of any of the given leg centres (laser frame)."""
    ok = np.isfinite(ranges_m)
    if not ok.any() or len(legs_laser_xy) == 0:
        return 0
    px = ranges_m[ok] * np.cos(angles_rad[ok])
    py = ranges_m[ok] * np.sin(angles_rad[ok])
    d2 = (px[:, None] - legs_laser_xy[None, :, 0]) ** 2 + (py[:, None] - legs_laser_xy[None, :, 1]) ** 2
    return int((d2.min(axis=1) <= radius_m * radius_m).sum())


def export_sequence(out: Path, setup: int = 1, seed: int = 0, duration_s: float = 60.0, robot: str = "follow",
                    dt_s: float = 0.05, labels: str = "visible", min_points: int = 2,
                    progress: bool = False) -> dict:
    """Run the simulator and write the sequence folder; returns a summary (scans, labels, people)."""
    from anchorbot.services.base.scan_file import write_scan_folder
    from anchorbot.services.sim.oracle_follower import OracleFollower
    from anchorbot.services.sim.people import LEG_RADIUS_M
    from anchorbot.services.sim.world import World, WorldConfig

    line = ProgressLine(enabled=progress, tty_period_s=0.0)
    if setup not in (1, 2):
        raise ValueError(f"setup must be 1 or 2, got {setup}")
    if robot not in ("follow", "static"):
        raise ValueError(f"robot must be 'follow' or 'static', got {robot!r}")
    if labels not in ("visible", "all"):
        raise ValueError(f"labels must be 'visible' or 'all', got {labels!r}")
    if not (duration_s > 0 and dt_s > 0):
        raise ValueError("duration and dt must be positive")
    world = World(WorldConfig(setup=f"setup{setup}"), seed=seed)
    lp = world.config.laser
    angles = lp.angles_rad()
    period_ns = int(round(1e9 / lp.rate_hz))
    dt_ns = int(round(dt_s * 1e9))
    follower = OracleFollower() if robot == "follow" else None
    end_ns = int(round(duration_s * 1e9))
    scans, stamps, gt_rows, odom_rows = [], [], [], []
    next_scan_ns = 0

    def odom_row() -> None:
        r = world.robot
        odom_rows.append((world.time_ns / 1e9, r.x_m, r.y_m, r.yaw_rad))

    odom_row()
    while world.time_ns <= end_ns and not world.done:
        if world.time_ns >= next_scan_ns:
            ranges = world.scan_ranges().astype(np.float64)
            k = len(scans)
            t_s = world.time_ns / 1e9
            scans.append(ranges)
            stamps.append(t_s)
            lx, ly, lyaw = world.laser_pose()
            c, s = math.cos(lyaw), math.sin(lyaw)
            for p in world.people:
                px, py = (float(v) for v in p.xy)
                gx, gy = c * (px - lx) + s * (py - ly), -s * (px - lx) + c * (py - ly)
                if labels == "visible":
                    legs = p.legs_xy()
                    legs_l = np.column_stack([c * (legs[:, 0] - lx) + s * (legs[:, 1] - ly),
                                              -s * (legs[:, 0] - lx) + c * (legs[:, 1] - ly)])
                    if seen_points(ranges, angles, legs_l, LEG_RADIUS_M + 0.03) < min_points:
                        continue
                gt_rows.append((k, t_s, p.person_id, gx, gy))
            next_scan_ns += period_ns
            if progress and k % 20 == 0:
                _progress(line, t_s, duration_s, "export")
        cmd = None
        if follower is not None and world.guide_state not in ("approach", "pause"):
            p1 = world.people[0]
            cmd = follower.command((world.robot.x_m, world.robot.y_m), world.robot.yaw_rad, p1.xy)
        step_ns = min(dt_ns, next_scan_ns - world.time_ns)
        world.step(step_ns / 1e9, cmd)
        odom_row()
    if progress:
        _progress(line, world.time_ns / 1e9, duration_s, "export", final=True)
        print(f"  ({len(scans)} scans, P1 {world.guide_state})", file=sys.stderr)
    out = Path(out)
    meta = {"target": "P1", "laser_x_m": float(world.config.robot.laser_x_m),
            "gt": {"file": "gt_people.csv", "frame": "laser", "position": "body centre", "labels": labels,
                   "min_points": min_points if labels == "visible" else None},
            "odom": {"file": "odom.csv", "pose": "robot base (axle centre) in the odometry frame",
                     "clock": "same as scans.csv stamp"},
            "source": {"simulator": "anchorbot services/sim", "setup": setup, "seed": seed, "robot": robot,
                       "duration_s": duration_s, "dt_s": dt_s, "p1_state_at_end": world.guide_state}}
    write_scan_folder(out, np.vstack(scans), np.array(stamps), angle_min_rad=lp.angle_min_rad,
                      angle_increment_rad=lp.angle_increment_rad, range_min_m=lp.range_min_m,
                      range_max_m=lp.range_max_m, frame_id=lp.frame_id, extra_meta=meta, range_decimals=3)
    with open(out / "gt_people.csv", "w", encoding="ascii") as fh:
        fh.write(GT_HEADER + "\n")
        fh.writelines(f"{k},{t:.9f},{pid},{x:.4f},{y:.4f}\n" for k, t, pid, x, y in gt_rows)
    with open(out / "odom.csv", "w", encoding="ascii") as fh:
        fh.write(ODOM_HEADER + "\n")
        fh.writelines(f"{t:.9f},{x:.5f},{y:.5f},{yaw:.6f}\n" for t, x, y, yaw in odom_rows)
    people = sorted({r[2] for r in gt_rows})
    return {"folder": str(out), "scans": len(scans), "labels": len(gt_rows), "people": people,
            "duration_s": stamps[-1] if stamps else 0.0, "p1_state_at_end": world.guide_state}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot export-sequence", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="output folder (created; refused if it holds a sequence, see --force)")
    ap.add_argument("--setup", type=int, choices=(1, 2), default=1,
                    help="the paper's setup: 1 = P1 and P2, 2 = P1..P5 (default 1)")
    ap.add_argument("--seed", type=int, default=0, help="world seed (P1's speed, gaze, route variation)")
    ap.add_argument("--duration", type=float, default=60.0,
                    help="seconds of simulated time (the run also ends when P1 has left; default 60)")
    ap.add_argument("--robot", choices=("follow", "static"), default="follow",
                    help="follow P1 with the ground-truth oracle follower, or stand still (default follow)")
    ap.add_argument("--labels", choices=("visible", "all"), default="visible",
                    help="label only people the laser sees (default) or everyone in every scan")
    ap.add_argument("--min-points", type=int, default=2,
                    help="scan points on a person's legs for them to count as seen (default 2)")
    ap.add_argument("--dt", type=float, default=0.05, help="simulation step between scans (s, default 0.05)")
    ap.add_argument("--force", action="store_true", help="overwrite an existing sequence in OUT")
    return run_tool(ap, export_main, argv, name="export-sequence")


def export_main(args: argparse.Namespace) -> int:
    if (args.out / "scans.csv").exists() and not args.force:
        raise ToolError(f"{args.out} already holds a sequence (use --force)")
    try:
        summary = export_sequence(args.out, args.setup, args.seed, args.duration, args.robot, args.dt,
                                  args.labels, args.min_points, progress=True)
    except ValueError as exc:
        raise ToolError(str(exc)) from exc
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
