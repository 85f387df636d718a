"""Face detection evaluation on images with boxes.csv: the skin + eigenface pipeline presets beside
OpenCV's Haar cascade, matched by the same rule (a detection whose centre lies inside a labelled
box finds that box; boxes marked ignore neither count as misses nor make a detection false)."""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from anchorbot.services.vision.face_model_file import (
    SHIPPED_MODEL,
    load_face_model,
    load_face_verifier,
    load_skin_prior,
)
from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
from anchorbot.services.vision.skin_model import SkinSegmenter
from anchorbot.tools.train.face_images import load_boxes

HAAR = dict(scaleFactor=1.1, minNeighbors=3)


def haar_detector():
    cc = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    if cc.empty():
        raise RuntimeError("haarcascade_frontalface_default.xml not found in cv2.data.haarcascades")

    def detect(bgr):
        g = cv2.equalizeHist(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
        return [tuple(map(float, d)) for d in cc.detectMultiScale(g, **HAAR)]
    return detect


def make_pipeline(model_path: Path | None, preset: str, skin_path: Path | None = None) -> FacePipeline:
    spaces = load_face_model(model_path or SHIPPED_MODEL)
    locus, glob = load_skin_prior(skin_path) if skin_path else load_skin_prior()
    return FacePipeline(spaces["detect"], SkinSegmenter(locus, glob), config=PipelineConfig(preset=preset),
                        verifier=load_face_verifier(model_path or SHIPPED_MODEL))


def match(dets, boxes, ignore):
    """(found boxes, false positives) by the centre-inside-box rule."""
    found, fp = set(), 0
    for (x, y, w, h) in dets:
        cx, cy = x + w / 2, y + h / 2
        inside = [i for i, (l, t, bw, bh) in enumerate(boxes) if l <= cx <= l + bw and t <= cy <= t + bh]
        if not inside:
            fp += 1
        found.update(i for i in inside if not ignore[i])
    return found, fp


def evaluate_detection(root: Path | list, model_path: Path | None, log, skin_path: Path | None = None) -> dict:
    """Every method on the labelled images of `root` (a folder with boxes.csv, or LabelledImages)."""
    images = load_boxes(root) if isinstance(root, (str, Path)) else list(root)
    methods = {}
    for preset in ("paper", "scan", "verified"):
        def det(bgr, preset=preset):
            pipe = make_pipeline(model_path, preset, skin_path)     # fresh skin models per photo
            return [d.box for d in pipe.process(bgr, 0.0, 0.0, 0)]
        methods[f"skin+eigenface ({preset})"] = det
    methods["Haar cascade"] = haar_detector()
    try:
        from anchorbot.tools.eval.blazeface_baseline import BlazeFace, BlazeFaceUnavailable
        methods["BlazeFace (full range)"] = BlazeFace("full")
    except BlazeFaceUnavailable as exc:
        log(f"  detection: BlazeFace baseline skipped: {exc}")
    res = {"rule": "detection centre inside a labelled box; ignore boxes excluded",
           "haar_parameters": {**HAAR, "cascade": "haarcascade_frontalface_default", "input": "equalised grey"},
           "images": len(images), "faces": int(sum(sum(not i for i in li.ignore) for li in images)),
           "methods": {}}
    for name, det in methods.items():
        tp = fp = 0
        ms = []
        per = []
        if images:
            det(images[0].bgr)      # untimed: loading numba's compiled kernels, OpenCV's first-call setup
        for li in images:
            t = time.perf_counter()
            d = det(li.bgr)
            ms.append((time.perf_counter() - t) * 1e3)
            found, f = match(d, li.boxes, li.ignore)
            tp += len(found)
            fp += f
            per.append({"file": li.file, "found": len(found), "fp": f})
        res["methods"][name] = {"recall": tp / max(res["faces"], 1), "found": tp,
                                "false_positives": fp, "fp_per_image": fp / len(images),
                                "ms_per_image": float(np.mean(ms)), "per_image": per}
        log(f"  detection {name}: recall {tp}/{res['faces']}, FP {fp}")
    return res


def print_detection(res: dict) -> None:
    print(f"\nFace detection{' (' + res['source'] + ')' if res.get('source') else ''} on {res['images']} images, {res['faces']} faces ({res['rule']}); Haar "
          f"{res['haar_parameters']}")
    print(f"  {'method':<26} {'recall':>8} {'found':>7} {'FP':>4} {'FP/img':>7} {'ms/img':>7}")
    for m, r in res["methods"].items():
        print(f"  {m:<26} {r['recall']:>8.3f} {r['found']:>4}/{res['faces']:<2} {r['false_positives']:>4} "
              f"{r['fp_per_image']:>7.2f} {r['ms_per_image']:>7.1f}")
