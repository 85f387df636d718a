"""`anchorbot eval track DIR...`: CLEAR-MOT scores of the laser-only pipeline on labelled sequences.

A sequence folder holds scans.csv + meta.json (the ../shared/data format), gt_people.csv
(scan_idx,bag_time,person_id,x,y: people in metres in the laser frame) and optionally odom.csv
(stamp,x,y,yaw: the robot base in the odometry frame, stamps on the scans' clock). meta.json may
give the laser's 2D mounting pose on the base, "laser_pose": {"x_m": .., "y_m": .., "yaw_rad": ..}
(or the older "laser_x_m": mounted that far ahead of the base; default 0) and "target" (the person
to follow).

Each scan goes through the leg detector (--preset); its laser-frame percepts (positions and
covariances) are moved into the robot frame with the full mounting pose (as the base service does)
and feed the pure AnchoringCore (legs only, no faces, no Zenoh); the person anchors after each scan
are the hypotheses. With odom.csv the anchors live in the odometry frame and the labels are moved
there with the robot pose at each scan; without it everything stays in the robot frame of a
standing robot.

--bearing-deg MIN MAX keeps only labels and hypotheses whose bearing in the LASER frame at that
scan lies in [MIN, MAX] degrees (both dropped before matching). --max-age S counts an anchor only if
its legs were seen within S seconds; `--max-age scan` means one scan period of each sequence (the
median stamp step). Scans without a single valid return are counted ("empty_scans").

Leigh et al.'s conventions (their clear_mot scoring of the ICRA 2015 benchmark, 0.75 m gate):
  moving robot, general tracking:  --mode general --bearing-deg -80 12 --max-age scan
                                   (only tracks seen in the current scan are published; with a
                                   fixed rate give the period, e.g. --max-age 0.133 at 7.5 Hz)
  following:                       --mode following   (every anchor counted, publish_occluded)
                                   --mode following --max-age 0.5   (legs seen in the last 0.5 s)
The JSON (--json) carries "results": {sequence: {mota, motp, idf1, num_switches, num_misses,
num_false_positives, ...}} beside the full per-sequence records under "sequences" (in following
mode mota, idf1 and num_false_positives are null: false positives are not counted there), and
"totals": the events pooled over all sequences, the real ones (not sim-*) and the moving-robot
ones (moving-*), also printed as "(all, pooled)", "(real, pooled)", "(moving, pooled)" rows.

--suite dev runs the real-data development suite (tools/eval/dev_suite.py: multi-person sequences
composited from the shared recordings, plus two simulator sequences), generating it into
--suite-dir (default build/dev-suite) first when it is missing or stale; in following mode only
its sequences with a target run.

Matching: CLEAR-MOT (py-motmetrics' events, see tools/eval/mot_accumulator.py) with a 0.75 m gate.
  --mode general    MOTA, MOTP (m), ID switches, misses, false positives, IDF1 over all labels.
  --mode following  only the target's labels count and false positives are ignored: ID switches,
                    misses, MOTP, valid frames (scans with the target labelled), as in Leigh et al.,
                    "Person Tracking and Following with 2D Laser Scanners", ICRA 2015, Table III.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from anchorbot.common.angle import wrap_angle
from anchorbot.tools.progress_line import ProgressLine

GT_COLUMNS = ("scan_idx", "bag_time", "person_id", "x", "y")
ODOM_COLUMNS = ("stamp", "x", "y", "yaw")
MATCH_RADIUS_M = 0.75
TARGET_FRAMES = 5  # "the person closest to the robot in the first labelled frames"
MODES = ("general", "following")
GENERAL_METRICS = ("mota", "motp", "num_switches", "num_misses", "num_false_positives", "idf1",
                   "num_objects", "num_matches", "num_frames", "num_unique_objects", "idtp", "idfp", "idfn")
FOLLOWING_METRICS = ("num_switches", "num_misses", "motp", "num_objects", "num_matches")


class TrackDataError(ValueError):
    """A sequence folder that cannot be evaluated, with the file and the reason."""


@dataclass
class LabelledSequence:
    name: str
    folder: Path
    scans: object  # anchorbot.services.base.scan_file.ScanSet
    gt_scan: np.ndarray  # (k,) scan index of each label
    gt_pid: list[str]  # (k,) person ids
    gt_xy: np.ndarray  # (k, 2) laser frame
    odom: np.ndarray | None  # (m, 4) stamp, x, y, yaw
    laser_x_m: float
    meta: dict = field(default_factory=dict)
    laser_pose: tuple[float, float, float] | None = None  # on the base: x, y, yaw; None = (laser_x_m, 0, 0)

    def __post_init__(self) -> None:
        if self.laser_pose is None:
            self.laser_pose = (float(self.laser_x_m), 0.0, 0.0)
        self.laser_x_m = float(self.laser_pose[0])

    @property
    def n_scans(self) -> int:
        return self.scans.n_scans

    @property
    def scan_period_s(self) -> float:
        """The median stamp step (0.1 s for a single scan)."""
        d = np.diff(self.scans.stamps_s)
        return float(np.median(d)) if len(d) else 0.1


# ---------------------------------------------------------------------------------------- loading
def _read_table(path: Path, columns: tuple[str, ...], what: str) -> list[list[str]]:
    if not path.is_file():
        raise TrackDataError(f"{path}: missing ({what} with columns {','.join(columns)})")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackDataError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise TrackDataError(f"{path}: empty (expected a header {','.join(columns)})")
    header = tuple(c.strip() for c in rows[0])
    if header != columns:
        raise TrackDataError(f"{path}: columns {','.join(header)!s}; expected {','.join(columns)}")
    body = [r for r in rows[1:] if r and any(c.strip() for c in r)]
    for n, r in enumerate(body, 2):
        if len(r) != len(columns):
            raise TrackDataError(f"{path}: line {n} has {len(r)} fields, expected {len(columns)}")
    return body


def _float(path: Path, line: int, name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise TrackDataError(f"{path}: line {line}: {name} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise TrackDataError(f"{path}: line {line}: {name} is {text}")
    return v


def read_gt(path: Path, n_scans: int) -> tuple[np.ndarray, list[str], np.ndarray]:
    """gt_people.csv -> scan indices, person ids, laser-frame positions; duplicate labels refused."""
    body = _read_table(path, GT_COLUMNS, "person labels")
    idx = np.empty(len(body), dtype=np.int64)
    xy = np.empty((len(body), 2))
    pids: list[str] = []
    seen: set[tuple[int, str]] = set()
    for n, r in enumerate(body):
        line = n + 2
        k = _float(path, line, "scan_idx", r[0])
        if k != int(k) or not (0 <= k < n_scans):
            raise TrackDataError(f"{path}: line {line}: scan_idx {r[0]} outside the {n_scans} scans of scans.csv")
        pid = r[2].strip()
        if not pid:
            raise TrackDataError(f"{path}: line {line}: empty person_id")
        if (int(k), pid) in seen:
            raise TrackDataError(f"{path}: line {line}: person {pid} labelled twice in scan {int(k)}")
        seen.add((int(k), pid))
        idx[n] = int(k)
        pids.append(pid)
        xy[n] = (_float(path, line, "x", r[3]), _float(path, line, "y", r[4]))
    return idx, pids, xy


def read_odom(path: Path) -> np.ndarray:
    body = _read_table(path, ODOM_COLUMNS, "odometry")
    if not body:
        raise TrackDataError(f"{path}: no rows")
    out = np.array([[_float(path, n + 2, c, v) for c, v in zip(ODOM_COLUMNS, r)] for n, r in enumerate(body)])
    if np.any(np.diff(out[:, 0]) < 0):
        raise TrackDataError(f"{path}: stamps go backwards")
    return out


def load_sequence(folder: Path | str) -> LabelledSequence:
    from anchorbot.services.base.scan_file import ScanFileError, read_scan_folder

    folder = Path(folder)
    if not folder.is_dir():
        raise TrackDataError(f"{folder}: not a folder (expected scans.csv, meta.json, gt_people.csv)")
    try:  # an object, before the scan reader looks inside it
        if not isinstance(json.loads((folder / "meta.json").read_text()), dict):
            raise TrackDataError(f"{folder / 'meta.json'}: not a JSON object")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        pass  # the scan reader says what is wrong
    try:
        sets = read_scan_folder(folder)
    except ScanFileError as exc:
        raise TrackDataError(str(exc)) from None
    if len(sets) != 1:
        raise TrackDataError(f"{folder}: meta.json lists {len(sets)} scan files; a sequence has one ('scans')")
    meta = json.loads((folder / "meta.json").read_text())
    if not isinstance(meta, dict):
        raise TrackDataError(f"{folder / 'meta.json'}: not a JSON object")
    scans = sets[0]
    if scans.n_beams < 2:
        raise TrackDataError(f"{scans.path}: {scans.n_beams} beams per scan (a scan needs at least 2)")
    st = scans.stamps_s
    if not np.all(np.isfinite(st)):
        bad = int(np.flatnonzero(~np.isfinite(st))[0])
        raise TrackDataError(f"{scans.path}: scan {bad} has stamp {st[bad]} (stamps must be finite seconds)")
    if np.any(np.diff(st) < 0):
        bad = int(np.flatnonzero(np.diff(st) < 0)[0]) + 1
        raise TrackDataError(f"{scans.path}: stamps go backwards at scan {bad}")
    gt_meta = meta.get("gt", {}) if isinstance(meta.get("gt", {}), dict) else {}
    odom_meta = meta.get("odom", {}) if isinstance(meta.get("odom", {}), dict) else {}
    gt_scan, gt_pid, gt_xy = read_gt(folder / gt_meta.get("file", "gt_people.csv"), scans.n_scans)
    odom_path = folder / odom_meta.get("file", "odom.csv")
    odom = read_odom(odom_path) if odom_path.exists() else None
    pose = read_laser_pose(meta, folder / "meta.json")
    return LabelledSequence(folder.name or str(folder), folder, scans, gt_scan, gt_pid, gt_xy, odom, pose[0], meta,
                            pose)


def read_laser_pose(meta: dict, where: Path) -> tuple[float, float, float]:
    """meta.json's "laser_pose" {x_m, y_m, yaw_rad} (missing keys 0), else "laser_x_m", else zeros."""
    if "laser_pose" in meta:
        lp = meta["laser_pose"]
        if not isinstance(lp, dict) or not set(lp) <= {"x_m", "y_m", "yaw_rad"}:
            raise TrackDataError(f"{where}: laser_pose must be an object with x_m, y_m, yaw_rad")
        try:
            pose = tuple(float(lp.get(k, 0.0)) for k in ("x_m", "y_m", "yaw_rad"))
        except (TypeError, ValueError):
            raise TrackDataError(f"{where}: laser_pose values must be numbers") from None
    else:
        try:
            pose = (float(meta.get("laser_x_m", 0.0)), 0.0, 0.0)
        except (TypeError, ValueError):
            raise TrackDataError(f"{where}: laser_x_m is not a number") from None
    if not all(math.isfinite(v) for v in pose):
        raise TrackDataError(f"{where}: laser pose {pose} is not finite")
    return pose  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------- frames
