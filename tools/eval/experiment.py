"""`anchorbot experiment`: the paper's experiment (section 7, Tables 1 and 2) in the simulator.

Each run is a fresh set of processes (sim in lockstep, base, vision, anchoring, as `anchorbot up
--lockstep` starts them) on a Zenoh hub of its own (own TCP port, CAN multicast group/port and
VISCA port, so `--jobs` runs go side by side on the cores); this tool is the hub and records the
bus. The sim stops when P1 has left through the door (or after --max-duration simulated seconds).
Run k uses seed S + k; lockstep makes a re-run give the same numbers (the wall-clock latencies
aside). The people's faces are real photos of people the face model never saw (services/sim/
face_texture.py, common/face_split.py) and every person (P1..P5) is pre-enrolled once from rendered
faces, as the paper's subjects were trained into the identification beforehand.

How each column is measured (all on the simulator's ground truth, GroundTruth at 10 Hz, the
nearest one in time to each message):

- association: in every PersonAnchors message each anchor is placed in the world with the true
  robot pose at its stamp (bearing, distance relative to the robot) and matched one-to-one to the
  true people within 0.75 m (Hungarian); "P1's anchor" is the one matched to P1 in that message.
- guiding phase: from the first anchor of interest (any person chosen by approach) to the end of
  the run (P1 through the door, or the time limit).
- t (s): the length of the guiding phase. v0 (m/s): the robot's true path length in it / t.
- lost: how often the anchor of interest stopped being P1's anchor (another person's anchor, an
  unmatched anchor or none) for at least 1 s after having been P1's.
- person / legs / face grounded (%): the fraction of laser steps (PersonAnchors published for a
  scan) of the guiding phase in which the anchor of interest is P1's anchor and is grounded / has
  its legs grounded / has its face grounded.
- legs per step: leg percepts per scan; faces per step: face percepts per image (guiding phase).
- failure: the anchor of interest was another true person's anchor for more than 5 s in a row
  ("The robot lost P1 and tried to follow Pk"), or P1 did not leave through the door within the
  time limit ("timeout"). Setup 3 (beyond the paper: P1 leaves through the door for 10-20 s and
  comes back among three others who cross its way): more than 2 s on someone else, or P1 not
  followed again after coming back; reid_s is the time from P1's return into the room to the
  first anchor of interest that is P1's.
- CLEAR-MOT (MOTA, MOTP in metres, ID switches) and IDF1 (py-motmetrics events through
  tools/eval/mot_accumulator.py) over the laser steps of the whole run: objects are the true people in
  front of the robot closer than 3 m (the paper's find region), hypotheses the grounded anchors.
- update rates over simulated time: leg percept messages (laser), face percept messages (faces),
  PersonAnchors messages (person attributes, updated on every percept message).
- latency (wall clock, ms, p50/p95): a scan's or image's arrival at this tool to the arrival of
  the PersonAnchors stamped with it (the whole percept -> anchor path of the processes, lockstep).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import anchorbot
from anchorbot.common import keys, system_graph
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode
from anchorbot.tools.eval import metrics
from anchorbot.tools.ops.launcher import Child, Supervisor, service_argv
from anchorbot.tools.progress_line import ProgressLine

MATCH_RADIUS_M = 0.75
LOST_DEBOUNCE_S = 1.0
FAILURE_FOLLOW_S = 5.0
SETUP3_FOLLOW_S = 2.0  # setup 3 (beyond the paper): never follow someone else for more than 2 s
SETUP3_OUT_X_M = 0.0  # setup 3: P1 out in the corridor's west end, behind the wall (y below DOOR_DONE_Y_M + 0.3)
SETUP3_BACK_X_M = 0.45  # ... and back at the door (its west post) from there; it stops in the door when the robot waits near it
DOOR_DONE_Y_M = -2.40  # P1 beyond the door, in the corridor (the route's last point is y = -2.60)
ROBOT = "sim"

PAPER = {  # Tables 1 and 2: t, v0, lost, person, legs, face grounded, legs/step, faces/step (None: failure)
    1: [(39, .19, 0, 99.7, 98.9, 63.1, 1.78, .76), (62, .12, 0, 96.6, 93.8, 36.4, 1.71, .90),
        (52, .14, 1, 95.4, 83.5, 51.0, 1.72, .57), (56, .13, 0, 99.3, 93.8, 54.1, 1.79, .59),
        (81, .09, 1, 96.4, 95.7, 34.7, 1.63, .40), (32, .23, 0, 99.2, 98.7, 51.1, 1.87, .78),
        (90, .08, 1, 80.9, 73.2, 22.0, 1.94, .49), (51, .15, 0, 99.2, 98.8, 56.5, 1.75, .70),
        (42, .18, 0, 98.0, 97.9, 35.7, 1.79, .45), (44, .17, 0, 88.6, 87.1, 16.3, 1.60, .39)],
    2: [(60, .13, 2, 93.6, 91.5, 27.7, 2.63, .41), (43, .17, 0, 96.7, 95.0, 20.7, 2.61, .32),
        "The robot lost P1 and tried to follow P3", (51, .15, 0, 98.7, 90.4, 66.0, 2.49, .74),
        (47, .16, 0, 96.2, 94.5, 7.1, 2.52, .20), "The robot lost P1 and tried to follow P2",
        (77, .10, 0, 99.8, 97.5, 72.0, 2.59, .85), (74, .10, 0, 93.4, 92.6, 20.3, 2.63, .22),
        (61, .12, 0, 97.7, 96.1, 36.4, 2.55, .56), (42, .18, 0, 86.1, 84.2, 11.9, 2.73, .26)],
}
PAPER_AVG = {1: (55, .14, None, 95.3, 92.1, 42.1, 1.76, .60), 2: (57, .13, None, 95.3, 92.7, 32.8, 2.59, .45)}
COLUMNS = ("t_s", "v0_mps", "lost", "person_grounded_pct", "legs_grounded_pct", "face_grounded_pct",
           "legs_per_step", "faces_per_step")
HEAD = ("t (s)", "v0", "lost", "person%", "legs%", "face%", "legs/st", "face/st")


# --------------------------------------------------------------------------- one run: processes
@dataclass(frozen=True)
class RunConfig:
    setup: int
    seed: int
    index: int = 0
    active_search: bool = True
    motion_model: str = "random_walk"
    max_duration_s: float = 150.0
    camera_rate_hz: float = 3.1
    identities: Path | None = None
    log_dir: Path | None = None
    hash_seed: str | None = None  # the processes' PYTHONHASHSEED ("random", "0".."4294967295"); None: inherited


@dataclass
class Recording:
    """Everything the hub heard in one run, decoded, with the wall time of arrival."""

    truth: list = field(default_factory=list)
    anchors: list = field(default_factory=list)
    interest: list = field(default_factory=list)
    legs: list = field(default_factory=list)
    faces: list = field(default_factory=list)
    velocity: list = field(default_factory=list)
    odometry: list = field(default_factory=list)
    pan_tilt: list = field(default_factory=list)  # PanTiltState and PanTiltCommand, in arrival order
    sim_detail: str = ""  # the sim's last Health.detail (its summary, with the lockstep timeouts)
    scan_arrival: dict = field(default_factory=dict)
    image_arrival: dict = field(default_factory=dict)
    anchors_arrival: dict = field(default_factory=dict)
    wall_s: float = 0.0
    sim_rc: int | None = None
    died: str | None = None  # a process that exited on its own ("sim exited with 1"); the run is failed
    log_dir: Path | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_SLOT_LOCK = threading.Lock()
_SLOTS: set[int] = set()


def _take_slot() -> int:
    with _SLOT_LOCK:
        k = next(i for i in range(64) if i not in _SLOTS)
        _SLOTS.add(k)
        return k


def _free_slot(k: int) -> None:
    with _SLOT_LOCK:
        _SLOTS.discard(k)


# the limits allowed ([base.can], 5 s): a process stalled for less changes nothing in a lockstep run
LOCKSTEP_HEARTBEAT_ENV = {"ANCHORBOT_BASE__CAN__DRIVE_HEARTBEAT_TIMEOUT_S": "5",
                          "ANCHORBOT_BASE__CAN__MASTER_HEARTBEAT_TIMEOUT_S": "5"}


def run_env(cfg: RunConfig, hub: str, slot: int) -> dict[str, str]:
    env = dict(os.environ)
    can_port, visca_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    group = f"239.74.164.{10 + slot}"
    services = [n for n in system_graph.load().profile("lockstep") if n != "sim"]
    env.update({
        # a star: every process a client of this tool's hub, so everything one process publishes
        # reaches the others through one link, in order, before anything it causes (odometry sampled
        # at t before the faces of an image taken after t); a peer mesh has no such order across links
        "ANCHORBOT_ZENOH__MODE": "client", "ANCHORBOT_ZENOH__LISTEN": "[]",
        "ANCHORBOT_ZENOH__CONNECT": f'["{hub}"]',
        "ANCHORBOT_RUNTIME__CLOCK": "sim", "ANCHORBOT_SIM__LOCKSTEP_START_SERVICES": json.dumps(services),
        # the CAN heartbeats are watched on wall time: a process starved for 0.2 s (a loaded machine, two
        # runs side by side) quick-stopped the drives at a wall-clock moment, a different run each time
        **LOCKSTEP_HEARTBEAT_ENV,
        "ANCHORBOT_SIM__CAN_CHANNEL": group, "ANCHORBOT_BASE__CAN__CHANNEL": group,
        "ANCHORBOT_SIM__CAN_PORT": str(can_port), "ANCHORBOT_BASE__CAN__PORT": str(can_port),
        "ANCHORBOT_SIM__VISCA_PORT": str(visca_port), "ANCHORBOT_BASE__PTZ__PORT": str(visca_port),
        "ANCHORBOT_SIM__CAMERA_RATE_HZ": str(cfg.camera_rate_hz),
        "ANCHORBOT_ANCHORING__ACTIVE_SEARCH": "true" if cfg.active_search else "false",
        "ANCHORBOT_ANCHORING__MOTION_MODEL": cfg.motion_model,
        "ANCHORBOT_LOG__LEVEL": os.environ.get("ANCHORBOT_EXPERIMENT_LOG_LEVEL", "WARNING"),
    })
    if cfg.identities is not None:
        env["ANCHORBOT_VISION__IDENTITIES_FILE"] = str(cfg.identities)
    if cfg.hash_seed is not None:  # no pin otherwise: results do not depend on it (tests/test_determinism.py)
        env["PYTHONHASHSEED"] = cfg.hash_seed
    return env


def service_children(cfg: RunConfig, log_dir: Path) -> list[Child]:
    """The processes of one run: the system graph's lockstep profile, each with its log in log_dir."""
    sim = ["--mode", "lockstep", "--setup", str(cfg.setup), "--seed", str(cfg.seed), "--duration",
           str(cfg.max_duration_s), "--stop-when-done"]
    return [Child(name, service_argv(name, *(sim if name == "sim" else [])), log_dir / f"{name}.log",
                  done_on_success=name == "sim") for name in system_graph.load().profile("lockstep")]


