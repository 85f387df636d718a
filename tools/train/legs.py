"""`anchorbot train-legs`: train the learned leg preset from labelled and leg-free scan sets.

A scikit-learn tree ensemble (HistGradientBoostingClassifier by default, or a random forest /
extra trees) over the detector's segment features, flattened to arrays (leg_classifier.TreeEnsemble)
and shipped as services/base/leg_model.npz + .json provenance; no scikit-learn at run time.

Training data (tools/train/leg_dataset.py): the labelled positive sets (their background segments are
negatives too), negative_2's three lasers, the Intel log, the static background of
demo_stationary (its people are unlabelled), the labelled people pasted at other ranges and
bearings into the negative scans (native geometry and resampled to the robot's 0.5 deg), and
optionally simulated scans; the labelled sets resampled to 0.5 deg are tested with their source set
(the "at 0.5 deg" figures) and train only with --resampled-weight. Held-out folds: leave one
labelled set out x train on one half in time of every negative file, test on the other; a pasted scan is in a fold's training data only if
neither its person's set nor its background is tested. The held-out scores give the calibration
(isotonic, kept as a piecewise-linear map) and the decision thresholds (held-out false positives per
scan <= target in every leg-free group, half of the budget for weaker legs that a partner leg backs:
choose_thresholds; only the leg-free scans' scores choose them). Memory is capped (RLIMIT_AS), seeds are fixed.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import resource
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from anchorbot.services.base.leg_classifier import TreeEnsemble
from anchorbot.services.base.leg_detection import FEATURE_NAMES, LEARNED_GATES
from anchorbot.services.base.leg_model_file import MODEL_PATH, save_model
from anchorbot.services.base.leg_motion import FREE_SPACE_FEATURES, MOTION_FEATURES, MOTION_LAG_S
from anchorbot.services.base.scan_file import ScanSet
from anchorbot.tools.train.leg_dataset import (
    DEMO_STATIONARY,
    RESAMPLED_GROUP,
    ROBOT_INCREMENT_RAD,
    Rows,
    collect,
    default_paths,
    extract_people,
    load_sets,
    paste_people,
    robot_geometry,
    simulated_set,
    split_halves,
    static_only,
    with_motion,
)

SIM_SCANS = 300        # simulated scans added to the training data by default
SIM_TRAIN_SEED = 0     # evaluation simulates with other seeds
PASTE_SCANS = 40       # pasted scans per (person set, background half, geometry)
MEMORY_CAP_BYTES = 6 << 30
# Half the false-positive budget to legs that score above the single threshold, half to weaker ones
# backed by a partner leg (held-out recall 0.478 -> 0.51-0.52 for shares 0.3-0.7, a flat optimum: the
# neutral half is kept rather than a share tuned on the held-out labels).
PAIR_SHARE = 0.5

# Columns the classifier may use: everything but the raw beam count n and `fill` (both depend on the
# scanner's angular step; arc_m is the step- and range-normalised count).
MODEL_FEATURES: tuple[str, ...] = tuple(f for f in FEATURE_NAMES if f not in ("n", "fill"))


@dataclass(frozen=True)
class TrainConfig:
    kind: str = "forest"            # forest | extra | hgb (held-out recall at 0.1 FP/scan, 12 folds:
    #                                 forest 0.50, extra trees 0.45, hgb 0.46; forest trains in a minute)
    max_iter: int = 150             # boosting iterations (hgb)
    learning_rate: float = 0.1
    max_leaf_nodes: int = 15
    min_samples_leaf: int = 40
    l2_regularization: float = 1.0
    max_features: float = 1.0       # fraction of the features tried per split (hgb), <1 decorrelates
    n_estimators: int = 30          # forest / extra trees
    max_depth: int = 12             # forest / extra trees
    forest_min_leaf: int = 5        # forest / extra trees: min samples per leaf
    forest_max_features: float | str = "sqrt"  # forest / extra trees: features tried per split
    positive_weight: float = 3.0    # sample weight of legs (negatives 1)
    pasted_weight: float = 0.3      # sample weight of the rows of pasted scans (1.0: held-out recall 0.44)
    resampled_weight: float = 0.0   # sample weight of the labelled sets resampled to 0.5 deg; 0 = tested only
    #                                 (1.0: held-out recall 0.535 native / 0.561 at 0.5 deg against 0.532 /
    #                                 0.503, but dev-suite moving MOTA 0.366 against 0.374: not shipped)
    range_balance: float = 10.0     # > 0: legs in 1 m range bins where legs are rarer among the segments than
    #                                 overall are weighted up to restore the overall ratio, at most this factor
    #                                 (the forest otherwise learns "near the laser" as part of a leg; held out,
    #                                 at 1 FP/scan: legs at 5-8 m kept 0-11 % -> 31-44 %, at 1-2 m 0.85 -> 0.78)
    seed: int = 0
    threads: int = 1                # OpenMP threads of the fit
    drop_features: tuple[str, ...] = ()  # MODEL_FEATURES the classifier must not use
    motion_kind: str = "nearest"    # nearest | free: which two motion columns (tools/train/leg_dataset.with_motion)
    motion_lag_s: float = 0.0       # > 0: also the two motion columns against the scan this many seconds
    #                                 earlier (services/base/leg_motion; the detector computes them with ScanMotion)

    @property
    def columns(self) -> tuple[str, ...]:
        extra = (FREE_SPACE_FEATURES if self.motion_kind == "free" else MOTION_FEATURES) if self.motion_lag_s > 0 else ()
        return tuple(f for f in MODEL_FEATURES + extra if f not in self.drop_features)


def ensure_memory_cap(limit_bytes: int = MEMORY_CAP_BYTES) -> None:
    """Cap this process's address space (a 24 GB training run was OOM-killed once)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = limit_bytes if hard == resource.RLIM_INFINITY else min(limit_bytes, hard)
    if soft == resource.RLIM_INFINITY or soft > want:
        resource.setrlimit(resource.RLIMIT_AS, (want, hard))


