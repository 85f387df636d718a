"""The dashboard's view of the bus: decoded messages in, one JSON-able snapshot out.

Pure: no zenoh, no clock. The server feeds `DashboardView.ingest(suffix, msg, received_ns)` from
the transport threads and calls `build_snapshot(view, now_ns)` at its push rate; times come in as
arguments. Everything spatial in the snapshot is in the odometry frame (metres, x, y), so the
page only scales and draws: laser points and percepts are moved from the robot frame with the
robot pose at their own acquisition time (nearest odometry sample), as the anchors are. Each person
says how fresh it is: how long before the anchors' stamp its legs and face were last seen.
"""
from __future__ import annotations

import bisect
import collections
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.services.base.laser_mount import LaserMount

TIMELINE_WINDOW_S = 60.0
MAX_LASER_POINTS = 720
ODOM_HISTORY = 400  # samples kept to find the pose at a percept's acquisition time (~8 s at 50 Hz)
RATE_WINDOW_S = 2.0
SIGMAS = 2.0
MAX_GAP_NS = 2_000_000_000  # a person unseen for longer leaves a gap in its timeline  # covariance ellipses drawn at 2 sigma


@dataclass(frozen=True)
class Pose:
    x_m: float
    y_m: float
    yaw_rad: float

    def to_odom(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> tuple[Any, Any]:
        """Robot-frame points to the odometry frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return self.x_m + c * x_m - s * y_m, self.y_m + s * x_m + c * y_m


IDENTITY = Pose(0.0, 0.0, 0.0)


@dataclass
class TimelineTrack:
    """Runs of one person's grounded state: [t0_ns, t1_ns, code] with code = legs | face<<1 | person<<2."""

    name: str = ""
    runs: collections.deque = field(default_factory=collections.deque)


@dataclass
class DashboardView:
    """The latest message of each kind, plus the short histories the page needs."""

    robot: str
    odometry: collections.deque = field(default_factory=lambda: collections.deque(maxlen=ODOM_HISTORY))
    scan: m.LaserScan | None = None
    legs: m.LegPercepts | None = None
    faces: m.FacePercepts | None = None
    persons: m.PersonAnchors | None = None
    interest: m.AnchorOfInterest | None = None
    truth: m.GroundTruth | None = None
    ptz: m.PanTiltState | None = None
    image: m.CameraImage | None = None
    health: dict[str, tuple[m.Health, int]] = field(default_factory=dict)  # service -> (msg, received_ns)
    alive: dict[str, bool] = field(default_factory=dict)
    timeline: dict[int, TimelineTrack] = field(default_factory=dict)
    arrivals: dict[str, collections.deque] = field(default_factory=dict)  # suffix -> received_ns
    counts: collections.Counter = field(default_factory=collections.Counter)
    rejected: collections.Counter = field(default_factory=collections.Counter)
    latency_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=100))
    laser_mount: LaserMount | None = None  # the laser's pose on the base ([base.laser]); None: at the base origin

    # ------------------------------------------------------------ input

    def ingest(self, suffix: str, msg: m.Message, received_ns: int) -> None:
        """Record one decoded message that arrived on anchorbot/<robot>/<suffix> at received_ns."""
        self.counts[suffix] += 1
        q = self.arrivals.setdefault(suffix, collections.deque(maxlen=512))
        q.append(received_ns)
        if isinstance(msg, m.Odometry):
            if self.odometry and msg.stamp_ns < self.odometry[-1].stamp_ns:
                self.odometry.clear()  # clock went back (replay restarted): drop the old history
            self.odometry.append(msg)
        elif isinstance(msg, m.LaserScan):
            self.scan = msg
        elif isinstance(msg, m.LegPercepts):
            self.legs = msg
        elif isinstance(msg, m.FacePercepts):
            self.faces = msg
        elif isinstance(msg, m.PersonAnchors):
            self.persons = msg
            self.latency_ms.append((received_ns - msg.stamp_ns) / 1e6)
            self._extend_timeline(msg)
        elif isinstance(msg, m.AnchorOfInterest):
            self.interest = msg
        elif isinstance(msg, m.GroundTruth):
            self.truth = msg
        elif isinstance(msg, m.PanTiltState):
            self.ptz = msg
        elif isinstance(msg, m.CameraImage):
            self.image = msg
        elif isinstance(msg, m.Health):
            self.health[msg.service] = (msg, received_ns)

    def reject(self, suffix: str) -> None:
        """A payload that did not decode: counted, never shown."""
        self.rejected[suffix] += 1

    def set_alive(self, service: str, alive: bool) -> None:
        self.alive[service] = alive

    def _extend_timeline(self, msg: m.PersonAnchors) -> None:
        t = msg.stamp_ns
        for a in msg.anchors:
            track = self.timeline.setdefault(a.anchor_id, TimelineTrack())
            track.name = best_name(a) or track.name
            code = int(a.legs_grounded) | int(a.face_grounded) << 1 | int(a.grounded) << 2
            runs = track.runs
            contiguous = bool(runs) and 0 <= t - runs[-1][1] <= MAX_GAP_NS
            if contiguous:
                runs[-1][1] = max(runs[-1][1], t)  # the previous state lasted until now
            if not contiguous or runs[-1][2] != code:
                runs.append([t, t, code])
        horizon = t - int(TIMELINE_WINDOW_S * 1e9)
        for anchor_id in list(self.timeline):
            runs = self.timeline[anchor_id].runs
            while runs and (runs[0][1] < horizon or runs[0][0] > t):  # old, or from before a clock jump
                runs.popleft()
            if not runs:
                del self.timeline[anchor_id]

    # ------------------------------------------------------------ queries

    def pose_at(self, stamp_ns: int) -> Pose | None:
        """The robot pose of the odometry sample nearest in time to stamp_ns; without odometry, the
        simulator's true robot pose (its world frame is odom at start); None: neither yet."""
        if not self.odometry:
            t = self.truth
            return None if t is None else Pose(t.robot_x_m, t.robot_y_m, t.robot_yaw_rad)
        stamps = [o.stamp_ns for o in self.odometry]
        i = bisect.bisect_left(stamps, stamp_ns)
        best = min((j for j in (i - 1, i) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - stamp_ns))
        o = self.odometry[best]
        return Pose(o.x_m, o.y_m, o.yaw_rad)


