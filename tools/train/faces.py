"""`anchorbot train-faces`: build the eigenface model (detection and identification face spaces and
the detection residual threshold) from a folder of face images such as ORL, and write the model
file the project ships (services/vision/face_model.npz plus a provenance .json)."""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from anchorbot.common.face_split import MODEL_PEOPLE, model_people
from anchorbot.services.vision.eigenface import (
    EQUALIZE,
    ORL_CENTRAL_BOX,
    STANDARDIZE,
    fit_face_space,
    fit_identity_space,
    jittered_samples,
    preprocess,
)
from anchorbot.services.vision.face_model_file import SHIPPED_MODEL, save_face_model
from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier, fit_background
from anchorbot.tools.tool_shell import ToolError, run_tool
from anchorbot.tools.train.face_images import DATA_DIR, load_people
from anchorbot.tools.train.face_verifier import train_verifier

ORL_CREDIT = ("AT&T Laboratories Cambridge (Olivetti Research Laboratory) Database of Faces; "
              "F. Samaria and A. Harter, 'Parameterisation of a stochastic model for human face "
              "identification', IEEE WACV 1994. Research use.")


def central_box(img: np.ndarray) -> tuple[float, float, float, float]:
    h, w = img.shape
    l, t, cw, ch = ORL_CENTRAL_BOX
    return (l * w / 92.0, t * h / 112.0, cw * w / 92.0, ch * h / 112.0)


def detection_samples(people: dict[str, list[np.ndarray]], jitter: int, rng: np.random.Generator):
    """Preprocessed central-face samples (the crop, mirrored and jittered copies) and their owners."""
    xs, owner = [], []
    for i, (_, imgs) in enumerate(people.items()):
        for img in imgs:
            v = jittered_samples(img, central_box(img), 1 + jitter, rng, shift_frac=0.03,
                                 scale_frac=0.04, mirror=True, mode=EQUALIZE)
            xs.append(v)
            owner += [i] * len(v)
    return np.vstack(xs), np.array(owner)


def negative_samples(people: dict[str, list[np.ndarray]]) -> np.ndarray:
    """Off-centre windows (shifted by 40 % of the window) from the face images: near misses."""
    out = []
    for imgs in people.values():
        for img in imgs[:3]:
            l, t, w, h = central_box(img)
            for dx, dy in ((0.4, 0), (-0.4, 0), (0, 0.4), (0, -0.4)):
                x0, y0 = int(l + dx * w), int(t + dy * h)
                x0 = min(max(x0, 0), img.shape[1] - int(w))
                y0 = min(max(y0, 0), img.shape[0] - int(h))
                out.append(preprocess(img[y0:y0 + int(h), x0:x0 + int(w)]))
    return np.stack(out)


def held_out_residuals(x: np.ndarray, owner: np.ndarray, n_components: int, folds: int,
                       rng: np.random.Generator) -> np.ndarray:
    """Residuals of faces of people left out of the face space (person-disjoint folds)."""
    ids = rng.permutation(np.unique(owner))
    res = []
    for f in range(folds):
        test = np.isin(owner, ids[f::folds])
        space = fit_face_space(x[~test], n_components)
        res.append(space.residual(x[test]))
    return np.concatenate(res)


def identity_vectors(people: dict[str, list[np.ndarray]], names: list[str]):
    """Standardised whole-frame vectors and owner indices of the named people's images."""
    x = [preprocess(im, STANDARDIZE) for n in names for im in people[n]]
    y = [i for i, n in enumerate(names) for _ in people[n]]
    return np.stack(x), np.array(y)


def fit_identity_with_background(people: dict[str, list[np.ndarray]], names: list[str], components: int,
                                 rng: np.random.Generator, ubm_components: int = 16):
    """(identity space, universal background model) from the named people (their jittered frames
    as run-time enrolment produces them), the unknown class for stranger rejection."""
    x, y = identity_vectors(people, names)
    space = fit_identity_space(x, y, components, STANDARDIZE)
    ident = FaceIdentifier(space.eigenvalues)
    jit = np.vstack([jittered_samples(im, (0, 0, im.shape[1], im.shape[0]), 4, rng, mode=STANDARDIZE)
                     for n in names for im in people[n]])
    ubm = fit_background(space.project(jit), ident.n_dims, ubm_components, ident._floor(), rng)
    return space, ubm


