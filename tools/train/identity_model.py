"""`anchorbot train-identity`: the lighting-normalised identification space (issue 11) that
`[vision] identification = "lighting_normalised"` runs: Tan-Triggs pixels plus HOG of the Tan-Triggs
image (services/vision/lighting.py), PCA then LDA over the people's images and their mirror images,
a universal background model (the "unknown" class) and its offset, written to
services/vision/identity_model_lighting.npz (+ .json provenance). The paper's identifier and the
shipped face model (train-faces) are left as they are."""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from anchorbot.common.face_split import MODEL_PEOPLE, model_people
from anchorbot.services.vision.eigenface import jittered_samples
from anchorbot.services.vision.face_model_file import save_face_model
from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier
from anchorbot.services.vision.identity_model_file import LIGHTING_NORMALISED_MODEL
from anchorbot.services.vision.lighting import TAN_TRIGGS_HOG
from anchorbot.tools.eval.strangers import space_with_background
from anchorbot.tools.tool_shell import ToolError, run_tool
from anchorbot.tools.train.face_images import DATA_DIR, load_people


def _frame(im: np.ndarray) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(im.shape[1]), float(im.shape[0]))


def calibrate_offset(people: dict, components: int, rng: np.random.Generator, rounds: int = 6,
                     held_out: int = 10, enrolled: int = 5, train_images: int = 5, log=None) -> tuple[float, dict]:
    """The unknown class' offset from people held out of the space and background model: per round
    `held_out` random people are held out (the space keeps >= 20 people, so it is LDA as shipped),
    `enrolled` of them enrolled from `train_images` images jittered x10 as the service enrols, the
    others strangers. The offset maximises the mean of (enrolled people's other faces accepted and
    correct) and (strangers' faces unknown), pooled over the rounds: train-faces' rule for the
    paper's identifier, with more people enrolled, as each enrolled person is one more chance for a
    stranger to be taken for someone (with 3 enrolled this chose 0.0, which left 0.903 of eval
    faces' strangers unknown with 9 enrolled; a 95 %-strangers-unknown target chose +2.25-2.75,
    where only 0.71-0.77 of the enrolled people's faces were accepted and correct)."""
    names = list(people)
    offsets = np.round(np.linspace(-4, 4, 33), 3)
    gen = np.zeros((rounds, len(offsets)))
    rej = np.zeros((rounds, len(offsets)))
    for f in range(rounds):
        held = [names[i] for i in rng.permutation(len(names))[:held_out]]
        space, ubm = space_with_background(people, [n for n in names if n not in held], components,
                                           TAN_TRIGGS_HOG, rng, mirror=True)
        ident = FaceIdentifier(space.eigenvalues, background=ubm)
        gx, gy = [], []
        for n in held[:enrolled]:
            idx = rng.permutation(len(people[n]))
            v = np.vstack([jittered_samples(people[n][k], _frame(people[n][k]), 10, rng, mode=TAN_TRIGGS_HOG)
                           for k in idx[:train_images]])
            ident.enrol(n, space.project(v), rng)
            gx += [people[n][k] for k in idx[train_images:]]
            gy += [n] * (len(idx) - train_images)
        gc = space.project(np.stack([space.prepare(im) for im in gx]))
        sc = space.project(np.stack([space.prepare(im) for n in held[enrolled:] for im in people[n]]))
        for j, off in enumerate(offsets):
            ident.config = replace(ident.config, background_offset=float(off))
            gen[f, j] = np.mean([r.name == t for r, t in zip(ident.identify_many(gc), gy)])
            rej[f, j] = np.mean([r.name == UNKNOWN for r in ident.identify_many(sc)])
        if log:
            log(f"  offset calibration round {f + 1}/{rounds}: enrolled {', '.join(held[:enrolled])}; "
                f"strangers {', '.join(held[enrolled:])}")
    j = int(np.argmax((gen.mean(0) + rej.mean(0)) / 2))
    return float(offsets[j]), {
        "rule": f"offset maximising the mean of (held-out enrolled people's other images accepted and "
                f"correct) and (held-out never-enrolled people's images unknown), pooled over rounds of "
                f"{held_out} random held-out people, {enrolled} of them enrolled",
        "rounds": rounds, "held_out": held_out, "enrolled_per_round": enrolled, "train_images": train_images,
        "offset": float(offsets[j]), "genuine_correct": float(gen.mean(0)[j]),
        "strangers_rejected": float(rej.mean(0)[j])}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="anchorbot train-identity",
        description="Build the lighting-normalised identification space (Tan-Triggs pixels + HOG of "
                    "the Tan-Triggs image, PCA then LDA, mirror images too), its universal background "
                    "model and unknown-class offset, for [vision] identification = "
                    "\"lighting_normalised\".")
    p.add_argument("--faces", type=Path, default=DATA_DIR / "faces" / "orl",
                   help="folder of person sub-folders (default ../shared/data/faces/orl)")
    p.add_argument("--out", type=Path, default=LIGHTING_NORMALISED_MODEL, help="model file (.npz; .json beside it)")
    p.add_argument("--date", default="unspecified", help="date recorded in the provenance")
    p.add_argument("--components", type=int, default=60, help="PCA components before LDA")
    p.add_argument("--ubm-components", type=int, default=16)
    p.add_argument("--rounds", type=int, default=6, help="rounds of held-out people for the offset")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", choices=("model", "all"), default="model",
                   help="model: only common/face_split.py's MODEL_PEOPLE (the service tests and the "
                        "simulator use the others); all: every person in the folder")
    p.add_argument("--memory-gb", type=float, default=4.0, help="address-space cap of this process")
    return run_tool(p, train, argv, name="train-identity", memory_gb=lambda a: a.memory_gb, blas_threads=1)


def train(args: argparse.Namespace) -> int:
    log = lambda m: print(m, file=sys.stderr, flush=True)   # noqa: E731
    rng = np.random.default_rng(args.seed)
    if not args.faces.is_dir():
        raise ToolError(f"{args.faces}: no such folder")
    try:
        everyone = load_people(args.faces)
    except FileNotFoundError as exc:
        raise ToolError(str(exc)) from None
    people = model_people(everyone) if args.split == "model" else everyone
    if len(people) < 20:
        raise ToolError(f"{len(people)} people under {args.faces}: the space's LDA needs >= 20 "
                        f"(model people {MODEL_PEOPLE[0]}..{MODEL_PEOPLE[-1]}, or --split all)")
    log(f"train-identity: {len(people)} people, {sum(map(len, people.values()))} images; space and "
        f"background model")
    space, ubm = space_with_background(people, list(people), args.components, TAN_TRIGGS_HOG, rng,
                                       args.ubm_components, mirror=True)
    offset, stats = calibrate_offset(people, args.components, rng, args.rounds, log=log)
    space.meta.update({"window": "whole ORL frame", "background": ubm, "background_offset": offset})
    prov = {"source": str(args.faces.name), "date": args.date, "tool": "anchorbot train-identity",
            "parameters": {**{k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                              if k not in ("out", "memory_gb")}, "faces": str(args.faces.name)},
            "people": len(people), "people_names": list(people),
            "identify": {"preprocessing": TAN_TRIGGS_HOG, "components": space.n_components,
                         "projection": space.meta.get("projection"), "mirror_images": True,
                         "background": {"components": args.ubm_components, **stats}}}
    save_face_model(args.out, {"identify": space}, prov)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} kB): {space.n_components} dims, "
          f"unknown-class offset {offset:+.2f} (held-out strangers unknown {stats['strangers_rejected']:.3f}, "
          f"enrolled accepted and correct {stats['genuine_correct']:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