# ---------------------------------------------------------------- pure helpers


def best_name(anchor: m.PersonAnchor) -> str:
    """The most probable enrolled name, '' when none or 'unknown'."""
    if not anchor.name:
        return ""
    best = max(anchor.name, key=lambda s: s.probability)
    return "" if best.name == "unknown" else best.name


def ellipse(cov: m.Covariance2, sigmas: float = SIGMAS) -> dict[str, float]:
    """Semi-axes (m) and orientation (rad, odom frame) of the `sigmas` covariance ellipse."""
    vals, vecs = np.linalg.eigh(cov.as_array())
    vals = np.clip(vals, 0.0, None)
    major = vecs[:, 1]
    return {"a_m": round(float(sigmas * math.sqrt(vals[1])), 4),
            "b_m": round(float(sigmas * math.sqrt(vals[0])), 4),
            "angle_rad": round(float(math.atan2(major[1], major[0])), 4)}


def laser_points(scan: m.LaserScan, pose: Pose, max_points: int = MAX_LASER_POINTS,
                 mount: LaserMount | None = None) -> list[list[float]]:
    """Valid returns of `scan` in the odometry frame (from the laser at `mount` on the base), at most
    max_points (evenly subsampled), in cm precision."""
    r = np.asarray(scan.ranges_m, dtype=np.float64)
    ang = scan.angles_rad()
    ok = np.isfinite(r) & (r > max(scan.range_min_m, 1e-6)) & (r <= scan.range_max_m)
    r, ang = r[ok], ang[ok]
    if len(r) > max_points:
        idx = np.linspace(0, len(r) - 1, max_points).round().astype(int)
        r, ang = r[idx], ang[idx]
    bx, by = r * np.cos(ang), r * np.sin(ang)
    if mount is not None:
        bx, by = mount.points_to_base(bx, by)
    x, y = pose.to_odom(bx, by)
    return np.round(np.stack([x, y], axis=1), 3).tolist()


def age_s(last_stamp_ns: int | None, at_ns: int) -> float | None:
    """Seconds from a component's last sighting to at_ns (0.1 s precision); None: never seen."""
    return None if last_stamp_ns is None else round(max(at_ns - last_stamp_ns, 0) / 1e9, 1)


