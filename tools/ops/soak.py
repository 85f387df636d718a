"""`anchorbot soak --minutes M`: `anchorbot up` with recording and the dashboard under a steady fuzz
load for M minutes, sampling every child's resident memory and the person anchors (issue 15, Bounds).

The run: `up` (simulated office, Unix-socket bus, its own robot name, CAN group and ports, so it runs
beside another `up`) with --record and --dashboard; this tool joins the same bus as a client and
sends, at --fuzz-hz, malformed payloads (garbage, truncated, not a map, another kind, wrong schema
version, unknown field, NaN/inf, a payload one byte past its kind's maximum) on every service's input
keys, plus valid-but-odd messages on the sensor and percept keys (stamps far outside the receiving
clock's window, the largest valid message, a JPEG that does not decode). Commands (op/*, cmd/*,
anchor/interest) get malformed payloads only: a valid command would rightly steer the robot.
Every --sample-s it reads VmRSS of each of up's descendants (/proc), the latest person anchors (P1
tracked: an anchor within 0.75 m of P1's true position on sim/truth, placed with the true robot
pose as tools/eval/experiment.py does), the fuzz rate and whether the dashboard answers.

Verdict (exit 0 when all hold, 1 otherwise, 2 on bad arguments):
- memory flat: per process, the mean RSS of the last 20 % of the samples after warm-up is within
  10 % of the mean of the first 20 %;
- no lost anchors: P1 was tracked, and once tracked never untracked for LOST_AFTER_S while within
  the find region (3 m, in front of the robot);
- every service stayed up: each child kept one pid the whole run (no restart) and up exited 0;
- rejects counted: for every fuzzed (service, key), its Health counts rejected + dropped at least
  the malformed payloads sent there.
Writes soak.png, soak.json, the recording and the logs to --out; progress on stderr.
"""
from __future__ import annotations

import argparse
import collections
import datetime
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np

import anchorbot
from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.angle import wrap_angle
from anchorbot.common.codec import CodecError, _to_wire, decode, encode, max_payload_bytes

SERVICES = ("sim", "base", "vision", "anchoring", "record", "dashboard")
#: input key -> the services that read it (tests/test_bad_input.py; base with drives and pan-tilt)
FUZZ_KEYS: dict[keys.Topic, tuple[str, ...]] = {
    keys.LASER_SCAN: ("base",), keys.ANCHOR_OF_INTEREST: ("base", "vision"), keys.PAN_TILT_COMMAND: ("base",),
    keys.LEG_PERCEPTS: ("anchoring",), keys.FACE_PERCEPTS: ("anchoring",), keys.ODOMETRY: ("anchoring",),
    keys.PAN_TILT_STATE: ("anchoring", "vision"), keys.INTEREST_COMMAND: ("anchoring",),
    keys.CAMERA_IMAGE: ("vision",), keys.ENROL_COMMAND: ("vision",), keys.PERSON_ANCHORS: ("vision",),
}
#: keys that also get valid messages with odd stamps or sizes (never commands, never anchors: this
#: tool and the dashboard read anchor/persons)
ODD_KEYS = (keys.LASER_SCAN, keys.LEG_PERCEPTS, keys.FACE_PERCEPTS, keys.ODOMETRY, keys.PAN_TILT_STATE,
            keys.CAMERA_IMAGE)
MATCH_RADIUS_M = 0.75   # an anchor this close to P1's true position tracks P1 (tools/eval/experiment.py)
FIND_RANGE_M = 3.0      # the paper's find region: P1 should be tracked when this close and in front
LOST_AFTER_S = 2.0      # P1 untracked this long within the find region: lost
FLAT_TOLERANCE = 0.10   # last 20 % vs first 20 % after warm-up
WINDOW_FRACTION = 0.20
S = 10**9


# ---------------------------------------------------------------- the fuzz load

COV = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
LEG = m.LegPercept(bearing_rad=0.1, range_m=1.2, is_pair=True, x_m=1.19, y_m=0.12, covariance=COV)
FACE = m.FacePercept(bearing_rad=0.1, distance_m=1.5, height_m=1.7, box_px=(10, 10, 30, 36),
                     identity=(m.IdentityScore(name="unknown", probability=1.0),))
PERSON = m.PersonAnchor(anchor_id=1, x_m=1.0, y_m=0.0, covariance=COV, bearing_rad=0.0, distance_m=1.0,
                        grounded=True, legs_grounded=True, face_grounded=False)


def template(cls: type[m.Message], stamp_ns: int, large: bool = False) -> m.Message:
    """A valid message of `cls` (large: its arrays at their bounds) that shows nobody new: the scan
    sees nothing, the odometry and the camera head stand still."""
    if cls is m.LaserScan:
        n = m.MAX_BEAMS if large else 361
        return m.LaserScan(stamp_ns=stamp_ns, angle_min_rad=-math.pi / 2, angle_increment_rad=math.pi / (n - 1),
                           range_max_m=8.0, ranges_m=np.full(n, 8.0, np.float32))
    if cls is m.Odometry:
        return m.Odometry(stamp_ns=stamp_ns, x_m=0.0, y_m=0.0, yaw_rad=0.0)
    if cls is m.PanTiltState:
        return m.PanTiltState(stamp_ns=stamp_ns, pan_rad=0.0, tilt_rad=0.0)
    if cls is m.CameraImage:
        return m.CameraImage(stamp_ns=stamp_ns, width_px=4, height_px=4, jpeg=b"\xff\xd8\xff\xe0garbage")
    if cls is m.PanTiltCommand:
        return m.PanTiltCommand(stamp_ns=stamp_ns, pan_rad=0.1, tilt_rad=0.0)
    if cls is m.InterestCommand:
        return m.InterestCommand(stamp_ns=stamp_ns, description="nearest")
    if cls is m.EnrolCommand:
        return m.EnrolCommand(stamp_ns=stamp_ns, name="Soak")
    if cls is m.LegPercepts:
        return m.LegPercepts(stamp_ns=stamp_ns, percepts=(LEG,) * (m.MAX_LEG_PERCEPTS if large else 1))
    if cls is m.FacePercepts:
        return m.FacePercepts(stamp_ns=stamp_ns, percepts=(FACE,) * (m.MAX_FACES if large else 1))
    if cls is m.AnchorOfInterest:
        return m.AnchorOfInterest(stamp_ns=stamp_ns, anchor_id=1)
    if cls is m.PersonAnchors:
        return m.PersonAnchors(stamp_ns=stamp_ns, anchors=(PERSON,))
    raise ValueError(f"no template for {cls.__name__}")


