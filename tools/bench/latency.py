"""`anchorbot bench latency`: end-to-end latency from a sensor's acquisition time to the person
anchors, across two machines (network namespaces joined by a veth pair), beside a plain Zenoh round
trip in Python measured in the same run; resident memory of every service process.

Setup (the default deployment, config/robot-pc1.toml / robot-pc2.toml):
  pc1 (10.78.0.1): scan source (the laser driver) -> base (leg percepts) -> anchoring;
  pc2 (10.78.0.2): camera source -> vision (face percepts, over the link to anchoring) and the probe,
                   which receives the person anchors anchoring publishes on pc1.
Laser -> person: probe receipt time minus the scan's stamp_ns, for the first PersonAnchors whose
stamp_ns is that scan's (one link crossing). Image -> face: probe receipt time minus the image's
stamp_ns, for the first PersonAnchors carrying it as a face_last_stamp_ns (two crossings: faces to
pc1, anchors back). Both namespaces share the kernel's CLOCK_REALTIME, so stamps compare directly.
Sources stamp with time.time_ns() just before building the message (acquisition), then encode and
publish. The scene: the simulator's office with one person standing 1.7 m ahead looking at the camera
(pre-rendered scans and JPEG frames, looped). Without root or `ip netns` it falls back to loopback.

Where the time goes: the probe also times leg percepts and face percepts on arrival (so the hops
split), the services report their own processing_ns, and the stages of the laser path (decode,
detect, encode, anchoring step, encode) are timed in this process on the same messages.
"""
from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PAPER_LASER_HZ, PAPER_CAMERA_HZ = 4.6, 3.1
PING_KEY, PONG_KEY = "bench/ping", "bench/pong"
PORTS = {"base": 7501, "anchoring": 7502, "source": 7503, "vision": 7511, "camera": 7512, "probe": 7513}
MACHINE = {"base": "pc1", "anchoring": "pc1", "source": "pc1", "vision": "pc2", "camera": "pc2", "probe": "pc2"}
ADDR = {"pc1": "10.78.0.1", "pc2": "10.78.0.2"}
SERVICES = ("base", "anchoring", "vision")
# --realtime: the laser path's processes under SCHED_FIFO (as CPUSchedulingPolicy=fifo in a unit),
# the baseline's two (source pings, probe echoes) too, so the ratio compares like with like
REALTIME = ("base", "anchoring", "source", "probe")


