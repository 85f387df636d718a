"""Segment feature rows with leg / non-leg labels from recorded scan sets (training and evaluation).

A gated segment of a labelled scan is a leg if its centroid lies within POS_RADIUS_M of a labelled
leg centre, a non-leg if it is farther than NEG_RADIUS_M from every label, and ignored between.
Scans of labelled sets without any label are skipped (the person may be there unlabelled). Every
gated segment of an unlabelled (negative) set is a non-leg.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.base.leg_detection import LEARNED_GATES, N_FEATURES, LegDetector, LegParams, gate
from services.base.scan_file import ScanSet, read_scans

POS_RADIUS_M = 0.1
NEG_RADIUS_M = 0.5
DATA_ROOT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def default_paths(root: Path = DATA_ROOT) -> list[Path]:
    """The evaluation sets of issue 2: the six labelled positive sets, negative_2, the Intel log."""
    tr = root / "laser" / "leg_tracker" / "training"
    pos = sorted(p for p in tr.glob("positive_*_extracted") if p.is_dir() and p.name[9:10].isdigit())
    return pos + [tr / "negative_2", root / "laser" / "carmen" / "intel-corrected.log"]


def load_sets(paths: list[Path | str], progress: bool = True) -> list[ScanSet]:
    out: list[ScanSet] = []
    for p in paths:
        if progress:
            print(f"reading {p}", file=sys.stderr)
        out.extend(read_scans(p))
    return out


def split_halves(s: ScanSet) -> tuple[ScanSet, ScanSet]:
    """First and second half of a set's scans in time (the negative sets' train/test split)."""
    h = s.n_scans // 2
    return (s.subset(np.arange(h), s.name + "[:half]"),
            s.subset(np.arange(h, s.n_scans), s.name + "[half:]"))


@dataclass
class Rows:
    X: np.ndarray        # (m, N_FEATURES)
    y: np.ndarray        # (m,) 1 leg, 0 non-leg
    group: np.ndarray    # (m,) index of the set each row came from


def collect(sets: list[ScanSet], gates: LegParams = LEARNED_GATES, progress: bool = True) -> Rows:
    det = LegDetector(gates, all_features=True)
    X, y, g = [], [], []
    for k, s in enumerate(sets):
        if progress:
            print(f"  features of {s.name} ({s.n_scans} scans)", file=sys.stderr)
        a = s.angles_rad()
        labelled = s.legs is not None
        for i in range(s.n_scans):
            L = s.legs_in_scan(i)
            if labelled and len(L) == 0:
                continue
            seg = det.detect_detail(s.ranges_m[i], a, s.range_min_m, s.range_max_m).segments
            c = np.flatnonzero(gate(seg.features, gates))
            if c.size == 0:
                continue
            F = seg.features[c]
            if labelled:
                xy = seg.centre_xy[c]
                d = np.hypot(xy[:, None, 0] - L[None, :, 0], xy[:, None, 1] - L[None, :, 1]).min(1)
                lab = np.where(d < POS_RADIUS_M, 1, np.where(d > NEG_RADIUS_M, 0, -1))
                F, lab = F[lab >= 0], lab[lab >= 0]
            else:
                lab = np.zeros(len(F), int)
            X.append(F)
            y.append(lab)
            g.append(np.full(len(F), k))
    if not X:
        return Rows(np.zeros((0, N_FEATURES)), np.zeros(0, int), np.zeros(0, int))
    return Rows(np.vstack(X), np.concatenate(y), np.concatenate(g))