def enrol_from_images(ident: FaceIdentifier, space, name: str, imgs: list[np.ndarray],
                      rng: np.random.Generator, per_image: int = 10) -> None:
    """Enrol as the vision service does: each image jittered and mirrored into `per_image` samples."""
    v = np.vstack([jittered_samples(im, (0, 0, im.shape[1], im.shape[0]), per_image, rng, mode=STANDARDIZE)
                   for im in imgs])
    ident.enrol(name, space.project(v), rng)


def calibrate_background_offset(people: dict[str, list[np.ndarray]], components: int,
                                rng: np.random.Generator, folds: int = 4, enrolled: int = 3,
                                train_images: int = 5, log=None) -> tuple[float, dict]:
    """The unknown hypothesis' log-likelihood offset, calibrated on people held out of the face space
    and the background model: per fold a quarter of the people is held out; `enrolled` of them are
    enrolled from `train_images` images, their other images are the genuine trials, every image of
    the other held-out people a stranger trial. The offset maximises the mean of (genuine accepted
    and correct) and (strangers rejected) over the folds."""
    names = list(people)
    order = [names[i] for i in rng.permutation(len(names))]
    offsets = np.linspace(-6, 6, 49)
    gen = np.zeros((folds, len(offsets)))
    rej = np.zeros((folds, len(offsets)))
    for f in range(folds):
        held = order[f::folds]
        space, ubm = fit_identity_with_background(people, [n for n in names if n not in held], components,
                                                  rng)
        enr, strangers = held[:enrolled], held[enrolled:]
        ident = FaceIdentifier(space.eigenvalues, background=ubm)
        gx, gy = [], []
        for n in enr:
            idx = rng.permutation(len(people[n]))
            enrol_from_images(ident, space, n, [people[n][k] for k in idx[:train_images]], rng)
            gx += [people[n][k] for k in idx[train_images:]]
            gy += [n] * (len(idx) - train_images)
        gc = space.project(np.stack([preprocess(im, STANDARDIZE) for im in gx]))
        sc = space.project(np.stack([preprocess(im, STANDARDIZE) for n in strangers for im in people[n]]))
        for j, off in enumerate(offsets):
            ident.config = replace(ident.config, background_offset=float(off))
            gp = [r.name for r in ident.identify_many(gc)]
            sp = [r.name for r in ident.identify_many(sc)]
            gen[f, j] = np.mean([a == b for a, b in zip(gp, gy)])
            rej[f, j] = np.mean([a == UNKNOWN for a in sp])
        if log:
            log(f"  background calibration fold {f + 1}/{folds}: held out {', '.join(held)}")
    obj = (gen.mean(0) + rej.mean(0)) / 2
    j = int(np.argmax(obj))
    return float(offsets[j]), {"rule": "offset maximising the mean of (held-out enrolled people's other images accepted "
                                       "and correct) and (held-out never-enrolled people's images "
                                       "rejected), people-disjoint folds",
                               "folds": folds, "enrolled_per_fold": enrolled, "train_images": train_images,
                               "offset": float(offsets[j]), "genuine_correct": float(gen.mean(0)[j]),
                               "strangers_rejected": float(rej.mean(0)[j])}


