"""`anchorbot eval faces`: face identification (--identify DIR, ORL layout; --lighting relights the
test images, tools/train/face_relighting.py) and face detection (--detect DIR with boxes.csv) on real
data, beside OpenCV baselines (cv2.face recognisers, Haar)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from anchorbot.services.vision.eigenface import STANDARDIZE, fit_identity_space, preprocess
from anchorbot.services.vision.identification import FaceIdentifier, IdentifierConfig
from anchorbot.services.vision.lighting import TAN_TRIGGS, TAN_TRIGGS_HOG
from anchorbot.tools.tool_shell import run_tool
from anchorbot.tools.train.face_images import load_people

PAPER = {"accuracy_9": 0.89, "accepted_correct_at_20pct_rejection_9": 0.96}
HAAR_FILE = "haarcascade_frontalface_default.xml"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- identification
def split_people(people: dict, names: list[str], n_train: int, rng: np.random.Generator):
    train, test = {}, {}
    for n in names:
        idx = rng.permutation(len(people[n]))
        train[n], test[n] = list(idx[:n_train]), list(idx[n_train:])
    return train, test


#: our identifiers: name -> (preprocessing, training images mirrored too). The paper's (standardised
#: grey levels), the lighting-normalised one (Tan-Triggs, services/vision/lighting.py) and that with
#: HOG of the normalised image (lighting.tan_triggs_hog_vector; the service's "lighting_normalised")
OURS = {"anchorbot GMM": (STANDARDIZE, False), "anchorbot GMM+TT": (TAN_TRIGGS, True),
        "anchorbot GMM+TT+HOG": (TAN_TRIGGS_HOG, True)}


def ours_fit(people, train, rng, cfg: IdentifierConfig, components: int, preprocessing: str = STANDARDIZE,
             mirror: bool = False):
    """Face space and mixtures from the training images of the split only (no test image seen);
    `mirror`: each training image's mirror image too (a face lit from the other side)."""
    x, y = [], []
    for n, idx in train.items():
        for k in idx:
            for im in ([people[n][k], np.ascontiguousarray(people[n][k][:, ::-1])] if mirror else [people[n][k]]):
                x.append(preprocess(im, preprocessing))
                y.append(n)
    x = np.stack(x)
    y = np.array(y)
    space = fit_identity_space(x, y, components, preprocessing)
    ident = FaceIdentifier(space.eigenvalues, cfg)
    c = space.project(x)
    for n in train:
        ident.enrol(n, c[y == n], rng)
    return space, ident


def ours_predict(space, ident, imgs):
    """(predicted name, confidence) per image; confidence = best enrolled posterior."""
    c = space.project(np.stack([space.prepare(im) for im in imgs]))
    labels, post = ident.posteriors(c)
    j = post[:, :-1].argmax(1)
    return [labels[i] for i in j], post[np.arange(len(j)), j]


def cv2_recognisers():
    f = cv2.face
    return {"cv2 Eigenface": f.EigenFaceRecognizer_create, "cv2 Fisherface": f.FisherFaceRecognizer_create,
            "cv2 LBPH": f.LBPHFaceRecognizer_create}


def cv2_fit_predict(make, people, train, test_imgs):
    names = sorted(train)
    size = people[names[0]][0].shape[::-1]
    imgs = [cv2.resize(people[n][k], size) for n in names for k in train[n]]
    labels = np.array([i for i, n in enumerate(names) for _ in train[n]], np.int32)
    rec = make()
    rec.train(imgs, labels)
    pred, conf = [], []
    for im in test_imgs:
        lab, dist = rec.predict(cv2.resize(im, size))
        pred.append(names[lab])
        conf.append(-float(dist))   # smaller distance = more confident
    return pred, np.array(conf)


def accepted_accuracy(correct: np.ndarray, conf: np.ndarray, reject_frac: float) -> float:
    """Accuracy over the (1 - reject_frac) most confident test images."""
    keep = np.argsort(-conf, kind="stable")[: max(1, int(round(len(conf) * (1 - reject_frac))))]
    return float(np.mean(correct[keep]))


def relit(imgs: list, level: str, seed: int) -> list:
    """The test images under `level` lighting (tools/train/face_relighting.py), seeded; as they are for none."""
    if level == "none":
        return imgs
    from anchorbot.tools.train.face_relighting import relight
    rng = np.random.default_rng(seed)
    return [relight(im, rng, level) for im in imgs]