def _columns(columns: tuple[str, ...]) -> np.ndarray:
    """Feature row indices of `columns` (the motion columns follow the detector's features)."""
    names = FEATURE_NAMES + MOTION_FEATURES
    n = len(FEATURE_NAMES)
    return np.array([names.index(c) if c in names else n + FREE_SPACE_FEATURES.index(c) for c in columns], np.intp)


def fit_sklearn(X: np.ndarray, y: np.ndarray, cfg: TrainConfig = TrainConfig(),
                columns: tuple[str, ...] = MODEL_FEATURES, weight: np.ndarray | None = None):
    """The scikit-learn estimator over `columns` of X (full feature rows); `weight` per row (1 if None)
    times positive_weight for legs."""
    Xc = X[:, _columns(columns)]
    w = np.where(y == 1, cfg.positive_weight, 1.0) * (1.0 if weight is None else weight)
    if cfg.kind == "hgb":
        from sklearn.ensemble import HistGradientBoostingClassifier
        est = HistGradientBoostingClassifier(
            max_iter=cfg.max_iter, learning_rate=cfg.learning_rate, max_leaf_nodes=cfg.max_leaf_nodes,
            min_samples_leaf=cfg.min_samples_leaf, l2_regularization=cfg.l2_regularization,
            max_features=cfg.max_features, early_stopping=False, random_state=cfg.seed)
    elif cfg.kind in ("forest", "extra"):
        from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier
        cls = RandomForestClassifier if cfg.kind == "forest" else ExtraTreesClassifier
        est = cls(n_estimators=cfg.n_estimators, max_depth=cfg.max_depth, min_samples_leaf=cfg.forest_min_leaf,
                  max_features=cfg.forest_max_features, random_state=cfg.seed, n_jobs=1)
    else:
        raise ValueError(f"unknown model kind {cfg.kind!r} (hgb, forest, extra)")
    from threadpoolctl import threadpool_limits
    with threadpool_limits(cfg.threads):  # the machine is shared: one core unless told otherwise
        est.fit(Xc, y, sample_weight=w)
    return est


