"""`anchorbot train-legs`: train the learned leg preset from labelled and leg-free scan sets.

Boosted oblivious trees (Newton steps on the logistic loss, histogram splits on quantile bins)
over the detector's segment features, fitted in numpy and shipped as arrays
(services/base/leg_model.npz + .json provenance). The decision threshold is chosen on held-out
scores: leave-one-set-out over the labelled sets, negatives split into first/second halves in time.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.base.leg_classifier import ObliviousBoost
from services.base.leg_detection import FEATURE_NAMES, LEARNED_GATES
from services.base.leg_model_file import MODEL_PATH, save_model
from services.base.scan_file import ScanSet
from tools.leg_dataset import Rows, collect, default_paths, load_sets, simulated_set, split_halves

SIM_SCANS = 600        # simulated scans added to the training data by default
SIM_TRAIN_SEED = 0     # evaluation simulates with other seeds


# Columns the classifier may use: everything but the raw beam count n and `fill` (both depend on the
# scanner's angular step; arc_m is the step- and range-normalised count).
MODEL_FEATURES: tuple[str, ...] = tuple(f for f in FEATURE_NAMES if f not in ("n", "fill"))


@dataclass(frozen=True)
class BoostConfig:
    n_trees: int = 120
    depth: int = 4
    learning_rate: float = 0.15
    l2: float = 1.0
    n_bins: int = 48
    positive_weight: float = 4.0


def fit_oblivious(X: np.ndarray, y: np.ndarray, cfg: BoostConfig = BoostConfig(),
                  columns: tuple[str, ...] = MODEL_FEATURES) -> ObliviousBoost:
    """Deterministic gradient boosting of oblivious trees on the logistic loss, over `columns` of X."""
    cols = np.array([FEATURE_NAMES.index(c) for c in columns], np.intp)
    X = X[:, cols]
    n, nf = X.shape
    w = np.where(y == 1, cfg.positive_weight, 1.0)
    qs = np.linspace(0, 1, cfg.n_bins + 2)[1:-1]
    edges = [np.unique(np.quantile(X[:, f], qs)) for f in range(nf)]
    Xb = np.stack([np.searchsorted(edges[f], X[:, f], side="left") for f in range(nf)], axis=1)
    # bin b means edges[b-1] < x <= edges[b]; split "x > edges[j]" sends bins > j right
    nb = cfg.n_bins + 1
    prior = float(np.clip(np.average(y, weights=w), 1e-6, 1 - 1e-6))
    bias = float(np.log(prior / (1 - prior)))
    F = np.full(n, bias)
    feats = np.zeros((cfg.n_trees, cfg.depth), np.intp)
    thrs = np.zeros((cfg.n_trees, cfg.depth))
    leaves = np.zeros((cfg.n_trees, 1 << cfg.depth))
    for t in range(cfg.n_trees):
        p = 1.0 / (1.0 + np.exp(-F))
        g = w * (p - y)
        h = w * np.maximum(p * (1 - p), 1e-6)
        leaf = np.zeros(n, np.intp)
        for d in range(cfg.depth):
            nl = 1 << d
            best = (-np.inf, 0, 0)
            for f in range(nf):
                ne = len(edges[f])
                if ne == 0:
                    continue
                key = leaf * nb + Xb[:, f]
                G = np.bincount(key, weights=g, minlength=nl * nb).reshape(nl, nb)
                H = np.bincount(key, weights=h, minlength=nl * nb).reshape(nl, nb)
                GL = np.cumsum(G, axis=1)[:, :ne]
                HL = np.cumsum(H, axis=1)[:, :ne]
                Gt, Ht = G.sum(1, keepdims=True), H.sum(1, keepdims=True)
                gain = (GL ** 2 / (HL + cfg.l2) + (Gt - GL) ** 2 / (Ht - HL + cfg.l2)).sum(0)
                j = int(np.argmax(gain))
                if gain[j] > best[0]:
                    best = (float(gain[j]), f, j)
            _, f, j = best
            feats[t, d] = f
            thrs[t, d] = edges[f][j] if len(edges[f]) else np.inf
            leaf = leaf * 2 + (X[:, f] > thrs[t, d])
        G = np.bincount(leaf, weights=g, minlength=1 << cfg.depth)
        H = np.bincount(leaf, weights=h, minlength=1 << cfg.depth)
        vals = -cfg.learning_rate * G / (H + cfg.l2)
        leaves[t] = vals
        F += vals[leaf]
    return ObliviousBoost(cols[feats], thrs, leaves, bias, FEATURE_NAMES)


def split_for_training(sets: list[ScanSet]) -> tuple[list[ScanSet], list[int], list[tuple[int, int]]]:
    """Labelled sets as they are; every unlabelled set as (first half, second half) in time."""
    out: list[ScanSet] = []
    pos: list[int] = []
    neg_halves: list[tuple[int, int]] = []
    for s in sets:
        if s.legs is not None:
            pos.append(len(out))
            out.append(s)
        else:
            a, b = split_halves(s)
            neg_halves.append((len(out), len(out) + 1))
            out.extend([a, b])
    return out, pos, neg_halves


def held_out_folds(pos: list[int], neg_halves: list[tuple[int, int]]):
    """(train groups, test groups) pairs: each labelled set held out once per negative half."""
    for k in pos:
        for h in (0, 1):
            train = [p for p in pos if p != k] + [pair[1 - h] for pair in neg_halves]
            test = [k] + [pair[h] for pair in neg_halves]
            yield train, test


def choose_threshold(scores: np.ndarray, y: np.ndarray, group_rows: list[np.ndarray], group_scans: list[int],
                     target_fp: float) -> float:
    """Smallest threshold whose held-out false positives per scan stay <= target in every unlabelled
    group (negative_2, the Intel log, ...): the largest of the per-group thresholds."""
    best = 0.05
    for rows, n_scans in zip(group_rows, group_scans):
        neg = np.sort(scores[rows & (y == 0)])[::-1]
        allowed = int(np.floor(target_fp * n_scans))
        if allowed < len(neg):
            best = max(best, float(neg[allowed]) + 1e-9)
    return float(min(best, 0.99))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot train-legs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", type=Path,
                    help="scan folders / CARMEN logs (default: the six positive_*_extracted sets, "
                         "negative_2 and the Intel log under ../shared/data)")
    ap.add_argument("--out", type=Path, default=MODEL_PATH, help=f"model file (default {MODEL_PATH})")
    ap.add_argument("--trees", type=int, default=BoostConfig.n_trees)
    ap.add_argument("--depth", type=int, default=BoostConfig.depth)
    ap.add_argument("--target-fp", type=float, default=0.3,
                    help="held-out false positives per negative scan the threshold aims at (default 0.3)")
    ap.add_argument("--no-cv", action="store_true", help="skip the held-out threshold choice (use 0.5)")
    ap.add_argument("--sim-scans", type=int, default=SIM_SCANS,
                    help=f"add this many simulated labelled scans (services/sim, seed {SIM_TRAIN_SEED}) "
                         f"to the training data (default {SIM_SCANS}; 0 = real scans only)")
    args = ap.parse_args(argv)
    paths = args.paths or default_paths()
    cfg = BoostConfig(n_trees=args.trees, depth=args.depth)
    sets = load_sets(paths)
    if args.sim_scans > 0:
        print(f"simulating {args.sim_scans} scans", file=sys.stderr)
        sets.append(simulated_set(args.sim_scans, SIM_TRAIN_SEED, "sim-train"))
    parts, pos, neg_halves = split_for_training(sets)
    rows: Rows = collect(parts, LEARNED_GATES)
    print(f"{len(rows.y)} gated segments, {int(rows.y.sum())} legs", file=sys.stderr)
    threshold = 0.5
    if not args.no_cv and pos and neg_halves:
        scores = np.zeros(len(rows.y))
        counts = np.zeros(len(rows.y))
        for fold, (train, test) in enumerate(held_out_folds(pos, neg_halves)):
            print(f"  held-out fold {fold + 1}/{2 * len(pos)}", file=sys.stderr)
            tr = np.isin(rows.group, train)
            te = np.isin(rows.group, test)
            m = fit_oblivious(rows.X[tr], rows.y[tr], cfg)
            scores[te] += m.predict_proba(rows.X[te])
            counts[te] += 1
        scores /= np.maximum(counts, 1)
        groups = sorted({parts[i].group for pair in neg_halves for i in pair})
        members = [[i for pair in neg_halves for i in pair if parts[i].group == g] for g in groups]
        threshold = choose_threshold(scores, rows.y, [np.isin(rows.group, m) for m in members],
                                     [sum(parts[i].n_scans for i in m) for m in members], args.target_fp)
        print(f"threshold {threshold:.3f} for <= {args.target_fp} held-out FP/scan", file=sys.stderr)
    model = fit_oblivious(rows.X, rows.y, cfg)
    params = LEARNED_GATES.model_copy(update={"score_threshold": threshold})
    provenance = {
        "what": "anchorbot learned leg preset: boosted oblivious trees over segment features",
        "trained_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "sources": [str(Path(p).resolve().relative_to(Path(p).resolve().parents[2]))
                    if len(Path(p).resolve().parents) > 2 else str(p) for p in paths],
        "credit": "leg_tracker data: BSD-3-Clause, A. Leigh et al., ICRA 2015; Intel log: Radish, D. Haehnel",
        "n_rows": int(len(rows.y)), "n_legs": int(rows.y.sum()),
        "config": cfg.__dict__, "score_threshold": threshold, "target_fp_per_scan": args.target_fp,
        "gates": LEARNED_GATES.model_dump(), "feature_names": list(FEATURE_NAMES),
        "model_features": list(MODEL_FEATURES), "sim_scans": args.sim_scans, "sim_seed": SIM_TRAIN_SEED,
    }
    save_model(args.out, model, params, provenance)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes) and {args.out.with_suffix('.json')}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