def robot_poses(seq: LabelledSequence) -> np.ndarray:
    """(n_scans, 3) robot pose in the odometry frame at each scan stamp (zeros without odom)."""
    n = seq.n_scans
    if seq.odom is None:
        return np.zeros((n, 3))
    t = seq.scans.stamps_s
    o = seq.odom
    yaw = np.unwrap(o[:, 3])
    out = np.column_stack([np.interp(t, o[:, 0], o[:, 1]), np.interp(t, o[:, 0], o[:, 2]),
                           np.interp(t, o[:, 0], yaw)])
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def _mount(laser_pose) -> tuple[float, float, float]:
    if isinstance(laser_pose, (int, float)):
        return (float(laser_pose), 0.0, 0.0)
    return (float(laser_pose[0]), float(laser_pose[1]), float(laser_pose[2]))


def laser_to_base(xy: np.ndarray, laser_pose) -> np.ndarray:
    """Laser-frame points (k, 2) into the robot base frame (laser_pose: x, y, yaw on the base, or
    a forward offset in metres)."""
    mx, my, myaw = _mount(laser_pose)
    c, s = math.cos(myaw), math.sin(myaw)
    return np.column_stack([mx + c * xy[:, 0] - s * xy[:, 1], my + s * xy[:, 0] + c * xy[:, 1]])


