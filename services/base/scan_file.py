"""Recorded laser scans from disk: the CSV + meta.json folders of ../shared/data and CARMEN logs.

This is the shell side of the leg pipeline (file reading); it is also the replay source of the
laser driver. Every reader raises ScanFileError naming the file and what is wrong with it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from anchorbot.common.messages import LaserScan


class ScanFileError(ValueError):
    """A scan file or folder that cannot be read, with the path and the reason."""

    def __init__(self, path: Path | str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


@dataclass(frozen=True)
class ScanSet:
    """Scans of one file: ranges (n_scans x n_beams, metres, NaN/inf/0 = no return) and geometry."""

    name: str
    path: str
    ranges_m: np.ndarray
    stamps_s: np.ndarray
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    frame_id: str = "laser"
    legs: np.ndarray | None = None  # rows: scan_idx, x_m, y_m (laser frame); None = unlabelled
    group: str = ""  # the data set this file belongs to (negative_2 has three files)
    extra: dict = field(default_factory=dict)

    @property
    def n_scans(self) -> int:
        return int(self.ranges_m.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[1])

    def angles_rad(self) -> np.ndarray:
        return self.angle_min_rad + self.angle_increment_rad * np.arange(self.n_beams)

    def legs_in_scan(self, i: int) -> np.ndarray:
        """Labelled leg centres (k x 2) of scan i; empty for unlabelled sets."""
        if self.legs is None or len(self.legs) == 0:
            return np.zeros((0, 2))
        return self.legs[self.legs[:, 0] == i, 1:3]

    def subset(self, rows: np.ndarray, name: str | None = None) -> "ScanSet":
        """The scans at `rows` (indices), labels renumbered to the new scan order."""
        rows = np.asarray(rows, dtype=int)
        legs = None
        if self.legs is not None:
            remap = -np.ones(self.n_scans, dtype=int)
            remap[rows] = np.arange(len(rows))
            keep = np.isin(self.legs[:, 0].astype(int), rows)
            legs = self.legs[keep].copy()
            legs[:, 0] = remap[legs[:, 0].astype(int)]
        return ScanSet(name or self.name, self.path, self.ranges_m[rows], self.stamps_s[rows],
                       self.angle_min_rad, self.angle_increment_rad, self.range_min_m,
                       self.range_max_m, self.frame_id, legs, self.group, dict(self.extra))

    def laser_scans(self) -> Iterator[LaserScan]:
        """The scans as LaserScan messages (stamp_ns from the sensor stamp)."""
        for i in range(self.n_scans):
            yield LaserScan(stamp_ns=max(int(round(float(self.stamps_s[i]) * 1e9)), 0), seq=i,
                            frame_id=self.frame_id, angle_min_rad=self.angle_min_rad,
                            angle_increment_rad=self.angle_increment_rad,
                            range_min_m=self.range_min_m, range_max_m=self.range_max_m,
                            ranges_m=self.ranges_m[i])


def _geometry(meta: dict, where: Path) -> dict:
    try:
        g = {k: float(meta[k]) for k in ("angle_min", "angle_increment", "range_min", "range_max")}
    except (KeyError, TypeError, ValueError) as exc:
        raise ScanFileError(where, f"meta.json scan entry lacks a numeric {exc}") from None
    if not (0 < g["angle_increment"] <= math.radians(10)) or not math.isfinite(g["angle_min"]):
        raise ScanFileError(where, f"implausible angle_increment {g['angle_increment']} rad")
    if not (0 <= g["range_min"] < g["range_max"]):
        raise ScanFileError(where, f"range_min {g['range_min']} / range_max {g['range_max']} invalid")
    return g


def read_scan_csv(path: Path, meta: dict, name: str, group: str = "",
                  legs: np.ndarray | None = None) -> ScanSet:
    """One scans CSV (header; idx, stamp, bag_time, r0..rN-1) with the geometry in `meta`."""
    g = _geometry(meta, path)
    try:
        with open(path, "r", encoding="ascii") as fh:
            header = fh.readline()
            if not header.startswith("idx"):
                raise ScanFileError(path, f"header should start with 'idx', got {header[:40]!r}")
            rows = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=np.float64)
    except OSError as exc:
        raise ScanFileError(path, f"cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise ScanFileError(path, f"malformed row ({exc})") from None
    if rows.shape[1] < 4 or rows.shape[0] == 0:
        raise ScanFileError(path, f"expected rows of idx, stamp, bag_time, ranges; got shape {rows.shape}")
    n_expected = meta.get("n_ranges")
    if n_expected is not None and rows.shape[1] - 3 != int(n_expected):
        raise ScanFileError(path, f"{rows.shape[1] - 3} ranges per row, meta.json says {n_expected}")
    ranges = np.ascontiguousarray(rows[:, 3:])
    _check_stamps(path, rows[:, 1])
    return ScanSet(name=name, path=str(path), ranges_m=ranges, stamps_s=rows[:, 1].copy(),
                   angle_min_rad=g["angle_min"], angle_increment_rad=g["angle_increment"],
                   range_min_m=g["range_min"], range_max_m=g["range_max"],
                   frame_id=str(meta.get("frame_id", "laser")), legs=legs, group=group or name)


def _check_stamps(path: Path, stamps_s: np.ndarray) -> None:
    """A NaN or infinite stamp would stall a timed replay without a word (issue 15)."""
    bad = np.flatnonzero(~np.isfinite(stamps_s))
    if len(bad):
        raise ScanFileError(path, f"{len(bad)} scan stamps are not finite numbers (the first in scan {bad[0]}: "
                                  f"{stamps_s[bad[0]]})")


def read_scan_folder(folder: Path) -> list[ScanSet]:
    """A folder with meta.json (under 'scans' or 'topics.<name>') and its CSVs; legs.csv if present."""
    folder = Path(folder)
    meta_path = folder / "meta.json"
    if not meta_path.is_file():
        raise ScanFileError(folder, "no meta.json (expected a scan folder or a CARMEN .log file)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ScanFileError(meta_path, f"not valid JSON ({exc})") from None
    group = folder.name
    legs = None
    if "legs" in meta or (folder / "legs.csv").is_file():
        legs_path = folder / meta.get("legs", {}).get("file", "legs.csv")
        try:
            legs = np.loadtxt(legs_path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
        except (OSError, ValueError) as exc:
            raise ScanFileError(legs_path, f"cannot read labels ({exc})") from None
        if legs.size == 0:
            legs = np.zeros((0, 3))
        if legs.shape[1] != 3:
            raise ScanFileError(legs_path, f"expected columns scan_idx,x,y; got {legs.shape[1]}")
    if "scans" in meta:
        entry = meta["scans"]
        return [read_scan_csv(folder / entry.get("file", "scans.csv"), entry, group, group, legs)]
    if "topics" in meta and isinstance(meta["topics"], dict) and meta["topics"]:
        return [read_scan_csv(folder / entry.get("file", f"{topic}.csv"), entry,
                              f"{group}/{topic}", group, None)
                for topic, entry in sorted(meta["topics"].items())]
    raise ScanFileError(meta_path, "meta.json has neither 'scans' nor 'topics'")


def read_carmen_log(path: Path, fov_rad: float = math.pi) -> ScanSet:
    """FLASER lines of a CARMEN log: n beams over 180 deg from -90 deg (the robot's right)."""
    path = Path(path)
    scans: list[np.ndarray] = []
    stamps: list[float] = []
    n_beams = None
    try:
        fh = open(path, "r", encoding="ascii", errors="replace")
    except OSError as exc:
        raise ScanFileError(path, f"cannot read ({exc.strerror})") from None
    with fh:
        for lineno, line in enumerate(fh, 1):
            if not line.startswith("FLASER"):
                continue
            parts = line.split()
            try:
                n = int(parts[1])
                values = np.array(parts[2:2 + n], dtype=np.float64)
                stamp = float(parts[2 + n + 6]) if len(parts) > 2 + n + 6 else float(len(scans))
            except (IndexError, ValueError) as exc:
                raise ScanFileError(path, f"line {lineno}: malformed FLASER ({exc})") from None
            if len(values) != n or n < 2:
                raise ScanFileError(path, f"line {lineno}: FLASER says {n} beams, has {len(values)}")
            if n_beams is None:
                n_beams = n
            elif n != n_beams:
                raise ScanFileError(path, f"line {lineno}: {n} beams, earlier lines had {n_beams}")
            scans.append(values)
            stamps.append(stamp)
    if not scans:
        raise ScanFileError(path, "no FLASER lines (not a CARMEN log?)")
    assert n_beams is not None
    ranges = np.vstack(scans)
    _check_stamps(path, np.array(stamps))
    inc = fov_rad / n_beams
    # CARMEN writes the sensor's maximum range for "no return"; treat >= 80 m as absent
    return ScanSet(name=path.stem, path=str(path), ranges_m=ranges, stamps_s=np.array(stamps),
                   angle_min_rad=-fov_rad / 2, angle_increment_rad=inc, range_min_m=0.0,
                   range_max_m=float(min(max(np.nanmax(ranges), 1.0), 80.0)),
                   frame_id="laser", legs=None, group=path.stem)


def read_scans(path: Path | str) -> list[ScanSet]:
    """Any supported source: a scan folder or a CARMEN .log file."""
    path = Path(path)
    if path.is_dir():
        return read_scan_folder(path)
    if path.is_file():
        return [read_carmen_log(path)]
    raise ScanFileError(path, "does not exist")


def write_scan_folder(folder: Path | str, ranges_m: np.ndarray, stamps_s: np.ndarray, *,
                      angle_min_rad: float, angle_increment_rad: float, range_min_m: float,
                      range_max_m: float, bag_times_s: np.ndarray | None = None, frame_id: str = "laser",
                      extra_meta: dict | None = None, range_decimals: int = 4) -> Path:
    """Write scans in the ../shared/data format read_scan_folder reads back: scans.csv (idx, stamp,
    bag_time, r0..rN-1; no return written as inf) and meta.json (geometry under 'scans', plus
    `extra_meta` at the top level, e.g. a labelled sequence's 'target')."""
    folder = Path(folder)
    r = np.asarray(ranges_m, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] == 0 or r.shape[1] < 2:
        raise ScanFileError(folder, f"ranges must be n_scans x n_beams (>= 1 x 2), got shape {r.shape}")
    stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
    bag = stamps if bag_times_s is None else np.asarray(bag_times_s, dtype=np.float64).reshape(-1)
    if len(stamps) != r.shape[0] or len(bag) != r.shape[0]:
        raise ScanFileError(folder, f"{r.shape[0]} scans but {len(stamps)} stamps / {len(bag)} bag times")
    _geometry({"angle_min": angle_min_rad, "angle_increment": angle_increment_rad, "range_min": range_min_m,
               "range_max": range_max_m}, folder)
    folder.mkdir(parents=True, exist_ok=True)
    n_scans, n = r.shape
    r = np.where(np.isfinite(r) & (r > 0), r, np.inf)
    rows = np.column_stack([np.arange(n_scans, dtype=np.float64), stamps, bag, r])
    header = "idx,stamp,bag_time," + ",".join(f"r{k}" for k in range(n))
    fmt = ["%d", "%.9f", "%.9f"] + [f"%.{int(range_decimals)}f"] * n
    np.savetxt(folder / "scans.csv", rows, delimiter=",", header=header, comments="", fmt=fmt)
    entry = {"frame_id": frame_id, "angle_min": float(angle_min_rad),
             "angle_max": float(angle_min_rad + angle_increment_rad * (n - 1)),
             "angle_increment": float(angle_increment_rad), "range_min": float(range_min_m),
             "range_max": float(range_max_m), "n_ranges": int(n), "n_scans": int(n_scans), "file": "scans.csv"}
    meta = dict(extra_meta or {})
    meta["scans"] = entry
    (folder / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return folder