def build(people: dict[str, list[np.ndarray]], args, rng: np.random.Generator, log=None):
    log = log or (lambda m: print(m, file=sys.stderr))
    log(f"train-faces: {len(people)} people, {sum(map(len, people.values()))} images")
    x, owner = detection_samples(people, args.jitter, rng)
    log(f"  detection samples {x.shape}; held-out residuals over {args.folds} folds")
    faces_res = held_out_residuals(x, owner, args.detect_components, args.folds, rng)
    threshold = float(np.percentile(faces_res, args.face_percentile))
    detect = fit_face_space(x, args.detect_components, EQUALIZE)
    neg_res = detect.residual(negative_samples(people))
    detect = detect.with_threshold(threshold)
    stats = {
        "held_out_face_residual_percentiles": {str(p): float(np.percentile(faces_res, p))
                                               for p in (50, 90, 95, 99)},
        "off_centre_window_residual_percentiles": {str(p): float(np.percentile(neg_res, p))
                                                   for p in (1, 5, 50)},
        "off_centre_below_threshold": float(np.mean(neg_res < threshold)),
    }
    ids, owners = [], []
    for pi, imgs in enumerate(people.values()):
        for img in imgs:
            ids.append(preprocess(img, STANDARDIZE))
            owners.append(pi)
    identify = fit_identity_space(np.stack(ids), np.array(owners), args.identify_components, STANDARDIZE)
    detect = type(detect)(detect.mean, detect.basis, detect.eigenvalues, detect.residual_threshold,
                          detect.preprocessing, {"window": "central face", **stats})
    identify = type(identify)(identify.mean, identify.basis, identify.eigenvalues, np.inf,
                              identify.preprocessing, {"window": "whole ORL frame", **identify.meta})
    verifier = None
    if args.verifier:
        log("  detection verifier (HOG + face-space statistics, logistic; hard-negative mining)")
        verifier, vstats = train_verifier(detect, people, rng, false_accept=args.verifier_false_accept,
                                          log=log, min_face_px=args.verifier_min_face_px,
                                          features=args.verifier_features, cell_px=args.verifier_cell_px)
        stats["verifier"] = vstats
    log("  universal background model (unknown class) and its offset, calibrated on held-out people")
    # the shipped space itself is fitted on un-jittered frames (above); refit the UBM in it
    ident = FaceIdentifier(identify.eigenvalues)
    jit = np.vstack([jittered_samples(im, (0, 0, im.shape[1], im.shape[0]), 4, rng, mode=STANDARDIZE)
                     for imgs in people.values() for im in imgs])
    ubm = fit_background(identify.project(jit), ident.n_dims, args.ubm_components, ident._floor(), rng)
    offset, bstats = calibrate_background_offset(people, args.identify_components, rng, log=log)
    stats["background"] = {"components": args.ubm_components, "people": len(people), **bstats}
    identify.meta["background"] = ubm
    identify.meta["background_offset"] = offset
    return {"detect": detect, "identify": identify}, stats, verifier


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="anchorbot train-faces",
        usage="anchorbot train-faces [options] (takes no positional arguments; see --help)",
        description="Build the eigenface face spaces (paper 6.2) from face images, one sub-folder per "
                    "person (ORL layout, face filling the frame), and write the model file. Detection "
                    "space: the central face (eyes, nose, mouth) cropped at "
                    f"{ORL_CENTRAL_BOX} (left, top, w, h of a 92x112 frame, scaled for other sizes), "
                    "37x43, histogram-equalised, with mirrored and slightly jittered copies. "
                    "Identification space: the whole frame at 37x43, standardised, PCA then LDA (Fisherfaces) over the people. Detection verifier: HOG + face-space statistics, logistic regression, ORL faces vs non-face windows of package sample photos and textures, with hard-negative mining. Threshold: a "
                    "percentile of the residuals of faces of people left out of the space.")
    p.add_argument("--faces", type=Path, default=DATA_DIR / "faces" / "orl",
                   help="folder of person sub-folders (default ../shared/data/faces/orl)")
    p.add_argument("--out", type=Path, default=SHIPPED_MODEL, help="model file (.npz; .json beside it)")
    p.add_argument("--date", default="unspecified",
                   help="date recorded in the provenance (an argument, so the output is reproducible)")
    p.add_argument("--detect-components", type=int, default=20)
    p.add_argument("--identify-components", type=int, default=60)
    p.add_argument("--ubm-components", type=int, default=16,
                   help="components of the universal background model (the 'unknown' class)")
    p.add_argument("--jitter", type=int, default=3, help="jittered copies per detection sample")
    p.add_argument("--folds", type=int, default=4, help="person-disjoint folds for the threshold")
    p.add_argument("--face-percentile", type=float, default=95.0,
                   help="threshold = this percentile of held-out face residuals")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-verifier", dest="verifier", action="store_false",
                   help="skip the second-stage detection verifier (faster; 'verified' preset unavailable)")
    p.add_argument("--verifier-false-accept", type=float, default=1e-5,
                   help="verifier threshold: this share of the non-face window pool (package photos, "
                        "textures) still accepted")
    p.add_argument("--verifier-features", choices=("frame", "window"), default="frame",
                   help="frame: frame-level HOG (orientation channels once per frame); window: per-window HOG "
                        "of the window resized to 37x43, cells of --verifier-cell-px at HOG resolution")
    p.add_argument("--verifier-cell-px", type=int, default=6,
                   help="window features: HOG cell size (6: the 37x43 window itself; 4: 25x29, 0.44 of the "
                        "pixels to scan)")
    p.add_argument("--verifier-min-face-px", type=float, default=16.0,
                   help="training faces are seen this .. 60 px wide (central window)")
    p.add_argument("--split", choices=("model", "all"), default="model",
                   help="model: only common/face_split.py's MODEL_PEOPLE (the simulator wears the others' "
                        "photos); all: every person in the folder")
    p.add_argument("--memory-gb", type=float, default=4.0, help="address-space cap of this process")
    # one BLAS thread: the products here are small, and on a shared (loaded) machine OpenBLAS's
    # thread pool made them up to 100x slower
    return run_tool(p, train, argv, name="train-faces", memory_gb=lambda a: a.memory_gb, blas_threads=1)


