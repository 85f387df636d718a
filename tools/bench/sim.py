"""`anchorbot bench sim`: cost of the simulated world per laser scan, camera frame and world step.

Baselines measured in the same run: the scan against casting every beam at every segment without
culling; the frame against cv2.GaussianBlur of a same-size frame (a fixed, well-known image cost).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np


def _time(fn, n: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def _service_run(setup: str, mode: str, duration_s: float) -> tuple[float, int]:
    """Run the sim service in-process (memory transport, virtual CAN, nobody downstream) and return
    (wall seconds, steps); lockstep with nobody alive never waits, so it is the sim's own speed."""
    import uuid

    from anchorbot.common.transport import MemoryTransport
    from anchorbot.services.sim.service import SimSection, SimSettings, build

    section = SimSection(setup=setup, mode=mode, duration_s=duration_s, can_interface="virtual",
                         can_channel=f"bench-{uuid.uuid4().hex}", visca_port=0)
    service = build(SimSettings(sim=section), MemoryTransport())
    service.run(install_signals=False)
    return service.simulator.wall_s, service.simulator.steps


def _service_rows(setup: str, duration_s: float) -> list[dict]:
    import logging
    logging.getLogger().setLevel(logging.WARNING)
    print("measuring sim service (realtime, then lockstep) ...", file=sys.stderr)
    rt_wall, rt_steps = _service_run(setup, "realtime", min(duration_s, 3.0))
    ls_wall, ls_steps = _service_run(setup, "lockstep", duration_s)
    rt_ms = rt_wall / (rt_steps * 0.01) * 1e3
    ls_ms = ls_wall / (ls_steps * 0.01) * 1e3
    return [dict(what=f"sim service lockstep: wall ms / sim s ({ls_steps / ls_wall:.0f} steps/s)", ms=ls_ms,
                 baseline=f"realtime ({rt_steps / rt_wall:.0f} st/s)", baseline_ms=rt_ms)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot bench sim", description=__doc__.splitlines()[0])
    ap.add_argument("--setup", choices=("1", "2"), default="2", help="setup 2 has five people (worst case)")
    ap.add_argument("--repeat", type=int, default=200, help="repetitions per measurement")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ap.add_argument("--service-s", type=float, default=5.0, help="simulated seconds of each sim service run")
    ap.add_argument("--no-service", action="store_true", help="skip the sim service rows")
    args = ap.parse_args(argv)

    import cv2

    from anchorbot.services.sim import laser_model
    from anchorbot.services.sim.camera_geometry import RESOLUTIONS, CameraParams
    from anchorbot.services.sim.world import World, WorldConfig

    rows = []
    world = World(WorldConfig(setup=f"setup{args.setup}"), seed=0)
    for _ in range(150):  # P1 into the room's middle
        world.step(0.1)
    print("measuring scan ...", file=sys.stderr)
    scan_s = _time(world.scan_ranges, args.repeat)
    lx, ly, yaw = world.laser_pose()
    ang = yaw + world.config.laser.angles_rad()
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    segs = world.room.laser_segments(world.config.laser.height_m)
    brute_s = _time(lambda: laser_model.cast((lx, ly), dirs, segs, world.leg_circles()), args.repeat)
    rows.append(dict(what=f"laser scan, 361 beams, {len(world.people)} people", ms=scan_s * 1e3,
                     baseline="cast without culling", baseline_ms=brute_s * 1e3))
    step_s = _time(lambda: world.step(0.01), args.repeat)
    rows.append(dict(what="world step (people, robot, pan-tilt)", ms=step_s * 1e3, baseline="", baseline_ms=math.nan))
    for name, (w, h) in RESOLUTIONS.items():
        print(f"measuring frame {name} ...", file=sys.stderr)
        wr = World(WorldConfig(setup=f"setup{args.setup}", camera=CameraParams(w, h)), seed=0)
        for _ in range(150):
            wr.step(0.1)
        n = max(5, args.repeat // (4 if w > 200 else 1) // 5)
        frame_s = _time(lambda: wr.render(0, 0.3, 0.0), n)
        img = wr.render(0, 0.3, 0.0)
        blur_s = _time(lambda: cv2.GaussianBlur(img, (15, 15), 0), n)
        rows.append(dict(what=f"camera frame {name}", ms=frame_s * 1e3, baseline="cv2.GaussianBlur 15x15",
                         baseline_ms=blur_s * 1e3))
    if not args.no_service:
        rows.extend(_service_rows(f"setup{args.setup}", args.service_s))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'what':44s} {'ms':>8s} {'baseline':>24s} {'base ms':>8s} {'ratio':>7s}")
    for r in rows:
        ratio = r["ms"] / r["baseline_ms"] if r["baseline_ms"] == r["baseline_ms"] else math.nan
        print(f"{r['what']:44s} {r['ms']:8.3f} {r['baseline']:>24s} {r['baseline_ms']:8.3f} {ratio:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