def laser_to_eval(xy: np.ndarray, poses: np.ndarray, laser_pose) -> np.ndarray:
    """Laser-frame points (k, 2) at poses (k, 3) into the evaluation (odometry) frame."""
    b = laser_to_base(np.asarray(xy, dtype=np.float64).reshape(-1, 2), laser_pose)
    x, y = b[:, 0], b[:, 1]
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack([poses[:, 0] + c * x - s * y, poses[:, 1] + s * x + c * y])


def eval_to_laser_bearing(xy: np.ndarray, pose, laser_pose) -> np.ndarray:
    """Bearings (k,) in the laser frame of evaluation-frame points seen from the robot at pose."""
    mx, my, myaw = _mount(laser_pose)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    lx, ly = pose[0] + c * mx - s * my, pose[1] + s * mx + c * my
    return wrap_angle(np.arctan2(xy[:, 1] - ly, xy[:, 0] - lx) - pose[2] - myaw)


def choose_target(seq: LabelledSequence) -> str:
    """meta.json's "target", else the person closest to the robot over the first labelled scans."""
    t = seq.meta.get("target")
    if t is not None:
        if str(t) not in set(seq.gt_pid):
            raise TrackDataError(f"{seq.folder}: meta.json target {t!r} has no labels in gt_people.csv")
        return str(t)
    if not seq.gt_pid:
        raise TrackDataError(f"{seq.folder}: gt_people.csv has no labels, so no target to follow")
    first = np.unique(seq.gt_scan)[:TARGET_FRAMES]
    sel = np.isin(seq.gt_scan, first)
    base = laser_to_base(seq.gt_xy[sel], seq.laser_pose)
    dist = np.hypot(base[:, 0], base[:, 1])
    pids = [p for p, s in zip(seq.gt_pid, sel) if s]
    best = {}
    for p, d in zip(pids, dist):
        best.setdefault(p, []).append(float(d))
    return min(best, key=lambda p: (float(np.mean(best[p])), p))


# ---------------------------------------------------------------------------------------- pipeline
@dataclass
class TrackRun:
    """Hypotheses per scan (anchor ids and eval-frame positions) and where the time went."""

    hyp_ids: list[list[int]]
    hyp_xy: list[np.ndarray]
    percepts: int
    detect_s: float
    anchor_s: float  # AnchoringCore.on_odometry + on_legs + step
    anchors_created: int
    glue_s: float = 0.0  # this tool's conversions: percepts into the robot frame, anchors out


