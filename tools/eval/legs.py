"""`anchorbot eval legs PATH...`: leg detection on recorded scans, every preset side by side.

Labelled sets (legs.csv) give recall: a labelled leg is found if a detected single leg or a member
leg of a detected pair lies within 0.15 m. Unlabelled sets (no people) give false positives per
scan: every leg-classified segment counts (legs/scan), and pairs/scan is shown beside it.
--cross-validate retrains the learned preset per fold exactly as train-legs does (leave-one-labelled-
set-out; unlabelled sets split into first/second half in time, train on one half, test on the other;
pasted scans only from recordings the fold does not test) so no figure of the learned preset is
measured on scans it was trained on. The calibration and the threshold come from the same folds'
held-out scores (the threshold keeps the held-out FP/scan of the leg-free groups at the shipped
target), as train-legs chooses them. It also reports the held-out people pasted into the held-out
negative halves at the robot's 0.5 deg, 0.5-9 m, in free space ("pasted", recall per range band),
the held-out labelled sets resampled to the robot's 0.5 deg ("@0.5deg": the same people as a
coarser laser sees them) and the recall of the real labels per range band.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from anchorbot.services.base.leg_detection import FEATURE_NAMES, LEARNED_GATES, PRESET_NAMES, LegDetector
from anchorbot.services.base.leg_model_file import MODEL_PATH, load_model, make_detector, motion_of
from anchorbot.services.base.scan_file import ScanSet
from anchorbot.tools.train.leg_dataset import (
    PASTE_EVAL_CLEARANCE_M,
    RESAMPLED_GROUP,
    collect,
    default_paths,
    laser_poses,
    load_sets,
    sequence_kind,
    simulated_set,
    with_motion,
)

MATCH_RADIUS_M = 0.15
SIM_EVAL_SEED = 1
RANGE_BINS_M = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)   # recall per label range band
PASTE_EVAL_SCANS = 20    # per fold and negative file: held-out people pasted into held-out backgrounds
PASTE_EVAL_SEED = 1000


def evaluate_set(det: LegDetector, s: ScanSet, stride: int = 1, progress: bool = False) -> dict:
    """Counts of one detector on one set (every `stride`-th scan). A detector with motion columns
    sees a sequence scan by scan with its stamps and laser poses (leg_dataset.sequence_kind), and
    scans that are no sequence without stamps (no motion), as train-legs labels them."""
    a = s.angles_rad()
    stamps = poses = None
    if det.motion is not None:
        det.motion.reset()
        kind = sequence_kind(s)
        if kind is not None:
            stamps = s.stamps_s
            poses = laser_poses(s, kind, progress) if not kind else None
    n_labels = found = legs = pairs = percepts = scans = 0
    nb = len(RANGE_BINS_M) - 1
    bin_labels, bin_found = np.zeros(nb), np.zeros(nb)
    t0 = time.perf_counter()
    for i in range(0, s.n_scans, stride):
        d = det.detect_detail(s.ranges_m[i], a, s.range_min_m, s.range_max_m,
                              None if stamps is None else float(stamps[i]),
                              None if poses is None else tuple(poses[i].tolist()))
        scans += 1
        legs += d.n_legs
        pairs += len(d.pairs)
        percepts += len(d.percepts)
        if s.legs is not None:
            L = s.legs_in_scan(i)
            n_labels += len(L)
            if len(L) == 0:
                continue
            b = np.clip(np.searchsorted(RANGE_BINS_M, np.hypot(L[:, 0], L[:, 1]), side="right") - 1, 0, nb - 1)
            np.add.at(bin_labels, b, 1)
            xy = d.leg_xy if d.is_leg is None else d.leg_xy[d.is_leg]
            if len(xy):
                dist = np.hypot(L[:, None, 0] - xy[None, :, 0], L[:, None, 1] - xy[None, :, 1])
                hit = dist.min(axis=1) < MATCH_RADIUS_M
                found += int(hit.sum())
                np.add.at(bin_found, b[hit], 1)
    dt = time.perf_counter() - t0
    out = {"set": s.name, "group": s.group, "scans": scans, "labelled": s.legs is not None,
           "legs": legs, "pairs": pairs, "percepts": percepts, "us_per_scan": 1e6 * dt / max(scans, 1)}
    if s.legs is not None:
        out.update(labels=n_labels, found=found, recall=found / n_labels if n_labels else float("nan"),
                   range_labels=bin_labels.tolist(), range_found=bin_found.tolist())
    out.update(legs_per_scan=legs / max(scans, 1), pairs_per_scan=pairs / max(scans, 1))
    return out


def summarise(rows: list[dict]) -> dict:
    """Totals: recall over all labelled sets, FP/scan per unlabelled group (negative_2, Intel...)."""
    lab = [r for r in rows if r["labelled"] and r["group"] not in ("sim", "pasted", RESAMPLED_GROUP)]
    summary: dict = {}
    if lab:
        nl = sum(r["labels"] for r in lab)
        summary["recall_all_labelled"] = sum(r["found"] for r in lab) / nl if nl else float("nan")
    for name, rs in (("real", lab), ("pasted", [r for r in rows if r["labelled"] and r["group"] == "pasted"])):
        if rs and all("range_labels" in r for r in rs):
            bl = np.sum([r["range_labels"] for r in rs], axis=0)
            bf = np.sum([r["range_found"] for r in rs], axis=0)
            for j in range(len(bl)):
                if bl[j]:
                    summary[f"recall_{name}_{RANGE_BINS_M[j]:g}-{RANGE_BINS_M[j + 1]:g}m"] = float(bf[j] / bl[j])
    coarse = [r for r in rows if r["labelled"] and r["group"] == RESAMPLED_GROUP]
    if coarse:
        nl = sum(r["labels"] for r in coarse)
        summary["recall[labelled sets @0.5deg]"] = sum(r["found"] for r in coarse) / nl if nl else float("nan")
    sim = [r for r in rows if r["labelled"] and r["group"] == "sim"]
    if sim:
        nl = sum(r["labels"] for r in sim)
        summary["recall[sim]"] = sum(r["found"] for r in sim) / nl if nl else float("nan")
    groups: dict[str, list[dict]] = {}
    for r in rows:
        if not r["labelled"]:
            groups.setdefault(r["group"], []).append(r)
    for g, rs in groups.items():
        n = sum(r["scans"] for r in rs)
        summary[f"fp_legs_per_scan[{g}]"] = sum(r["legs"] for r in rs) / n
        summary[f"fp_pairs_per_scan[{g}]"] = sum(r["pairs"] for r in rs) / n
    return summary


def cross_validated(sets: list[ScanSet], stride: int, progress: bool, extra_train: list[ScanSet] = (),
                    demo: list[ScanSet] = (), paste_scans: int | None = None,
                    paste_eval_scans: int = PASTE_EVAL_SCANS, drop_features: tuple[str, ...] = (),
                    model_path: Path = MODEL_PATH) -> list[dict]:
    """Learned preset retrained per fold (train-legs' folds, data and config); per-set rows measured
    only on held-out scans. Leave-one-labelled-set-out, unlabelled sets split in halves (train on one,
    test on the other); `extra_train` sets (simulated scans) are in every fold's training data and
    never tested. Calibration and threshold as train-legs chooses them (held-out scores of the same
    folds). With paste_eval_scans, each fold also tests the held-out set's people pasted into the
    held-out negative halves at the robot's 0.5 deg (ranges 0.5-9 m): the 'pasted' rows. `drop_features`:
    model features the folds' classifiers must not use (ablations; the shipped model uses them all)."""
    from anchorbot.tools.train.leg_dataset import extract_people, paste_people, robot_geometry
    from anchorbot.tools.train.legs import (
        PASTE_SCANS,
        TrainConfig,
        build_parts,
        calibration_knots,
        choose_thresholds,
        cross_validate,
        with_calibration,
    )

    shipped, shipped_params = load_model(model_path)
    sim_train = extra_train[0] if extra_train else None
    parts = build_parts(list(sets), list(demo), PASTE_SCANS if paste_scans is None else paste_scans, sim_train,
                        progress=progress)
    cfg = TrainConfig(drop_features=tuple(drop_features), motion_lag_s=shipped.motion_lag_s)
    rows_data = collect([p.set for p in parts], LEARNED_GATES, progress=progress)
    if cfg.motion_lag_s > 0:   # the shipped model's motion columns, labelled as train-legs labels them
        standing = [None if p.role in ("pasted", "sim") else p.role != "negative" for p in parts]
        rows_data = with_motion(rows_data, [p.set for p in parts], standing, cfg.motion_lag_s, progress=progress)
    cv = cross_validate(rows_data, parts, cfg, with_sim=sim_train is not None, progress=progress)
    real = np.isfinite(cv.raw) & np.isin(rows_data.group, [i for i, p in enumerate(parts)
                                                          if p.role in ("labelled", "negative")])
    knots = calibration_knots(cv.raw[real], rows_data.y[real])
    target = float(json.loads(model_path.with_suffix(".json").read_text()).get("target_fp_per_scan", 0.095)) \
        if model_path.with_suffix(".json").exists() else 0.095
    meta_json = json.loads(model_path.with_suffix(".json").read_text()) if model_path.with_suffix(".json").exists() else {}
    share = float(meta_json.get("pair_share", 0.0))
    threshold, pair_threshold = choose_thresholds(cv.fold_scores(knots), rows_data, parts, target, share)
    params = shipped_params.model_copy(update={"score_threshold": threshold, "pair_score_threshold": pair_threshold})
    if progress:
        print(f"held-out calibration: {len(knots[0])} knots, threshold {threshold:.3f}, paired legs "
              f"{pair_threshold:.3f} (target {target} FP/scan)", file=sys.stderr)
    acc: dict[str, list[dict]] = {}
    meta: dict[str, dict] = {}
    for f, (name, test, model) in enumerate(cv.models):
        det = LegDetector(params, with_calibration(model, knots), name="learned-cv", motion=motion_of(shipped))
        tests = [(parts[k].set, parts[k].set.name.split("[")[0]) for k in test]
        held = parts[test[0]].set
        if paste_eval_scans > 0 and held.group != "sim":
            rng = np.random.default_rng(PASTE_EVAL_SEED + f)
            people = extract_people(held, 0, every=2)
            for k in test[1:]:
                if parts[k].role != "negative":
                    continue
                bg = robot_geometry(parts[k].set)
                ps = paste_people(bg, people, paste_eval_scans, rng, name=f"pasted {held.name}",
                                  clearance_m=PASTE_EVAL_CLEARANCE_M, tries=20)
                tests.append((ScanSet(ps.name, ps.path, ps.ranges_m, ps.stamps_s, ps.angle_min_rad,
                                      ps.angle_increment_rad, ps.range_min_m, ps.range_max_m, ps.frame_id, ps.legs,
                                      "pasted"), "pasted people, held-out backgrounds @0.5deg"))
        for s, key in tests:
            acc.setdefault(key, []).append(evaluate_set(det, s, stride))
            meta.setdefault(key, {"group": s.group, "labelled": s.legs is not None})
        if progress:
            print(f"cross-validate fold {f + 1}/{len(cv.models)}: {name}", file=sys.stderr)
    out = []
    for key, rs in acc.items():
        labelled = meta[key]["labelled"]
        m = {"set": key, "group": meta[key]["group"], "labelled": labelled, "folds": len(rs), "threshold": threshold}
        # a set tested by several folds: average its counts (negative halves: the folds testing each half)
        w = 1.0 / len(rs) if labelled and meta[key]["group"] != "pasted" else (2.0 / len(rs) if not labelled else 1.0)
        for k in ("scans", "legs", "pairs", "percepts", "labels", "found"):
            m[k] = w * sum(r.get(k, 0) for r in rs)
        if labelled:
            m["range_labels"] = (w * np.sum([r["range_labels"] for r in rs], axis=0)).tolist()
            m["range_found"] = (w * np.sum([r["range_found"] for r in rs], axis=0)).tolist()
        m["us_per_scan"] = float(np.mean([r["us_per_scan"] for r in rs]))
        m["legs_per_scan"] = m["legs"] / max(m["scans"], 1)
        m["pairs_per_scan"] = m["pairs"] / max(m["scans"], 1)
        if labelled:
            m["recall"] = m["found"] / m["labels"] if m["labels"] else float("nan")
        out.append(m)
    return out


def format_table(results: dict[str, list[dict]], extra_rows: dict[str, list[dict]] | None = None) -> str:
    presets = list(results)
    names = [r["set"] for r in results[presets[0]]]
    head = f"{'set':<28}{'scans':>6}  " + "".join(f"{p:>24}" for p in presets)
    lines = [head, "-" * len(head)]
    for i, name in enumerate(names):
        cells = []
        for p in presets:
            r = results[p][i]
            if r["labelled"]:
                cells.append(f"recall {r['recall'] * 100:5.1f}% ({r['found']:.0f}/{r['labels']:.0f})")
            else:
                cells.append(f"FP {r['legs_per_scan']:.3f} (pairs {r['pairs_per_scan']:.3f})")
        lines.append(f"{name:<28}{results[presets[0]][i]['scans']:>6.0f}  " + "".join(f"{c:>24}" for c in cells))
    lines.append("-" * len(head))
    sums = {p: summarise(results[p]) for p in presets}
    for key in [k for k in sums[presets[0]] if not k.startswith(("recall_real_", "recall_pasted_"))]:
        label = key.replace("fp_legs_per_scan", "FP legs/scan").replace("fp_pairs_per_scan", "FP pairs/scan")
        label = label.replace("recall_all_labelled", "recall, all real labelled")
        cells = [f"{sums[p].get(key, float('nan')) * (100 if key.startswith('recall') else 1):.3f}"
                 + ("%" if key.startswith("recall") else "") for p in presets]
        lines.append(f"{label:<36}" + "".join(f"{c:>24}" for c in cells))
    lines.append("per-scan time (us): " + ", ".join(
        f"{p} {np.mean([r['us_per_scan'] for r in results[p]]):.0f}" for p in presets))
    for p, rs in (extra_rows or {}).items():
        for r in rs:
            lines.append(f"{p}: {r['set']}: recall {r['recall'] * 100:.1f}% ({r['found']:.0f}/{r['labels']:.0f}) in "
                         f"{r['scans']:.0f} scans")
        summ = summarise(results[p] + rs)
        if "recall[labelled sets @0.5deg]" in summ:
            lines.append(f"{p}: recall, all real labelled sets resampled to the robot's 0.5 deg: "
                         f"{summ['recall[labelled sets @0.5deg]'] * 100:.1f}%")
        bands = [f"{k.split('_')[-1]} {v * 100:.0f}%" for k, v in summ.items() if k.startswith("recall_pasted_")]
        if bands:
            lines.append(f"{p}: pasted recall by range: " + ", ".join(bands))
    for p in presets:
        bands = [f"{k.split('_')[-1]} {v * 100:.0f}%" for k, v in summarise(results[p]).items()
                 if k.startswith("recall_real_")]
        if bands:
            lines.append(f"{p}: real recall by range: " + ", ".join(bands))
    return "\n".join(lines)


def draw_png(path: Path, sets: list[ScanSet], detectors: dict[str, LegDetector], n_scans: int = 4) -> None:
    """A few scans per labelled set (and one unlabelled), points grey, legs by preset, labels black."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks: list[tuple[ScanSet, int]] = []
    lab = [s for s in sets if s.legs is not None]
    for s in lab[:n_scans]:
        with_legs = np.unique(s.legs[:, 0]).astype(int) if s.legs is not None and len(s.legs) else [0]
        picks.append((s, int(with_legs[len(with_legs) // 2])))
    for s in [s for s in sets if s.legs is None][:2]:
        picks.append((s, s.n_scans // 2))
    if not picks:
        return
    cols = min(3, len(picks))
    rows = (len(picks) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 5 * rows), squeeze=False)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:orange"]
    for ax, (s, i) in zip(axes.ravel(), picks):
        a = s.angles_rad()
        r = s.ranges_m[i]
        ok = np.isfinite(r) & (r > max(s.range_min_m, 0)) & (r <= s.range_max_m)
        ax.scatter(r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]), s=1, c="0.6")
        L = s.legs_in_scan(i)
        if len(L):
            ax.scatter(L[:, 0], L[:, 1], s=60, facecolors="none", edgecolors="k", label="labelled leg")
        for c, (name, det) in zip(colours, detectors.items()):
            d = det.detect_detail(r, a, s.range_min_m, s.range_max_m)
            if len(d.leg_xy):
                ax.scatter(d.leg_xy[:, 0], d.leg_xy[:, 1], s=18, marker="x", c=c, label=f"{name} leg")
            for p in d.percepts:
                if p.is_pair:
                    ax.scatter([p.x_m], [p.y_m], s=90, marker="+", c=c)
        ax.scatter([0], [0], marker="^", c="k", s=40)
        ax.set_aspect("equal")
        ax.set_xlim(-1, 6)
        ax.set_ylim(-4, 4)
        ax.set_title(f"{s.name} scan {i}", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes.ravel()[len(picks):]:
        ax.axis("off")
    fig.suptitle("leg detections (x = leg, + = pair centre, o = label)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot eval legs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="*", type=Path,
                    help="scan folders (scans.csv + meta.json [+ legs.csv]) or CARMEN .log files "
                         "(default: positive_*_extracted, negative_2, intel-corrected.log in ../shared/data)")
    ap.add_argument("--preset", action="append", choices=PRESET_NAMES,
                    help="evaluate only this preset (repeatable; default: all)")
    ap.add_argument("--json", action="store_true", help="print a machine-readable summary instead of the table")
    ap.add_argument("--png", type=Path, help="draw a few scans with the detections to this PNG")
    ap.add_argument("--cross-validate", action="store_true",
                    help="also evaluate the learned preset retrained per fold on held-out scans only")
    ap.add_argument("--stride", type=int, default=1, help="use every N-th scan (faster, default 1)")
    ap.add_argument("--sim-scans", type=int, default=200,
                    help=f"also evaluate on this many simulated labelled scans (seed {SIM_EVAL_SEED}; "
                         "0 = none; default 200)")
    ap.add_argument("--cv-sim", choices=("with", "without", "both"), default="both",
                    help="cross-validation: train each fold with the simulated training scans (as "
                         "train-legs does by default), without them, or report both (default)")
    ap.add_argument("--paste-eval-scans", type=int, default=PASTE_EVAL_SCANS,
                    help="cross-validation: per fold and negative file, scans of the held-out people pasted into "
                         f"the held-out backgrounds at 0.5 deg, 0.5-9 m (recall by range; default {PASTE_EVAL_SCANS}, "
                         "0 = none)")
    ap.add_argument("--drop-features", nargs="+", default=[], metavar="NAME", choices=FEATURE_NAMES,
                    help="cross-validation: the folds' classifiers do not use these features (an ablation: "
                         "what the held-out figures are without them)")
    ap.add_argument("--model", type=Path, default=MODEL_PATH,
                    help="the learned preset's model file; cross-validation takes its motion lag, false-positive "
                         "target and pair share (default: the shipped one)")
    args = ap.parse_args(argv)
    if not args.model.is_file():
        print(f"eval legs: no model file {args.model}", file=sys.stderr)
        return 2
    if args.drop_features and not args.cross_validate:
        print("eval legs: --drop-features needs --cross-validate (the shipped model uses every feature)",
              file=sys.stderr)
        return 2
    paths = args.paths or default_paths()
    presets = args.preset or list(PRESET_NAMES)
    try:
        sets = load_sets(paths)
    except ValueError as exc:
        print(f"eval legs: {exc}", file=sys.stderr)
        return 2
    if args.sim_scans > 0:
        print(f"simulating {args.sim_scans} scans", file=sys.stderr)
        sets.append(simulated_set(args.sim_scans, SIM_EVAL_SEED, "sim (held-out seed)"))
    try:
        detectors = {p: make_detector(p, args.model) for p in presets}
    except ValueError as exc:
        print(f"eval legs: {exc}", file=sys.stderr)
        return 2
    results: dict[str, list[dict]] = {}
    extra_rows: dict[str, list[dict]] = {}
    for p, det in detectors.items():
        results[p] = []
        for s in sets:
            print(f"{p}: {s.name}", file=sys.stderr)
            results[p].append(evaluate_set(det, s, args.stride))
    if args.cross_validate:
        from anchorbot.tools.train.legs import SIM_SCANS, SIM_TRAIN_SEED
        modes = ["with", "without"] if args.cv_sim == "both" else [args.cv_sim]
        from anchorbot.tools.train.leg_dataset import DEMO_STATIONARY
        demo = load_sets([DEMO_STATIONARY]) if DEMO_STATIONARY.exists() and not args.paths else []
        for mode in modes:
            extra = [simulated_set(SIM_SCANS, SIM_TRAIN_SEED, "sim-train")] if mode == "with" else []
            cv = cross_validated(sets, args.stride, progress=True, extra_train=extra, demo=demo,
                                 paste_eval_scans=args.paste_eval_scans, drop_features=tuple(args.drop_features),
                                 model_path=args.model)
            order = {r["set"]: r for r in cv}
            key = f"held-out, {mode} sim"
            results[key] = [order[r["set"]] for r in results[presets[0]]]
            extra_rows[key] = [r for r in cv if r["set"] not in {q["set"] for q in results[presets[0]]}]
    if args.png:
        draw_png(args.png, sets, detectors)
        print(f"wrote {args.png}", file=sys.stderr)
    if args.json:
        everything = {p: rs + extra_rows.get(p, []) for p, rs in results.items()}
        print(json.dumps({"presets": {p: {"sets": rs, "summary": summarise(rs)} for p, rs in everything.items()},
                          "match_radius_m": MATCH_RADIUS_M, "stride": args.stride}, indent=1, default=float))
    else:
        print(format_table(results, extra_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