MALFORMED = ("garbage", "truncated", "not_a_map", "wrong_kind", "version", "unknown_field", "nan", "oversize")


def _floats(obj, path=()):
    """Paths of the float fields of a wire dict (into nested maps and lists' first items)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _floats(v, path + (k,))
    elif isinstance(obj, list) and obj:
        yield from _floats(obj[0], path + (0,))
    elif isinstance(obj, float):
        yield path


def malformed(cls: type[m.Message], kind: str, rng: np.random.Generator, now_ns: int) -> bytes:
    """A payload of `kind` for a key carrying `cls` that the codec must refuse."""
    valid = encode(template(cls, now_ns))
    if kind == "garbage":
        return rng.bytes(int(rng.integers(1, 300)))
    if kind == "truncated":
        return valid[:int(rng.integers(1, len(valid)))]
    if kind == "not_a_map":
        return msgpack.packb([[1, 2], 3, "laser", None, b"\x00", 1.5][int(rng.integers(0, 6))])
    if kind == "oversize":  # a msgpack map header, then one byte past the kind's maximum
        return b"\x83" + bytes(max_payload_bytes(cls))
    wire = {"v": m.SCHEMA_VERSION, "t": cls.kind, "d": _to_wire(template(cls, now_ns))}
    if kind == "wrong_kind":
        others = [c for c in (m.Odometry, m.PanTiltState, m.LegPercepts, m.InterestCommand) if c is not cls]
        return encode(template(others[int(rng.integers(0, len(others)))], now_ns))
    if kind == "version":
        wire["v"] = [0, 2, "1", None][int(rng.integers(0, 4))]
    elif kind == "unknown_field":
        wire["d"]["bogus_field"] = int(rng.integers(0, 100))
    elif kind == "nan":
        paths = list(_floats(wire["d"]))
        if not paths:  # no float field: a string where the stamp belongs
            wire["d"]["stamp_ns"] = "now"
        else:
            obj = wire["d"]
            path = paths[int(rng.integers(0, len(paths)))]
            for p in path[:-1]:
                obj = obj[p]
            obj[path[-1]] = [math.nan, math.inf, -math.inf][int(rng.integers(0, 3))]
    return msgpack.packb(wire, use_bin_type=True)


def odd(cls: type[m.Message], rng: np.random.Generator, now_ns: int) -> tuple[str, bytes]:
    """A valid message no service should act on: stamped far outside any receiving clock's window,
    or the largest valid one (stale), or (camera) a JPEG that does not decode."""
    if cls is m.CameraImage and rng.random() < 0.5:
        return "bad_jpeg", encode(m.CameraImage(stamp_ns=now_ns, width_px=64, height_px=48,
                                                jpeg=b"\xff\xd8" + rng.bytes(4000)))
    stamps = {"future_60s": now_ns + 60 * S, "future_10y": now_ns + 10 * 365 * 86400 * S,
              "stamp_max": 2**64 - 1, "past_1h": now_ns - 3600 * S, "stamp_1": 1}
    name = list(stamps)[int(rng.integers(0, len(stamps)))]
    large = cls in (m.LaserScan, m.LegPercepts, m.FacePercepts) and rng.random() < 0.3
    return ("largest_" if large else "") + name, encode(template(cls, stamps[name], large))


def _decodes(payload: bytes, cls: type[m.Message]) -> bool:
    try:
        decode(payload, cls)
    except CodecError:
        return False
    return True


@dataclass
class FuzzLoad:
    """Which payload goes where, message by message: key round robin, one in OVERSIZE_EVERY one byte
    past its kind's maximum, one in ODD_EVERY valid-but-odd (where allowed), the rest malformed."""

    robot: str
    seed: int = 0
    oversize_every: int = 20
    odd_every: int = 8
    i: int = 0
    sent: collections.Counter = field(default_factory=collections.Counter)       # key -> payloads
    malformed_sent: collections.Counter = field(default_factory=collections.Counter)  # key -> must be rejected
    #: (service, key) -> malformed payloads sent while the service was up (its Health seen)
    malformed_to: collections.Counter = field(default_factory=collections.Counter)
    kinds: collections.Counter = field(default_factory=collections.Counter)
    bytes_sent: int = 0

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)
        self.topics = list(FUZZ_KEYS)

    def next(self, now_ns: int, services_up: frozenset[str] | set[str] = frozenset()) -> tuple[str, bytes]:
        """The next (key, payload); services_up: the services that are listening now."""
        topic = self.topics[self.i % len(self.topics)]
        turn = self.i // len(self.topics)
        self.i += 1
        key = topic.key(self.robot)
        if turn % self.oversize_every == self.oversize_every - 1:
            kind, payload = "oversize", malformed(topic.message, "oversize", self.rng, now_ns)
        elif turn % self.odd_every == self.odd_every - 1 and topic in ODD_KEYS:
            kind, payload = odd(topic.message, self.rng, now_ns)
        else:
            kind = MALFORMED[int(self.rng.integers(0, len(MALFORMED) - 1))]  # oversize has its own turn
            payload = malformed(topic.message, kind, self.rng, now_ns)
        if kind in MALFORMED and kind != "oversize" and _decodes(payload, topic.message):
            if topic in ODD_KEYS:  # a float field that takes NaN: valid after all
                kind = kind + "_valid"
            else:  # never a valid command
                kind, payload = "garbage", self.rng.bytes(int(self.rng.integers(1, 300)))
        self.sent[key] += 1
        if kind in MALFORMED:
            self.malformed_sent[key] += 1
            for service in FUZZ_KEYS[topic]:
                if service in services_up:
                    self.malformed_to[(service, key)] += 1
        self.kinds[kind] += 1
        self.bytes_sent += len(payload)
        return key, payload