def flatten(est, columns: tuple[str, ...] = MODEL_FEATURES) -> TreeEnsemble:
    """A fitted HistGradientBoostingClassifier / RandomForest / ExtraTrees as flattened arrays over the
    full feature rows (uncalibrated: identity knots over the raw score)."""
    cols = _columns(columns)
    roots, feat, thr, left, right, value = [], [], [], [], [], []
    off = 0
    if hasattr(est, "_predictors"):
        if est.n_trees_per_iteration_ != 1:
            raise ValueError("only binary classifiers can be flattened")
        for (pred,) in est._predictors:
            nd = pred.nodes
            if nd["is_categorical"].any():
                raise ValueError("categorical splits are not supported")
            leaf = nd["is_leaf"].astype(bool)
            tree = _breadth_first(np.where(leaf, 0, cols[nd["feature_idx"]]), np.where(leaf, 0.0, nd["num_threshold"]),
                                  np.where(leaf, -1, nd["left"].astype(np.int64)),
                                  np.where(leaf, -1, nd["right"].astype(np.int64)), np.where(leaf, nd["value"], 0.0))
            roots.append(off)
            for acc, v in zip((feat, thr, left, right, value), tree):
                acc.append(np.where(v >= 0, v + off, v) if acc is left or acc is right else v)
            off += len(nd)
        bias, mean_of_trees = float(np.ravel(est._baseline_prediction)[0]), False
        lo, hi = -50.0, 50.0
    else:
        for tree in est.estimators_:
            t = tree.tree_
            leaf = t.children_left < 0
            v = t.value[:, 0, :]
            p1 = v[:, 1] / np.maximum(v.sum(axis=1), 1e-300)
            tree = _breadth_first(np.where(leaf, 0, cols[np.maximum(t.feature, 0)]), np.where(leaf, 0.0, t.threshold),
                                  np.where(leaf, -1, t.children_left.astype(np.int64)),
                                  np.where(leaf, -1, t.children_right.astype(np.int64)), np.where(leaf, p1, 0.0))
            roots.append(off)
            for acc, v in zip((feat, thr, left, right, value), tree):
                acc.append(np.where(v >= 0, v + off, v) if acc is left or acc is right else v)
            off += t.node_count
        bias, mean_of_trees = 0.0, True
        lo, hi = 0.0, 1.0
    knots_y = np.array([0.0, 1.0]) if mean_of_trees else 1.0 / (1.0 + np.exp(-np.array([lo, hi])))
    return TreeEnsemble(np.array(roots, np.int64), np.concatenate(feat), np.concatenate(thr),
                        np.concatenate(left), np.concatenate(right), np.concatenate(value), bias, mean_of_trees,
                        np.array([lo, hi]), knots_y, FEATURE_NAMES)


def _breadth_first(feat, thr, left, right, value, root: int = 0):
    """One tree renumbered breadth-first from its root so that siblings are adjacent."""
    order = [root]
    new_left = []
    k = 0
    while k < len(order):
        q = order[k]
        if left[q] >= 0:
            new_left.append(len(order))
            order += [int(left[q]), int(right[q])]
        else:
            new_left.append(-1)
        k += 1
    o = np.array(order)
    nl = np.array(new_left, np.int64)
    return feat[o], thr[o], nl, np.where(nl >= 0, nl + 1, -1), value[o]


def sklearn_raw(est, X: np.ndarray, columns: tuple[str, ...] = MODEL_FEATURES) -> np.ndarray:
    """scikit-learn's own score matching TreeEnsemble.raw: decision_function (hgb) or P(leg) (forests)."""
    Xc = X[:, _columns(columns)]
    return est.decision_function(Xc) if hasattr(est, "_predictors") else est.predict_proba(Xc)[:, 1]


