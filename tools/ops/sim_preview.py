"""Preview of the simulated office as a PNG: the room top-down with furniture, people, P1's route
and trail, the robot's trail, one laser scan, and one rendered camera frame beside it.

    python -m anchorbot.tools.ops.sim_preview --setup 1 --seed 0 --png /tmp/sim.png [--at 20]
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_preview", description=__doc__.splitlines()[0] + " "
                                 "The robot follows P1 with the simulator's ground-truth follower.")
    ap.add_argument("--setup", choices=("1", "2"), default="1", help="1: P1 + P2; 2: P1..P5 (paper 7)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the run (P1's speed, gaze, route)")
    ap.add_argument("--png", required=True, help="output PNG path")
    ap.add_argument("--at", type=float, default=None,
                    help="time (s) of the scan and frame shown; default: shortly after P1 starts guiding")
    ap.add_argument("--resolution", default="189x139", choices=("189x139", "320x240", "640x480"))
    ap.add_argument("--dt", type=float, default=0.05, help="simulation step (s)")
    args = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from anchorbot.services.sim.camera_geometry import RESOLUTIONS, CameraParams
    from anchorbot.services.sim.oracle_follower import OracleFollower
    from anchorbot.services.sim.world import World, WorldConfig

    w_px, h_px = RESOLUTIONS[args.resolution]
    world = World(WorldConfig(setup=f"setup{args.setup}", camera=CameraParams(w_px, h_px)), seed=args.seed)
    follower = OracleFollower()
    robot_trail, p1_trail = [], []
    snap = None
    t = 0.0
    while t < 240.0 and not world.done:
        p1 = world.people[0]
        cmd = None if world.guide_state in ("approach", "pause") else follower.command(
            (world.robot.x_m, world.robot.y_m), world.robot.yaw_rad, p1.xy)
        world.step(args.dt, cmd)
        t += args.dt
        robot_trail.append((world.robot.x_m, world.robot.y_m))
        p1_trail.append(tuple(p1.xy))
        p1_bearing = math.atan2(p1.xy[1] - world.robot.y_m, p1.xy[0] - world.robot.x_m) - world.robot.yaw_rad
        p1_dist = math.hypot(p1.xy[0] - world.robot.x_m, p1.xy[1] - world.robot.y_m)
        world.command_pan_tilt(p1_bearing, math.atan2(p1.head_xyz()[2] - world.config.robot.camera_z_m, p1_dist))
        due = (args.at is not None and t >= args.at) or (args.at is None and world.guide_state == "guide"
                                                           and world.crowd.guide.guided_m > 0.8)
        if snap is None and due:
            lx, ly, lyaw = world.laser_pose()
            scan = world.scan()
            frame = world.render()
            snap = dict(t=t, scan=scan, laser=(lx, ly, lyaw), frame=frame,
                        people=[(p.person_id, p.xy.copy(), p.legs_xy().copy(), p.gaze_rad, p.looking_at_robot)
                                for p in world.people],
                        robot=(world.robot.x_m, world.robot.y_m, world.robot.yaw_rad),
                        pan=world.pan_tilt.pan_rad)
        if int(t / args.dt) % int(round(5.0 / args.dt)) == 0:
            print(f"t={t:6.1f}s P1 {world.guide_state}", file=sys.stderr)
    if snap is None:
        print("no snapshot taken (run ended first)", file=sys.stderr)
        return 1

    room = world.room
    fig, (ax, axc) = plt.subplots(1, 2, figsize=(15, 6), gridspec_kw={"width_ratios": [1.35, 1]})
    # lighting field as background
    gx, gy = np.meshgrid(np.linspace(room.x_min_m, room.x_max_m, 92), np.linspace(room.y_min_m, room.y_max_m, 68))
    light = room.lighting.gain_rgb(gx, gy)
    ax.imshow(np.clip(light / light.max(), 0, 1) * 0.35 + 0.6, origin="lower", alpha=0.6,
              extent=(room.x_min_m, room.x_max_m, room.y_min_m, room.y_max_m))
    for wall in room.walls:
        ax.plot([wall.x0_m, wall.x1_m], [wall.y0_m, wall.y1_m], color="k", lw=3)
    for b in room.boxes:
        laser_hit = b.spans_height(world.config.laser.height_m)
        ax.add_patch(Rectangle((b.x_min_m, b.y_min_m), b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m,
                               facecolor=np.array(b.rgb) / 255, edgecolor="k" if laser_hit else "none",
                               alpha=1.0 if laser_hit else 0.45, lw=0.5))
    route = np.asarray(world.crowd.guide.route_xy_m)
    ax.plot(route[:, 0], route[:, 1], "o--", color="tab:purple", ms=3, lw=1, label=f"P1 route ({room.route_length_m():.1f} m nominal)")
    pt, rt = np.asarray(p1_trail), np.asarray(robot_trail)
    ax.plot(pt[:, 0], pt[:, 1], color="tab:red", lw=1, alpha=0.7, label="P1 trail")
    ax.plot(rt[:, 0], rt[:, 1], color="tab:blue", lw=1, alpha=0.7, label="robot trail")
    # the scan in the world frame
    lx, ly, lyaw = snap["laser"]
    r = snap["scan"].ranges_m
    a = snap["scan"].angles_rad() + lyaw
    ok = np.isfinite(r)
    ax.scatter(lx + r[ok] * np.cos(a[ok]), ly + r[ok] * np.sin(a[ok]), s=2, color="tab:green", label="laser scan", zorder=5)
    rx, ry, ryaw = snap["robot"]
    ax.add_patch(Circle((rx, ry), world.config.robot.radius_m, facecolor="none", edgecolor="tab:blue", lw=1.5))
    ax.arrow(rx, ry, 0.35 * math.cos(ryaw), 0.35 * math.sin(ryaw), head_width=0.06, color="tab:blue")
    cam_az = ryaw + snap["pan"]
    half = world.config.camera.fov_h_rad / 2
    for s in (-1, 1):
        ax.plot([rx, rx + 2.5 * math.cos(cam_az + s * half)], [ry, ry + 2.5 * math.sin(cam_az + s * half)],
                color="tab:orange", lw=0.8)
    for pid, xy, legs, gaze, looking in snap["people"]:
        for lxy in legs:
            ax.add_patch(Circle(lxy, 0.06, facecolor="0.3", edgecolor="none", zorder=6))
        ax.add_patch(Circle(xy, 0.2, facecolor="none", edgecolor="tab:red" if pid == "P1" else "0.2", lw=1, zorder=6))
        ax.arrow(xy[0], xy[1], 0.3 * math.cos(gaze), 0.3 * math.sin(gaze), head_width=0.05,
                 color="tab:orange" if looking else "0.5", zorder=7)
        ax.text(xy[0] + 0.2, xy[1] + 0.2, pid, fontsize=9, zorder=8)
    ax.set_aspect("equal")
    ax.set_xlim(room.x_min_m - 0.3, room.x_max_m + 0.3)
    ax.set_ylim(room.y_min_m - 1.7, room.y_max_m + 0.2)
    ax.set_title(f"setup {args.setup}, seed {args.seed}: snapshot at t = {snap['t']:.1f} s, run {t:.1f} s "
                 f"(P1 {world.guide_state}, guided {world.crowd.guide.guided_m:.1f} m)")
    ax.legend(loc="lower right", fontsize=7)
    axc.imshow(snap["frame"][..., ::-1], interpolation="nearest")
    axc.set_title(f"camera {w_px}x{h_px}, pan {math.degrees(snap['pan']):.0f} deg")
    axc.axis("off")
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