def run_pipeline(seq: LabelledSequence, detector, params=None, max_age_s: float = math.inf,
                 progress=None, tracker_params=None) -> TrackRun:
    """Leg detector [-> leg tracker] -> AnchoringCore.on_legs -> step, scan by scan, with the poses
    of robot_poses; tracker_params (LegTrackerParams) puts the leg tracker in between, as the base does."""
    from anchorbot.common.laser_mount import LaserMount
    from anchorbot.services.anchoring.anchoring_core import AnchoringCore
    from anchorbot.services.anchoring.percept import LegPercept, Pose2D
    from anchorbot.services.base.leg_tracker import LegTracker, scan_points

    core = AnchoringCore(params)
    if detector.motion is not None:
        detector.motion.reset()   # a new sequence: no earlier scan
    tracker = LegTracker(tracker_params) if tracker_params is not None else None
    s = seq.scans
    angles = s.angles_rad()
    poses = robot_poses(seq)
    mx, my, myaw = _mount(seq.laser_pose)
    mc, ms = math.cos(myaw), math.sin(myaw)
    laser = LaserMount.model_construct(x_m=mx, y_m=my, yaw_rad=myaw)  # the sequence's pose, as meta.json gives it
    max_age_ns = max_age_s * 1e9
    hyp_ids: list[list[int]] = []
    hyp_xy: list[np.ndarray] = []
    n_perc = 0
    t_det = t_anc = t_glue = 0.0
    clock = time.perf_counter
    for i in range(s.n_scans):
        stamp_ns = int(round(float(s.stamps_s[i]) * 1e9))
        t0 = clock()
        det, tracked = (), []
        stamp_s = float(s.stamps_s[i])
        lpose = laser.pose_in_odom(tuple(poses[i].tolist())) if detector.motion is not None else None
        if tracker is None:
            det = detector.detect_arrays(s.ranges_m[i], angles, s.range_min_m, s.range_max_m, stamp_s, lpose)
        else:  # the leg tracker (services/base/leg_tracker.py): legs and returns in the base frame at the
            # scan's pose in, person percepts in the base frame out
            d = detector.detect_detail(s.ranges_m[i], angles, s.range_min_m, s.range_max_m, stamp_s, lpose)
            rot = np.array([[mc, -ms], [ms, mc]])
            pts = scan_points(s.ranges_m[i], angles, s.range_min_m, s.range_max_m) @ rot.T + (mx, my)
            for p in tracker.update(stamp_ns, tuple(poses[i].tolist()), d.leg_xy @ rot.T + (mx, my), d.leg_score,
                                    pts, (mx, my)):
                c = p.covariance
                tracked.append(LegPercept(p.x_m, p.y_m, ((c.xx_m2, c.xy_m2), (c.xy_m2, c.yy_m2)), p.is_pair, p.score,
                                          p.track_id))
        t1 = clock()  # detection (and tracking) time
        percepts = tracked
        for p in det:  # laser frame -> base frame with the full mounting pose: x' = t + R x, C' = R C R^T
            c = p.covariance
            xx = mc * mc * c.xx_m2 - 2 * mc * ms * c.xy_m2 + ms * ms * c.yy_m2
            yy = ms * ms * c.xx_m2 + 2 * mc * ms * c.xy_m2 + mc * mc * c.yy_m2
            xy = mc * ms * (c.xx_m2 - c.yy_m2) + (mc * mc - ms * ms) * c.xy_m2
            percepts.append(LegPercept(mx + mc * p.x_m - ms * p.y_m, my + ms * p.x_m + mc * p.y_m,
                                       ((xx, xy), (xy, yy)), p.is_pair, p.score))
        n_perc += len(percepts)
        pose = Pose2D(float(poses[i, 0]), float(poses[i, 1]), float(poses[i, 2]))
        t2 = clock()
        if seq.odom is not None:
            core.on_odometry(stamp_ns, pose)
        core.on_legs(stamp_ns, percepts, pose)
        out = core.step(stamp_ns)
        t3 = clock()
        ids, xy = [], []
        for v in out.persons:
            last = v.legs_last_stamp_ns
            if last is None or stamp_ns - last > max_age_ns:
                continue
            ids.append(v.anchor_id)
            xy.append((v.x_m, v.y_m))
        hyp_ids.append(ids)
        hyp_xy.append(np.array(xy).reshape(-1, 2))
        t_det += t1 - t0
        t_anc += t3 - t2
        t_glue += (t2 - t1) + (clock() - t3)
        if progress is not None:
            progress(i + 1)
    return TrackRun(hyp_ids, hyp_xy, n_perc, t_det, t_anc, core.supervisor.counters.anchors_created, t_glue)


# ---------------------------------------------------------------------------------------- scoring
def gt_frames(seq: LabelledSequence, only: str | None = None) -> list[tuple[list[str], np.ndarray]]:
    """Per scan: the labelled person ids and their eval-frame positions (only one person if given)."""
    poses = robot_poses(seq)
    xy = laser_to_eval(seq.gt_xy, poses[seq.gt_scan], seq.laser_pose) if len(seq.gt_scan) else np.zeros((0, 2))
    frames: list[tuple[list[str], list]] = [([], []) for _ in range(seq.n_scans)]
    for k, p, q in zip(seq.gt_scan.tolist(), seq.gt_pid, xy.tolist()):
        if only is None or p == only:
            frames[k][0].append(p)
            frames[k][1].append(q)
    return [(ids, np.array(q).reshape(-1, 2)) for ids, q in frames]


def in_sector(seq: LabelledSequence, gt: list[tuple[list[str], np.ndarray]], run: TrackRun,
              bearing_deg: tuple[float, float]) -> tuple[list[tuple[list[str], np.ndarray]], TrackRun]:
    """Labels and hypotheses whose bearing in the laser frame at their scan is in [lo, hi] degrees."""
    lo, hi = (math.radians(v) for v in bearing_deg)
    poses = robot_poses(seq)
    gt_out = []
    hyp_ids, hyp_xy = [], []
    for i, ((ids, gxy), hids, hxy) in enumerate(zip(gt, run.hyp_ids, run.hyp_xy)):
        bg = eval_to_laser_bearing(gxy, poses[i], seq.laser_pose)
        keep = (bg >= lo) & (bg <= hi)
        gt_out.append(([p for p, k in zip(ids, keep) if k], gxy[keep].reshape(-1, 2)))
        bh = eval_to_laser_bearing(hxy, poses[i], seq.laser_pose)
        kh = (bh >= lo) & (bh <= hi)
        hyp_ids.append([h for h, k in zip(hids, kh) if k])
        hyp_xy.append(hxy[kh].reshape(-1, 2))
    return gt_out, TrackRun(hyp_ids, hyp_xy, run.percepts, run.detect_s, run.anchor_s, run.anchors_created,
                            run.glue_s)


