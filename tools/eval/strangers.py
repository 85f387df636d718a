"""Stranger rejection as the vision service decides it (issue 11), for `anchorbot eval faces
--identify`: the first 9 people (ORL s1..s9, the paper's test size) are enrolled from 5 images each
(jittered and mirrored as run-time enrolment does), the other people are strangers. The identity
space and the universal background model (the "unknown" class) must not have seen the strangers
tested, so the strangers are split into people-disjoint folds: per fold the space and background
model come from the other folds' people, and that fold's people are the strangers tested. The
unknown class' offset is the shipped model's (calibrated by train-faces on its own people)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from anchorbot.services.vision.eigenface import STANDARDIZE, fit_identity_space, jittered_samples, preprocess
from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier, IdentifierConfig, fit_background
from anchorbot.tools.eval.faces import accepted_accuracy


def _frame(im: np.ndarray) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(im.shape[1]), float(im.shape[0]))


def space_with_background(people: dict, names: list[str], components: int, preprocessing: str,
                          rng: np.random.Generator, ubm_components: int = 16, mirror: bool = False):
    """(identity space, background model) from the named people's images (frames jittered for the
    background model as enrolment produces samples); `mirror`: the space from each image's mirror
    image too (as eval faces fits the lighting-normalised identifiers)."""
    imgs = [(i, v) for i, n in enumerate(names) for im in people[n]
            for v in ([im, np.ascontiguousarray(im[:, ::-1])] if mirror else [im])]
    x = np.stack([preprocess(v, preprocessing) for _, v in imgs])
    y = np.array([i for i, _ in imgs])
    space = fit_identity_space(x, y, components, preprocessing)
    ident = FaceIdentifier(space.eigenvalues)
    jit = np.vstack([jittered_samples(im, _frame(im), 4, rng, mode=preprocessing) for n in names for im in people[n]])
    return space, fit_background(space.project(jit), ident.n_dims, ubm_components, ident._floor(), rng)


def evaluate_strangers(people: dict, enrolled: list[str], strangers: list[str], offsets: list[float],
                       preprocessing: str = STANDARDIZE, components: int = 60, folds: int = 3,
                       train_per_person: int = 5, seed: int = 0, relight=None, log=None,
                       mirror: bool = False) -> list[dict]:
    """Per unknown-class offset, pooled over the folds: strangers' faces called unknown, enrolled
    people's other faces correct, accepted-and-correct, and correct among the 80 % most confident
    enrolled faces. `relight(imgs, seed)`: the test images' lighting (None: as they are)."""
    rng = np.random.default_rng(seed)
    order = [strangers[i] for i in rng.permutation(len(strangers))]
    relight = relight or (lambda imgs, s: imgs)
    per = [{"k": [], "s": []} for _ in offsets]
    conf_k, ok_k = [], []
    for f in range(folds):
        tested = order[f::folds]
        space, ubm = space_with_background(people, [n for n in order if n not in tested], components,
                                           preprocessing, rng, mirror=mirror)
        ident = FaceIdentifier(space.eigenvalues, IdentifierConfig(), background=ubm)
        kimgs, truth = [], []
        for n in enrolled:
            idx = rng.permutation(len(people[n]))
            tr = [people[n][k] for k in idx[:train_per_person]]
            v = np.vstack([jittered_samples(im, _frame(im), 10, rng, mode=preprocessing) for im in tr])
            ident.enrol(n, space.project(v), rng)
            kimgs += [people[n][k] for k in idx[train_per_person:]]
            truth += [n] * (len(idx) - train_per_person)
        kc = space.project(np.stack([space.prepare(im) for im in relight(kimgs, seed + f)]))
        sc = space.project(np.stack([space.prepare(im) for n in tested for im in relight(people[n], seed + 100 + f)]))
        for j, off in enumerate(offsets):
            ident.config = replace(ident.config, background_offset=float(off))
            kr, sr = ident.identify_many(kc), ident.identify_many(sc)
            per[j]["k"] += [(r.name, t) for r, t in zip(kr, truth)]
            per[j]["s"] += [r.name for r in sr]
            if j == 0:   # the best enrolled person's posterior does not depend much on the offset
                best = [max(((k, v) for k, v in r.posteriors.items() if k != UNKNOWN), key=lambda kv: kv[1]) for r in kr]
                conf_k += [v for _, v in best]
                ok_k += [b[0] == t for b, t in zip(best, truth)]
        if log:
            log(f"  strangers fold {f + 1}/{folds} ({preprocessing}): {len(tested)} never-enrolled people")
    at_20pct = accepted_accuracy(np.array(ok_k), np.array(conf_k), 0.2)
    out = []
    for off, d in zip(offsets, per):
        accepted = [(g, t) for g, t in d["k"] if g != UNKNOWN]
        out.append({"offset": float(off),
                    "strangers_unknown": float(np.mean([n == UNKNOWN for n in d["s"]])),
                    "enrolled_correct": float(np.mean([g == t for g, t in d["k"]])),
                    "enrolled_accepted": float(len(accepted) / max(len(d["k"]), 1)),
                    "accepted_correct": float(np.mean([g == t for g, t in accepted])) if accepted else 0.0,
                    "correct_at_20pct_rejection": at_20pct,
                    "stranger_images": len(d["s"]), "enrolled_test_images": len(d["k"])})
    return out
