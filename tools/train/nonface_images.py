"""Non-face grey images for training the face verifier, none from the detection evaluation photos:
the sample photos shipped inside installed packages (scikit-learn's china.jpg and flower.jpg,
matplotlib's sample_data pictures, with Grace Hopper's head cut out) and seeded synthetic textures
(wood grain, skin-coloured blobs, noise, gradients, stripes)."""
from __future__ import annotations

import os
import sys

import cv2
import numpy as np

# grace_hopper.jpg (512x600): the head with the cap, generously (left, top, right, bottom)
GRACE_HOPPER_HEAD = (130, 50, 400, 430)


def package_photos(log=None) -> dict[str, np.ndarray]:
    """{name: grey uint8 image} of the non-face photos shipped with scikit-learn and matplotlib."""
    out: dict[str, np.ndarray] = {}
    try:
        from sklearn.datasets import load_sample_images
        ds = load_sample_images()
        for name, im in zip(ds.filenames, ds.images):
            out[os.path.basename(name)] = cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)
    except Exception as e:          # pragma: no cover - depends on the installed packages
        (log or print)(f"nonface: scikit-learn sample images unavailable ({e})")
    try:
        import matplotlib
        d = os.path.join(matplotlib.get_data_path(), "sample_data")
        for f in ("grace_hopper.jpg", "logo2.png", "Minduka_Present_Blue_Pack.png"):
            im = cv2.imread(os.path.join(d, f), cv2.IMREAD_GRAYSCALE)
            if im is None:
                continue
            if f == "grace_hopper.jpg":
                l, t, r, b = GRACE_HOPPER_HEAD
                # keep the four face-free margins as separate pictures
                for k, part in enumerate((im[:, :l], im[:, r:], im[:t, :], im[b:, :])):
                    if min(part.shape) >= 24:
                        out[f"grace_hopper_margin{k}"] = np.ascontiguousarray(part)
            else:
                out[f] = im
        for f in ("topobathy.npz", "jacksboro_fault_dem.npz"):
            p = os.path.join(d, f)
            if os.path.exists(p):
                with np.load(p) as z:
                    a = np.asarray(z[z.files[0]], np.float64)
                if a.ndim == 2 and min(a.shape) >= 32:
                    a = (a - np.nanmin(a)) / max(np.nanmax(a) - np.nanmin(a), 1e-9) * 255
                    out[f] = np.nan_to_num(a).astype(np.uint8)
    except Exception as e:          # pragma: no cover
        (log or print)(f"nonface: matplotlib sample data unavailable ({e})", file=sys.stderr)
    return out


def synthetic_textures(n: int, rng: np.random.Generator, size: int = 160) -> list[np.ndarray]:
    """`n` seeded grey textures of the kinds a robot sees behind people (wood, walls, blobs, stripes)."""
    out = []
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    for i in range(n):
        kind = i % 6
        if kind == 0:       # wood grain: warped sinusoid
            f = rng.uniform(0.05, 0.4)
            warp = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), 12) * 40
            img = 128 + 50 * np.sin(f * (yy + warp) + rng.uniform(0, 6))
        elif kind == 1:     # smooth skin-like blobs (arms, hands, necks in grey)
            img = np.full((size, size), rng.uniform(60, 200), np.float32)
            for _ in range(rng.integers(1, 5)):
                cx, cy = rng.uniform(0, size, 2)
                ax, ay = rng.uniform(8, 60, 2)
                a = rng.uniform(0, np.pi)
                u = (xx - cx) * np.cos(a) + (yy - cy) * np.sin(a)
                v = -(xx - cx) * np.sin(a) + (yy - cy) * np.cos(a)
                img += rng.uniform(-80, 80) * np.exp(-(u / ax) ** 2 - (v / ay) ** 2)
        elif kind == 2:     # blurred noise
            img = cv2.GaussianBlur(rng.normal(128, 60, (size, size)).astype(np.float32), (0, 0),
                                   rng.uniform(0.5, 6))
        elif kind == 3:     # gradient with an edge
            a = rng.uniform(0, 2 * np.pi)
            img = 128 + 0.8 * ((xx - size / 2) * np.cos(a) + (yy - size / 2) * np.sin(a))
            img += np.where(xx * np.cos(a + 1) + yy * np.sin(a + 1) > rng.uniform(0, size), 50, -20)
        elif kind == 4:     # stripes / blinds / shelves
            p = rng.uniform(4, 30)
            img = 128 + 60 * np.sign(np.sin((xx if rng.integers(2) else yy) * 2 * np.pi / p))
            img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), rng.uniform(0.5, 2))
        else:               # random rectangles (furniture, posters)
            img = np.full((size, size), rng.uniform(40, 220), np.float32)
            for _ in range(rng.integers(3, 12)):
                x0, y0 = rng.integers(0, size, 2)
                x1, y1 = x0 + rng.integers(5, 80), y0 + rng.integers(5, 80)
                cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), float(rng.uniform(0, 255)), -1)
        img = img + rng.normal(0, rng.uniform(1, 10), img.shape)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out