def accumulate(gt: list[tuple[list[str], np.ndarray]], run: TrackRun, radius_m: float = MATCH_RADIUS_M):
    """CLEAR-MOT events of every scan (person ids mapped to integers for motmetrics)."""
    from anchorbot.tools.eval.mot_accumulator import FastMOTAccumulator

    acc = FastMOTAccumulator(auto_id=True)
    code: dict[str, int] = {}
    for (ids, gxy), hids, hxy in zip(gt, run.hyp_ids, run.hyp_xy):
        oids = [code.setdefault(p, len(code)) for p in ids]
        if oids and hids:
            d = np.hypot(gxy[:, None, 0] - hxy[None, :, 0], gxy[:, None, 1] - hxy[None, :, 1])
            d[d > radius_m] = np.nan
        else:
            d = np.zeros((len(oids), len(hids)))
        acc.update(oids, hids, d)
    return acc, {v: k for k, v in code.items()}


def compute_metrics(acc, mode: str) -> dict:
    import motmetrics as mm

    names = GENERAL_METRICS if mode == "general" else FOLLOWING_METRICS
    row = mm.metrics.create().compute(acc, metrics=list(names), name="seq").iloc[0]
    out: dict = {}
    for k in names:
        v = float(row[k])
        out[k] = None if not math.isfinite(v) else (int(round(v)) if k.startswith("num_") else v)
    if mode == "following":
        valid = out.pop("num_objects")
        out.pop("num_matches")
        out["valid_frames"] = valid
        out["misses_pct"] = 100.0 * out["num_misses"] / valid if valid else None
    return out