def eval_closed_set(people, names, args, cfg, methods):
    rows = {m: {"accuracy": [], "accepted_correct_at_20pct_rejection": []} for m in methods}
    n_test = 0
    for split in range(args.splits):
        rng = np.random.default_rng(args.seed + split)
        train, test = split_people(people, names, args.train_per_person, rng)
        timgs = relit([people[n][k] for n in names for k in test[n]], args.lighting, 5000 + args.seed + split)
        truth = np.array([n for n in names for _ in test[n]])
        n_test = len(truth)
        for m in methods:
            if m in OURS:   # the paper's identifier draws on from the split's generator, as it always did
                fit_rng = rng if m == "anchorbot GMM" else np.random.default_rng(args.seed + split)
                space, ident = ours_fit(people, train, fit_rng, cfg, args.components, *OURS[m])
                pred, conf = ours_predict(space, ident, timgs)
            else:
                pred, conf = cv2_fit_predict(cv2_recognisers()[m], people, train, timgs)
            correct = np.array(pred) == truth
            rows[m]["accuracy"].append(float(correct.mean()))
            rows[m]["accepted_correct_at_20pct_rejection"].append(accepted_accuracy(correct, conf, 0.2))
        log(f"  split {split + 1}/{args.splits} ({len(names)} people): " + ", ".join(
            f"{m} {rows[m]['accuracy'][-1]:.3f}" for m in methods))
    out = {}
    for m, r in rows.items():
        out[m] = {k: {"mean": float(np.mean(v)), "std": float(np.std(v))} for k, v in r.items()}
    return out, n_test


def eval_open_set(people, enrolled, strangers, args, cfg):
    """Enrol `enrolled` (train split), test on their test images and on every image of `strangers`.
    Sweep the acceptance threshold: fraction of strangers rejected vs accuracy on enrolled people."""
    curves: dict[str, list] = {m: [] for m in (*OURS, "cv2 LBPH", "cv2 Eigenface")}
    for split in range(args.splits):
        rng = np.random.default_rng(args.seed + 1000 + split)
        train, test = split_people(people, enrolled, args.train_per_person, rng)
        kimgs = relit([people[n][k] for n in enrolled for k in test[n]], args.lighting, 6000 + args.seed + split)
        truth = np.array([n for n in enrolled for _ in test[n]])
        simgs = relit([im for n in strangers for im in people[n]], args.lighting, 7000 + args.seed + split)
        for m in curves:
            if m in OURS:
                fit_rng = rng if m == "anchorbot GMM" else np.random.default_rng(args.seed + 1000 + split)
                space, ident = ours_fit(people, train, fit_rng, cfg, args.components, *OURS[m])
                kp, kc = ours_predict(space, ident, kimgs)
                _, sc = ours_predict(space, ident, simgs)
            else:
                kp, kc = cv2_fit_predict(cv2_recognisers()[m], people, train, kimgs)
                _, sc = cv2_fit_predict(cv2_recognisers()[m], people, train, simgs)
            ok = np.array(kp) == truth
            ths = np.unique(np.concatenate([kc, sc, [np.inf]]))
            pts = [(float(np.mean(sc < t)), float(np.mean(ok & (kc >= t))), float(np.mean(kc >= t)))
                   for t in ths]
            curves[m].append(pts)
    summary = {}
    for m, runs in curves.items():
        # at each stranger-rejection level, the best known-person accuracy (correct and accepted)
        levels = np.linspace(0, 1, 21)
        acc = []
        for lv in levels:
            acc.append(float(np.mean([max((a for r, a, _ in pts if r >= lv), default=0.0)
                                      for pts in runs])))
        summary[m] = {"stranger_rejection": levels.tolist(), "known_correct_and_accepted": acc}
    return summary


