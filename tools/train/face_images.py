"""Loading folders of face images (one sub-folder per person, as ORL) and box files (dlib_train's
boxes.csv) for the face tools; the shell around the pure vision modules."""
from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXT = {".pgm", ".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm"}
DATA_DIR = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"


def _natural(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def load_people(root: Path) -> dict[str, list[np.ndarray]]:
    """{person folder name: [grey uint8 images]}, folders and files in natural order; unreadable
    files are skipped."""
    root = Path(root)
    people: dict[str, list[np.ndarray]] = {}
    for d in sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: _natural(p.name)):
        imgs = []
        for f in sorted(d.iterdir(), key=lambda p: _natural(p.name)):
            if f.suffix.lower() in IMAGE_EXT:
                img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
                if img is not None:
                    imgs.append(img)
        if imgs:
            people[d.name] = imgs
    if not people:
        raise FileNotFoundError(f"no person folders with images under {root}")
    return people


@dataclass(frozen=True)
class LabelledImage:
    file: str
    bgr: np.ndarray
    boxes: list[tuple[int, int, int, int]]    # left, top, w, h
    ignore: list[bool]


def load_boxes(root: Path) -> list[LabelledImage]:
    """Images with face boxes from `root/boxes.csv` (split,file,img_w,img_h,left,top,width,height,ignore)."""
    root = Path(root)
    by: dict[str, tuple[list, list]] = {}
    with open(root / "boxes.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            b, ig = by.setdefault(r["file"], ([], []))
            b.append(tuple(int(float(r[k])) for k in ("left", "top", "width", "height")))
            ig.append(str(r.get("ignore", "0")).strip() not in ("0", "", "false", "False"))
    out = []
    for f, (b, ig) in by.items():
        img = cv2.imread(str(root / f), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(root / f)
        out.append(LabelledImage(f, img, b, ig))
    return out