def interest_why(i: m.AnchorOfInterest) -> str:
    """Why the robot follows whom (issue 12): 'following Anna: face 0.97, 2.1 s ago', 'searching for
    Anna (jump)', 'waiting for Anna (lost)', or '' when the message says nothing about identity."""
    if i.anchor_id is not None and i.identity_name:
        age = age_s(i.identity_face_ns, i.stamp_ns)
        face = "no face yet" if age is None else f"face {i.identity_p or 0.0:.2f}, {age:.1f} s ago"
        return f"following {i.identity_name}: {face}" + (" (checking faces)" if i.searching else "")
    if i.searching and i.target_name:
        return f"searching for {i.target_name}"
    if i.anchor_id is None and i.wanted_name:
        return f"waiting for {i.wanted_name} (lost)"
    return ""


def freshness_text(legs_age_s: float | None, face_age_s: float | None) -> str:
    """'legs 0.2 s ago, face 3.1 s ago' ('never' for a component not seen yet)."""
    def one(what: str, age: float | None) -> str:
        return f"{what} never" if age is None else f"{what} {age:.1f} s ago"
    return f"{one('legs', legs_age_s)}, {one('face', face_age_s)}"


def anchor_ages(anchor: m.PersonAnchor, at_ns: int) -> tuple[float | None, float | None]:
    """How long ago the anchor's legs and face were seen, at the anchors' own stamp (the newest
    percept fused: the same reading on the simulator's time and a robot's wall clock)."""
    return age_s(anchor.legs_last_stamp_ns, at_ns), age_s(anchor.face_last_stamp_ns, at_ns)


def _face_point(f: m.FacePercept, pose: Pose) -> tuple[float, float]:
    x, y = pose.to_odom(f.distance_m * math.cos(f.bearing_rad), f.distance_m * math.sin(f.bearing_rad))
    return float(x), float(y)


