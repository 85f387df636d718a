"""`anchorbot bench dashboard`: what the web dashboard costs and pushes under a realistic bus load.

A peer in this process publishes a scene (laser, odometry, 5 persons, percepts, camera JPEG, truth)
at sensor rates; `python -m anchorbot.tools.ops.dashboard` runs as a Zenoh client in a child process. Phase 1: no
browser (baseline: subscription and decoding only). Phase 2: one reading browser and one stalled
one (reads once a second). Reports the child's CPU, the push rates each browser got, and the
ratio of phase-2 CPU to the baseline.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
import uuid

import cv2
import numpy as np

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.common.settings import PROJECT_ROOT
from anchorbot.common.transport import ZenohTransport


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _payloads(robot: str, stamp: int, n_persons: int, jpeg: bytes) -> dict[str, list[tuple[str, bytes]]]:
    cov = m.Covariance2(xx_m2=0.02, xy_m2=0.005, yy_m2=0.03)
    anchors = tuple(m.PersonAnchor(anchor_id=i, x_m=1 + 0.5 * i, y_m=math.sin(stamp / 1e9 + i), covariance=cov,
                                   bearing_rad=0.1 * i, distance_m=1 + 0.5 * i, grounded=True, legs_grounded=True,
                                   face_grounded=i % 2 == 0) for i in range(n_persons))
    ranges = (2.0 + np.sin(np.arange(720) / 30.0)).astype(np.float32)
    leg_cov = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
    k = lambda t: t.key(robot)  # noqa: E731
    return {
        "laser": [(k(keys.LASER_SCAN), encode(m.LaserScan(stamp_ns=stamp, angle_min_rad=-math.pi / 2,
                                                          angle_increment_rad=math.pi / 719, range_max_m=10,
                                                          ranges_m=ranges))),
                  (k(keys.LEG_PERCEPTS), encode(m.LegPercepts(stamp_ns=stamp, percepts=tuple(
                      m.LegPercept(bearing_rad=0.1 * i, range_m=1.0, is_pair=True, x_m=1.0, y_m=0.1 * i,
                                   covariance=leg_cov) for i in range(n_persons))))),
                  (k(keys.PERSON_ANCHORS), encode(m.PersonAnchors(stamp_ns=stamp, anchors=anchors))),
                  (k(keys.GROUND_TRUTH), encode(m.GroundTruth(stamp_ns=stamp, robot_x_m=0, robot_y_m=0,
                                                              robot_yaw_rad=0)))],
        "odom": [(k(keys.ODOMETRY), encode(m.Odometry(stamp_ns=stamp, x_m=0.0, y_m=0.0, yaw_rad=0.0)))],
        "camera": [(k(keys.CAMERA_IMAGE), encode(m.CameraImage(stamp_ns=stamp, width_px=320, height_px=240,
                                                                jpeg=jpeg))),
                   (k(keys.FACE_PERCEPTS), encode(m.FacePercepts(stamp_ns=stamp, percepts=(
                       m.FacePercept(bearing_rad=0.0, distance_m=1.5, height_m=1.7, box_px=(100, 50, 40, 50)),))))],
    }


def _publish(transport: ZenohTransport, robot: str, rates: dict[str, float], n_persons: int,
             stop: threading.Event) -> None:
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", cv2.GaussianBlur(img, (9, 9), 3))[1].tobytes()
    next_t = {name: time.monotonic() for name in rates}
    while not stop.is_set():
        now = time.monotonic()
        due = [n for n, t in next_t.items() if t <= now]
        if due:
            payloads = _payloads(robot, time.time_ns(), n_persons, jpeg)
            for name in due:
                for key, payload in payloads[name]:
                    transport.publish(key, payload)
                next_t[name] += 1.0 / rates[name]
        stop.wait(max(0.0, min(next_t.values()) - time.monotonic()))


def _client(url: str, seconds: float, read_period_s: float, out: dict) -> None:
    from websockets.sync.client import connect

    snaps = images = nbytes = 0
    with connect(url, open_timeout=10, max_size=2 ** 24) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if read_period_s:
                time.sleep(read_period_s)
            try:
                frame = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            nbytes += len(frame)
            if isinstance(frame, str):
                snaps += 1
            else:
                images += 1
    out.update(snapshots_hz=snaps / seconds, images_hz=images / seconds, kbytes_per_s=nbytes / seconds / 1e3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="anchorbot bench dashboard", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=6.0, help="length of each phase (default 6)")
    p.add_argument("--scale", type=float, default=1.0, help="multiply the sensor rates (default 1)")
    p.add_argument("--persons", type=int, default=5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rates = {"laser": 40.0 * args.scale, "odom": 50.0 * args.scale, "camera": 15.0 * args.scale}
    robot = f"bench{uuid.uuid4().hex[:6]}"
    endpoint, http_port = f"tcp/127.0.0.1:{_free_port()}", _free_port()
    pub = ZenohTransport(mode="peer", listen=[endpoint])
    child = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.ops.dashboard", "--robot", robot, "--connect", endpoint,
                              "--port", str(http_port)], cwd=PROJECT_ROOT, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    feeder = threading.Thread(target=_publish, args=(pub, robot, rates, args.persons, stop), daemon=True)
    try:
        seen = []
        for _ in range(50):  # log lines, then "... open http://..." once serving
            seen.append(child.stderr.readline())
            if "open http" in seen[-1] or not seen[-1]:
                break
        if "open http" not in seen[-1]:
            print("dashboard did not start:\n" + "".join(seen), file=sys.stderr)
            return 1
        threading.Thread(target=child.stderr.read, daemon=True).start()  # keep draining its log
        feeder.start()
        time.sleep(1.0)
        print("phase 1: no browser ...", file=sys.stderr)
        c0, t0 = _cpu_s(child.pid), time.monotonic()
        time.sleep(args.seconds)
        base_cpu = (_cpu_s(child.pid) - c0) / (time.monotonic() - t0)
        print("phase 2: one browser reading, one stalled ...", file=sys.stderr)
        fast, slow = {}, {}
        url = f"ws://127.0.0.1:{http_port}/ws"
        threads = [threading.Thread(target=_client, args=(url, args.seconds, 0.0, fast)),
                   threading.Thread(target=_client, args=(url, args.seconds, 1.0, slow))]
        c0, t0 = _cpu_s(child.pid), time.monotonic()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        push_cpu = (_cpu_s(child.pid) - c0) / (time.monotonic() - t0)
    finally:
        stop.set()
        child.terminate()
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()
        pub.close()
    result = {"rates_hz": rates, "persons": args.persons,
              "cpu_no_browser_pct": round(100 * base_cpu, 1), "cpu_two_browsers_pct": round(100 * push_cpu, 1),
              "cpu_ratio": round(push_cpu / base_cpu, 2) if base_cpu else None,
              "reading_browser": {k: round(v, 1) for k, v in fast.items()},
              "stalled_browser": {k: round(v, 2) for k, v in slow.items()}}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"bus: laser {rates['laser']:.0f} Hz, odom {rates['odom']:.0f} Hz, camera {rates['camera']:.0f} Hz, "
              f"{args.persons} persons")
        print(f"{'case':<28}{'CPU %':>8}{'snap/s':>9}{'img/s':>8}{'kB/s':>9}")
        print(f"{'no browser (baseline)':<28}{result['cpu_no_browser_pct']:>8}{'-':>9}{'-':>8}{'-':>9}")
        for name, r in (("reading browser", fast), ("stalled browser (1 read/s)", slow)):
            print(f"{name:<28}{result['cpu_two_browsers_pct']:>8}{r['snapshots_hz']:>9.1f}{r['images_hz']:>8.1f}"
                  f"{r['kbytes_per_s']:>9.0f}")
        print(f"CPU with browsers / baseline: {result['cpu_ratio']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
