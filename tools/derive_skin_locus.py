"""Derive the shipped skin colour prior (services/vision/skin_locus.json): the Soriano et al. (2000)
quadratic skin locus in r-g, checked against real skin pixels, and the global (initial) skin Gaussian
fitted to the skin pixels inside the locus. Skin pixels: an ellipse inside each face box of
../shared/data/faces/dlib_train (PASCAL VOC photos, dlib example labels)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from services.vision.skin_model import SkinLocus, chromaticity
from tools.face_images import DATA_DIR, load_boxes

OUT = Path(__file__).resolve().parents[1] / "services" / "vision" / "skin_locus.json"


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.derive_skin_locus", description=__doc__)
    p.add_argument("--boxes", type=Path, default=DATA_DIR / "faces" / "dlib_train")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--date", default="unspecified")
    args = p.parse_args(argv)
    locus = SkinLocus()
    rg = []
    for li in load_boxes(args.boxes):
        for (l, t, w, h), ig in zip(li.boxes, li.ignore):
            if ig:
                continue
            m = np.zeros(li.bgr.shape[:2], np.uint8)
            cv2.ellipse(m, (l + w // 2, t + h // 2 + h // 10), (int(w * 0.3), int(h * 0.35)), 0, 0, 360, 1, -1)
            rg.append(chromaticity(li.bgr[m > 0]))
    rg = np.vstack(rg)
    inside = locus.contains(rg[:, 0], rg[:, 1])
    sel = rg[inside]
    out = {
        "locus": {"form": "lower(r) < g < upper(r), quadratics a r^2 + b r + c; r_min <= r <= r_max; "
                          "outside a white_radius circle around (1/3, 1/3)",
                  "upper": list(locus.upper), "lower": list(locus.lower),
                  "white_radius": locus.white_radius, "r_min": locus.r_min, "r_max": locus.r_max,
                  "source": "M. Soriano, B. Martinkauppi, S. Huovinen, M. Laaksonen, 'Skin detection in "
                            "video under changing illumination conditions', ICPR 2000 (published locus)"},
        "global_model": {"mean_rg": sel.mean(0).tolist(), "cov_rg": np.cov(sel.T).tolist()},
        "provenance": {"skin_pixels": int(len(rg)), "inside_locus": float(inside.mean()),
                       "data": "ellipses (0.3 w x 0.35 h half-axes, 0.1 h below centre) in the 18 face "
                               "boxes of dlib_train (4 PASCAL VOC 2011 photos; dlib examples, Boost "
                               "licence); note: the same photos are the detection evaluation set",
                       "date": args.date, "tool": "python -m tools.derive_skin_locus"},
    }
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}: {len(rg)} skin pixels, {inside.mean():.1%} inside the locus")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