def log(text: str) -> None:
    print(f"[bench latency] {text}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- the scene (sources, stage costs)


def scene(n_scans: int, n_frames: int, laser_hz: float, camera_hz: float):
    """Scans (ranges arrays) and JPEG frames of the office with one person standing 1.7 m ahead,
    facing and looking at the robot (P1 sent out of the room, P2 turned to the camera)."""
    import cv2
    import numpy as np

    from anchorbot.services.sim.face_texture import eigenface_texture
    from anchorbot.services.sim.service import SimSection, world_config
    from anchorbot.services.sim.world import World
    from anchorbot.services.vision.face_model_file import load_face_model

    section = SimSection(laser_rate_hz=min(laser_hz, 50.0), camera_rate_hz=min(camera_hz, 40.0))
    texture = {"face_texture": eigenface_texture(load_face_model()["detect"])} if n_frames else {}
    world = World(world_config(section), seed=0, **texture)
    guide = world.crowd.guide
    guide.person.x_m, guide.person.y_m, guide.state = 20.0, 20.0, "done"
    p2 = world.crowd.bystanders[0]
    p2.person.yaw_rad = math.pi
    p2.gaze_offsets_rad = np.zeros_like(p2.gaze_offsets_rad)
    world.step(0.5)
    scans, frames = [], []
    dt = 0.01
    t, next_scan, next_frame = 0.0, 0.0, 0.0
    while len(scans) < n_scans or len(frames) < n_frames:
        if len(scans) < n_scans and t >= next_scan:
            scans.append(world.scan(0))
            next_scan += 1.0 / laser_hz
        if len(frames) < n_frames and t >= next_frame:
            ok, jpeg = cv2.imencode(".jpg", world.render(0), [cv2.IMWRITE_JPEG_QUALITY, 90])
            frames.append(jpeg.tobytes())
            next_frame += 1.0 / camera_hz
        world.step(dt)
        t += dt
    return scans, frames, world.config.camera


def _transport(name: str, addrs: dict[str, str]):
    from anchorbot.common.transport import ZenohTransport
    me = f"tcp/{addrs[MACHINE[name]]}:{PORTS[name]}"
    others = [f"tcp/{addrs[MACHINE[n]]}:{p}" for n, p in PORTS.items() if n != name]
    return ZenohTransport(mode="peer", listen=[me], connect=others)


def _phases(args) -> list[tuple[str, float, float, float, float]]:
    """(label, start_s, end_s, laser_hz, camera_hz) after the go time; a ping phase first."""
    out, t = [], args.ping_s + args.idle_pings / PAPER_LASER_HZ + 0.5
    for x in args.rates:
        d = args.duration_s if x > 1 else max(args.duration_s, args.min_paper_s)
        out.append((f"{x:g}x", t, t + d, PAPER_LASER_HZ * x, PAPER_CAMERA_HZ * x))
        t += d + args.gap_s
    return out


def _ready_then_go(what: str) -> float:
    """Tell the orchestrator this role is ready, then read the common start time (wall clock, s)."""
    print(json.dumps({"ready": what}), flush=True)
    line = sys.stdin.readline()
    return float(line)


def _watch_alive(t, robot: str, wanted: set[str]) -> threading.Event:
    from anchorbot.common import keys
    seen: set[str] = set()
    ok = threading.Event()

    def on(key: str, up: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        (seen.add if up else seen.discard)(name)
        if wanted <= seen:
            ok.set()
    t.subscribe_liveliness(keys.liveliness_all(robot), on)
    return ok


def _sleep_until(t_wall: float) -> None:
    while True:
        left = t_wall - time.time()
        if left <= 0:
            return
        time.sleep(min(left, 0.05) if left > 0.002 else 0.0002)


def _tracing(args, role: str):
    """With --trace: the stage_trace module, installed in this process and dumped at its exit."""
    if not args.trace_dir:
        return None
    from anchorbot.tools.bench import stage_trace
    stage_trace.install()
    stage_trace.dump_at_exit(str(Path(args.trace_dir) / f"{role}.json"), role)
    return stage_trace


def role_source(args) -> int:
    """pc1's laser driver: pings the probe (Zenoh round trip), then scans at each phase's rate."""
    from anchorbot.common import keys
    from anchorbot.common.codec import encode
    from anchorbot.common.messages import LaserScan

    phases = _phases(args)
    top = max(p[3] for p in phases)
    scans, _, _ = scene(int(top * 2), 0, top, 1.0)
    rtts: list[float] = []
    idle_rtts: list[float] = []
    got = threading.Event()
    trace = _tracing(args, "source")
    with _transport("source", args.addrs) as t:
        t.subscribe(PONG_KEY, lambda k, p: got.set())
        alive = _watch_alive(t, args.robot, {"base", "anchoring"})
        in_a_row = 0
        while in_a_row < 10 or not alive.is_set():  # the link to pc2 is up both ways
            got.clear()
            t.publish(PING_KEY, b"x" * 64)
            in_a_row = in_a_row + 1 if got.wait(0.2) else 0
        args.go = _ready_then_go("source")
        _sleep_until(args.go)
        end = args.go + args.ping_s
        while time.time() < end:  # one ping at a time: round trip = put -> echo -> callback
            got.clear()
            t0 = time.perf_counter_ns()
            t.publish(PING_KEY, b"x" * 64)
            if got.wait(0.5):
                rtts.append((time.perf_counter_ns() - t0) / 1e6)
            time.sleep(0.005)
        for i in range(args.idle_pings):  # after the idle gap the scans see at the paper's rate
            _sleep_until(end + (i + 1) / PAPER_LASER_HZ)
            got.clear()
            t0 = time.perf_counter_ns()
            t.publish(PING_KEY, b"x" * 64)
            if got.wait(0.5 / PAPER_LASER_HZ):
                idle_rtts.append((time.perf_counter_ns() - t0) / 1e6)
        key, seq, sent = keys.LASER_SCAN.key(args.robot), 0, []
        rate_rtts: dict[str, list[float]] = {}
        for label, start, stop, laser_hz, _ in phases:
            k = 0
            while True:
                due = args.go + start + k / laser_hz
                if due >= args.go + stop:
                    break
                _sleep_until(due)
                s = scans[seq % len(scans)]
                if trace:
                    trace.mark("acquire", label)
                stamp = time.time_ns()  # acquisition
                sent.append(stamp)
                t.publish(key, encode(LaserScan(stamp_ns=stamp, seq=seq, frame_id=s.frame_id,
                                                angle_min_rad=s.angle_min_rad,
                                                angle_increment_rad=s.angle_increment_rad, range_min_m=s.range_min_m,
                                                range_max_m=s.range_max_m, ranges_m=s.ranges_m)))
                seq, k = seq + 1, k + 1
                if args.rate_pings:  # half a period later: a round trip after the scans' idle gaps
                    _sleep_until(due + 0.5 / laser_hz)
                    got.clear()
                    t0 = time.perf_counter_ns()
                    t.publish(PING_KEY, b"x" * 64)
                    if got.wait(0.4 / laser_hz):
                        rate_rtts.setdefault(label, []).append((time.perf_counter_ns() - t0) / 1e6)
        print(json.dumps({"rtt_ms": rtts, "idle_rtt_ms": idle_rtts, "scans": seq, "scan_stamps": sent,
                          "rate_rtt_ms": rate_rtts}), flush=True)
    return 0


def role_camera(args) -> int:
    """pc2's camera driver: JPEG frames at each phase's rate."""
    from anchorbot.common import keys
    from anchorbot.common.codec import encode
    from anchorbot.common.messages import CameraImage

    phases = _phases(args)
    top = max(p[4] for p in phases)
    _, frames, cam = scene(1, int(min(top, 40.0) * 2), 46.0, top)
    key, seq = keys.CAMERA_IMAGE.key(args.robot), 0
    with _transport("camera", args.addrs) as t:
        _watch_alive(t, args.robot, {"vision"}).wait(120)
        args.go = _ready_then_go("camera")
        for _label, start, stop, _, camera_hz in phases:
            k = 0
            while True:
                due = args.go + start + k / camera_hz
                if due >= args.go + stop:
                    break
                _sleep_until(due)
                stamp = time.time_ns()
                t.publish(key, encode(CameraImage(stamp_ns=stamp, seq=seq, width_px=cam.width_px,
                                                  height_px=cam.height_px, jpeg=frames[seq % len(frames)])))
                seq, k = seq + 1, k + 1
        print(json.dumps({"images": seq}), flush=True)
    return 0


def role_probe(args) -> int:
    """pc2: echoes pings; records (receipt ns, stamps) of leg percepts, face percepts and anchors."""
    from anchorbot.common import keys
    from anchorbot.common import messages as m
    from anchorbot.common.codec import decode

    legs, faces, anchors, scans = [], [], [], []
    _tracing(args, "probe")
    with _transport("probe", args.addrs) as t:
        t.subscribe(PING_KEY, lambda k, p: t.publish(PONG_KEY, p))

        def on_scan(k, p):  # the scan itself, one hop from the source: splits laser -> legs
            now = time.time_ns()
            scans.append((now, decode(p, m.LaserScan, k).stamp_ns))

        def on_legs(k, p):
            now = time.time_ns()
            msg = decode(p, m.LegPercepts, k)
            legs.append((now, msg.stamp_ns, msg.processing_ns, len(msg.percepts)))

        def on_faces(k, p):
            now = time.time_ns()
            msg = decode(p, m.FacePercepts, k)
            faces.append((now, msg.stamp_ns, msg.processing_ns, len(msg.percepts)))

        def on_anchors(k, p):
            now = time.time_ns()
            msg = decode(p, m.PersonAnchors, k)
            anchors.append((now, msg.stamp_ns, [a.face_last_stamp_ns for a in msg.anchors if a.face_last_stamp_ns],
                            sum(a.legs_grounded for a in msg.anchors), sum(a.face_grounded for a in msg.anchors)))

        if args.legs_hop:
            t.subscribe(keys.LEG_PERCEPTS.key(args.robot), on_legs)
        if args.scan_hop:
            t.subscribe(keys.LASER_SCAN.key(args.robot), on_scan)
        t.subscribe(keys.FACE_PERCEPTS.key(args.robot), on_faces)
        t.subscribe(keys.PERSON_ANCHORS.key(args.robot), on_anchors)
        _watch_alive(t, args.robot, set(SERVICES)).wait(120)
        args.go = _ready_then_go("probe")
        _sleep_until(args.go + _phases(args)[-1][2] + 1.5)
        print(json.dumps({"legs": legs, "faces": faces, "anchors": anchors, "scans": scans}), flush=True)
    return 0


# ---------------------------------------------------------------- stage costs (in this process)


def stage_costs(n: int = 200, gap_s: float = 0.0) -> dict[str, float]:
    """Median µs of each step of the laser path on the scene's scans, in this process; with gap_s,
    one scan every gap_s seconds (asleep between them), as the services get them: after an idle gap
    the same code runs several times slower on a busy machine (caches taken by other processes)."""
    from anchorbot.common.codec import decode, encode
    from anchorbot.common.messages import LaserScan, LegPercepts, PersonAnchors
    from anchorbot.services.anchoring import message_mapping as mm
    from anchorbot.services.anchoring.parameters import AnchoringParameters
    from anchorbot.services.anchoring.service import AnchoringService
    from anchorbot.services.base.service import BaseSection, LegPerception, make_leg_detector

    scans, _, _ = scene(40, 0, 46.0, 1.0)
    perception = LegPerception(make_leg_detector(BaseSection(leg_preset="paper")), 0.10)
    shell = AnchoringService(AnchoringParameters())
    cost: dict[str, list[float]] = {k: [] for k in ("encode scan", "decode scan", "detect legs", "leg percepts message",
                                                     "encode legs", "decode legs", "anchoring step",
                                                     "anchors message", "encode anchors", "decode anchors")}
    base_ns = time.time_ns()
    step_ns = max(int(gap_s * 1e9), 21_700_000)
    for i in range(n):
        if gap_s:
            time.sleep(gap_s)
        s = scans[i % len(scans)]
        stamp = base_ns + i * step_ns
        c = time.perf_counter_ns
        t0 = c()
        payload = encode(LaserScan(stamp_ns=stamp, seq=i, frame_id=s.frame_id, angle_min_rad=s.angle_min_rad,
                                   angle_increment_rad=s.angle_increment_rad, range_min_m=s.range_min_m,
                                   range_max_m=s.range_max_m, ranges_m=s.ranges_m))
        t1 = c()
        scan = decode(payload, LaserScan)
        t2 = c()
        percepts = perception.detector.detect(scan)
        percepts = perception.to_base_frame(percepts)
        t3 = c()
        legs = LegPercepts(stamp_ns=stamp, scan_seq=i, percepts=percepts, processing_ns=t3 - t2)
        t4 = c()
        lp = encode(legs)
        t5 = c()
        legs2 = decode(lp, LegPercepts)
        t6 = c()
        shell.core.on_legs(*mm.legs_from_message(legs2))
        out = shell.core.step(stamp)
        t7 = c()
        msg = mm.anchors_message(out)
        mm.interest_message(out)
        t8 = c()
        ap = encode(msg)
        t9 = c()
        decode(ap, PersonAnchors)
        t10 = c()
        for k, (a, b) in zip(cost, ((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t5, t6), (t6, t7),
                                    (t7, t8), (t8, t9), (t9, t10))):
            cost[k].append((b - a) / 1e3)
    return {k: round(statistics.median(v[n // 4:]), 1) for k, v in cost.items()}


def _cold_stage_costs(n: int) -> dict[str, float]:
    """stage_costs at the paper's laser rate in a child process (a fresh interpreter, as a service)."""
    if n <= 0:
        return {}
    code = (f"import json; from anchorbot.tools.bench.latency import stage_costs; "
            f"print(json.dumps(stage_costs({n}, {1.0 / PAPER_LASER_HZ!r})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120 + n / PAPER_LASER_HZ, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    if out.returncode != 0:
        log(f"cold stage costs failed: {out.stderr.strip()[-300:]}")
        return {}
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- orchestration


def _netns_ok() -> str | None:
    if os.geteuid() != 0:
        return "not root"
    if shutil.which("ip") is None:
        return "no `ip`"
    probe = f"ablat{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode:
        return f"`ip netns add` fails: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Net:
    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ns = {"pc1": f"ablat1-{tag}", "pc2": f"ablat2-{tag}"}
        self.ifs = (f"ablv1{tag}", f"ablv2{tag}")

    def up(self) -> None:
        def ip(*a):
            subprocess.run(["ip", *a], check=True, capture_output=True, text=True)
        for ns in self.ns.values():
            ip("netns", "add", ns)
        ip("link", "add", self.ifs[0], "type", "veth", "peer", "name", self.ifs[1])
        for (machine, ns), dev in zip(self.ns.items(), self.ifs):
            ip("link", "set", dev, "netns", ns)
            ip("-n", ns, "addr", "add", f"{ADDR[machine]}/24", "dev", dev)
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "link", "set", dev, "up")

    def down(self) -> None:
        for ns in self.ns.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _read_line(proc: subprocess.Popen, deadline: float) -> str | None:
    """The next stdout line of proc, or None at the deadline or its exit."""
    box: list[str] = []
    th = threading.Thread(target=lambda: box.append(proc.stdout.readline()), daemon=True)
    th.start()
    th.join(max(deadline - time.monotonic(), 0.0))
    return box[0] if box and box[0] else None


def _rss_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) in MB from /proc/<pid>/status."""
    vals = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(("VmRSS:", "VmHWM:")):
                vals[line.split(":")[0]] = int(line.split()[1]) / 1024
    except OSError:
        pass
    return round(vals.get("VmRSS", 0.0), 1), round(vals.get("VmHWM", 0.0), 1)


HEAVY_LIBS = {"numba": "/llvmlite/", "scipy": "/scipy/", "sklearn": "/sklearn/"}  # path parts of their .so files


def _heavy_libs(pid: int) -> list[str]:
    """Which of numba (llvmlite: about 110 MB with its kernels), scipy and scikit-learn (about 128 MB
    with scipy, for a GaussianMixture) the process has loaded, from its memory maps."""
    try:
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return []
    return [name for name, part in HEAVY_LIBS.items() if part in maps]


def _pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    xs = sorted(xs)
    return round(xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))], 3)


def analyse(probe: dict, phases, go: float, sent_scans: list[int] | None = None) -> dict[str, dict]:
    """Per phase: laser -> legs (probe, --legs-hop), laser -> anchors, image -> faces, image -> face
    update. The scans are the stamps the source sent (`sent_scans`), else those of the leg percepts."""
    out = {}
    legs = probe["legs"]
    faces = probe["faces"]
    anchors = probe["anchors"]
    scan_stamps = set(sent_scans) if sent_scans is not None else {s for _, s, _, _ in legs}
    legs_at: dict[int, int] = {}
    for now, s, _, _ in legs:
        legs_at.setdefault(s, now)
    first_anchor: dict[int, int] = {}
    first_face: dict[int, int] = {}
    image_stamps = {s for _, s, _, _ in faces}
    ordered = sorted(image_stamps)

    def image_of(face_stamp: int) -> int | None:
        """The image a face_last_stamp_ns came from: anchoring shifts face stamps by vision's
        measured clock offset (a few us of noise on a shared clock), so the nearest within 2 ms."""
        i = bisect.bisect_left(ordered, face_stamp)
        best = min((ordered[j] for j in (i - 1, i) if 0 <= j < len(ordered)),
                   key=lambda s: abs(s - face_stamp), default=None)
        return best if best is not None and abs(best - face_stamp) <= 2_000_000 else None

    for now, stamp, face_stamps, _, _ in anchors:
        first_anchor.setdefault(stamp, now)
        for f in face_stamps:
            img = image_of(f)
            if img is not None:
                first_face.setdefault(img, now)
    for label, start, stop, laser_hz, camera_hz in phases:
        lo, hi = int((go + start + 0.5) * 1e9), int((go + stop) * 1e9)  # the first 0.5 s settle
        inside = lambda s: lo <= s < hi  # noqa: E731
        leg_ms = [(now - s) / 1e6 for now, s, _, _ in legs if inside(s)]
        det_ms = [p / 1e6 for _, s, p, _ in legs if inside(s)]
        person_ms = [(first_anchor[s] - s) / 1e6 for s in scan_stamps if inside(s) and s in first_anchor]
        # the anchoring stage: its leg percepts' hop on pc1, decode, step, encode, the anchors' hop to
        # pc2, less the leg percepts' own hop to pc2 (both seen at the probe)
        anchoring_ms = [(first_anchor[s] - legs_at[s]) / 1e6 for s in scan_stamps
                        if inside(s) and s in first_anchor and s in legs_at]
        scan_hop_ms = [(now - s) / 1e6 for now, s in probe.get("scans", []) if inside(s)]
        face_ms = [(now - s) / 1e6 for now, s, _, _ in faces if inside(s)]
        vis_ms = [p / 1e6 for _, s, p, _ in faces if inside(s)]
        update_ms = [(first_face[s] - s) / 1e6 for s in image_stamps if inside(s) and s in first_face]
        n_img = sum(1 for s in image_stamps if inside(s))
        grounded = [(lg, fg) for now, s, _, lg, fg in anchors if inside(s)]
        out[label] = {
            "laser_hz": laser_hz, "camera_hz": camera_hz,
            "scans": sum(1 for s in scan_stamps if inside(s)), "images": n_img,
            "laser_to_person_p50_ms": _pct(person_ms, 0.5), "laser_to_person_p99_ms": _pct(person_ms, 0.99),
            "laser_to_person_n": len(person_ms),
            "laser_to_legs_p50_ms": _pct(leg_ms, 0.5), "laser_to_legs_p99_ms": _pct(leg_ms, 0.99),
            "legs_to_person_p50_ms": _pct(anchoring_ms, 0.5), "legs_to_person_p99_ms": _pct(anchoring_ms, 0.99),
            "laser_to_scan_p50_ms": _pct(scan_hop_ms, 0.5), "laser_to_scan_p99_ms": _pct(scan_hop_ms, 0.99),
            "laser_to_scan_n": len(scan_hop_ms),
            "detect_p50_ms": _pct(det_ms, 0.5),
            "image_to_faces_p50_ms": _pct(face_ms, 0.5), "image_to_faces_p99_ms": _pct(face_ms, 0.99),
            "vision_processing_p50_ms": _pct(vis_ms, 0.5),
            "image_to_face_update_p50_ms": _pct(update_ms, 0.5), "image_to_face_update_p99_ms": _pct(update_ms, 0.99),
            "face_updates": len(update_ms),
            "legs_grounded_fraction": round(sum(1 for lg, _ in grounded if lg) / len(grounded), 3) if grounded else 0.0,
            "face_grounded_fraction": round(sum(1 for _, fg in grounded if fg) / len(grounded), 3) if grounded else 0.0,
        }
    return out


def run(args) -> dict:
    from anchorbot.tools.ops import launcher
    usage_error = None
    if args.realtime and not (1 <= args.realtime <= 99 and shutil.which("chrt")):
        usage_error = "--realtime wants a priority 1-99 and `chrt` (util-linux)"
    if args.cpus is not None and not (shutil.which("taskset") and args.cpus.replace(",", "").replace("-", "").isdigit()):
        usage_error = "--cpus wants a CPU list such as 1 or 0,1 and `taskset` (util-linux)"
    if usage_error:
        print(f"anchorbot bench latency: {usage_error}", file=sys.stderr)
        raise SystemExit(2)
    why = None if args.loopback else _netns_ok()
    use_ns = not args.loopback and why is None
    addrs = dict(ADDR) if use_ns else {"pc1": "127.0.0.1", "pc2": "127.0.0.1"}
    if not use_ns:
        log(f"network namespaces unavailable ({why or '--loopback'}): everything on loopback")
    robot = f"lat{uuid.uuid4().hex[:6]}"
    logdir = Path(args.log_dir or tempfile.mkdtemp(prefix="anchorbot-bench-latency-"))
    logdir.mkdir(parents=True, exist_ok=True)
    net = Net() if use_ns else None
    procs: dict[str, subprocess.Popen] = {}
    files = []
    common_args = ["--robot", robot, "--addrs", json.dumps(addrs),
                   "--rates", ",".join(f"{x:g}" for x in args.rates), "--duration", str(args.duration_s),
                   "--min-paper-s", str(args.min_paper_s), "--ping-s", str(args.ping_s), "--gap-s", str(args.gap_s),
                   "--idle-pings", str(args.idle_pings),
                   *(["--rate-pings"] if args.rate_pings else []), *(["--scan-hop"] if args.scan_hop else []),
                   *(["--legs-hop"] if args.legs_hop else [])]
    trace_dir = logdir / "trace" if args.trace else None
    if trace_dir:
        trace_dir.mkdir(exist_ok=True)
        common_args += ["--trace-dir", str(trace_dir)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANCHORBOT_")}
    env.update(PYTHONPATH=str(ROOT), ANCHORBOT_CONFIG=str(ROOT / "config" / "sim.toml"), ANCHORBOT_ROBOT__NAME=robot,
               ANCHORBOT_VISION__IDENTITIES_FILE=str(logdir / "ids.npz"), ANCHORBOT_LOG__LEVEL="WARNING")

    def start(name: str, argv: list[str]) -> None:
        me = f"tcp/{addrs[MACHINE[name]]}:{PORTS[name]}"
        others = [f"tcp/{addrs[MACHINE[n]]}:{p}" for n, p in PORTS.items() if n != name]
        e = dict(env, ANCHORBOT_ZENOH__LISTEN=json.dumps([me]), ANCHORBOT_ZENOH__CONNECT=json.dumps(others))
        prefix = ["ip", "netns", "exec", net.ns[MACHINE[name]]] if net else []
        if args.realtime and name in REALTIME:
            prefix += ["chrt", "--fifo", str(args.realtime)]
        if args.cpus and name in REALTIME:
            prefix += ["taskset", "-c", args.cpus]
        f = open(logdir / f"{name}.log", "w")
        files.append(f)
        procs[name] = launcher.spawn(argv, subprocess.PIPE, e, ROOT, new_session=False, stdin=subprocess.PIPE,
                                     stderr=f, prefix=prefix, text=True)  # dies with the bench

    phases = _phases(args)
    rss: dict[str, dict] = {}
    from anchorbot.common.kernel_library import ensure_built
    kernels = ensure_built()  # what `up` runs: the services as a user runs them
    log(kernels)
    try:
        if net:
            net.up()
        log(f"{'namespaces pc1/pc2 over a veth pair' if net else 'loopback'}; logs in {logdir}")
        for name in SERVICES:  # the system graph's bench profile (tests/test_system_graph.py)
            argv = launcher.service_argv(name, *(("--no-drives", "--no-ptz") if name == "base" else ()))
            if trace_dir and argv[1] == "-m":  # the same module under the stage tracer
                argv = [argv[0], "-m", "anchorbot.tools.bench.stage_trace", str(trace_dir / f"{name}.json"), *argv[2:]]
            start(name, argv)
        for role in ("probe", "source", "camera"):
            start(role, [sys.executable, "-m", "anchorbot.tools.bench.latency", "--role", role, *common_args])
        log("stage costs in this process while the services start ...")
        costs = stage_costs()
        roles = ("probe", "source", "camera")
        deadline = time.monotonic() + args.start_timeout_s
        for role in roles:  # each prints {"ready": ...} once it sees the services (and pongs) it needs
            line = _read_line(procs[role], deadline)
            if line is None or "ready" not in line:
                raise RuntimeError(f"{role} not ready after {args.start_timeout_s:g} s; see {logdir}")
        time.sleep(1.0)  # the last peer links settle
        go = time.time() + 0.5
        for role in roles:
            procs[role].stdin.write(f"{go!r}\n")
            procs[role].stdin.flush()
        total = phases[-1][2] + 2.0
        log(f"measuring: ping {args.ping_s:g} s, then " + ", ".join(
            f"{p[0]} (laser {p[3]:g} Hz, camera {p[4]:g} Hz) {p[2] - p[1]:g} s" for p in phases))
        samples: dict[str, list[tuple[float, float]]] = {n: [] for n in SERVICES}
        while time.time() < go + total:
            for n in SERVICES:
                if procs[n].poll() is None:
                    samples[n].append(_rss_mb(procs[n].pid))
            dead = [n for n, p in procs.items() if p.poll() is not None and n in SERVICES]
            if dead:
                raise RuntimeError(f"{dead} exited early; see {logdir}")
            time.sleep(0.5)
        for n in SERVICES:
            cur, hwm = samples[n][-1] if samples[n] else (0.0, 0.0)
            rss[n] = {"start_rss_mb": samples[n][0][0] if samples[n] else 0.0, "rss_mb": cur,
                      "peak_rss_mb": max([h for _, h in samples[n]] or [0.0]), "heavy_libs": _heavy_libs(procs[n].pid)}
        results = {}
        for role in ("source", "camera", "probe"):
            out = procs[role].stdout.read()
            procs[role].wait(60)
            lines = [ln for ln in out.splitlines() if ln.startswith("{")]
            if not lines:
                raise RuntimeError(f"{role} printed nothing; see {logdir}/{role}.log")
            results[role] = json.loads(lines[-1])
        if args.cold_stages:
            log(f"stage costs again, one scan per {1e3 / PAPER_LASER_HZ:.0f} ms ({args.cold_stages} scans) ...")
        cold = _cold_stage_costs(args.cold_stages)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in files:
            f.close()
        if net:
            net.down()
    rtt = results["source"]["rtt_ms"]
    idle_rtt = results["source"].get("idle_rtt_ms", [])
    per_phase = analyse(results["probe"], phases, go, results["source"].get("scan_stamps"))
    trace = _trace_breakdown(trace_dir, [p[0] for p in phases]) if trace_dir else {}
    for label, xs in results["source"].get("rate_rtt_ms", {}).items():
        per_phase[label].update(rtt_at_rate_p50_ms=_pct(xs, 0.5), rtt_at_rate_p99_ms=_pct(xs, 0.99), rtt_at_rate_n=len(xs))
    return {"setup": ("namespaces" if net else "loopback") + (f", SCHED_FIFO {args.realtime} for {', '.join(REALTIME)}"
                                                           if args.realtime else "")
            + (f", CPUs {args.cpus} for {', '.join(REALTIME)}" if args.cpus else "")
            + (", probe receives the leg percepts" if args.legs_hop else ""), "fallback_reason": why,
            "zenoh_rtt_p50_ms": _pct(rtt, 0.5), "zenoh_rtt_p99_ms": _pct(rtt, 0.99), "pings": len(rtt),
            "zenoh_rtt_idle_p50_ms": _pct(idle_rtt, 0.5), "zenoh_rtt_idle_p99_ms": _pct(idle_rtt, 0.99),
            "idle_pings": len(idle_rtt), "trace": trace,
            "phases": per_phase, "stage_costs_us": costs, "stage_costs_cold_us": cold, "rss": rss, "kernels": kernels,
            "targets": {"laser_to_person_p50_ms": 2.0, "laser_to_person_p99_ms": 5.0, "rss_mb": 150.0}}


def _trace_breakdown(trace_dir: Path, labels: list[str]) -> dict:
    """--trace: each phase's laser path step by step from the processes' stamps (stage_trace)."""
    from anchorbot.tools.bench import stage_trace
    traces = {}
    for f in sorted(trace_dir.glob("*.json")):
        try:
            traces[f.stem] = json.loads(f.read_text())["events"]
        except (OSError, ValueError, KeyError) as exc:
            log(f"trace {f} unreadable: {exc}")
    if "source" not in traces:
        return {}
    out = {}
    for label in labels:
        acq = [e[0] for e in traces["source"] if e[1] == "acquire" and e[2] == label]
        out[label] = stage_trace.breakdown(traces, acq)
    return out


def table(r: dict) -> str:
    rtt = r["zenoh_rtt_p50_ms"] or float("nan")
    lines = [f"anchorbot bench latency ({r['setup']}"
             + (f", fallback: {r['fallback_reason']}" if r["fallback_reason"] else "") + ")",
             f"baseline: Zenoh round trip in Python, pc1 -> pc2 -> pc1: p50 {r['zenoh_rtt_p50_ms']} ms, "
             f"p99 {r['zenoh_rtt_p99_ms']} ms ({r['pings']} pings 5 ms apart)",
             *([f"          after the scans' idle gap ({1e3 / PAPER_LASER_HZ:.0f} ms, the paper's laser period): p50 "
                f"{r['zenoh_rtt_idle_p50_ms']} ms, p99 {r['zenoh_rtt_idle_p99_ms']} ms ({r['idle_pings']} pings); "
                f"p50/RTT idle in brackets"] if r.get("idle_pings") else []), "",
             f"{'path':<34}{'rate':>6}{'n':>6}{'p50 ms':>9}{'p99 ms':>9}{'p50/RTT':>14}  target"]

    idle = r.get("zenoh_rtt_idle_p50_ms")

    def row(name, ph, key, n, target=""):
        p50, p99 = ph[f"{key}_p50_ms"], ph.get(f"{key}_p99_ms")
        ratio = f"{p50 / rtt:.1f}" if p50 is not None else "-"
        if p50 is not None and idle:
            ratio += f" ({p50 / idle:.1f})"
        lines.append(f"{name:<34}{ph['label']:>6}{n:>6}{p50 if p50 is not None else '-':>9}"
                     f"{p99 if p99 is not None else '-':>9}{ratio:>14}  {target}")

    for label, ph in r["phases"].items():
        ph = dict(ph, label=label)
        row("laser -> person anchors (pc2)", ph, "laser_to_person", ph["laser_to_person_n"], "p50 <= 2, p99 <= 5")
        if ph.get("laser_to_legs_p50_ms") is not None:  # --legs-hop
            row("  laser -> leg percepts (pc2)", ph, "laser_to_legs", ph["scans"])
            row("  leg percepts -> anchors (pc2)", ph, "legs_to_person", ph["laser_to_person_n"])
        if ph.get("laser_to_scan_n"):
            row("  laser -> the scan itself (pc2)", ph, "laser_to_scan", ph["laser_to_scan_n"])
        if ph.get("rtt_at_rate_n"):
            row("  round trip between scans", ph, "rtt_at_rate", ph["rtt_at_rate_n"])
        row("image -> face update (pc2)", ph, "image_to_face_update", ph["face_updates"])
        row("  image -> face percepts (pc2)", ph, "image_to_faces", ph["images"])
        lines.append(f"{'':<4}laser {ph['laser_hz']:g} Hz, camera {ph['camera_hz']:g} Hz; leg detector p50 "
                     f"{ph['detect_p50_ms'] if ph['detect_p50_ms'] is not None else '-'} ms, vision p50 {ph['vision_processing_p50_ms']} ms; persons' legs "
                     f"grounded {ph['legs_grounded_fraction']:.0%}, face grounded {ph['face_grounded_fraction']:.0%} "
                     f"of anchor messages")
        if r.get("trace", {}).get(label):
            from anchorbot.tools.bench.stage_trace import breakdown_table
            lines.append(breakdown_table(r["trace"][label], label))
    lines.append("")
    lines.append("laser path stages in one process (median us): " + ", ".join(
        f"{k} {v}" for k, v in r["stage_costs_us"].items()) + f"; sum {sum(r['stage_costs_us'].values()):.0f}")
    if r.get("stage_costs_cold_us"):
        cold = r["stage_costs_cold_us"]
        lines.append(f"  the same, one scan per {1e3 / PAPER_LASER_HZ:.0f} ms as the services get them (median us): "
                     + ", ".join(f"{k} {v}" for k, v in cold.items()) + f"; sum {sum(cold.values()):.0f}")
    target = r["targets"]["rss_mb"]
    lines.append(f"resident memory (VmRSS at the start / at the end / peak VmHWM, MB; target <= {target:g} each; "
                 f"{r.get('kernels', '')}):")
    for n, v in r["rss"].items():
        verdict = "ok" if v["peak_rss_mb"] <= target else f"OVER by {v['peak_rss_mb'] - target:.0f} MB"
        lib = ("loaded: " + ", ".join(v["heavy_libs"])) if v.get("heavy_libs") else "no numba, scipy or sklearn"
        lines.append(f"    {n:<10} {v.get('start_rss_mb', '-'):>7} {v['rss_mb']:>7} {v['peak_rss_mb']:>7}  {verdict:<16}"
                     f"{lib}")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot bench latency",
        description="End-to-end latency laser scan -> person anchors and camera image -> face update across "
                    "two network namespaces (pc1: scan source, base, anchoring; pc2: camera source, vision, the "
                    "measuring probe), p50/p99 at the paper's rates (laser 4.6 Hz, camera 3.1 Hz) and multiples, "
                    "beside a plain Zenoh round trip in Python measured in the same run; resident memory per "
                    "service. Needs root for the namespaces, else loopback (said so in the output).")
    p.add_argument("--rates", type=lambda s: [float(x) for x in s.split(",")], default=[1.0, 10.0],
                   help="multiples of the paper's sensor rates, comma-separated (default 1,10)")
    p.add_argument("--duration", dest="duration_s", type=float, default=8.0, help="seconds per rate (default 8)")
    p.add_argument("--min-paper-s", type=float, default=15.0,
                   help="at least this long at rates <= 1x, for enough samples (default 15)")
    p.add_argument("--ping-s", type=float, default=2.0, help="seconds of round-trip pings first (default 2)")
    p.add_argument("--gap-s", type=float, default=1.0, help=argparse.SUPPRESS)
    p.add_argument("--start-timeout-s", type=float, default=120.0,
                   help="give up when the services and sources are not connected by then (default 120)")
    p.add_argument("--loopback", action="store_true", help="no namespaces: everything on 127.0.0.1")
    p.add_argument("--cold-stages", type=int, default=30, metavar="N",
                   help="after the run, time the laser path's stages again on N scans at the paper's laser "
                        "rate (asleep between them, as the services get them); 0: skip (default 30, ~7 s)")
    p.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                   help="run base, anchoring and the baseline's source and probe under SCHED_FIFO at this "
                        "priority (1-99; needs root and chrt): wake-ups no longer wait for other work on a "
                        "loaded machine (default 0: normal scheduling)")
    p.add_argument("--rate-pings", action="store_true",
                   help="also ping half a laser period after each scan: the round trip after the same idle "
                        "gaps the scans see (a diagnostic: it halves those gaps, so that run's laser figures are "
                        "not comparable with a run without it)")
    p.add_argument("--cpus", metavar="LIST",
                   help="run base, anchoring and the baseline's source and probe on these CPUs (taskset -c LIST, "
                        "as CPUAffinity= in a unit would): a wake-up on the CPU that last ran the pipeline "
                        "needs no inter-processor interrupt")
    p.add_argument("--legs-hop", action="store_true",
                   help="the probe also receives the leg percepts: splits laser -> person anchors into laser -> "
                        "leg percepts and the anchoring stage at the probe; a second subscriber of the base's "
                        "put, which delays anchoring's copy by ~0.1 ms (--trace splits it without)")
    p.add_argument("--scan-hop", action="store_true",
                   help="the probe also receives the scans (one hop from the source, over the link): splits "
                        "laser -> leg percepts into the hop and the base's part (the source then sends each "
                        "scan twice)")
    p.add_argument("--idle-pings", type=int, default=20, metavar="N",
                   help="after the ping phase, N round trips one laser period apart (the idle gap each scan "
                        "sees at the paper's rate): the baseline measured as the scans are (default 20, ~4 s)")
    p.add_argument("--trace", action="store_true",
                   help="run the services under tools/bench/stage_trace.py: every step of each scan's way "
                        "(receive, queue, decode, detect, step, encode, put; all processes' monotonic clock), "
                        "the laser path cut into its hops and stages per phase")
    p.add_argument("--trace-dir", help=argparse.SUPPRESS)
    p.add_argument("--log-dir", help="keep the process logs here (default: a temp dir)")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.add_argument("--role", choices=("source", "camera", "probe"), help=argparse.SUPPRESS)
    p.add_argument("--robot", help=argparse.SUPPRESS)
    p.add_argument("--addrs", type=json.loads, help=argparse.SUPPRESS)
    return p


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    if args.role:
        return {"source": role_source, "camera": role_camera, "probe": role_probe}[args.role](args)
    r = run(args)
    print(json.dumps(r, indent=2) if args.json else table(r))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