def write_curve_png(path: Path, curves: dict, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for m, c in curves.items():
        ax.plot(c["stranger_rejection"], c["known_correct_and_accepted"], marker="o", ms=3, label=m)
    ax.set_xlabel("never-enrolled people's images rejected")
    ax.set_ylabel("enrolled people's images accepted and correct")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_identify(args) -> dict:
    people = load_people(args.identify)
    names = list(people)
    cfg = IdentifierConfig()
    methods = [*OURS, *cv2_recognisers()]
    protocol = (f"per person {args.train_per_person} random images for training (face space and "
                f"mixtures from those only), the rest for testing, lit: {args.lighting} "
                f"(tools/train/face_relighting.py); {args.splits} random splits, "
                f"seeds {args.seed}..{args.seed + args.splits - 1}; the same splits for every method; "
                f"'accepted correct at 20% rejection' = accuracy over the 80% most confident test images")
    res: dict = {"protocol": protocol, "paper": PAPER, "groups": {}}
    groups = []
    if len(names) >= 10 and not args.all_only:
        groups.append(("first 9 people", names[:9]))
    groups.append((f"all {len(names)} people", names))
    for label, group in groups:
        log(f"identification: {label}")
        table, n_test = eval_closed_set(people, group, args, cfg, methods)
        res["groups"][label] = {"test_images_per_split": n_test, "methods": table}
    if len(names) >= 10 and not args.all_only:
        log("identification: open set (first 9 enrolled, the others never enrolled)")
        res["open_set"] = eval_open_set(people, names[:9], names[9:], args, cfg)
        res["open_set"]["protocol"] = (f"enrol {', '.join(names[:9])} ({args.train_per_person} "
                                       f"images each); test on their other images and on all images "
                                       f"of the {len(names) - 9} others; {args.splits} splits")
        log("identification: strangers as the service decides (the unknown class, people-disjoint folds)")
        res["strangers"] = strangers_table(people, names, args)
        if args.png:
            write_curve_png(args.png, {k: v for k, v in res["open_set"].items() if k != "protocol"},
                            "ORL: 9 enrolled, 31 never enrolled")
            res["png"] = str(args.png)
    return res


def strangers_table(people, names, args) -> dict:
    """tools/eval/strangers.py for each of our identifiers at its shipped unknown-class offset (the
    face model's; the lighting-normalised model's own for GMM+TT+HOG) and a few others."""
    from anchorbot.services.vision.face_model_file import SHIPPED_MODEL, load_face_model
    from anchorbot.services.vision.identity_model_file import LIGHTING_NORMALISED_MODEL
    from anchorbot.tools.eval.strangers import evaluate_strangers

    shipped = float(load_face_model(args.model or SHIPPED_MODEL)["identify"].meta.get("background_offset", 0.0))
    own = {m: shipped for m in OURS}
    try:
        own["anchorbot GMM+TT+HOG"] = float(load_face_model(LIGHTING_NORMALISED_MODEL)["identify"].meta["background_offset"])
    except (OSError, KeyError, ValueError):
        pass   # no lighting-normalised model file: the face model's offset
    offsets = sorted({*own.values(), -1.5, -1.0, -0.5, 0.0, 0.5, 1.0})
    out = {"protocol": f"enrol {', '.join(names[:9])} ({args.train_per_person} images each, jittered x10 as "
                       f"the service enrols); strangers: the {len(names) - 9} others in 3 people-disjoint "
                       f"folds, the identity space and background model from the other folds' people; "
                       f"test images lit: {args.lighting}", "shipped_offset": shipped,
           "shipped_offsets": own, "methods": {}}
    for m, (prep, mirror) in OURS.items():
        out["methods"][m] = evaluate_strangers(
            people, names[:9], names[9:], offsets, preprocessing=prep, components=args.components,
            train_per_person=args.train_per_person, seed=args.seed,
            relight=lambda imgs, s: relit(imgs, args.lighting, 8000 + s), log=log, mirror=mirror)
    return out


def print_identify(res: dict) -> None:
    print("Face identification  (" + res["protocol"] + ")")
    print(f"paper (9 people, 76 test images): accuracy {PAPER['accuracy_9']:.2f}, "
          f">{PAPER['accepted_correct_at_20pct_rejection_9']:.2f} of accepted correct at 20% rejection")
    for label, g in res["groups"].items():
        print(f"\n{label} ({g['test_images_per_split']} test images per split)")
        print(f"  {'method':<20} {'accuracy':>16} {'accepted correct @20% rej':>28}")
        for m, t in g["methods"].items():
            a, b = t["accuracy"], t["accepted_correct_at_20pct_rejection"]
            print(f"  {m:<20} {a['mean']:>9.3f} +-{a['std']:.3f} {b['mean']:>20.3f} +-{b['std']:.3f}")
    if "open_set" in res:
        o = res["open_set"]
        print(f"\nopen set: {o['protocol']}")
        print("  enrolled images accepted and correct when this share of strangers is rejected:")
        print(f"  {'method':<20} " + " ".join(f"{lv:>6.0%}" for lv in (0.5, 0.8, 0.9, 0.95)))
        for m, c in o.items():
            if m == "protocol":
                continue
            lv = np.array(c["stranger_rejection"])
            vals = [c["known_correct_and_accepted"][int(np.argmin(abs(lv - x)))] for x in (0.5, 0.8, 0.9, 0.95)]
            print(f"  {m:<20} " + " ".join(f"{v:>6.3f}" for v in vals))
    if "strangers" in res:
        st = res["strangers"]
        print(f"\nstrangers: {st['protocol']}")
        print(f"  {'method':<20} {'offset':>6} {'strangers unknown':>18} {'enrolled correct':>17} "
              f"{'accepted correct':>17} {'correct @20% rej':>17}")
        for m, rows in st["methods"].items():
            for r in rows:
                mark = " (shipped)" if r["offset"] == st.get("shipped_offsets", {}).get(m, st["shipped_offset"]) else ""
                print(f"  {m:<20} {r['offset']:>6.2f} {r['strangers_unknown']:>18.3f} {r['enrolled_correct']:>17.3f} "
                      f"{r['accepted_correct']:>17.3f} {r['correct_at_20pct_rejection']:>17.3f}{mark}")
    if "png" in res:
        print(f"\ncurve: {res['png']}")


# ----------------------------------------------------------------------------- detection
def run_detect(args) -> dict:
    from anchorbot.tools.eval.face_detection import evaluate_detection
    return evaluate_detection(args.detect, args.model, log, args.skin)


def run_detect_sim(args) -> dict:
    from anchorbot.tools.eval.face_detection import evaluate_detection
    from anchorbot.tools.eval.sim_face_frames import sim_frames
    log(f"detection: {args.detect_sim} simulator frames (setup 2, faces: {args.sim_faces})")
    res = evaluate_detection(sim_frames(args.detect_sim, args.seed, faces=args.sim_faces), args.model, log, args.skin)
    res["source"] = f"simulator frames 189x139, setup 2, seeds {args.seed}..{args.seed + args.detect_sim - 1}, " \
                    f"faces: {args.sim_faces}"
    return res


def print_detect(res: dict) -> None:
    from anchorbot.tools.eval.face_detection import print_detection
    print_detection(res)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="anchorbot eval faces",
        description="Evaluate face identification and/or detection on real data, beside OpenCV "
                    "baselines measured in the same run. --identify DIR: one sub-folder of images "
                    "per person (ORL layout). --detect DIR: images with a boxes.csv "
                    "(split,file,img_w,img_h,left,top,width,height,ignore).")
    p.add_argument("--identify", type=Path, help="folder of person sub-folders, e.g. "
                   "../shared/data/faces/orl")
    p.add_argument("--detect", type=Path, help="folder with boxes.csv and its images, e.g. "
                   "../shared/data/faces/dlib_train")
    p.add_argument("--detect-sim", type=int, metavar="N", help="face detection on N labelled simulator "
                   "frames (tools/eval/sim_face_frames.py; the simulator's people wear held-out real photos)")
    p.add_argument("--sim-faces", default="photo", choices=("photo", "eigenface", "placeholder"),
                   help="--detect-sim: the simulated people's face textures")
    p.add_argument("--train-per-person", type=int, default=5)
    p.add_argument("--lighting", default="none", choices=("none", "moderate", "strong", "extreme"),
                   help="--identify: relight the test images (side or top lamp, seeded; "
                        "tools/train/face_relighting.py); training images stay as they are")
    p.add_argument("--splits", type=int, default=5, help="random train/test splits")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--components", type=int, default=60, help="identification face-space size")
    p.add_argument("--all-only", action="store_true", help="only the all-people closed-set table")
    p.add_argument("--model", type=Path, default=None, help="face model file (default: shipped)")
    p.add_argument("--skin", type=Path, default=None,
                   help="skin prior json (default: the shipped services/vision/skin_locus.json)")
    p.add_argument("--png", type=Path, help="write the open-set accuracy/rejection curve here")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary instead")
    # one BLAS thread: small products; a BLAS thread pool on a loaded machine only slows them
    return run_tool(p, lambda args: evaluate(p, args), argv, blas_threads=1)


def evaluate(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if not args.identify and not args.detect and not args.detect_sim:
        p.error("give --identify DIR, --detect DIR and/or --detect-sim N")
    for d in (args.identify, args.detect):
        if d is not None and not d.is_dir():
            p.error(f"{d}: no such folder")
    out = {}
    t0 = time.perf_counter()
    if args.identify:
        out["identify"] = run_identify(args)
    if args.detect:
        out["detect"] = run_detect(args)
    if args.detect_sim:
        out["detect_sim"] = run_detect_sim(args)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        if "identify" in out:
            print_identify(out["identify"])
        for k in ("detect", "detect_sim"):
            if k in out:
                print_detect(out[k])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