def train(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    everyone = load_people(args.faces)
    people = model_people(everyone) if args.split == "model" else everyone
    if not people:
        raise ToolError(f"none of the model people ({MODEL_PEOPLE[0]}..{MODEL_PEOPLE[-1]}) under "
                        f"{args.faces}; use --split all")
    spaces, stats, verifier = build(people, args, rng)
    background = stats.pop("background")
    prov = {
        "source": str(args.faces.name if args.faces.name else args.faces),
        "source_credit": ORL_CREDIT,
        "date": args.date,
        "tool": "anchorbot train-faces",
        "parameters": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                       if k not in ("out",)},
        "people": len(people), "images": int(sum(map(len, people.values()))),
        "people_split": (f"common/face_split.py MODEL_PEOPLE ({', '.join(people)}); SIM_PEOPLE held out "
                         f"for the simulator" if args.split == "model" else "every person in the folder"),
        "orl_central_box_left_top_w_h_of_92x112": list(ORL_CENTRAL_BOX),
        "detect": {"components": spaces["detect"].n_components,
                   "residual_threshold": spaces["detect"].residual_threshold, **stats},
        "identify": {"components": spaces["identify"].n_components,
                     "background": background},
    }
    prov["parameters"]["faces"] = prov["source"]
    prov["identify"]["projection"] = spaces["identify"].meta.get("projection")
    if verifier is not None:
        prov["verifier"] = stats.pop("verifier")
        prov["detect"].pop("verifier", None)
        prov["skin_prior"] = ("services/vision/skin_locus.json: published locus (Soriano et al. 2000) and "
                              "a global model from grace_hopper.jpg's face (tools/train/skin_locus.py); "
                              "not used in training")
    save_face_model(args.out, spaces, prov, verifier)
    size = args.out.stat().st_size
    print(f"wrote {args.out} ({size / 1024:.0f} kB): detect {spaces['detect'].n_components} comps, "
          f"threshold {spaces['detect'].residual_threshold:.2f}; identify "
          f"{spaces['identify'].n_components} comps; off-centre windows below threshold "
          f"{stats['off_centre_below_threshold']:.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
