"""Derive the shipped skin colour prior (services/vision/skin_locus.json): the Soriano et al. (2000)
quadratic skin locus in r-g, and the global (initial) skin Gaussian (paper 6.2) fitted to skin pixels
inside the locus. Sources of skin pixels, none of them the detection evaluation set by default:
"grace_hopper" (default): an ellipse on the face of matplotlib's sample photo grace_hopper.jpg;
"locus": no pixels, the mean and covariance of the locus area itself (uniform over the shell);
"dlib": ellipses in the face boxes of ../shared/data/faces/dlib_train (the detection evaluation
photos: a leak, kept only for comparison)."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from anchorbot.services.vision.skin_model import SkinLocus, chromaticity
from anchorbot.tools.train.face_images import DATA_DIR, load_boxes

OUT = Path(__file__).resolve().parents[2] / "services" / "vision" / "skin_locus.json"
# grace_hopper.jpg (512x600): the face below the cap, cheek to cheek, brow to chin (centre, half-axes)
GRACE_HOPPER_FACE = ((264, 268), (66, 96))


def grace_hopper_pixels() -> tuple[np.ndarray, str]:
    import matplotlib
    path = os.path.join(matplotlib.get_data_path(), "sample_data", "grace_hopper.jpg")
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(path)
    m = np.zeros(img.shape[:2], np.uint8)
    cv2.ellipse(m, GRACE_HOPPER_FACE[0], GRACE_HOPPER_FACE[1], 0, 0, 360, 1, -1)
    return chromaticity(img[m > 0]), (f"an ellipse (centre {GRACE_HOPPER_FACE[0]}, half-axes "
                                      f"{GRACE_HOPPER_FACE[1]} px) on the face of matplotlib's sample "
                                      "photo grace_hopper.jpg (public domain, US Navy)")


def locus_area_pixels(locus: SkinLocus) -> tuple[np.ndarray, str]:
    r, g = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    rg = np.stack([r.ravel(), g.ravel()], 1)
    return rg, "a 401x401 grid over r-g (the locus area, uniform); no image pixels"


def dlib_pixels(root: Path) -> tuple[np.ndarray, str]:
    rg = []
    for li in load_boxes(root):
        for (l, t, w, h), ig in zip(li.boxes, li.ignore):
            if ig:
                continue
            m = np.zeros(li.bgr.shape[:2], np.uint8)
            cv2.ellipse(m, (l + w // 2, t + h // 2 + h // 10), (int(w * 0.3), int(h * 0.35)), 0, 0, 360, 1, -1)
            rg.append(chromaticity(li.bgr[m > 0]))
    return np.vstack(rg), ("ellipses in the face boxes of dlib_train (the detection evaluation photos: "
                           "a leak, for comparison only)")


def derive(source: str, boxes: Path, date: str) -> dict:
    locus = SkinLocus()
    if source == "grace_hopper":
        rg, data = grace_hopper_pixels()
    elif source == "locus":
        rg, data = locus_area_pixels(locus)
    else:
        rg, data = dlib_pixels(boxes)
    inside = locus.contains(rg[:, 0], rg[:, 1])
    sel = rg[inside]
    return {
        "locus": {"form": "lower(r) < g < upper(r), quadratics a r^2 + b r + c; r_min <= r <= r_max; "
                          "outside a white_radius circle around (1/3, 1/3)",
                  "upper": list(locus.upper), "lower": list(locus.lower),
                  "white_radius": locus.white_radius, "r_min": locus.r_min, "r_max": locus.r_max,
                  "source": "M. Soriano, B. Martinkauppi, S. Huovinen, M. Laaksonen, 'Skin detection in "
                            "video under changing illumination conditions', ICPR 2000 (published locus)"},
        "global_model": {"mean_rg": sel.mean(0).tolist(), "cov_rg": np.cov(sel.T).tolist()},
        "provenance": {"source": source, "pixels": int(len(rg)), "inside_locus": float(inside.mean()),
                       "data": data, "date": date, "tool": "python -m anchorbot.tools.train.skin_locus"},
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m anchorbot.tools.train.skin_locus", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", choices=("grace_hopper", "locus", "dlib"), default="grace_hopper")
    p.add_argument("--boxes", type=Path, default=DATA_DIR / "faces" / "dlib_train", help="for --source dlib")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--date", default="unspecified")
    args = p.parse_args(argv)
    out = derive(args.source, args.boxes, args.date)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    pv = out["provenance"]
    print(f"wrote {args.out}: {pv['pixels']} pixels ({args.source}), {pv['inside_locus']:.1%} inside the "
          f"locus; global mean r-g {out['global_model']['mean_rg']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