def run_once(cfg: RunConfig, on_progress=None) -> Recording:
    """Start the four services for one run, record the bus until the sim stops, stop them."""
    from anchorbot.common.transport import ZenohTransport

    rec = Recording()
    slot = _take_slot()
    port = free_port()
    hub = f"tcp/127.0.0.1:{port}"
    env = run_env(cfg, hub, slot)
    log_dir = cfg.log_dir or Path(tempfile.mkdtemp(prefix="anchorbot-exp-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    children = service_children(cfg, log_dir)
    procs = {c.name: c for c in children}
    prefix = keys.robot_prefix(ROBOT) + "/"
    sim_health = keys.health_status(ROBOT, "sim")
    # key suffix -> (Topic, Recording list it goes to), for the keys that are only collected
    collected = {t.suffix: (t, name) for t, name in (
        (keys.ANCHOR_OF_INTEREST, "interest"), (keys.LEG_PERCEPTS, "legs"), (keys.FACE_PERCEPTS, "faces"),
        (keys.VELOCITY_COMMAND, "velocity"), (keys.ODOMETRY, "odometry"),
        (keys.PAN_TILT_STATE, "pan_tilt"), (keys.PAN_TILT_COMMAND, "pan_tilt"))}

    def on_sample(key: str, payload: bytes) -> None:
        now = time.monotonic_ns()
        suffix = key[len(prefix):] if key.startswith(prefix) else key
        try:
            if suffix == keys.GROUND_TRUTH.suffix:
                msg = decode(payload, m.GroundTruth, key)
                with rec.lock:
                    rec.truth.append(msg)
                if on_progress is not None:
                    on_progress(cfg, msg.stamp_ns)
            elif suffix == keys.PERSON_ANCHORS.suffix:
                msg = decode(payload, m.PersonAnchors, key)
                with rec.lock:
                    rec.anchors.append(msg)
                    rec.anchors_arrival.setdefault(msg.stamp_ns, now)
            elif suffix in collected:
                topic, name = collected[suffix]
                msg = decode(payload, topic.message, key)
                with rec.lock:
                    getattr(rec, name).append(msg)
            elif key == sim_health:
                detail = decode(payload, m.Health, key).detail
                if detail:
                    with rec.lock:
                        rec.sim_detail = detail
            elif suffix == keys.LASER_SCAN.suffix:
                st = int(decode(payload, m.LaserScan, key).stamp_ns)
                with rec.lock:
                    rec.scan_arrival[st] = now
            elif suffix == keys.CAMERA_IMAGE.suffix:
                st = int(decode(payload, m.CameraImage, key).stamp_ns)
                with rec.lock:
                    rec.image_arrival[st] = now
        except CodecError:
            pass

    t0 = time.monotonic()
    try:
        with ZenohTransport(mode="peer", listen=[hub], connect=[], multicast_scouting=False) as hub_t:
            for topic in (keys.GROUND_TRUTH, keys.PERSON_ANCHORS, keys.ANCHOR_OF_INTEREST, keys.LEG_PERCEPTS,
                          keys.FACE_PERCEPTS, keys.LASER_SCAN, keys.CAMERA_IMAGE, keys.VELOCITY_COMMAND,
                          keys.ODOMETRY, keys.PAN_TILT_STATE, keys.PAN_TILT_COMMAND):
                hub_t.subscribe(topic.key(ROBOT), on_sample)
            hub_t.subscribe(sim_health, on_sample)
            for child in children:  # tools/ops/launcher.py: its own log, dies with this process
                child.log_path.unlink(missing_ok=True)  # this run's output only (the launcher appends)
                child.start(env, Path(anchorbot.IMPORT_ROOT), time.monotonic())  # not the package folder (sys.path[0])
            limit = 60.0 + 20.0 * cfg.max_duration_s  # wall-clock safety net
            while time.monotonic() - t0 < limit:
                rc = procs["sim"].proc.poll()
                if rc is not None:
                    rec.sim_rc = rc
                    if rc != 0:
                        rec.died = f"sim exited with {rc}"
                    break
                dead = [n for n, c in procs.items() if not c.alive()]
                if dead:  # the run is over (recorded as failed); the other runs go on
                    rec.died = ", ".join(f"{n} exited with {procs[n].proc.returncode}" for n in dead)
                    break
                time.sleep(0.1)
            time.sleep(0.3)  # the last anchors in flight
    finally:
        Supervisor([c for c in children if c.proc is not None], env, Path(anchorbot.IMPORT_ROOT)).stop_all(timeout_s=5.0)
        _free_slot(slot)
    rec.wall_s = time.monotonic() - t0
    rec.log_dir = log_dir
    return rec


def log_tail(path: Path, lines: int = 5) -> list[str]:
    """The last lines of a process log (what a failed run's report shows)."""
    try:
        text = path.read_bytes()[-8192:].decode("utf-8", "replace")
    except OSError as exc:
        return [f"({path}: {exc.strerror})"]
    return [ln for ln in text.splitlines() if ln.strip()][-lines:]


def died_result(cfg: RunConfig, what: str, log_dir: Path | None) -> dict:
    """A run one of whose processes died (or that raised): failed, with the dead process's log."""
    name = what.split(" ", 1)[0]
    log = log_dir / f"{name}.log" if log_dir is not None and name in ("sim", "base", "anchoring", "vision") else None
    return {"setup": cfg.setup, "seed": cfg.seed, "active_search": cfg.active_search, "motion_model": cfg.motion_model,
            "ok": False, "failure": what + (f" (log {log})" if log is not None else ""),
            "log": str(log) if log is not None else None, "log_tail": log_tail(log) if log is not None else []}


# --------------------------------------------------------------------------- analysis
def _truth_index(rec: Recording):
    truth = sorted(rec.truth, key=lambda g: g.stamp_ns)
    stamps = np.array([g.stamp_ns for g in truth], dtype=np.int64)
    return truth, stamps


def _nearest(stamps: np.ndarray, s: int) -> int:
    i = int(np.searchsorted(stamps, s))
    if i <= 0:
        return 0
    if i >= len(stamps):
        return len(stamps) - 1
    return i if stamps[i] - s < s - stamps[i - 1] else i - 1


def anchor_world(a: m.PersonAnchor, g: m.GroundTruth) -> tuple[float, float]:
    ang = g.robot_yaw_rad + a.bearing_rad
    return g.robot_x_m + a.distance_m * math.cos(ang), g.robot_y_m + a.distance_m * math.sin(ang)


def associate(anchors: m.PersonAnchors, g: m.GroundTruth) -> dict[int, str]:
    """anchor id -> true person id (one-to-one within MATCH_RADIUS_M)."""
    if not anchors.anchors or not g.people:
        return {}
    axy = np.array([anchor_world(a, g) for a in anchors.anchors])
    pxy = np.array([(p.x_m, p.y_m) for p in g.people])
    return {anchors.anchors[i].anchor_id: g.people[j].person_id for i, j in metrics.one_to_one(axy, pxy, MATCH_RADIUS_M)}


def lockstep_timeouts(sim_detail: str) -> int | None:
    """The number of lockstep waits that timed out, from the sim's summary ("... lockstep timeouts
    {'velocity': 2}" or "... lockstep timeouts 0"); None if the sim did not report."""
    import ast

    _, sep, rest = sim_detail.rpartition("lockstep timeouts ")
    if not sep:
        return None
    try:
        v = ast.literal_eval(rest.strip())
    except (ValueError, SyntaxError):
        return None
    return sum(v.values()) if isinstance(v, dict) else int(v)


def analyse(rec: Recording, cfg: RunConfig) -> dict:
    """The paper's columns and the tracking metrics of one run (definitions: module docstring)."""
    if rec.died is not None:
        return died_result(cfg, rec.died, rec.log_dir)
    truth, tstamps = _truth_index(rec)
    if not truth:
        return {"setup": cfg.setup, "seed": cfg.seed, "active_search": cfg.active_search,
                "motion_model": cfg.motion_model, "failure": "no ground truth received", "ok": False}
    anchors = sorted(rec.anchors, key=lambda a: a.stamp_ns)
    interest = sorted(rec.interest, key=lambda a: a.stamp_ns)
    leg_stamps = {x.stamp_ns for x in rec.legs}
    assoc: dict[int, dict[int, str]] = {}
    anchors_at: dict[int, m.PersonAnchors] = {}
    for a in anchors:
        g = truth[_nearest(tstamps, a.stamp_ns)]
        assoc[a.stamp_ns] = associate(a, g)
        anchors_at[a.stamp_ns] = a
    t_first = truth[0].stamp_ns
    t_end = truth[-1].stamp_ns
    # who the anchor of interest is, per AnchorOfInterest message
    aoi_seq = []  # (stamp, anchor_id, true id or None)
    for msg in interest:
        who = assoc.get(msg.stamp_ns, {}).get(msg.anchor_id) if msg.anchor_id is not None else None
        aoi_seq.append((msg.stamp_ns, msg.anchor_id, who, msg.reason))
    t_start = next((s for s, aid, _, _ in aoi_seq if aid is not None), None)
    p1_last = next((p for p in truth[-1].people if p.person_id == "P1"), None)
    done = p1_last is not None and p1_last.y_m <= DOOR_DONE_Y_M
    out: dict = {"setup": cfg.setup, "seed": cfg.seed, "active_search": cfg.active_search,
                 "motion_model": cfg.motion_model, "sim_s": (t_end - t_first) / 1e9, "wall_s": rec.wall_s,
                 "p1_done": done, "lockstep_timeouts": lockstep_timeouts(rec.sim_detail)}
    if t_start is None:
        out.update({"failure": "no anchor of interest", "ok": False})
        return out
    # t, v0
    guide = [g for g in truth if g.stamp_ns >= t_start]
    path = metrics.path_length_m(np.array([(g.robot_x_m, g.robot_y_m) for g in guide]))
    t_s = (t_end - t_start) / 1e9
    out.update({"t_s": t_s, "v0_mps": path / t_s if t_s > 0 else 0.0, "robot_path_m": path})
    # lost and failure from the AOI sequence
    follow = metrics.follow_outcome(((s, aid, who) for s, aid, who, _ in aoi_seq), t_start, LOST_DEBOUNCE_S,
                                    SETUP3_FOLLOW_S if cfg.setup == 3 else FAILURE_FOLLOW_S)
    lost, switches = follow.lost, follow.switches
    failure = None if follow.followed_other is None else f"The robot lost P1 and tried to follow {follow.followed_other}"
    if cfg.setup == 3:  # P1 left and came back: the time until the anchor of interest is P1's again
        out["reid_s"] = _reidentified_after_s(truth, aoi_seq)
        if failure is None and out["reid_s"] is None:
            failure = "P1 came back and was not followed again"
    if failure is None and not done:
        failure = f"timeout: P1 not through the door after {out['sim_s']:.0f} s"
    out.update({"lost": lost, "aoi_switches": switches, "failure": failure, "ok": failure is None})
    # grounded fractions on the laser steps of the guiding phase
    aoi_at = {}
    for s, aid, who, _ in aoi_seq:
        aoi_at[s] = (aid, who)
    person, legs, face = [], [], []
    for a in anchors:
        if a.stamp_ns < t_start or a.stamp_ns not in leg_stamps:
            continue
        aid, who = aoi_at.get(a.stamp_ns, (None, None))
        v = next((x for x in a.anchors if x.anchor_id == aid), None) if who == "P1" else None
        person.append(v is not None and v.grounded)
        legs.append(v is not None and v.legs_grounded)
        face.append(v is not None and v.face_grounded)
    out.update({"person_grounded_pct": metrics.percent(person), "legs_grounded_pct": metrics.percent(legs),
                "face_grounded_pct": metrics.percent(face)})
    lg = [len(x.percepts) for x in rec.legs if x.stamp_ns >= t_start]
    fc = [len(x.percepts) for x in rec.faces if x.stamp_ns >= t_start]
    out.update({"legs_per_step": float(np.mean(lg)) if lg else 0.0, "faces_per_step": float(np.mean(fc)) if fc else 0.0})
    # CLEAR-MOT on laser steps
    def frames():
        for a in anchors:
            if a.stamp_ns not in leg_stamps:
                continue
            g = truth[_nearest(tstamps, a.stamp_ns)]
            gt = []
            for p in g.people:
                dx, dy = p.x_m - g.robot_x_m, p.y_m - g.robot_y_m
                b = math.atan2(dy, dx) - g.robot_yaw_rad
                if math.hypot(dx, dy) < 3.0 and math.cos(b) > 0:
                    gt.append(p)
            hyp = [x for x in a.anchors if x.grounded]
            d = metrics.gated_distances(np.array([(p.x_m, p.y_m) for p in gt]).reshape(-1, 2),
                                        np.array([anchor_world(x, g) for x in hyp]).reshape(-1, 2), MATCH_RADIUS_M)
            yield [p.person_id for p in gt], [x.anchor_id for x in hyp], d

    mot = metrics.clear_mot(metrics.mot_events(frames()))
    out.update({"mota": mot["mota"], "motp_m": mot["motp"], "id_switches": int(mot["num_switches"]),
                "idf1": mot["idf1"]})
    out["anchors_created"] = len({x.anchor_id for a in anchors for x in a.anchors})
    out["p1_anchor_ids"] = len({aid for st, mp in assoc.items() for aid, who in mp.items() if who == "P1"})
    # update rates and latency
    dur = max(out["sim_s"], 1e-9)
    out.update({"laser_hz": len(rec.legs) / dur, "faces_hz": len(rec.faces) / dur, "person_hz": len(anchors) / dur})
    lat_scan = [(rec.anchors_arrival[s] - t) / 1e6 for s, t in rec.scan_arrival.items() if s in rec.anchors_arrival]
    lat_img = [(rec.anchors_arrival[s] - t) / 1e6 for s, t in rec.image_arrival.items() if s in rec.anchors_arrival]
    for name, v in (("scan", lat_scan), ("image", lat_img)):
        out[f"latency_{name}_p50_ms"] = float(np.percentile(v, 50)) if v else None
        out[f"latency_{name}_p95_ms"] = float(np.percentile(v, 95)) if v else None
    out["face_identity"] = face_identity_counts(rec.faces, truth, tstamps)
    out["aoi_timeline"] = [((s - t_first) / 1e9, aid, who) for s, aid, who, _ in aoi_seq]
    out["aoi_reasons"] = _reason_changes(aoi_seq, t_first)
    out["_plot"] = _plot_data(truth, anchors, assoc, aoi_seq, t_first, leg_stamps)
    return out


FACE_MATCH_RAD = math.radians(4.0)  # a face percept is a true person's if nearest in bearing and this close
FACE_WIDTH_BINS_PX = (0, 14, 18, 24, 32, 10_000)  # face box widths (camera pixels) of the identity counts


def face_percept_identity(f: m.FacePercept, reject_below: float = 0.5) -> str:
    """The name a face percept identifies (its best posterior; "unknown" below reject_below or none)."""
    if not f.identity or f.identity[0].probability < reject_below:
        return "unknown"
    return f.identity[0].name


def face_identity_counts(faces: list, truth: list, tstamps: np.ndarray) -> dict:
    """Per true person: how many face percepts were theirs (nearest true person in bearing, within
    FACE_MATCH_RAD, the second nearest farther) and how many of them the face identified as that
    person ("self"), someone else ("other") or nobody ("unknown"), in all, per face width bin and
    while the person looked at the robot ("frontal"); the diagnosis of re-identification (which
    faces of P1 come out unknown, at which size)."""
    out: dict = {}
    if not truth:
        return out
    for fp in faces:
        g = truth[_nearest(tstamps, fp.stamp_ns)]
        if not g.people:
            continue
        for f in fp.percepts:
            ang = [abs(math.remainder(math.atan2(p.y_m - g.robot_y_m, p.x_m - g.robot_x_m) - g.robot_yaw_rad
                                      - f.bearing_rad, 2 * math.pi)) for p in g.people]
            order = np.argsort(ang)
            if ang[order[0]] > FACE_MATCH_RAD or (len(ang) > 1 and ang[order[1]] < 2 * FACE_MATCH_RAD):
                continue
            p = g.people[int(order[0])]
            nm = face_percept_identity(f)
            kind = "self" if nm == p.name else "unknown" if nm == "unknown" else "other"
            w = f.box_px[2]
            b = next(i for i in range(len(FACE_WIDTH_BINS_PX) - 1) if w < FACE_WIDTH_BINS_PX[i + 1])
            label = f"{FACE_WIDTH_BINS_PX[b]}-{FACE_WIDTH_BINS_PX[b + 1]}px" if b < len(FACE_WIDTH_BINS_PX) - 2 \
                else f">={FACE_WIDTH_BINS_PX[b]}px"
            per = out.setdefault(p.person_id, {})
            for k in ("all", label) + (("frontal",) if p.looking_at_robot else ()):
                c = per.setdefault(k, {"self": 0, "other": 0, "unknown": 0})
                c[kind] += 1
            if kind == "other":  # whom they were taken for
                per.setdefault("taken_for", {})[nm] = per.get("taken_for", {}).get(nm, 0) + 1
    return out


def _reason_changes(aoi_seq, t0: int) -> list[tuple[float, int | None, str]]:
    """(seconds, anchor of interest, reason) whenever either changes: why the robot followed whom."""
    out, prev = [], None
    for s, aid, _, why in aoi_seq:
        if (aid, why) != prev:
            out.append(((s - t0) / 1e9, aid, why))
            prev = (aid, why)
    return out


def _reidentified_after_s(truth, aoi_seq) -> float | None:
    """Setup 3: seconds from P1's return (back at the door, SETUP3_BACK_X_M, after having been out in
    the corridor's west end) to the first anchor of interest that is P1's; None if never (or P1 never returned)."""
    out_seen, back_ns = False, None
    for g in truth:
        p1 = next((p for p in g.people if p.person_id == "P1"), None)
        if p1 is None:
            continue
        if p1.y_m < DOOR_DONE_Y_M + 0.3 and p1.x_m < SETUP3_OUT_X_M:
            out_seen = True
        elif out_seen and p1.x_m > SETUP3_BACK_X_M:
            back_ns = g.stamp_ns
            break
    if back_ns is None:
        return None
    first = next((s for s, _, who, _ in aoi_seq if s >= back_ns and who == "P1"), None)
    return None if first is None else (first - back_ns) / 1e9


def _plot_data(truth, anchors, assoc, aoi_seq, t0, leg_stamps) -> dict:
    tstamps = np.array([g.stamp_ns for g in truth], dtype=np.int64)
    robot = [(g.robot_x_m, g.robot_y_m) for g in truth]
    people: dict[str, list] = {}
    for g in truth:
        for p in g.people:
            people.setdefault(p.person_id, []).append((p.x_m, p.y_m))
    pts = []  # (x, y, anchor_id, grounded)
    aoi = {s: aid for s, aid, _, _ in aoi_seq}
    timeline = []  # (t, aoi is P1, grounded, legs, face)
    for a in anchors:
        g = truth[_nearest(tstamps, a.stamp_ns)]
        for x in a.anchors:
            wx, wy = anchor_world(x, g)
            pts.append((wx, wy, x.anchor_id, x.grounded))
        if a.stamp_ns in leg_stamps:
            aid = aoi.get(a.stamp_ns)
            v = next((x for x in a.anchors if x.anchor_id == aid), None)
            isp1 = v is not None and assoc.get(a.stamp_ns, {}).get(aid) == "P1"
            timeline.append(((a.stamp_ns - t0) / 1e9, isp1, bool(v and v.grounded and isp1),
                             bool(v and v.legs_grounded and isp1), bool(v and v.face_grounded and isp1)))
    return {"robot": robot, "people": people, "anchors": pts, "timeline": timeline}


def plot_run(r: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from anchorbot.services.sim.room import office

    d = r.get("_plot")
    if d is None:  # no anchor of interest: nothing to draw
        return
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1.1, 1]})
    room = office()
    for w in room.walls:
        ax.plot([w.x0_m, w.x1_m], [w.y0_m, w.y1_m], color="0.3", lw=2)
    for b in room.boxes:
        if b.z_min_m < 1.0:
            ax.add_patch(plt.Rectangle((b.x_min_m, b.y_min_m), b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m,
                                       color="#c8a070", alpha=0.4))
    a = np.array(d["anchors"], dtype=float).reshape(-1, 4)
    if len(a):
        ids = a[:, 2].astype(int)
        cmap = plt.get_cmap("tab20")
        g = a[:, 3] > 0
        ax.scatter(a[g, 0], a[g, 1], s=5, c=[cmap(i % 20) for i in ids[g]], label="anchors (grounded)")
        ax.scatter(a[~g, 0], a[~g, 1], s=5, c="0.75", marker="x", lw=0.5, label="anchors (ungrounded)")
    for pid, xy in d["people"].items():
        xy = np.array(xy)
        ax.plot(xy[:, 0], xy[:, 1], lw=1.5 if pid == "P1" else 0, marker=None if pid == "P1" else "o",
                ms=6, color="red" if pid == "P1" else "k", label=pid if pid in ("P1", "P2") else None)
        ax.annotate(pid, xy[-1], fontsize=8)
    rb = np.array(d["robot"])
    ax.plot(rb[:, 0], rb[:, 1], color="blue", lw=2, label="robot")
    ax.set_aspect("equal")
    ax.set_xlim(-0.8, 4.2)
    ax.set_ylim(-2.8, 1.9)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"setup {r['setup']} seed {r['seed']}: {'OK' if r['ok'] else r['failure']}", fontsize=9)
    tl = np.array(d["timeline"], dtype=float).reshape(-1, 5)
    if len(tl):
        for k, (name, col) in enumerate((("AOI is P1", "k"), ("person grounded", "g"), ("legs grounded", "b"),
                                         ("face grounded", "orange"))):
            y = tl[:, 1 + k]
            bx.fill_between(tl[:, 0], 3 - k, 3 - k + 0.8 * y, step="post", color=col, alpha=0.7, label=name)
        bx.set_yticks([3.4, 2.4, 1.4, 0.4], ["AOI=P1", "person", "legs", "face"])
    bx.set_xlabel("simulated time (s)")
    bx.set_title("grounded state of the anchor of interest (laser steps)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --------------------------------------------------------------------------- enrolment
ENROL_DISTANCES_M = (0.7, 1.0, 1.4, 1.9, 2.4)
ENROL_SAMPLES_PER_FRAME = 2  # 5 distances x 5 places x 2 = 50, the identifier's max_samples: all kept
def enrol_people(path: Path, names: list[str], seed: int = 0, faces: str = "photo") -> Path:
    """Pre-enrol the simulated people from faces rendered with the sim's renderer (frontal, at
    0.7-2.4 m: from where P1 stops in front of the robot to where the others stand, under the
    room's lighting) through the vision pipeline, into an identities file. Two samples per frame,
    so the identifier's max_samples (50) keeps every distance (with four it kept only the newest
    50, the faces at 1.6-2.0 m, and P1's faces in front of the robot came out 'unknown')."""
    import cv2

    from anchorbot.services.sim import camera_geometry as cg
    from anchorbot.services.sim.camera_render import Renderer
    from anchorbot.services.sim.face_photos import load_face_texture
    from anchorbot.services.sim.people import Person
    from anchorbot.services.sim.room import office
    from anchorbot.services.vision.enrolment import identity_samples
    from anchorbot.services.vision.identity_store import save_identities
    from anchorbot.services.vision.service import VisionSection, build_pipeline

    rng = np.random.default_rng(seed)
    texture = load_face_texture(faces)
    renderer = Renderer(office(), cg.CameraParams(), *([texture] if texture is not None else []))
    pipeline, identifier = build_pipeline(VisionSection(face_width_m=0.126))
    space = pipeline.identify_space
    for name in names:
        coeffs = []
        for d in ENROL_DISTANCES_M:
            for k in range(5):
                p = Person("X", name, 0.9 + d, 0.1 * (k - 2) / 2, math.pi, height_m=1.75, gaze_rad=math.pi)
                tilt = math.atan2(1.62 - 1.4, d)
                img = renderer.render(np.array([0.9, 0.0, 1.4]), 0.0, tilt, [p], rng)
                dets = pipeline.process(img, 0.0, tilt, k)
                if dets:
                    det = max(dets, key=lambda x: x.window_w_px)
                    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                    coeffs.append(identity_samples(grey, det.centre_px, det.window_w_px, space, ENROL_SAMPLES_PER_FRAME,
                                                    rng, preset=pipeline.preset))
        if coeffs:
            identifier.enrol(name, np.concatenate(coeffs), rng)
    save_identities(path, identifier)
    return path


# --------------------------------------------------------------------------- tables
def _f(v, spec) -> str:
    return "-" if v is None else format(v, spec)


SPECS = (".0f", ".2f", "d", ".1f", ".1f", ".1f", ".2f", ".2f")


def table(setup: int, results: list[dict]) -> str:
    lines = [f"Setup {setup}: measured (left) beside the paper's Table {setup} (right)" if setup in PAPER
             else f"Setup {setup} (beyond the paper): measured",
             f"{'run':>3} {'seed':>5} | " + " ".join(f"{h:>7}" for h in HEAD) + " | failure"
             + " " * 26 + "| paper: " + " ".join(f"{h:>7}" for h in HEAD)]
    for i, r in enumerate(results):
        paper = PAPER[setup][i] if i < 10 and setup in PAPER else None
        mine = " ".join(f"{_f(r.get(c), s):>7}" for c, s in zip(COLUMNS, SPECS))
        fail = (r.get("failure") or "-")[:33]
        ptxt = (paper if isinstance(paper, str) else
                " ".join(f"{_f(v, s):>7}" for v, s in zip(paper, SPECS)) if paper else "")
        lines.append(f"{i + 1:>3} {r['seed']:>5} | {mine} | {fail:<33}| paper: {ptxt}")
    avg = average(results)
    mine = " ".join(f"{_f(avg.get(c), s if c != 'lost' else '.1f'):>7}" for c, s in zip(COLUMNS, SPECS))
    ptxt = " ".join(f"{_f(v, s):>7}" for v, s in zip(PAPER_AVG[setup], SPECS)) if setup in PAPER_AVG else "(beyond the paper)"
    lines.append(f"{'avg':>3} {'':>5} | {mine} | {avg['failures']} failures{'':<22}| paper: {ptxt}")
    lines.append(f"    CLEAR-MOT: MOTA {_f(avg.get('mota'), '.3f')}, MOTP {_f(avg.get('motp_m'), '.3f')} m, "
                 f"ID switches {_f(avg.get('id_switches'), '.1f')}/run, IDF1 {_f(avg.get('idf1'), '.3f')}; "
                 f"anchors per run {_f(avg.get('anchors_created'), '.1f')}, P1's anchor ids {_f(avg.get('p1_anchor_ids'), '.1f')}")
    lines.append(f"    rates: laser {_f(avg.get('laser_hz'), '.2f')} Hz (paper 4.6), faces {_f(avg.get('faces_hz'), '.2f')} Hz "
                 f"(paper 3.1), person attributes {_f(avg.get('person_hz'), '.2f')} Hz (paper 7.7); latency "
                 f"scan->anchors p50 {_f(avg.get('latency_scan_p50_ms'), '.1f')} ms p95 {_f(avg.get('latency_scan_p95_ms'), '.1f')}, "
                 f"image->anchors p50 {_f(avg.get('latency_image_p50_ms'), '.1f')} ms p95 {_f(avg.get('latency_image_p95_ms'), '.1f')}")
    ids = identity_summary(results, "P1")
    if ids:
        lines.append(f"    P1's faces (all runs), identified as P1 / someone else / unknown: {ids}")
    return "\n".join(lines)


def identity_summary(results: list[dict], person: str) -> str:
    """One line of a person's face identification counts over runs, in total and per face width."""
    tot: dict[str, dict[str, int]] = {}
    for r in results:
        for k, c in (r.get("face_identity") or {}).get(person, {}).items():
            if k == "taken_for":
                continue
            t = tot.setdefault(k, {"self": 0, "other": 0, "unknown": 0})
            for kk, v in c.items():
                t[kk] += v
    parts = []
    widths = sorted((k for k in tot if k.endswith("px")), key=lambda k: int(k.strip(">=").split("-")[0].rstrip("px")))
    for k in ["all", "frontal"] + widths:
        if k in tot:
            c = tot[k]
            parts.append(f"{k} {c['self']}/{c['other']}/{c['unknown']}")
    return ", ".join(parts)


def average(results: list[dict]) -> dict:
    """Means over the successful runs (as the paper averages), failures counted."""
    ok = [r for r in results if r.get("ok")]
    out: dict = {"runs": len(results), "failures": len(results) - len(ok)}
    keys_ = COLUMNS + ("mota", "motp_m", "id_switches", "idf1", "anchors_created", "p1_anchor_ids", "laser_hz",
                       "faces_hz", "person_hz", "latency_scan_p50_ms", "latency_scan_p95_ms", "latency_image_p50_ms",
                       "latency_image_p95_ms", "wall_s", "sim_s")
    for k in keys_:
        src = ok if k in COLUMNS else results
        v = [r[k] for r in src if r.get(k) is not None and not (isinstance(r[k], float) and math.isnan(r[k]))]
        out[k] = float(np.mean(v)) if v else None
    return out


# --------------------------------------------------------------------------- CLI
class Progress:
    """The runs' progress on stderr (tools/progress_line.py: redrawn on a terminal, plain lines every
    10 s in a log), a line per finished run with a failed run's last log lines."""

    def __init__(self, total_runs: int, max_s: float, enabled: bool):
        self.total, self.max_s, self.enabled = total_runs, max_s, enabled
        self.done = 0
        self.sim: dict[int, float] = {}
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.line = ProgressLine(enabled=enabled)

    def tick(self, cfg: RunConfig, stamp_ns: int) -> None:
        with self.lock:
            self.sim[cfg.index] = (stamp_ns - 1_000_000_000_000_000_000) / 1e9
            self.draw()

    def finish(self, r: dict) -> None:
        with self.lock:
            self.done += 1
            self.sim.pop(r.get("_index", -1), None)
            self.line.message(f"run setup {r['setup']} seed {r['seed']}: {'ok' if r.get('ok') else r.get('failure')} "
                              f"({r.get('sim_s', 0):.0f} sim s in {r.get('wall_s', 0):.0f} s)")
            for line in r.get("log_tail", []):
                self.line.message(f"    | {line}")
            self.draw(force=True)

    def draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        k = int(30 * self.done / max(self.total, 1))
        running = " ".join(f"#{i + 1}:{t:.0f}s" for i, t in sorted(self.sim.items()))
        self.line.update(f"experiment [{'#' * k}{'.' * (30 - k)}] {self.done}/{self.total} runs, "
                         f"{time.monotonic() - self.t0:.0f} s wall; running {running}", force=force)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot experiment",
        description="The paper's experiment (section 7, Tables 1 and 2) in the simulator: every run starts "
                    "sim (lockstep), base, vision and anchoring as processes over Zenoh, P1 approaches the robot "
                    "and guides it around P2 (setup 2: P3-P5 stand too) out of the door. Prints per run and on "
                    "average the paper's columns beside its table, CLEAR-MOT and IDF1 against the ground truth, "
                    "update rates and latency; writes CSV, JSON and PNG plots to --out. Column definitions: "
                    "tools/eval/experiment.py's docstring.")
    p.add_argument("--setup", default="1", choices=("1", "2", "3", "both"),
                   help="1: P1, P2; 2: P1..P5; both (1 and 2); 3 (beyond the paper): P1 leaves through the door "
                        "for 10-20 s and comes back among P2..P4 who cross its way")
    p.add_argument("--runs", type=int, default=10, help="runs per setup (default 10)")
    p.add_argument("--seed", type=int, default=0, help="run k uses seed S + k (default 0)")
    p.add_argument("--active-search", choices=("on", "off", "both"), default="on",
                   help="active search for the person of interest when lost or contradicted (default on)")
    p.add_argument("--motion-model", default="random_walk",
                   help="random_walk (paper), constant_velocity (or random-walk, constant-velocity), or a comma "
                        "list to compare")
    p.add_argument("--max-duration", type=float, default=150.0, metavar="S", help="simulated seconds per run at most")
    p.add_argument("--camera-rate", type=float, default=3.1, metavar="HZ",
                   help="camera frame rate (default 3.1 Hz, the paper's face rate)")
    p.add_argument("--jobs", type=int, default=2, help="runs side by side (default 2, one per core)")
    p.add_argument("--out", type=Path, default=None, help="results folder (default experiment-results/ in the current directory; an installed "
                                                                 "wheel has no project folder to write into)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    setups = [1, 2] if args.setup == "both" else [int(args.setup)]
    searches = {"on": [True], "off": [False], "both": [False, True]}[args.active_search]
    models = [s.strip().replace("-", "_") for s in args.motion_model.split(",") if s.strip()]  # random-walk too
    for mm_ in models:
        if mm_ not in ("random_walk", "constant_velocity"):
            print(f"anchorbot experiment: unknown motion model {mm_!r}", file=sys.stderr)
            return 2
    out = args.out or Path("experiment-results")
    out.mkdir(parents=True, exist_ok=True)
    ident = enrol_people(out / "identities.npz", ["Anna", "Ben", "Clara", "David", "Eva"])
    variants = [(s, a, mo) for s in setups for a in searches for mo in models]
    cfgs = []
    for s, a, mo in variants:
        for k in range(args.runs):
            cfgs.append(RunConfig(s, args.seed + k, len(cfgs), a, mo, args.max_duration, args.camera_rate, ident,
                                  out / "logs" / f"setup{s}-{'as' if a else 'noas'}-{mo}-seed{args.seed + k}"))
    for c in cfgs:
        if not args.quiet:
            print(f"run {c.index + 1}: setup {c.setup}, seed {c.seed}, active search {'on' if c.active_search else 'off'}, "
                  f"{c.motion_model}", file=sys.stderr)
    prog = Progress(len(cfgs), args.max_duration, not args.quiet)
    t0 = time.monotonic()

    def one(c: RunConfig) -> dict:
        try:
            r = analyse(run_once(c, prog.tick), c)
        except Exception as exc:  # noqa: BLE001 - one broken run is a failed run, the others go on
            r = died_result(c, f"run raised {type(exc).__name__}: {exc}", None)
        r["_index"] = c.index
        prog.finish(r)
        return r

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(one, cfgs))
    wall = time.monotonic() - t0
    prog.line.close()
    summary: dict = {"wall_s": wall, "variants": []}
    texts = []
    for s, a, mo in variants:
        rs = [r for r in results if r["setup"] == s and r["active_search"] == a and r["motion_model"] == mo]
        texts.append(f"== active search {'on' if a else 'off'}, motion model {mo}\n" + table(s, rs))
        summary["variants"].append({"setup": s, "active_search": a, "motion_model": mo, "average": average(rs),
                                    "runs": [{k: v for k, v in r.items()
                                              if not k.startswith("_") and k not in ("aoi_timeline", "aoi_reasons")}
                                             for r in rs]})
        if not args.no_plots:
            for r in rs:
                plot_run(r, out / f"setup{s}-{'as' if a else 'noas'}-{mo}-seed{r['seed']}.png")
    if len(variants) > 1:
        texts.append(comparison(summary["variants"]))
    for r in results:
        if r.get("log"):
            texts.append(f"run setup {r['setup']} seed {r['seed']} failed: {r['failure']}\n"
                         + "\n".join(f"    | {ln}" for ln in r["log_tail"]))
    texts.append(f"{len(cfgs)} runs in {wall:.0f} s wall ({args.jobs} side by side)")
    fields = ["setup", "active_search", "motion_model", "seed", *COLUMNS, "failure", "ok", "mota", "motp_m",
              "id_switches", "idf1", "anchors_created", "p1_anchor_ids", "aoi_switches", "laser_hz", "faces_hz",
              "person_hz", "latency_scan_p50_ms", "latency_image_p50_ms", "sim_s", "wall_s", "log"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in results:
            w.writerow(r)
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    (out / "aoi_timelines.json").write_text(json.dumps(
        [{"setup": r["setup"], "seed": r["seed"], "aoi": r.get("aoi_timeline", []), "reasons": r.get("aoi_reasons", [])}
         for r in results], default=str))
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    else:
        print("\n\n".join(texts))
        print(f"results: {out}/results.csv, results.json, *.png")
    return 0


def comparison(variants: list[dict]) -> str:
    lines = ["Comparison (averages over successful runs; failures of all runs)",
             f"{'setup':>5} {'search':>6} {'model':>17} | {'fail':>4} " + " ".join(f"{h:>7}" for h in HEAD)
             + f" {'MOTA':>6} {'IDsw':>5} {'IDF1':>5}"]
    for v in variants:
        a = v["average"]
        lines.append(f"{v['setup']:>5} {'on' if v['active_search'] else 'off':>6} {v['motion_model']:>17} | "
                     f"{a['failures']:>4} " + " ".join(f"{_f(a.get(c), s if c != 'lost' else '.1f'):>7}"
                                                      for c, s in zip(COLUMNS, SPECS))
                     + f" {_f(a.get('mota'), '.3f'):>6} {_f(a.get('id_switches'), '.1f'):>5} {_f(a.get('idf1'), '.3f'):>5}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