def calibration_knots(raw: np.ndarray, y: np.ndarray, max_knots: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Isotonic regression of P(leg) on held-out raw scores, as increasing piecewise-linear knots."""
    from sklearn.isotonic import IsotonicRegression
    iso = IsotonicRegression(y_min=0.0, y_max=1.0, out_of_bounds="clip").fit(raw, y)
    x, yy = iso.X_thresholds_, iso.y_thresholds_
    if len(x) > max_knots:  # thin the knots, keeping the ends
        keep = np.unique(np.linspace(0, len(x) - 1, max_knots).round().astype(int))
        x, yy = x[keep], yy[keep]
    keep = np.concatenate([[True], np.diff(x) > 1e-12])
    x, yy = x[keep], np.maximum.accumulate(yy[keep])
    if len(x) < 2:
        x, yy = np.array([x[0] - 1.0, x[0] + 1.0]), np.array([yy[0], yy[0]])
    return x.astype(np.float64), yy.astype(np.float64)


def with_calibration(model: TreeEnsemble, knots: tuple[np.ndarray, np.ndarray]) -> TreeEnsemble:
    return TreeEnsemble(model.roots, model.feature, model.threshold, model.left, model.right, model.value,
                        model.bias, model.mean_of_trees, knots[0], knots[1], model.feature_names)


# ---------------------------------------------------------------- training parts and held-out folds

@dataclass(frozen=True)
class Part:
    """One scan set of the training data and the real recordings it is made of (for the folds)."""

    set: ScanSet
    role: str                     # labelled | resampled | negative | static | pasted | sim
    provenance: frozenset[str]    # names of the recordings (labelled sets, negative halves) in it
    half: int | None = None       # negative halves: 0 = first half in time, 1 = second


def build_parts(sets: list[ScanSet], demo: list[ScanSet] = (), paste_scans: int = PASTE_SCANS,
                sim_train: ScanSet | None = None, seed: int = 0, progress: bool = True,
                paste_into_labelled: bool = False, resampled: bool = True,
                paste_clearance_m: float = 0.0) -> list[Part]:
    """Labelled sets (with `resampled`, each also at the robot's coarser 0.5 deg: the same people and
    rooms as a coarser laser sees them), negative halves, demo static halves, pasted people (one part
    per person set x background half x geometry) and the optional simulated training set."""
    rng = np.random.default_rng(seed)
    parts: list[Part] = []
    halves: list[tuple[ScanSet, int]] = []
    for s in sets:
        if s.legs is not None:
            parts.append(Part(s, "sim" if s.group == "sim" else "labelled", frozenset([s.name])))
            if resampled and s.group != "sim" and s.angle_increment_rad < 0.9 * ROBOT_INCREMENT_RAD:
                coarse = robot_geometry(s)
                coarse = ScanSet(coarse.name, coarse.path, coarse.ranges_m, coarse.stamps_s, coarse.angle_min_rad,
                                 coarse.angle_increment_rad, coarse.range_min_m, coarse.range_max_m,
                                 coarse.frame_id, coarse.legs, RESAMPLED_GROUP, coarse.extra)
                parts.append(Part(coarse, "resampled", frozenset([s.name])))
        else:
            for h, part in enumerate(split_halves(s)):
                parts.append(Part(part, "negative", frozenset([part.name]), h))
                halves.append((part, h))
    for s in demo:
        for h, part in enumerate(split_halves(s)):
            parts.append(Part(static_only(part), "static", frozenset([part.name]), h))
    if paste_scans > 0:
        for k, s in enumerate(sets):
            if s.legs is None or s.group == "sim":
                continue
            people = extract_people(s, k, every=2)
            if not people:
                continue
            if progress:
                print(f"  pasting {len(people)} people of {s.name} into {len(halves)} backgrounds", file=sys.stderr)
            for bg, h in halves:
                geos = [bg] + ([robot_geometry(bg)] if bg.angle_increment_rad < 0.9 * ROBOT_INCREMENT_RAD else [])
                for g in geos:
                    ps = paste_people(g, people, paste_scans, rng, name=f"{s.name}>{g.name}",
                                      clearance_m=paste_clearance_m, tries=20 if paste_clearance_m > 0 else 5)
                    parts.append(Part(ps, "pasted", frozenset([s.name, bg.name]), h))
            if paste_into_labelled:  # into the other labelled sets' scans (their people stay labelled)
                for j, other in enumerate(sets):
                    if j != k and other.legs is not None and other.group != "sim":
                        ps = paste_people(other, people, paste_scans // 2, rng, max_people=2,
                                          name=f"{s.name}>{other.name}")
                        parts.append(Part(ps, "pasted", frozenset([s.name, other.name])))
    if sim_train is not None:
        parts.append(Part(sim_train, "sim", frozenset(["sim-train"])))
    return parts


def folds(parts: list[Part], with_sim: bool = False):
    """(fold name, train part indices, test part indices): each labelled set (and simulated test set)
    held out once per negative half, with its resampled copy; training never sees a recording the
    fold tests."""
    tested = [i for i, p in enumerate(parts) if p.role in ("labelled", "sim") and "sim-train" not in p.provenance]
    for k in tested:
        for h in (0, 1):
            test = [k] + [i for i, p in enumerate(parts) if p.role == "resampled" and p.provenance == parts[k].provenance] \
                + [i for i, p in enumerate(parts) if p.role == "negative" and p.half == h]
            prov = set().union(*(parts[i].provenance for i in test))
            train = [i for i, p in enumerate(parts) if not (p.provenance & prov)
                     and (p.role != "sim" or (with_sim and "sim-train" in p.provenance))]
            yield f"hold out {parts[k].set.name}, negatives' half {1 - h} trains", train, test


def choose_threshold(fold_scores: list[tuple[np.ndarray, np.ndarray]], rows: Rows, parts: list[Part],
                     target_fp: float) -> float:
    """Smallest threshold whose held-out false positives per scan stay <= target in every leg-free
    group (negative_2, the Intel log), counted as `eval legs --cross-validate` counts them: every
    fold's scores of the negative halves it tests, over all those folds' scans; the largest of the
    per-group thresholds. fold_scores: per fold (row indices, calibrated scores)."""
    best = 0.0
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(parts):
        if p.role == "negative":
            groups.setdefault(p.set.group or p.set.name, []).append(i)
    for members in groups.values():
        neg, n_scans = [], 0
        for idx, score in fold_scores:
            g = rows.group[idx]
            sel = np.isin(g, members) & (rows.y[idx] == 0)
            if not sel.any():
                continue
            neg.append(score[sel])
            n_scans += sum(parts[i].set.n_scans for i in members if (g == i).any())
        if not neg:
            continue
        neg = np.sort(np.concatenate(neg))[::-1]
        allowed = int(np.floor(target_fp * n_scans))
        if allowed < len(neg):
            best = max(best, float(neg[allowed]) + 1e-9)
    return float(min(max(best, 0.01), 0.99))


def partner_scores(idx: np.ndarray, score: np.ndarray, rows: Rows, max_distance_m: float) -> np.ndarray:
    """(len(idx),) best score of another row of the same scan within max_distance_m (-inf if none):
    the second leg a pair would take (rows: one fold's test rows and their scores)."""
    out = np.full(len(idx), -np.inf)
    if rows.xy is None or len(idx) < 2:
        return out
    key = rows.group[idx].astype(np.int64) * 1_000_000 + rows.scan[idx]
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    for g in np.split(order, cuts):
        if len(g) < 2:
            continue
        xy = rows.xy[idx[g]]
        d2 = ((xy[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2)
        np.fill_diagonal(d2, np.inf)
        near = d2 < max_distance_m * max_distance_m
        out[g] = np.where(near, score[g][None, :], -np.inf).max(axis=1)
    return out


def choose_thresholds(fold_scores: list[tuple[np.ndarray, np.ndarray]], rows: Rows, parts: list[Part],
                      target_fp: float, pair_share: float = 0.5,
                      pair_max_distance_m: float = LEARNED_GATES.pair_max_distance_m) -> tuple[float, float]:
    """(score_threshold, pair_score_threshold) from the leg-free groups' held-out scores only (no
    positive label is used): single legs above score_threshold take (1 - pair_share) of the false
    positive budget, then the lowest pair threshold keeps every group's held-out FP/scan, counted
    as LegDetector decides (p >= score_threshold, or p >= pair threshold with a partner >= it
    within pair_max_distance_m), <= target_fp. pair_share 0: the single threshold (pair rule off)."""
    single = choose_threshold(fold_scores, rows, parts, target_fp * (1.0 - pair_share))
    if pair_share <= 0.0:
        return single, 1.0
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(parts):
        if p.role == "negative":
            groups.setdefault(p.set.group or p.set.name, []).append(i)
    pair = 0.0
    for members in groups.values():
        above, weak, n_scans = 0, [], 0
        for idx, score in fold_scores:
            g = rows.group[idx]
            sel = np.isin(g, members) & (rows.y[idx] == 0)
            if not sel.any():
                continue
            m = np.minimum(score, partner_scores(idx, score, rows, pair_max_distance_m))
            above += int((score[sel] >= single).sum())
            weak.append(m[sel & (score < single)])
            n_scans += sum(parts[i].set.n_scans for i in members if (g == i).any())
        if not weak:
            continue
        allowed = int(np.floor(target_fp * n_scans)) - above
        w = np.sort(np.concatenate(weak))[::-1]
        need = single if allowed < 0 else (float(w[allowed]) + 1e-9 if allowed < len(w) else 0.0)
        pair = max(pair, need)
    pair = min(max(pair, 0.01), single)
    return single, float(pair)


def row_weights(rows: Rows, parts: list[Part], cfg: TrainConfig) -> np.ndarray:
    """Per-row sample weight by the role of its part (pasted scans: cfg.pasted_weight, resampled
    labelled sets: cfg.resampled_weight; rows of weight 0 are left out of the fit)."""
    pasted = [i for i, p in enumerate(parts) if p.role == "pasted"]
    coarse = [i for i, p in enumerate(parts) if p.role == "resampled"]
    w = np.where(np.isin(rows.group, pasted), cfg.pasted_weight, 1.0)
    w = np.where(np.isin(rows.group, coarse), cfg.resampled_weight, w)
    return w * range_balance_factors(rows, w, cfg.range_balance) if cfg.range_balance > 0 else w


RANGE_BIN_M = 1.0


def range_balance_factors(rows: Rows, w: np.ndarray, max_factor: float) -> np.ndarray:
    """Per-row factor: 1 for non-legs; for legs in a range bin (RANGE_BIN_M, by the segment's mean
    range) where their weighted share of the segments is below the overall share, the factor that
    restores it, capped at max_factor. Far legs are rare in the labelled sets (people walk near the
    laser) while far clutter is common, so without it the forest learns nearness as part of a leg."""
    rng = rows.X[:, FEATURE_NAMES.index("mean_m")]
    b = np.floor(np.nan_to_num(rng, nan=0.0) / RANGE_BIN_M).astype(np.int64)
    leg = rows.y == 1
    wl, wn = float(w[leg].sum()), float(w[~leg].sum())
    out = np.ones(len(w))
    if wl <= 0 or wn <= 0:
        return out
    target = wl / wn
    for k in np.unique(b[leg]):
        inb = b == k
        pl, pn = float(w[inb & leg].sum()), float(w[inb & ~leg].sum())
        if pl > 0 and pn > 0:
            out[inb & leg] = min(max(target * pn / pl, 1.0), max_factor)
    return out


@dataclass
class CrossValidation:
    raw: np.ndarray                   # held-out raw score per row (mean over the folds testing it), NaN if none
    models: list[tuple[str, list[int], TreeEnsemble]] = field(default_factory=list)  # (name, test parts, model)
    fold_raw: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # per fold (test rows, raw)

    def fold_scores(self, knots: tuple[np.ndarray, np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per fold (test rows, calibrated scores)."""
        from anchorbot.services.base.leg_segments import calibrate_kernel
        return [(idx, calibrate_kernel(raw, *knots)) for idx, raw in self.fold_raw]


def cross_validate(rows: Rows, parts: list[Part], cfg: TrainConfig, with_sim: bool = False,
                   progress: bool = True) -> CrossValidation:
    """Every fold's model (uncalibrated) and the held-out raw score of every tested row."""
    acc = np.zeros(len(rows.y))
    cnt = np.zeros(len(rows.y))
    out = CrossValidation(acc)
    fl = list(folds(parts, with_sim))
    weight = row_weights(rows, parts, cfg)
    for f, (name, train, test) in enumerate(fl):
        t0 = time.perf_counter()
        tr = np.isin(rows.group, train) & (weight > 0)
        te = np.isin(rows.group, test)
        est = fit_sklearn(rows.X[tr], rows.y[tr], cfg, cfg.columns, weight=weight[tr])
        model = flatten(est, cfg.columns)
        raw = model.raw(rows.X[te])
        acc[te] += raw
        cnt[te] += 1
        out.fold_raw.append((np.flatnonzero(te), raw))
        out.models.append((name, test, model))
        if progress:
            print(f"  fold {f + 1}/{len(fl)} ({name}): {int(tr.sum())} rows, {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
    out.raw = np.where(cnt > 0, acc / np.maximum(cnt, 1), np.nan)
    return out


def held_out_summary(prob: np.ndarray, rows: Rows, parts: list[Part], threshold: float,
                     pair_threshold: float = 1.0) -> dict:
    """Row-level held-out figures at the thresholds (the pair rule as LegDetector applies it): legs
    kept per labelled set, FP per scan per group."""
    out: dict = {}
    p_or = np.where(np.isfinite(prob), prob, -np.inf)
    leg = p_or >= threshold
    if pair_threshold < threshold:
        every = np.arange(len(prob))
        leg |= np.minimum(p_or, partner_scores(every, p_or, rows, LEARNED_GATES.pair_max_distance_m)) >= pair_threshold
    for i, p in enumerate(parts):
        sel = (rows.group == i) & np.isfinite(prob)
        if not sel.any():
            continue
        if p.role in ("labelled", "resampled", "sim"):
            pos = sel & (rows.y == 1)
            out[f"leg_rows_kept[{p.set.name}]"] = float(leg[pos].mean()) if pos.any() else None
        elif p.role == "negative":
            key = f"fp_per_scan[{p.set.group or p.set.name}]"
            out.setdefault(key, [0, 0])
            out[key][0] += int(leg[sel].sum())
            out[key][1] += p.set.n_scans
    for k, v in list(out.items()):
        if isinstance(v, list):
            out[k] = v[0] / max(v[1], 1)
    return out


def library_versions() -> dict:
    import numba
    import sklearn
    return {"python": platform.python_version(), "numpy": np.__version__, "scikit-learn": sklearn.__version__,
            "numba": numba.__version__}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot train-legs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", type=Path,
                    help="scan folders / CARMEN logs (default: the six positive_*_extracted sets, "
                         "negative_2 and the Intel log under ../shared/data)")
    ap.add_argument("--out", type=Path, default=MODEL_PATH, help=f"model file (default {MODEL_PATH})")
    ap.add_argument("--kind", choices=("forest", "extra", "hgb"), default=TrainConfig.kind)
    ap.add_argument("--depth", type=int, default=TrainConfig.max_depth, help="tree depth (forest, extra)")
    ap.add_argument("--pasted-weight", type=float, default=TrainConfig.pasted_weight,
                    help="sample weight of pasted scans' rows")
    ap.add_argument("--resampled-weight", type=float, default=TrainConfig.resampled_weight,
                    help="sample weight of the labelled sets resampled to the robot's 0.5 deg (default 0: they are "
                         "only tested, the held-out 'at 0.5 deg' figures)")
    ap.add_argument("--iterations", type=int, default=TrainConfig.max_iter, help="boosting iterations (hgb)")
    ap.add_argument("--leaves", type=int, default=TrainConfig.max_leaf_nodes, help="leaves per tree (hgb)")
    ap.add_argument("--trees", type=int, default=TrainConfig.n_estimators, help="trees (forest, extra)")
    ap.add_argument("--seed", type=int, default=TrainConfig.seed)
    ap.add_argument("--target-fp", type=float, default=0.095,
                    help="held-out false positives per leg-free scan the threshold aims at (default 0.095)")
    ap.add_argument("--pair-share", type=float, default=PAIR_SHARE,
                    help="share of the false-positive budget for legs that only a partner leg makes legs (the "
                         f"pair rule; 0 = off; default {PAIR_SHARE})")
    ap.add_argument("--paste-scans", type=int, default=PASTE_SCANS,
                    help=f"pasted scans per person set x background half x geometry (default {PASTE_SCANS})")
    ap.add_argument("--paste-clearance", type=float, default=0.0, metavar="M",
                    help="paste people only where no background return is nearer than M to them (default 0: "
                         "anywhere, as the shipped model was trained; 0.4: held-out recall 0.544 native / 0.526 at "
                         "0.5 deg, dev-suite moving MOTA 0.353 against 0.374)")
    ap.add_argument("--range-balance", type=float, default=TrainConfig.range_balance, metavar="MAX_FACTOR",
                    help="weight legs up in 1 m range bins where they are rarer among the segments than overall, "
                         f"by at most this factor (default {TrainConfig.range_balance:g}; 0: off, the model before "
                         "2026-12-18)")
    ap.add_argument("--no-demo", action="store_true", help="leave out demo_stationary's static background")
    ap.add_argument("--paste-into-labelled", action="store_true",
                    help="also paste each set's people into the other labelled sets' scans (held-out recall "
                         "0.48 vs 0.50 without, 12 folds)")
    ap.add_argument("--sim-scans", type=int, default=SIM_SCANS,
                    help=f"add this many simulated labelled scans (services/sim, seed {SIM_TRAIN_SEED}) "
                         f"to the final model's training data (default {SIM_SCANS}; 0 = real scans only)")
    ap.add_argument("--drop-features", nargs="+", default=[], metavar="NAME", choices=MODEL_FEATURES,
                    help="model features the classifier must not use")
    ap.add_argument("--motion-lag", type=float, default=0.0, metavar="SECONDS",
                    help="add the motion features (services/base/leg_motion.py: a segment's distance to the nearest "
                         "return of the scan aged nearest this, the laser's own motion removed, and its partner's; "
                         f"{MOTION_LAG_S} s = 2 scans of the shared data at 7.5 Hz); the detector computes them. "
                         "Default 0: the shipped single-scan model. 0.27: held-out leg rows kept 0.539 -> 0.640 at "
                         "0.086 FP/scan, but the dev suite's moving MOTA 0.158 -> 0.135 through the leg tracker "
                         "(fewer false positives, more misses): not shipped")
    ap.add_argument("--motion-kind", choices=("nearest", "free"), default="nearest",
                    help="experiment: 'free' = the share of the segment's points in space the earlier scan saw "
                         "through instead (held-out leg rows kept 0.53 against 0.65; the detector computes "
                         "'nearest' only, so 'free' needs --out)")
    ap.add_argument("--memory-gb", type=float, default=MEMORY_CAP_BYTES / (1 << 30), help="address-space cap")
    args = ap.parse_args(argv)
    ensure_memory_cap(int(args.memory_gb * (1 << 30)))
    t_start = time.perf_counter()
    paths = args.paths or default_paths()
    cfg = TrainConfig(kind=args.kind, max_iter=args.iterations, max_leaf_nodes=args.leaves,
                      n_estimators=args.trees, max_depth=args.depth, pasted_weight=args.pasted_weight, range_balance=args.range_balance,
                      resampled_weight=args.resampled_weight, seed=args.seed,
                      drop_features=tuple(args.drop_features), motion_lag_s=max(args.motion_lag, 0.0),
                      motion_kind=args.motion_kind)
    if args.motion_kind == "free" and args.out.resolve() == MODEL_PATH.resolve():
        print("train-legs: --motion-kind free needs --out: the detector computes the 'nearest' motion features "
              "only, so such a model must not replace the shipped one", file=sys.stderr)
        return 2
    try:
        sets = load_sets(paths)
        demo = [] if args.no_demo or not DEMO_STATIONARY.exists() else load_sets([DEMO_STATIONARY])
    except ValueError as exc:
        print(f"train-legs: {exc}", file=sys.stderr)
        return 2
    n_lab = sum(1 for s in sets if s.legs is not None)
    if n_lab < 2 or n_lab == len(sets):
        print(f"train-legs: need at least two labelled sets (legs.csv) and one leg-free set for the held-out "
              f"folds; got {n_lab} labelled of {len(sets)}", file=sys.stderr)
        return 2
    sim = None
    if args.sim_scans > 0:
        print(f"simulating {args.sim_scans} scans", file=sys.stderr)
        sim = simulated_set(args.sim_scans, SIM_TRAIN_SEED, "sim-train")
    parts = build_parts(sets, demo, args.paste_scans, sim, seed=args.seed, paste_into_labelled=args.paste_into_labelled,
                        paste_clearance_m=args.paste_clearance)
    rows = collect([p.set for p in parts], LEARNED_GATES)
    if cfg.motion_lag_s > 0:
        standing = [None if p.role in ("pasted", "sim") else p.role != "negative" for p in parts]
        rows = with_motion(rows, [p.set for p in parts], standing, cfg.motion_lag_s, kind=cfg.motion_kind)
    print(f"{len(rows.y)} gated segments, {int(rows.y.sum())} legs, {len(parts)} parts", file=sys.stderr)
    cv = cross_validate(rows, parts, cfg)
    real = np.isfinite(cv.raw) & np.isin(rows.group, [i for i, p in enumerate(parts) if p.role in ("labelled", "negative")])
    knots = calibration_knots(cv.raw[real], rows.y[real])
    prob = np.full(len(rows.y), np.nan)
    prob[np.isfinite(cv.raw)] = with_calibration(cv.models[0][2], knots).calibrate(cv.raw[np.isfinite(cv.raw)])
    threshold, pair_threshold = choose_thresholds(cv.fold_scores(knots), rows, parts, args.target_fp, args.pair_share)
    held = held_out_summary(prob, rows, parts, threshold, pair_threshold)
    print(f"threshold {threshold:.3f} (paired legs {pair_threshold:.3f}) for <= {args.target_fp} held-out FP/scan; "
          f"{json.dumps(held)}", file=sys.stderr)
    print("final model on every part", file=sys.stderr)
    weight = row_weights(rows, parts, cfg)
    fit = weight > 0
    est = fit_sklearn(rows.X[fit], rows.y[fit], cfg, cfg.columns, weight=weight[fit])
    model = with_calibration(flatten(est, cfg.columns), knots)
    params = LEARNED_GATES.model_copy(update={"score_threshold": threshold, "pair_score_threshold": pair_threshold})
    provenance = {
        "what": f"anchorbot learned leg preset: scikit-learn {cfg.kind} over segment features, flattened to arrays, "
                "isotonic calibration on held-out folds",
        "trained_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "sources": [str(Path(p).resolve().relative_to(Path(p).resolve().parents[2]))
                    if len(Path(p).resolve().parents) > 2 else str(p) for p in paths]
                   + ([] if not demo else ["leg_tracker/demos/demo_stationary_simple_environment (static background)"]),
        "credit": "leg_tracker data: BSD-3-Clause, A. Leigh et al., ICRA 2015; Intel log: Radish, D. Haehnel",
        "n_rows": int(len(rows.y)), "n_legs": int(rows.y.sum()),
        "parts": {r: sum(1 for p in parts if p.role == r) for r in sorted({p.role for p in parts})},
        "config": asdict(cfg), "seeds": {"train": args.seed, "paste": args.seed, "sim": SIM_TRAIN_SEED},
        "paste_scans": args.paste_scans, "paste_into_labelled": args.paste_into_labelled,
        "paste_clearance_m": args.paste_clearance, "resampled_weight": args.resampled_weight, "sim_scans": args.sim_scans,
        "score_threshold": threshold, "pair_score_threshold": pair_threshold, "pair_share": args.pair_share,
        "target_fp_per_scan": args.target_fp, "held_out_rows": held,
        "n_trees": model.n_trees, "n_nodes": model.n_nodes, "calibration_knots": len(knots[0]),
        "gates": LEARNED_GATES.model_dump(), "feature_names": list(FEATURE_NAMES),
        "model_features": list(cfg.columns), "libraries": library_versions(),
        "train_seconds": round(time.perf_counter() - t_start, 1),
    }
    save_model(args.out, model, params, provenance, motion_lag_s=cfg.motion_lag_s,
               motion_names=FREE_SPACE_FEATURES if cfg.motion_kind == "free" else MOTION_FEATURES)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes) and {args.out.with_suffix('.json')}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
