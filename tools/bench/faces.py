"""`anchorbot bench faces`: ms per frame of the full face pipeline (skin segmentation, eigenface
verification, identification) at 189x139, 320x240 and 640x480 with 0, 1 and 3 faces, beside the Haar
cascade (the baseline of the speed-up) and, where its weights are installed, MediaPipe's BlazeFace on
the same frames in the same run. Frames: a deterministic textured background with
wooden (skin-coloured) furniture areas and real ORL faces tinted to skin colour pasted in. The
frames are a video (one pipeline, its skin models and tracked face sizes kept from frame to frame);
"verified-untracked" is the verified preset scanning every plausible window size in every frame (its
cost on a new face, or on a single photo)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from anchorbot.services.vision.eigenface import STANDARDIZE, preprocess
from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
from anchorbot.services.vision.identification import FaceIdentifier
from anchorbot.services.vision.skin_model import SkinSegmenter
from anchorbot.tools.eval.face_detection import haar_detector
from anchorbot.tools.tool_shell import run_tool
from anchorbot.tools.train.face_images import DATA_DIR, load_people

SIZES = ((189, 139), (320, 240), (640, 480))


def compose_frame(w: int, h: int, faces: list[np.ndarray], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (150, 160, 165)
    img = cv2.add(img, rng.integers(0, 25, (h, w, 3), dtype=np.uint8))
    # wooden furniture: skin-coloured boxes with grain
    for _ in range(3):
        x0, y0 = int(rng.uniform(0, 0.7) * w), int(rng.uniform(0.4, 0.8) * h)
        bw, bh = int(rng.uniform(0.15, 0.3) * w), int(rng.uniform(0.1, 0.2) * h)
        cv2.rectangle(img, (x0, y0), (min(w - 1, x0 + bw), min(h - 1, y0 + bh)), (70, 120, 175), -1)
    for i, face in enumerate(faces):
        fw = max(24, w // 6)
        fh = int(fw * 112 / 92)
        x0 = int((i + 0.5) * w / max(len(faces), 1) - fw / 2)
        y0 = int(h * 0.15)
        g = cv2.resize(face, (fw, fh)).astype(np.float32) / 255.0
        tint = np.array([0.55, 0.72, 1.0], np.float32) * 235
        img[y0:y0 + fh, x0:x0 + fw] = np.clip(g[..., None] * tint, 0, 255).astype(np.uint8)
    return img


def build_pipeline(people, preset: str = "auto", model=None) -> FacePipeline:
    spaces = load_face_model(model) if model else load_face_model()
    locus, glob = load_skin_prior()
    ident = FaceIdentifier(spaces["identify"].eigenvalues)
    rng = np.random.default_rng(0)
    for name in list(people)[:3]:
        x = np.stack([preprocess(im, STANDARDIZE) for im in people[name][:5]])
        ident.enrol(name, spaces["identify"].project(x), rng)
    cfg = PipelineConfig(preset="verified", verify_track_steps=-1) if preset == "verified-untracked" \
        else PipelineConfig(preset=preset)
    return FacePipeline(spaces["detect"], SkinSegmenter(locus, glob), identify_space=spaces["identify"],
                        identifier=ident, config=cfg, verifier=load_face_verifier(model) if model else load_face_verifier())


def time_it(fn, frames, repeats: int, clock=time.perf_counter) -> float:
    fn(frames[0])
    t = clock()
    for _ in range(repeats):
        for f in frames:
            fn(f)
    return (clock() - t) * 1e3 / (repeats * len(frames))


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="anchorbot bench faces", description=__doc__)
    p.add_argument("--faces", default=str(DATA_DIR / "faces" / "orl"), help="ORL-layout face folder")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--model", type=Path, action="append", default=None,
                   help="face model file (default: the shipped one); given twice or more, each model's presets "
                        "in the same run (named by the file's folder)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--preset", default="auto", choices=("auto", "paper", "scan", "verified", "verified-untracked"),
                   help="pipeline preset (auto: paper, verified and verified-untracked)")
    p.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES),
                   help="frame sizes, comma-separated (e.g. 320x240)")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall: elapsed time; cpu: this process's CPU time, all threads (OpenCV's Haar "
                        "uses several): steadier on a machine shared with other work")
    # one BLAS thread: the products here are small, and on a shared (loaded) machine OpenBLAS's
    # thread pool made them up to 100x slower
    return run_tool(p, lambda args: bench(p, args), argv, blas_threads=1)


def bench(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    people = load_people(args.faces)
    crops = [people[n][0] for n in list(people)[:3]]
    presets = ["paper", "verified", "verified-untracked"] if args.preset == "auto" else [args.preset]
    models = args.model or [None]
    haar = haar_detector()
    try:
        from anchorbot.tools.eval.blazeface_baseline import BlazeFace, BlazeFaceUnavailable
        blaze = BlazeFace("full")
    except BlazeFaceUnavailable as exc:
        print(f"bench faces: BlazeFace skipped: {exc}", file=sys.stderr)
        blaze = None
    rows = []
    try:
        sizes = [tuple(int(v) for v in t.split("x")) for t in args.sizes.split(",")]
    except ValueError:
        p.error(f"--sizes {args.sizes!r}: WxH[,WxH...]")
    for (w, h) in sizes:
        for nf in (0, 1, 3):
            frames = [compose_frame(w, h, crops[:nf], seed) for seed in range(3)]
            print(f"bench faces: {w}x{h}, {nf} faces", file=sys.stderr, flush=True)
            base = time_it(haar, frames, max(1, args.repeats // 3), clock)
            for model in models:
                for preset in presets:
                    if model is not None and not model.is_file():
                        p.error(f"--model {model}: no such file")
                    pipe = build_pipeline(people, preset, model)
                    ours = time_it(lambda f: pipe.process(f, 0.0, 0.0, 0), frames, args.repeats, clock)
                    found = len(pipe.process(frames[0], 0.0, 0.0, 0))
                    name = preset if len(models) == 1 else f"{preset} [{model.parent.name if model else 'shipped'}]"
                    rows.append({"size": f"{w}x{h}", "faces": nf, "preset": name, "pipeline_ms": ours,
                                 "haar_ms": base, "speedup": base / ours, "pipeline_found": found})
            if blaze is not None:
                ms = time_it(blaze, frames, args.repeats, clock)
                rows.append({"size": f"{w}x{h}", "faces": nf, "preset": "blazeface", "pipeline_ms": ms,
                             "haar_ms": base, "speedup": base / ms, "pipeline_found": len(blaze(frames[0]))})
    if args.json:
        print(json.dumps({"clock": args.clock, "rows": rows, "targets": {"320x240_3faces_ms": 5, "640x480_ms": 15,
                                                    "speedup": 5, "320x240_3faces_speedup": 8}}, indent=2))
        return 0
    print(f"{args.clock} clock")
    print(f"{'frame':>8} {'faces':>5} {'preset':>30} {'pipeline ms':>12} {'Haar ms':>9} {'speedup':>8} {'found':>6}")
    for r in rows:
        print(f"{r['size']:>8} {r['faces']:>5} {r['preset']:>30} {r['pipeline_ms']:>12.2f} {r['haar_ms']:>9.2f} "
              f"{r['speedup']:>7.1f}x {r['pipeline_found']:>6}")
    print("targets: <= 5 ms at 320x240 with 3 faces, <= 15 ms at 640x480, >= 5x Haar; the robot's preset "
          ">= 8x Haar at 320x240 with 3 faces (issue 11)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