def evaluate(seq: LabelledSequence, detector, mode: str = "general", target: str | None = None,
             params=None, max_age_s: float = math.inf, radius_m: float = MATCH_RADIUS_M, progress=None,
             bearing_deg: tuple[float, float] | None = None, tracker_params=None) -> dict:
    """One sequence: pipeline, matching, metrics and timings (plus what draw_png needs, under '_');
    bearing_deg: only labels and hypotheses in that laser-frame sector are matched."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    if bearing_deg is not None and not (bearing_deg[0] <= bearing_deg[1]):
        raise ValueError(f"bearing sector {bearing_deg}: MIN must not exceed MAX")
    import motmetrics  # noqa: F401  (imports outside the timed part)
    import scipy.optimize  # noqa: F401

    from anchorbot.services.anchoring import anchoring_core  # noqa: F401
    from anchorbot.tools.eval import mot_accumulator  # noqa: F401
    t0 = time.perf_counter()
    run = run_pipeline(seq, detector, params, max_age_s, progress, tracker_params)
    t1 = time.perf_counter()
    tgt = (target or choose_target(seq)) if mode == "following" else None
    if tgt is not None and tgt not in set(seq.gt_pid):
        raise TrackDataError(f"{seq.folder}: target {tgt!r} has no labels (ids: {', '.join(sorted(set(seq.gt_pid)))})")
    gt = gt_frames(seq, tgt)
    scored = run
    if bearing_deg is not None:
        gt, scored = in_sector(seq, gt, run, bearing_deg)
    acc, _ = accumulate(gt, scored, radius_m)
    t2 = time.perf_counter()
    metrics = compute_metrics(acc, mode)
    t3 = time.perf_counter()
    n = seq.n_scans
    pipeline_s = t1 - t0 + (t2 - t1)
    empty = int(np.sum(~np.any(np.isfinite(seq.scans.ranges_m) & (seq.scans.ranges_m > 0), axis=1)))
    return {"sequence": seq.name, "mode": mode, "target": tgt, "scans": n, "labels": len(seq.gt_pid),
            "labels_scored": int(sum(len(ids) for ids, _ in gt)), "empty_scans": empty,
            "bearing_deg": list(bearing_deg) if bearing_deg is not None else None,
            "max_age_s": None if math.isinf(max_age_s) else max_age_s,
            "laser_pose": list(seq.laser_pose),
            "odom": seq.odom is not None, "percepts_per_scan": run.percepts / max(n, 1),
            "anchors_created": run.anchors_created, **metrics,
            "timing": {"detect_ms_per_scan": 1e3 * run.detect_s / max(n, 1),
                       "anchoring_ms_per_scan": 1e3 * run.anchor_s / max(n, 1),
                       "eval_glue_ms_per_scan": 1e3 * run.glue_s / max(n, 1),
                       "matching_ms_per_scan": 1e3 * (t2 - t1) / max(n, 1),
                       "pipeline_only_scans_per_s": (n / (run.detect_s + run.anchor_s)
                                                     if run.detect_s + run.anchor_s > 0 else None),
                       "metrics_s": t3 - t2, "pipeline_scans_per_s": n / pipeline_s if pipeline_s > 0 else None,
                       "total_scans_per_s": n / (t3 - t0) if t3 > t0 else None},
            "_": {"gt": gt_frames(seq), "run": run, "poses": robot_poses(seq), "events": acc}}


# ---------------------------------------------------------------------------------------- output
class ProgressBar:
    """A bar of scans done on stderr (tools/progress_line.py: redrawn at most every 0.1 s on a
    terminal, a plain line every 10 s in a log)."""

    def __init__(self, total: int, label: str, enabled: bool = True):
        self.total, self.label, self.enabled = max(total, 1), label, enabled
        self.t0 = time.perf_counter()
        self.line = ProgressLine(enabled=enabled, tty_period_s=0.1)

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        k = int(30 * min(done, self.total) / self.total)
        rate = done / (now - self.t0) if now > self.t0 else 0.0
        text = f"{self.label} [{'#' * k}{'.' * (30 - k)}] {done}/{self.total} scans {rate:,.0f}/s"
        if done >= self.total:
            self.line.close(text)
        else:
            self.line.update(text)


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def totals(results: list[dict], mode: str) -> dict:
    """Pooled figures over sequences: "all", "real" (without the simulator's sim-* sequences) and
    "moving" (the moving-* sequences) when there are others beside them. MOTA from the summed events, MOTP weighted by
    matches, IDF1 from the summed identity counts, 2 IDTP / (2 IDTP + IDFP + IDFN), as py-motmetrics pools it (null
    when a sequence lacks them)."""
    groups = {"all": results}
    real = [r for r in results if not r["sequence"].startswith("sim-")]
    if real and len(real) < len(results):
        groups["real"] = real
    moving = [r for r in results if r["sequence"].startswith("moving-")]
    if moving and len(moving) < len(results):
        groups["moving"] = moving  # the dev suite's moving-robot sequences (Leigh's moving convention)
    out = {}
    for name, rs in groups.items():
        sw, mi = sum(r["num_switches"] or 0 for r in rs), sum(r["num_misses"] or 0 for r in rs)
        if mode == "general":
            fp = sum(r["num_false_positives"] or 0 for r in rs)
            obj = sum(r["num_objects"] or 0 for r in rs)
            mat = sum(r["num_matches"] or 0 for r in rs)
            motp = sum((r["motp"] or 0.0) * (r["num_matches"] or 0) for r in rs) / mat if mat else None
            idf1 = None
            if all(r.get(k) is not None for r in rs for k in ("idtp", "idfp", "idfn")):
                tp, fp_id, fn_id = (sum(r[k] for r in rs) for k in ("idtp", "idfp", "idfn"))
                idf1 = 2 * tp / (2 * tp + fp_id + fn_id) if 2 * tp + fp_id + fn_id > 0 else None
            out[name] = {"sequences": len(rs), "scans": sum(r["scans"] for r in rs), "num_objects": obj,
                         "num_matches": mat, "num_switches": sw, "num_misses": mi, "num_false_positives": fp,
                         "mota": 1.0 - (mi + fp + sw) / obj if obj else None, "motp": motp, "idf1": idf1}
        else:
            valid = sum(r["valid_frames"] or 0 for r in rs)
            out[name] = {"sequences": len(rs), "valid_frames": valid, "num_switches": sw, "num_misses": mi,
                         "misses_pct": 100.0 * mi / valid if valid else None}
    return out


def format_table(results: list[dict], mode: str) -> str:
    lines = []
    pooled = totals(results, mode) if len(results) > 1 else {}
    if mode == "general":
        lines.append(f"{'sequence':<24} {'scans':>6} {'MOTA':>7} {'MOTP m':>7} {'IDsw':>5} {'miss':>6} "
                     f"{'FP':>6} {'IDF1':>6} {'scans/s':>8}")
        for r in results:
            lines.append(f"{r['sequence'][:24]:<24} {r['scans']:>6} {_fmt(r['mota'], '.3f'):>7} "
                         f"{_fmt(r['motp'], '.3f'):>7} {r['num_switches']:>5} {r['num_misses']:>6} "
                         f"{r['num_false_positives']:>6} {_fmt(r['idf1'], '.3f'):>6} "
                         f"{_fmt(r['timing']['pipeline_scans_per_s'], ',.0f'):>8}")
        for name, t in pooled.items():
            lines.append(f"{'(' + name + ', pooled)':<24} {t['scans']:>6} {_fmt(t['mota'], '.3f'):>7} "
                         f"{_fmt(t['motp'], '.3f'):>7} {t['num_switches']:>5} {t['num_misses']:>6} "
                         f"{t['num_false_positives']:>6} {'-':>6}")
    else:
        lines.append(f"{'sequence':<24} {'target':>6} {'valid':>6} {'IDsw':>5} {'miss':>6} {'miss %':>7} "
                     f"{'MOTP m':>7} {'scans/s':>8}")
        for r in results:
            lines.append(f"{r['sequence'][:24]:<24} {r['target']:>6} {r['valid_frames']:>6} {r['num_switches']:>5} "
                         f"{r['num_misses']:>6} {_fmt(r['misses_pct'], '.1f'):>7} {_fmt(r['motp'], '.3f'):>7} "
                         f"{_fmt(r['timing']['pipeline_scans_per_s'], ',.0f'):>8}")
        for name, t in pooled.items():
            lines.append(f"{'(' + name + ', pooled)':<24} {'':>6} {t['valid_frames']:>6} {t['num_switches']:>5} "
                         f"{t['num_misses']:>6} {_fmt(t['misses_pct'], '.1f'):>7}")
    for r in results:
        t = r["timing"]
        lines.append(f"  {r['sequence']}: per scan: detect {t['detect_ms_per_scan']:.3f} ms, anchoring core "
                     f"{t['anchoring_ms_per_scan']:.3f} ms (detector + core alone: "
                     f"{_fmt(t['pipeline_only_scans_per_s'], ',.0f')} scans/s), eval glue "
                     f"{t['eval_glue_ms_per_scan']:.3f} ms, matching {t['matching_ms_per_scan']:.3f} ms; "
                     f"metrics {t['metrics_s']:.2f} s; {r['percepts_per_scan']:.2f} leg percepts/scan, "
                     f"{r['anchors_created']} anchors created")
    return "\n".join(lines)


def draw_png(path: Path, results: list[dict]) -> None:
    """Top-down tracks per sequence: labels as lines (one colour per person), anchors as dots."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(7 * len(results), 6.5), squeeze=False)
    for ax, r in zip(axes[0], results):
        gt, run, poses = r["_"]["gt"], r["_"]["run"], r["_"]["poses"]
        tracks: dict[str, list] = {}
        for ids, xy in gt:
            for p, q in zip(ids, xy.tolist()):
                tracks.setdefault(p, []).append(q)
        cmap = plt.get_cmap("tab10")
        for n, (p, pts) in enumerate(sorted(tracks.items())):
            a = np.array(pts)
            lw = 6.0 if p == r.get("target") else 4.0
            ax.plot(a[:, 0], a[:, 1], "-", color=cmap(n % 10), lw=lw, alpha=0.3, solid_capstyle="round",
                    label=f"label {p}")
            ax.scatter(a[-1:, 0], a[-1:, 1], color=cmap(n % 10), s=60, alpha=0.5)
        hx = [xy for xy in run.hyp_xy if len(xy)]
        hi = [ids for ids, xy in zip(run.hyp_ids, run.hyp_xy) if len(xy)]
        if hx:
            a = np.vstack(hx)
            c = np.concatenate([np.array(i) for i in hi])
            ax.scatter(a[:, 0], a[:, 1], c=c % 20, cmap="tab20", vmin=0, vmax=19, s=7, marker="x", lw=0.8,
                       label="person anchors (colour = id, 'a<id>' where it starts)")
            for aid in np.unique(c):
                first = a[np.flatnonzero(c == aid)[0]]
                ax.annotate(f"a{aid}", first, fontsize=7, xytext=(3, 3), textcoords="offset points")
        if r["odom"]:
            ax.plot(poses[:, 0], poses[:, 1], "k--", lw=1, label="robot")
        else:
            ax.plot([0], [0], "k^", ms=8, label="robot")
        if r["mode"] == "general":
            title = (f"{r['sequence']}: MOTA {_fmt(r['mota'], '.2f')}, MOTP {_fmt(r['motp'], '.2f')} m, "
                     f"IDsw {r['num_switches']}, IDF1 {_fmt(r['idf1'], '.2f')}")
        else:
            title = (f"{r['sequence']}: follow {r['target']}: IDsw {r['num_switches']}, misses {r['num_misses']}/"
                     f"{r['valid_frames']}, MOTP {_fmt(r['motp'], '.2f')} m")
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, odometry frame)" if r["odom"] else "x (m, robot frame)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def public(r: dict) -> dict:
    return {k: v for k, v in r.items() if k != "_"}