def _rate(arrivals: collections.deque, now_ns: int) -> float:
    start = now_ns - int(RATE_WINDOW_S * 1e9)
    n = sum(1 for t in arrivals if start < t <= now_ns)
    return round(n / RATE_WINDOW_S, 1)


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def build_snapshot(view: DashboardView, now_ns: int) -> dict[str, Any]:
    """Everything the page draws at now_ns, as plain JSON types (the image travels separately)."""
    latest = view.odometry[-1] if view.odometry else None
    if latest is not None:
        pose, pose_stamp, pose_source = Pose(latest.x_m, latest.y_m, latest.yaw_rad), latest.stamp_ns, "odometry"
    elif view.truth is not None:
        t = view.truth
        pose, pose_stamp, pose_source = Pose(t.robot_x_m, t.robot_y_m, t.robot_yaw_rad), t.stamp_ns, "truth"
    else:
        pose, pose_stamp, pose_source = None, None, None
    interest_id = view.interest.anchor_id if view.interest is not None else None

    persons = []
    if view.persons is not None:
        for a in view.persons.anchors:
            legs_age, face_age = anchor_ages(a, view.persons.stamp_ns)
            persons.append({
                "id": a.anchor_id, "x_m": _r(a.x_m), "y_m": _r(a.y_m), "ellipse": ellipse(a.covariance),
                "name": best_name(a),
                "name_p": _r(max((s.probability for s in a.name), default=0.0), 2),
                "grounded": a.grounded, "legs": a.legs_grounded, "face": a.face_grounded,
                "legs_state": a.legs_state, "face_state": a.face_state,
                "height_m": None if a.height_m is None else _r(a.height_m, 2),
                "distance_m": _r(a.distance_m, 2), "bearing_rad": _r(a.bearing_rad),
                "interest": a.anchor_id == interest_id,
                "legs_age_s": legs_age, "face_age_s": face_age, "seen": freshness_text(legs_age, face_age),
            })

    laser = None
    if view.scan is not None:
        scan_pose = view.pose_at(view.scan.stamp_ns) or IDENTITY
        laser = {"stamp_ns": view.scan.stamp_ns, "seq": view.scan.seq,
                 "points": laser_points(view.scan, scan_pose, mount=view.laser_mount)}

    legs = []
    if view.legs is not None:
        lp = view.pose_at(view.legs.stamp_ns) or IDENTITY
        for p in view.legs.percepts:
            x, y = lp.to_odom(p.x_m, p.y_m)
            legs.append({"x_m": _r(x), "y_m": _r(y), "pair": p.is_pair})

    faces, boxes = [], None
    if view.faces is not None:
        fp = view.pose_at(view.faces.stamp_ns) or IDENTITY
        items = []
        for f in view.faces.percepts:
            x, y = _face_point(f, fp)
            best = max(f.identity, key=lambda s: s.probability) if f.identity else None
            name = best.name if best is not None and best.name != "unknown" else ""
            faces.append({"x_m": _r(x), "y_m": _r(y), "name": name})
            items.append({"box_px": list(f.box_px), "name": name,
                          "p": _r(best.probability, 2) if best is not None else 0.0})
        boxes = {"image_seq": view.faces.image_seq, "stamp_ns": view.faces.stamp_ns, "boxes": items}

    truth = []
    if view.truth is not None:
        truth = [{"x_m": _r(p.x_m), "y_m": _r(p.y_m), "name": p.name or p.person_id} for p in view.truth.people]

    interest = None
    if view.interest is not None:
        i = view.interest
        interest = {"id": i.anchor_id, "reason": i.reason, "searching": i.searching,
                    "target_name": i.target_name, "x_m": _r(i.x_m), "y_m": _r(i.y_m),
                    "legs_age_s": age_s(i.legs_last_stamp_ns, i.stamp_ns),
                    "face_age_s": age_s(i.face_last_stamp_ns, i.stamp_ns), "why": interest_why(i)}

    image = None
    if view.image is not None:
        image = {"seq": view.image.seq, "stamp_ns": view.image.stamp_ns,
                 "width_px": view.image.width_px, "height_px": view.image.height_px}

    horizon = now_ns - int(TIMELINE_WINDOW_S * 1e9)
    timeline = []
    for anchor_id in sorted(view.timeline):
        track = view.timeline[anchor_id]
        runs = [[_r((t0 - now_ns) / 1e9, 2), _r((t1 - now_ns) / 1e9, 2), code]
                for t0, t1, code in track.runs if t1 >= horizon]
        if runs:
            timeline.append({"id": anchor_id, "name": track.name, "runs": runs})

    names = sorted(set(view.health) | set(view.alive))
    services = []
    for name in names:
        h, received = view.health.get(name, (None, None))
        services.append({
            "name": name, "alive": view.alive.get(name),
            # its token gone (dead, or restarting under `anchorbot up`): the last Health is stale
            "state": ("down" if view.alive.get(name) is False else h.state) if h else None,
            "detail": h.detail if h else "",
            "age_s": None if received is None else _r((now_ns - received) / 1e9, 1),
            "handled": sum(h.handled.values()) if h else 0,
            "rejected": sum(h.rejected.values()) if h else 0,
            "dropped": sum(h.dropped.values()) if h else 0,
        })

    lat = sorted(view.latency_ms)
    return {
        "robot": view.robot,
        "now_ns": now_ns,
        "pose": None if pose is None else {"x_m": _r(pose.x_m), "y_m": _r(pose.y_m), "yaw_rad": _r(pose.yaw_rad),
                                           "stamp_ns": pose_stamp, "source": pose_source},
        "persons": persons,
        "interest": interest,
        "laser": laser,
        "legs": legs,
        "faces": faces,
        "face_boxes": boxes,
        "truth": truth,
        "image": image,
        "ptz": None if view.ptz is None else {"pan_rad": _r(view.ptz.pan_rad), "tilt_rad": _r(view.ptz.tilt_rad),
                                               "fov_h_rad": _r(view.ptz.fov_h_rad)},
        "timeline": {"window_s": TIMELINE_WINDOW_S, "persons": timeline},
        "services": services,
        "rates_hz": {k: _rate(q, now_ns) for k, q in sorted(view.arrivals.items())},
        "rejected": dict(sorted(view.rejected.items())),
        "latency_ms": None if not lat else {"p50": _r(lat[len(lat) // 2], 1),
                                            "max": _r(lat[-1], 1)},
    }


def suffix_of(robot: str, key: str) -> str | None:
    """The part of `key` after anchorbot/<robot>/, or None for another robot's key."""
    prefix = keys.robot_prefix(robot) + "/"
    return key[len(prefix):] if key.startswith(prefix) else None


def message_type(suffix: str) -> type[m.Message] | None:
    """The message type that travels on a suffix (Topics plus health/status/<service>)."""
    if suffix.startswith("health/status/"):
        return m.Health
    for topic in keys.TOPICS:
        if topic.suffix == suffix:
            return topic.message
    return None