def publish_blocking(transport, key: str, payload: bytes) -> None:
    """Publish with Zenoh's BLOCK congestion control (a plain Transport: its publish): a fuzz message
    queued behind an oversize payload must wait, not be dropped here where no service can count it.
    Without Zenoh's shared memory (common/transport.py) an 8 MB payload really crosses the socket,
    and the default DROP lost the next 1-2 % of the fuzz (the keys after camera/image)."""
    session = getattr(transport, "session", None)
    if session is None:
        transport.publish(key, payload)
        return
    import zenoh
    session.put(key, bytes(payload), congestion_control=zenoh.CongestionControl.BLOCK)


# ---------------------------------------------------------------- what is sampled

def rss_mb(pid: int) -> float | None:
    """VmRSS of a process in MB (None: it is gone, or a kernel thread)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError):
        return None
    return None


def descendants(root: int) -> list[int]:
    """Every live descendant of pid root (from /proc/*/stat parent pids)."""
    children = collections.defaultdict(list)
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children[ppid].append(int(entry.name))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), ()):
            out.append(c)
            todo.append(c)
    return out


def process_name(pid: int) -> str | None:
    """'base' for python -m anchorbot.services.base, 'record' for anchorbot.tools.ops.record, 'up' for anchorbot.tools.cli up; None for
    the launcher wrapper before its exec and for what is unreadable."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "-m" in argv[:-1]:
        module = argv[argv.index("-m") + 1]
        if module == "anchorbot.tools.ops.launcher":
            return None
        if module == "anchorbot.tools.cli":
            rest = argv[argv.index("-m") + 2:]
            return rest[0] if rest else "cli"
        return module.rsplit(".", 1)[-1] if module.startswith(("anchorbot.services.", "anchorbot.tools.")) else module
    return Path(argv[0]).name if argv and argv[0] else None


def _cmdline(pid: int) -> bytes | None:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None


def _parent(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds a process has used (/proc/<pid>/stat utime, stime)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def children_rss(up_pid: int) -> dict[str, tuple[int, float, float | None]]:
    """name -> (pid, RSS MB, CPU s) of up and its descendants (a second process of one name: 'name.1').
    A fork not yet exec'd (its command line still its parent's) is not a process of its own yet."""
    out: dict[str, tuple[int, float]] = {}
    for pid in [up_pid] + descendants(up_pid):
        name = "up" if pid == up_pid else process_name(pid)
        rss = rss_mb(pid)
        if name is None or rss is None:
            continue
        if pid != up_pid and _cmdline(pid) == _cmdline(_parent(pid) or 0):
            continue
        unique, k = name, 0
        while unique in out:
            k += 1
            unique = f"{name}.{k}"
        out[unique] = (pid, rss, cpu_s(pid))
    return out


def anchor_world(a: m.PersonAnchor, g: m.GroundTruth) -> tuple[float, float]:
    """An anchor placed in the world with the true robot pose (as tools/eval/experiment.py does)."""
    ang = g.robot_yaw_rad + a.bearing_rad
    return g.robot_x_m + a.distance_m * math.cos(ang), g.robot_y_m + a.distance_m * math.sin(ang)


def p1_status(anchors: m.PersonAnchors, g: m.GroundTruth) -> tuple[bool, bool, int | None, float | None]:
    """(P1 tracked, P1 in the find region, the anchor id tracking P1, P1's distance to the robot)."""
    p1 = next((p for p in g.people if p.person_id == "P1"), None)
    if p1 is None:
        return False, False, None, None
    dx, dy = p1.x_m - g.robot_x_m, p1.y_m - g.robot_y_m
    dist = math.hypot(dx, dy)
    rel = wrap_angle(math.atan2(dy, dx) - g.robot_yaw_rad)
    in_region = dist <= FIND_RANGE_M and abs(rel) <= math.pi / 2
    best, best_d = None, MATCH_RADIUS_M
    for a in anchors.anchors:
        if not a.grounded:
            continue
        x, y = anchor_world(a, g)
        d = math.hypot(x - p1.x_m, y - p1.y_m)
        if d <= best_d:
            best, best_d = a.anchor_id, d
    return best is not None, in_region, best, dist


class BusWatch:
    """The soak's view of the bus: the newest Health per service, truth, and P1's status per anchors
    message (filled by transport threads)."""

    def __init__(self, robot: str, clock_ns=time.time_ns):
        self.robot, self.clock_ns = robot, clock_ns
        self.lock = threading.Lock()
        self.health: dict[str, m.Health] = {}
        self.health_states: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        self.truth: collections.deque = collections.deque(maxlen=100)
        self.anchor_log: list[tuple[float, int, tuple[int, ...], bool, bool, int | None]] = []
        self.t0 = time.monotonic()
        self.ignored_anchors = 0
        self.sim_lag_s: float | None = None  # how far the simulator's stamps are behind this clock

    def on_health(self, key: str, payload: bytes) -> None:
        try:
            h = decode(payload, m.Health, key)
        except CodecError:
            return
        with self.lock:
            self.health[h.service] = h
            self.health_states[h.service][h.state] += 1

    def on_truth(self, key: str, payload: bytes) -> None:
        try:
            g = decode(payload, m.GroundTruth, key)
        except CodecError:
            return
        lag_s = (self.clock_ns() - g.stamp_ns) / S
        with self.lock:
            self.truth.append(g)
            self.sim_lag_s = lag_s

    def on_anchors(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload, m.PersonAnchors, key)
        except CodecError:
            return  # the fuzz load's
        now = self.clock_ns()
        with self.lock:
            if abs(now - msg.stamp_ns) > 600 * S or not self.truth:  # not on this clock: the fuzz load's
                self.ignored_anchors += 1
                return
            g = min(self.truth, key=lambda t: abs(t.stamp_ns - msg.stamp_ns))
            tracked, in_region, aid, _ = p1_status(msg, g)
            self.anchor_log.append((time.monotonic() - self.t0, len(msg.anchors),
                                    tuple(a.anchor_id for a in msg.anchors), tracked, in_region, aid))


# ---------------------------------------------------------------- the verdict (pure)

def memory_verdict(times_s: list[float], rss: dict[str, list[float | None]], warmup_end_s: float) -> dict:
    """Per process: mean RSS of the first and last WINDOW_FRACTION of the samples after warm-up, the
    ratio, and whether it is within FLAT_TOLERANCE."""
    out = {}
    idx = [i for i, t in enumerate(times_s) if t >= warmup_end_s]
    for name, series in rss.items():
        vals = [(times_s[i], series[i]) for i in idx if series[i] is not None]
        if len(vals) < 2:
            out[name] = {"samples": len(vals), "flat": None}
            continue
        n = max(1, int(round(len(vals) * WINDOW_FRACTION)))
        first = float(np.mean([v for _, v in vals[:n]]))
        last = float(np.mean([v for _, v in vals[-n:]]))
        ratio = last / first if first > 0 else math.inf
        out[name] = {"samples": len(vals), "window_samples": n, "first_mb": round(first, 1), "last_mb": round(last, 1),
                     "ratio": round(ratio, 3), "peak_mb": round(max(v for _, v in vals), 1),
                     "flat": abs(ratio - 1.0) <= FLAT_TOLERANCE}
    return out


def cpu_percent(samples: list[dict], from_s: float) -> dict[str, float]:
    """Mean CPU use per process (% of one core) from the first sample after from_s to the last,
    for the processes that kept their pid."""
    after = [s for s in samples if s["t_s"] >= from_s and "cpu_s" in s]
    if len(after) < 2:
        return {}
    a, b = after[0], after[-1]
    dt = b["t_s"] - a["t_s"]
    return {n: round(100 * (b["cpu_s"][n] - a["cpu_s"][n]) / dt, 1) for n in sorted(b["cpu_s"])
            if n in a["cpu_s"] and a["pids"].get(n) == b["pids"].get(n) and dt > 0}


def anchor_verdict(log: list[tuple], end_s: float) -> dict:
    """P1 tracked at all, and once tracked, the longest stretch untracked while in the find region."""
    first = next((t for t, _, _, tracked, _, _ in log if tracked), None)
    out = {"anchor_messages": len(log), "p1_first_tracked_s": None if first is None else round(first, 1)}
    if first is None:
        return {**out, "p1_tracked": False, "lost": None, "reason": "P1 was never tracked"}
    after = [row for row in log if row[0] >= first]
    tracked = sum(1 for row in after if row[3])
    in_region = [row for row in after if row[4]]
    longest, lost_at, since = 0.0, [], None
    for t, _, _, is_tracked, region, _ in after + [(end_s, 0, (), True, True, None)]:
        if is_tracked or not region:
            if since is not None:
                gap = t - since
                longest = max(longest, gap)
                if gap >= LOST_AFTER_S:
                    lost_at.append((round(since, 1), round(gap, 1)))
                since = None
        elif since is None:
            since = t
    ids = sorted({row[5] for row in after if row[5] is not None})
    return {**out, "p1_tracked": True, "tracked_fraction": round(tracked / len(after), 3),
            "tracked_fraction_in_region": round(sum(1 for r in in_region if r[3]) / len(in_region), 3) if in_region else None,
            "longest_gap_in_region_s": round(longest, 2), "lost": lost_at, "p1_anchor_ids": ids,
            "max_anchors": max(row[1] for row in log)}


def rejects_verdict(health: dict[str, m.Health], malformed_to: dict[tuple[str, str], int],
                    sent: dict[str, int]) -> list[dict]:
    """Per fuzzed (service, key): sent, of which malformed while the service listened, and the
    service's rejected/dropped/handled (rejected also counts valid messages refused: stamps outside
    the window, JPEGs that do not decode, real percepts that arrived too late)."""
    rows = []
    for topic, services in FUZZ_KEYS.items():
        for service in services:
            key = next((k for k in sent if k.endswith("/" + topic.suffix)), None)
            if key is None:
                continue
            h = health.get(service)
            rej = h.rejected.get(key, 0) if h else None
            drop = h.dropped.get(key, 0) if h else None
            bad = malformed_to.get((service, key), 0)
            rows.append({"service": service, "key": topic.suffix, "sent": sent[key], "malformed": bad,
                         "rejected": rej, "dropped": drop, "handled": h.handled.get(key, 0) if h else None,
                         "counted": h is not None and rej + drop >= bad})
    return rows


# ---------------------------------------------------------------- the plot

def plot(path: Path, samples: list[dict], memory: dict, warmup_end_s: float, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["t_s"] for s in samples]) / 60.0
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(10, 9), sharex=True,
                                        gridspec_kw={"height_ratios": [3, 1.6, 1.2]})
    names = sorted({n for s in samples for n in s["rss_mb"]})
    for name in names:
        y = [s["rss_mb"].get(name, np.nan) for s in samples]
        v = memory.get(name, {})
        label = name + (f" ({v['first_mb']:.0f} -> {v['last_mb']:.0f} MB)" if v.get("first_mb") else "")
        ax1.plot(t, y, label=label, lw=1.4)
    ax1.axvspan(0, warmup_end_s / 60.0, color="0.9", label="warm-up (not judged)")
    after = t[t >= warmup_end_s / 60.0]
    if len(after) >= 2:  # the windows compared: first and last 20 % of the samples after warm-up
        n = max(1, int(round(len(after) * WINDOW_FRACTION)))
        ax1.axvspan(after[0], after[n - 1], color="C2", alpha=0.08, label="first / last 20 %")
        ax1.axvspan(after[-n], after[-1], color="C2", alpha=0.08)
    ax1.set_ylabel("resident memory (MB)")
    ax1.legend(fontsize=8, ncol=2, loc="upper left")
    ax1.set_title(title, fontsize=10)
    ax1.grid(alpha=0.3)
    ax2.step(t, [s["anchors"] for s in samples], where="post", label="person anchors (newest)", color="C0")
    tracked = np.array([s["p1_tracked_fraction"] if s["p1_tracked_fraction"] is not None else np.nan
                        for s in samples])
    ax2.step(t, tracked, where="post", label="P1 tracked (fraction of anchor messages)", color="C2")
    lag = [s.get("sim_lag_s") for s in samples]
    if any(v is not None for v in lag):
        ax2b = ax2.twinx()
        ax2b.plot(t, [np.nan if v is None else v for v in lag], color="C4", ls="--", lw=1,
                  label="sim stamps behind the wall clock (s)")
        ax2b.set_ylabel("sim lag (s)")
        ax2b.legend(fontsize=8, loc="upper right")
    ax2.set_ylabel("anchors / P1")
    ax2.set_ylim(-0.1, max([s["anchors"] for s in samples] + [1]) + 0.5)
    ax2.legend(fontsize=8, loc="upper left")
    ax2.grid(alpha=0.3)
    ax3.step(t, [s["fuzz_hz"] for s in samples], where="post", label="fuzz messages/s", color="C3")
    ax3b = ax3.twinx()
    ax3b.step(t, [s["fuzz_mbps"] for s in samples], where="post", label="fuzz MB/s", color="C1", alpha=0.6)
    ax3b.set_ylabel("MB/s")
    ax3.set_ylabel("messages/s")
    ax3.set_xlabel("minutes since up started")
    ax3.legend(fontsize=8, loc="upper left")
    ax3b.legend(fontsize=8, loc="upper right")
    ax3.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------- the run

def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot soak",
        description="Run anchorbot up (simulated office, recording, dashboard) under a steady fuzz load for "
                    "--minutes, sample every child's resident memory and the person anchors, write soak.png "
                    "and soak.json, print a verdict (memory flat, P1 tracked throughout, every service stayed "
                    "up, rejects counted per key). Exit 0: good, 1: not, 2: bad arguments.")
    p.add_argument("--minutes", type=float, required=True, help="length of the run, start-up included (0.2 .. 1440)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: a new soak-<stamp> under the temp dir)")
    p.add_argument("--fuzz-hz", type=float, default=20.0, help="fuzz messages per second, all keys together (0 .. 500)")
    p.add_argument("--sample-s", type=float, default=2.0, help="sampling period (0.5 .. 60 s)")
    p.add_argument("--warmup-s", type=float, default=None,
                   help="seconds after the fuzz starts that the memory verdict ignores (default min(60, 20 %% of the run))")
    p.add_argument("--setup", type=int, choices=(1, 2), default=1, help="the paper's setup (default 1)")
    p.add_argument("--seed", type=int, default=0, help="world seed and fuzz seed (default 0)")
    p.add_argument("--no-vision", action="store_true", help="legs only")
    return p


def check_args(args: argparse.Namespace) -> str | None:
    if not (math.isfinite(args.minutes) and 0.2 <= args.minutes <= 1440):
        return "--minutes must be in [0.2, 1440]"
    if not (math.isfinite(args.fuzz_hz) and 0 <= args.fuzz_hz <= 500):
        return "--fuzz-hz must be in [0, 500]"
    if not (math.isfinite(args.sample_s) and 0.5 <= args.sample_s <= 60):
        return "--sample-s must be in [0.5, 60]"
    if args.warmup_s is not None and not (math.isfinite(args.warmup_s) and 0 <= args.warmup_s < args.minutes * 60):
        return "--warmup-s must be in [0, the run's length)"
    if args.seed < 0:
        return "--seed must be >= 0"
    return None


def say(text: str) -> None:
    try:
        print(text, file=sys.stderr, flush=True)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    problem = check_args(args)
    if problem:
        say(f"anchorbot soak: {problem}")
        return 2
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out or Path(tempfile.gettempdir()) / f"soak-{stamp}-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / ".write-test").write_text("")
        (out / ".write-test").unlink()
    except OSError as exc:
        say(f"anchorbot soak: cannot write to --out {out}: {exc.strerror or exc}")
        return 2
    return Soak(args, out.resolve()).run()


class Soak:
    """One soak run: up as a child, the fuzz load and the sampler as threads of this process."""

    def __init__(self, args: argparse.Namespace, out: Path):
        self.args, self.out = args, out
        self.robot = f"soak{os.getpid()}"
        self.duration_s = args.minutes * 60.0
        self.stop = threading.Event()
        self.fuzz = FuzzLoad(self.robot, seed=args.seed)
        self.fuzz_lock = threading.Lock()
        self.fuzz_window: tuple[float, float] | None = None  # (start, end) in run seconds
        self.watch = BusWatch(self.robot)
        self.samples: list[dict] = []
        self.pids: dict[str, set[int]] = collections.defaultdict(set)
        self.dashboard_port = free_port()
        self.dashboard_polls = collections.Counter()
        self.sampled_until = 0.0

    def env(self) -> dict[str, str]:
        can, visca = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
        group = f"239.74.{os.getpid() % 200 + 20}.{(os.getpid() // 200) % 250 + 1}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("ANCHORBOT_") or k == "ANCHORBOT_CONFIG"}
        env.update(ANCHORBOT_ROBOT__NAME=self.robot, PYTHONPATH=anchorbot.IMPORT_ROOT,
                   ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
                   ANCHORBOT_SIM__CAN_CHANNEL=group, ANCHORBOT_BASE__CAN__CHANNEL=group,
                   ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
                   ANCHORBOT_VISION__IDENTITIES_FILE=str(self.out / "identities.npz"))
        return env

    def run(self) -> int:
        a = self.args
        up_cmd = [sys.executable, "-m", "anchorbot.tools.cli", "up", "--setup", str(a.setup), "--seed", str(a.seed),
                  "--record", str(self.out / "soak.mcap"), "--dashboard", "--dashboard-port", str(self.dashboard_port),
                  "--headless", "--period", "5", "--duration", str(self.duration_s + 60),
                  "--log-dir", str(self.out / "logs")] + (["--no-vision"] if a.no_vision else [])
        say(f"anchorbot soak: {a.minutes:g} min of up (robot {self.robot!r}, dashboard http://127.0.0.1:"
            f"{self.dashboard_port}/), fuzz {a.fuzz_hz:g} msg/s; output in {self.out}")
        up_log = open(self.out / "up.log", "wb")
        t0 = time.monotonic()
        self.t0 = t0
        self.watch.t0 = t0
        up = subprocess.Popen(up_cmd, cwd=anchorbot.IMPORT_ROOT, env=self.env(), stdout=up_log, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL)
        previous = {s: signal.signal(s, lambda *_: self.stop.set()) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        transport = None
        threads = []
        interrupted = False
        try:
            transport = self.connect(up, t0)
            if transport is not None:
                for target, name in ((self.fuzz_loop, "fuzz"), ):
                    th = threading.Thread(target=target, args=(transport,), name=name, daemon=True)
                    th.start()
                    threads.append(th)
            self.sample_loop(up)
            self.sampled_until = time.monotonic() - t0
            interrupted = self.stop.is_set() and time.monotonic() - t0 < self.duration_s - 1
        finally:
            self.stop.set()
            for th in threads:
                th.join(10)
            up_code = self.stop_up(up)
            up_log.close()
            if transport is not None:
                transport.close()
            for s, h in previous.items():
                signal.signal(s, h)
        return self.report(up_code, time.monotonic() - t0, interrupted, transport is not None)

    def connect(self, up: subprocess.Popen, t0: float):
        """A client session on up's Unix-socket bus, once the socket exists (None: up ended first)."""
        from anchorbot.common.transport import TransportError, ZenohTransport
        from anchorbot.tools.ops import local_bus
        deadline = t0 + min(90.0, self.duration_s)
        while not self.stop.is_set() and time.monotonic() < deadline and up.poll() is None:
            try:
                endpoint = local_bus.find(self.robot)
            except OSError:
                endpoint = None
            if endpoint is not None:
                try:
                    t = ZenohTransport(mode="client", connect=[endpoint])
                except TransportError:
                    time.sleep(0.2)
                    continue
                t.subscribe(keys.robot_prefix(self.robot) + "/health/status/*", self.watch.on_health)
                t.subscribe(keys.GROUND_TRUTH.key(self.robot), self.watch.on_truth)
                t.subscribe(keys.PERSON_ANCHORS.key(self.robot), self.watch.on_anchors)
                say(f"anchorbot soak: on the bus ({endpoint}) after {time.monotonic() - t0:.1f} s")
                return t
            time.sleep(0.2)
        say("anchorbot soak: up's bus never appeared" + (f" (up exited {up.returncode})" if up.poll() is not None else ""))
        return None

    def fuzz_loop(self, transport) -> None:
        """Wait for the fuzzed services' Health, then send at --fuzz-hz until SETTLE_S before the end."""
        settle_s = min(5.0, 0.1 * self.duration_s)
        needed = {s for services in FUZZ_KEYS.values() for s in services}
        if self.args.no_vision:
            needed.discard("vision")
        while not self.stop.is_set():
            with self.watch.lock:
                if needed <= set(self.watch.health):
                    break
            if time.monotonic() - self.t0 > self.duration_s * 0.5:
                say(f"anchorbot soak: no health from {', '.join(sorted(needed - set(self.watch.health)))} by "
                    "half time; fuzzing anyway")
                break
            self.stop.wait(0.2)
        start = time.monotonic()
        end_at = self.t0 + self.duration_s - settle_s
        with self.fuzz_lock:
            self.fuzz_window = (start - self.t0, end_at - self.t0)
        say(f"anchorbot soak: fuzzing from {start - self.t0:.1f} s")
        if self.args.fuzz_hz <= 0:
            return
        period, k = 1.0 / self.args.fuzz_hz, 0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= end_at:
                break
            due = start + k * period
            if due > now:
                self.stop.wait(due - now)
                continue
            if now - due > 1.0:  # far behind (a loaded machine): never burst to catch up
                start, k = now, 0
            with self.watch.lock:
                listening = set(self.watch.health)
            with self.fuzz_lock:
                key, payload = self.fuzz.next(time.time_ns(), listening)
            try:
                publish_blocking(transport, key, payload)
            except Exception as exc:  # the session closed under us at the end
                say(f"anchorbot soak: fuzz stopped: {exc}")
                break
            k += 1

    def sample_loop(self, up: subprocess.Popen) -> None:
        next_at, last_progress = self.t0, self.t0
        last_sent, last_bytes, last_log = 0, 0, 0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - self.t0 >= self.duration_s or up.poll() is not None:
                break
            if now < next_at:
                self.stop.wait(min(next_at - now, 0.5))
                continue
            next_at += self.args.sample_s
            procs = children_rss(up.pid)
            for name, (pid, _, _) in procs.items():
                self.pids[name].add(pid)
            with self.fuzz_lock:
                sent, nbytes = sum(self.fuzz.sent.values()), self.fuzz.bytes_sent
            with self.watch.lock:
                rows = self.watch.anchor_log[last_log:]
                last_log = len(self.watch.anchor_log)
                newest = self.watch.anchor_log[-1] if self.watch.anchor_log else None
                sim_lag = self.watch.sim_lag_s
            dt = self.samples and (now - self.t0 - self.samples[-1]["t_s"]) or self.args.sample_s
            sample = {"t_s": round(now - self.t0, 2), "rss_mb": {n: round(r, 1) for n, (_, r, _) in procs.items()},
                      "pids": {n: p for n, (p, _, _) in procs.items()},
                      "cpu_s": {n: c for n, (_, _, c) in procs.items() if c is not None},
                      "anchors": newest[1] if newest else 0, "anchor_ids": list(newest[2]) if newest else [],
                      "p1_tracked_fraction": (sum(r[3] for r in rows) / len(rows)) if rows else None,
                      "anchor_messages": len(rows), "sim_lag_s": None if sim_lag is None else round(sim_lag, 3),
                      "fuzz_hz": round((sent - last_sent) / dt, 2), "fuzz_mbps": round((nbytes - last_bytes) / dt / 1e6, 3),
                      "dashboard_ok": self.poll_dashboard()}
            last_sent, last_bytes = sent, nbytes
            self.samples.append(sample)
            if now - last_progress >= 15 or len(self.samples) == 1:
                last_progress = now
                rss = " ".join(f"{n} {r:.0f}" for n, (_, r, _) in sorted(procs.items()))
                p1 = sample["p1_tracked_fraction"]
                lag = "-" if sim_lag is None else f"{sim_lag:.1f} s"
                say(f"[{now - self.t0:6.0f}/{self.duration_s:.0f} s] RSS MB: {rss or '-'} | anchors {sample['anchors']} "
                    f"P1 {'-' if p1 is None else f'{p1:.0%}'} (sim lag {lag}) | fuzz {sample['fuzz_hz']:.0f}/s, {sent} sent")

    def poll_dashboard(self) -> bool | None:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.dashboard_port}/stats.json", timeout=2) as r:
                ok = r.status == 200 and isinstance(json.loads(r.read()), dict)
        except (OSError, ValueError):
            ok = False
        if ok or self.dashboard_polls["ok"]:  # while it starts it cannot answer yet
            self.dashboard_polls["ok" if ok else "failed"] += 1
        return ok

    def stop_up(self, up: subprocess.Popen) -> int | None:
        """SIGTERM up (it stops its children in order); SIGKILL after 40 s (the children then die
        by their death signal)."""
        t = time.monotonic()
        if up.poll() is None:
            say(f"anchorbot soak: {t - self.t0:.0f} s: stopping up")
            up.send_signal(signal.SIGTERM)
        try:
            code = up.wait(40)
            say(f"anchorbot soak: up stopped in {time.monotonic() - t:.1f} s (exit {code})")
            return code
        except subprocess.TimeoutExpired:
            say("anchorbot soak: up did not stop within 40 s; killing it")
            up.kill()
            up.wait()
            return None

    def report(self, up_code: int | None, ran_s: float, interrupted: bool, on_bus: bool) -> int:
        with self.watch.lock:
            health = dict(self.watch.health)
            states = {k: dict(v) for k, v in self.watch.health_states.items()}
            log = [row for row in self.watch.anchor_log if row[0] <= self.sampled_until]
            ignored = self.watch.ignored_anchors
        fuzz_start = self.fuzz_window[0] if self.fuzz_window else 0.0
        warmup = self.args.warmup_s if self.args.warmup_s is not None else min(60.0, 0.2 * self.duration_s)
        warmup_end = fuzz_start + warmup
        times = [s["t_s"] for s in self.samples]
        names = sorted({n for s in self.samples for n in s["rss_mb"]})
        rss = {n: [s["rss_mb"].get(n) for s in self.samples] for n in names}
        memory = memory_verdict(times, rss, warmup_end)
        anchors = anchor_verdict(log, self.sampled_until)
        rejects = rejects_verdict(health, self.fuzz.malformed_to, self.fuzz.sent)
        expected = list(SERVICES) if not self.args.no_vision else [s for s in SERVICES if s != "vision"]
        up_text = (self.out / "up.log").read_text(errors="replace")
        down_lines = [ln for ln in up_text.splitlines() if " DOWN" in ln and "anchorbot up:" in ln]
        first_full = next((i for i, s in enumerate(self.samples) if set(expected) <= set(s["rss_mb"])), None)
        missing = {n: sum(1 for s in self.samples[first_full:] if n not in s["rss_mb"]) for n in expected} \
            if first_full is not None else {n: None for n in expected}
        stop_lines = [ln for ln in up_text.splitlines() if "while stopping" in ln]
        services_up = (first_full is not None and all(len(self.pids.get(n, ())) == 1 for n in expected)
                       and not any(missing.values()) and not down_lines
                       and self.sampled_until >= self.duration_s - self.args.sample_s)  # up did not end early
        checks = {
            "memory_flat": bool(memory) and all(v["flat"] for v in memory.values() if v["flat"] is not None)
                           and any(v["flat"] is not None for v in memory.values()),
            "no_lost_anchors": anchors["p1_tracked"] and not anchors["lost"],
            "services_stayed_up": services_up,
            "rejects_counted": on_bus and bool(rejects) and all(r["counted"] for r in rejects),
        }
        good = all(checks.values()) and not interrupted
        summary = {
            "verdict": "good" if good else "bad", "checks": checks, "interrupted": interrupted,
            "minutes": self.args.minutes, "ran_s": round(ran_s, 1), "robot": self.robot, "up_exit_code": up_code,
            "fuzz": {"hz": self.args.fuzz_hz, "window_s": self.fuzz_window, "sent": sum(self.fuzz.sent.values()),
                     "malformed": sum(self.fuzz.malformed_sent.values()), "bytes": self.fuzz.bytes_sent,
                     "kinds": dict(self.fuzz.kinds)},
            "warmup_end_s": round(warmup_end, 1), "memory": memory, "anchors": anchors,
            "cpu_percent_after_warmup": cpu_percent(self.samples, warmup_end),
            "sim_lag_max_s": max((s["sim_lag_s"] for s in self.samples if s.get("sim_lag_s") is not None), default=None),
            "services": {n: {"pids": sorted(self.pids.get(n, ())), "samples_missing": missing.get(n)} for n in expected},
            "down_events": down_lines, "stop_problems": stop_lines, "rejects": rejects,
            "health_states_seen": states,
            "health_detail": {n: h.detail for n, h in health.items() if h.state != "running"},
            "dashboard_polls": dict(self.dashboard_polls), "anchor_messages_ignored": ignored,
            "recording_bytes": (self.out / "soak.mcap").stat().st_size if (self.out / "soak.mcap").exists() else None,
            "samples": self.samples,
        }
        (self.out / "soak.json").write_text(json.dumps(summary, indent=1))
        t_plot = time.monotonic()
        try:
            plot(self.out / "soak.png", self.samples, memory, warmup_end,
                 f"anchorbot soak {self.args.minutes:g} min{' (interrupted)' if interrupted else ''}, "
                 f"fuzz {self.args.fuzz_hz:g} msg/s: "
                 f"{'GOOD' if good else 'BAD'} ({', '.join(k for k, v in checks.items() if not v) or 'all checks hold'})")
        except Exception as exc:  # the summary is written; a plot that fails must not hide it
            say(f"anchorbot soak: plot failed: {exc}")
        say(f"anchorbot soak: plot drawn in {time.monotonic() - t_plot:.1f} s")
        print(verdict_text(summary, self.out), flush=True)
        return 0 if good else 1


def verdict_text(summary: dict, out: Path) -> str:
    c = summary["checks"]
    mem = summary["memory"]
    worst = max((v for v in mem.values() if v.get("ratio") is not None), key=lambda v: abs(v["ratio"] - 1), default=None)
    worst_name = next((n for n, v in mem.items() if v is worst), None)
    a = summary["anchors"]
    rej = summary["rejects"]
    lines = [f"soak verdict: {summary['verdict'].upper()}" + (" (interrupted)" if summary["interrupted"] else ""),
             f"  memory flat: {'yes' if c['memory_flat'] else 'NO'} ("
             + ", ".join(f"{n} {v['first_mb']:.0f}->{v['last_mb']:.0f} MB" for n, v in mem.items() if v.get("first_mb"))
             + (f"; worst {worst_name} x{worst['ratio']:.3f}" if worst else "") + ")",
             "  CPU after warm-up (% of one core): " + (", ".join(
                 f"{n} {v:.0f}" for n, v in summary.get("cpu_percent_after_warmup", {}).items()) or "-"),
             f"  no lost anchors: {'yes' if c['no_lost_anchors'] else 'NO'} ("
             + (a.get("reason") or f"P1 tracked from {a['p1_first_tracked_s']} s, {a['tracked_fraction']:.1%} of "
                f"anchor messages, longest gap in view {a['longest_gap_in_region_s']} s, lost {len(a['lost'])}x, "
                f"P1 anchor ids {a['p1_anchor_ids']}")
             + (f"; the simulator's stamps fell up to {summary['sim_lag_max_s']:.1f} s behind the wall clock"
                if (summary.get("sim_lag_max_s") or 0) > 1.0 else "") + ")",
             f"  every service stayed up: {'yes' if c['services_stayed_up'] else 'NO'} (up exit {summary['up_exit_code']}"
             + (f", {len(summary['down_events'])} DOWN events" if summary["down_events"] else "")
             + (f", {len(summary['stop_problems'])} not stopped in time" if summary["stop_problems"] else "")
             + ", pids " + ", ".join(f"{n} {len(v['pids'])}" for n, v in summary["services"].items()) + ")",
             f"  rejects counted per key: {'yes' if c['rejects_counted'] else 'NO'} ("
             + f"{summary['fuzz']['sent']} fuzz messages, {summary['fuzz']['malformed']} malformed)"]
    for r in rej:
        lines.append(f"    {r['service']:<9} {r['key']:<20} sent {r['sent']:6d} malformed {r['malformed']:6d} "
                     f"rejected {r['rejected'] if r['rejected'] is not None else '-':>6} dropped "
                     f"{r['dropped'] if r['dropped'] is not None else '-':>5}")
    lines.append(f"  {out / 'soak.png'}  {out / 'soak.json'}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