RESULT_KEYS = ("mota", "motp", "idf1", "num_switches", "num_misses", "num_false_positives", "num_objects",
               "num_matches", "num_frames", "num_unique_objects", "valid_frames", "misses_pct", "labels_scored",
               "scans", "target", "mode")


def results_by_name(results: list[dict]) -> dict:
    """{sequence: the CLEAR-MOT figures} (keys missing in a mode are null)."""
    out: dict = {}
    for r in results:
        name, n = r["sequence"], 2
        while name in out:  # two folders of one name
            name, n = f"{r['sequence']}#{n}", n + 1
        out[name] = {k: r.get(k) for k in RESULT_KEYS}
    return out


def parse_max_age(text: str) -> float | str:
    """Seconds (>= 0, 'inf' allowed) or 'scan' (one scan period of each sequence)."""
    if text.strip().lower() == "scan":
        return "scan"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither seconds nor 'scan'") from None
    if math.isnan(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: the age must be >= 0 seconds")
    return v


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


ROBOT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "robot-pc1.toml"


@dataclass(frozen=True)
class RobotPipeline:
    """The laser pipeline a robot's settings file runs: detector, leg tracker, anchoring parameters."""

    preset: str
    detector: object
    tracker_params: object  # LegTrackerParams, or None without the tracker
    core_params: object     # AnchoringParameters

    @classmethod
    def from_config(cls, path: Path, preset: str | None = None, tracker: str | None = None) -> "RobotPipeline":
        """[base] leg_preset with its [base.legs] overrides (or `preset` with its own parameters),
        [base.tracker] (or `tracker` 'on'/'off' with its parameters), [anchoring] of `path`."""
        from anchorbot.common.settings import SettingsError, load_settings, service_settings
        from anchorbot.services.anchoring.service import NAME, AnchoringSection, parameters_from_section
        from anchorbot.services.base.leg_model_file import make_detector
        from anchorbot.services.base.leg_tracker import with_candidate_threshold
        from anchorbot.services.base.service import BaseSettings, make_leg_detector

        if not Path(path).is_file():
            raise TrackDataError(f"{path}: no such settings file (--config)")
        try:
            base = load_settings(BaseSettings, path).base  # type: ignore[attr-defined]
            anchoring = load_settings(service_settings(NAME, AnchoringSection), path).anchoring  # type: ignore[attr-defined]
        except SettingsError as exc:
            raise TrackDataError(f"--config: {exc}") from None
        detector = make_leg_detector(base) if preset is None else make_detector(preset)
        on = base.tracker.enabled if tracker is None else tracker == "on"
        params = base.tracker.params() if on else None
        if params is not None:
            detector = with_candidate_threshold(detector, params)
        return cls(preset or base.leg_preset, detector, params, parameters_from_section(anchoring))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot eval track", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="*", type=Path, help="sequence folders (scans.csv, meta.json, gt_people.csv "
                                                       "[, odom.csv]); `anchorbot.tools.ops.export_sequence` and "
                                                       "`anchorbot dev-suite` write them")
    ap.add_argument("--suite", choices=("dev",), help="run the real-data development suite (tools/eval/dev_suite.py), "
                                                      "generated first if missing or stale")
    ap.add_argument("--suite-dir", type=Path, help="where the suite lives (default build/dev-suite)")
    ap.add_argument("--bearing-deg", nargs=2, type=_finite_float, metavar=("MIN", "MAX"),
                    help="only labels and hypotheses at these bearings in the laser frame count "
                         "(Leigh's moving-robot convention: -80 12)")
    ap.add_argument("--mode", choices=MODES, default="general", help="general (all people) or following (the target)")
    ap.add_argument("--target", help="following mode: the person id to follow (default: meta.json 'target', "
                                     "else the person closest to the robot in the first labelled scans)")
    from anchorbot.services.base.leg_detection import DEFAULT_PRESET, PRESET_NAMES
    ap.add_argument("--preset", choices=PRESET_NAMES, default=None,
                    help=f"leg detector preset with its own parameters (default: --config's [base] leg_preset "
                         f"with its [base.legs] overrides; the code default is {DEFAULT_PRESET})")
    ap.add_argument("--max-age", type=parse_max_age, default=math.inf, metavar="S",
                    help="count an anchor as a hypothesis only if its legs were seen within S seconds "
                         "(default: every anchor the core publishes; 0 = grounded in this scan only; "
                         "'scan' = one scan period of each sequence, Leigh's moving-robot convention)")
    ap.add_argument("--tracker", choices=("on", "off"), default=None,
                    help="the leg tracker between detector and anchoring core (services/base/leg_tracker.py) "
                         "with --config's [base.tracker] parameters (default: as --config sets it, on for "
                         "robot-pc1.toml); its time counts as detection")
    ap.add_argument("--config", type=Path, default=ROBOT_CONFIG, metavar="TOML",
                    help="the robot settings whose pipeline is scored: [base] leg preset and [base.legs] "
                         "overrides, [base.tracker], [anchoring] (e.g. the find range); default "
                         "config/robot-pc1.toml, what the real robot's pc1 runs. --preset / --tracker override it")
    ap.add_argument("--radius", type=float, default=MATCH_RADIUS_M, help="match gate in metres (default 0.75)")
    ap.add_argument("--json", action="store_true", help="print a machine-readable summary instead of the table")
    ap.add_argument("--png", type=Path, help="write the tracks top-down (labels vs anchors) to this PNG")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    from anchorbot.services.base.leg_model_file import LegModelError

    if not args.dirs and not args.suite:
        print("eval track: give sequence folders or --suite dev", file=sys.stderr)
        return 2
    if args.bearing_deg is not None and args.bearing_deg[0] > args.bearing_deg[1]:
        print(f"eval track: --bearing-deg {args.bearing_deg[0]:g} {args.bearing_deg[1]:g}: MIN exceeds MAX",
              file=sys.stderr)
        return 2
    try:
        dirs = list(args.dirs)
        if args.suite == "dev":
            from anchorbot.tools.eval import dev_suite
            try:
                suite = dev_suite.ensure(args.suite_dir or dev_suite.DEFAULT_OUT, progress=not args.quiet)
            except (dev_suite.DevSuiteError, OSError) as exc:
                raise TrackDataError(f"dev suite: {exc}") from None
            if args.mode == "following":
                suite = [d for d in suite if "target" in json.loads((d / "meta.json").read_text())]
            dirs += suite
        seqs = [load_sequence(d) for d in dirs]
        robot = RobotPipeline.from_config(args.config, args.preset, args.tracker)
        detector, tracker_params, core_params = robot.detector, robot.tracker_params, robot.core_params
        args.preset, args.tracker = robot.preset, "on" if tracker_params is not None else "off"
    except (TrackDataError, LegModelError) as exc:
        print(f"eval track: {exc}", file=sys.stderr)
        return 2
    results = []
    sector = tuple(args.bearing_deg) if args.bearing_deg is not None else None
    for seq in seqs:
        bar = ProgressBar(seq.n_scans, seq.name, enabled=not args.quiet)
        max_age = seq.scan_period_s if args.max_age == "scan" else args.max_age
        try:
            results.append(evaluate(seq, detector, args.mode, args.target, core_params, max_age, args.radius, bar,
                                    sector, tracker_params))
        except TrackDataError as exc:
            print(f"eval track: {exc}", file=sys.stderr)
            return 2
    if args.png:
        draw_png(args.png, results)
        print(f"wrote {args.png}", file=sys.stderr)
    summary = {"mode": args.mode, "config": str(args.config), "preset": args.preset, "tracker": args.tracker,
               "find_max_range_m": core_params.find_max_range_m, "match_radius_m": args.radius,
               "max_age_s": args.max_age if args.max_age == "scan" or not math.isinf(args.max_age) else None,
               "bearing_deg": list(sector) if sector is not None else None,
               "results": results_by_name(results), "totals": totals(results, args.mode),
               "sequences": [public(r) for r in results]}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(format_table(results, args.mode))
    return 0


if __name__ == "__main__":
    sys.exit(main())
