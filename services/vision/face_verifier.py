"""Second-stage face verification of candidate 37x43 windows: a linear (logistic) classifier on
gradient-orientation histograms (HOG) of the window plus its eigenface statistics: the whitened
face-space coefficients, the distance from face space (DFFS, the paper's residual) and the distance
in face space (DIFS, Moghaddam & Pentland's Mahalanobis term). The residual alone separates faces
from skin-coloured clutter poorly (paper 6.2 verification, improved).

Speed: HOG is computed on the raw (not equalised) window, so one cell grid computed over a rescaled
image region serves every cell-aligned window in it (`hog_blocks_image` + `dense_hog_scores`); a
HOG-only linear gate (`gate_*`) drops most windows before the eigenface statistics (which need the
per-window histogram equalisation) are computed.

Pure: arrays in, arrays out; the weights are fitted by `anchorbot train-faces` and shipped in the
face model file.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from anchorbot.common.kernel_library import kernel
from anchorbot.services.vision.eigenface import FACE_H, FACE_PIXELS, FACE_W, FaceSpace, equalize_rows

CELL = 6                                               # px, at HOG resolution (verifiers before issue 11's
                                                       # speed work; a verifier's `cell_px` may be smaller)
BINS = 9
# HOG resolution of the 37x43 window (at half resolution, 18x21 with 3-px cells, scanning cost a
# quarter but the verifier was much weaker: 4.4 % instead of 0.1 % of non-face windows through the
# gate, 0.53 instead of 0.75 held-out face recall)
HOG_W, HOG_H = FACE_W, FACE_H
HOG_PER_WINDOW = HOG_W / FACE_W                        # HOG image scale relative to the 37x43 window
WIN_CELLS = (HOG_H // CELL, HOG_W // CELL)             # 7 x 6 cells on the top-left 42x36 core
WIN_BLOCKS = (WIN_CELLS[0] - 1, WIN_CELLS[1] - 1)      # 6 x 5 blocks of 2x2 cells
BLOCK_DIM = 4 * BINS
N_HOG = WIN_BLOCKS[0] * WIN_BLOCKS[1] * BLOCK_DIM      # L2-Hys normalised blocks


def hog_window_px(cell_px: int = CELL) -> tuple[int, int]:
    """(w, h) of the 37x43 window at the HOG resolution of `cell_px`-pixel cells (6: the window itself;
    4: 25x29, whose top-left 24x28 are the 6 x 7 cells). Smaller cells scan small faces without
    upsampling their regions as far: (4 / 6)^2 = 0.44 of the pixels."""
    return int(round(FACE_W * cell_px / CELL)), int(round(FACE_H * cell_px / CELL))


def _cells(mag: np.ndarray, ang: np.ndarray, cell: int = CELL) -> np.ndarray:
    """Cell histograms (..., hc, wc, BINS) from gradient magnitude and angle (radians) images
    (..., h, w); soft (linear) binning of unsigned orientation (one numba pass over the pixels)."""
    *lead, h, w = mag.shape
    hc, wc = h // cell, w // cell
    m3 = np.ascontiguousarray(mag, np.float32).reshape(-1, h, w)
    a3 = np.ascontiguousarray(ang, np.float32).reshape(-1, h, w)
    return _cells_kernel(m3, a3, hc, wc, cell).reshape(*lead, hc, wc, BINS)


@kernel("f4[:, :, ::1]", "f4[:, :, ::1]", "i8", "i8", "i8", fastmath=False)
def _cells_kernel(mag, ang, hc, wc, cell):
    """(n, hc, wc, BINS) float32 sums over cell x cell pixels of the magnitude, split linearly between
    the two nearest of BINS unsigned orientation bins (float32 binning, float64 sums)."""
    n = mag.shape[0]
    acc = np.zeros((n, hc, wc, BINS), np.float64)
    pi = np.float32(np.pi)
    scale = np.float32(BINS / np.pi)
    for k in range(n):     # pixels in row order, as (cell row, row in it, cell column, column in it)
        for cy in range(hc):
            for yy in range(cell):
                y = cy * cell + yy
                for cx in range(wc):
                    for xx in range(cell):
                        x = cx * cell + xx
                        m = mag[k, y, x]
                        a = ang[k, y, x]
                        if a >= pi:
                            a = a - pi
                        a = a * scale
                        f0 = np.floor(a)
                        frac = a - f0
                        b0 = int(f0)          # a in [0, BINS]: b0 % BINS without a division
                        if b0 >= BINS:
                            b0 -= BINS
                        b1 = b0 + 1
                        if b1 == BINS:
                            b1 = 0
                        acc[k, cy, cx, b0] += m * (np.float32(1.0) - frac)
                        acc[k, cy, cx, b1] += m * frac
    return acc.astype(np.float32)


def _blocks(cells: np.ndarray) -> np.ndarray:
    """2x2-cell blocks with L2-Hys normalisation (Dalal & Triggs): (..., hc-1, wc-1, 36)."""
    *lead, hc, wc, _ = cells.shape
    c4 = np.ascontiguousarray(cells, np.float32).reshape(-1, hc, wc, BINS)
    return _blocks_kernel(c4).reshape(*lead, max(hc - 1, 0), max(wc - 1, 0), BLOCK_DIM)


@kernel("f4[:, :, :, ::1]", fastmath=False)
def _blocks_kernel(cells):
    """Blocks of cells (n, hc, wc, BINS) in the order (top-left, bottom-left, top-right,
    bottom-right cell), each divided by sqrt(|b|^2 + 1e-3), clipped at 0.2 and divided again."""
    n, hc, wc, nb = cells.shape
    out = np.empty((n, max(hc - 1, 0), max(wc - 1, 0), 4 * nb), np.float32)
    eps = np.float32(1e-3)
    clip = np.float32(0.2)
    for k in range(n):
        for y in range(hc - 1):
            for x in range(wc - 1):
                o = out[k, y, x]
                for q in range(4):
                    yy = y + (q & 1)
                    xx = x + (q >> 1)
                    for b in range(nb):
                        o[q * nb + b] = cells[k, yy, xx, b]
                ss = np.float32(0.0)
                for j in range(4 * nb):
                    ss += o[j] * o[j]
                inv = np.float32(1.0) / np.sqrt(ss + eps)
                ss = np.float32(0.0)
                for j in range(4 * nb):
                    v = min(o[j] * inv, clip)
                    o[j] = v
                    ss += v * v
                inv = np.float32(1.0) / np.sqrt(ss + eps)
                for j in range(4 * nb):
                    o[j] = o[j] * inv
    return out


def hog_blocks_and_scores(img: np.ndarray, w: np.ndarray, b: float, cell: int = CELL) -> tuple[np.ndarray, np.ndarray]:
    """`hog_blocks_image` of a grey image and `dense_hog_scores` of its block grid, in one numba call
    after OpenCV's gradients (the verified preset's per-size scan)."""
    x = np.asarray(img, np.float32)
    gx = cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    w3 = np.ascontiguousarray(w, np.float32).reshape(WIN_BLOCKS[0], WIN_BLOCKS[1], BLOCK_DIM)
    return _blocks_scores_kernel(mag, ang, w3, np.float32(b), cell)


@kernel("f4[:, ::1]", "f4[:, ::1]", "f4[:, :, ::1]", "f4", "i8")
def _blocks_scores_kernel(mag, ang, w3, b, cell):
    h, w = mag.shape
    blocks = _blocks_kernel(_cells_kernel(mag.reshape(1, h, w), ang.reshape(1, h, w), h // cell, w // cell, cell))[0]
    ny, nx = blocks.shape[0] - w3.shape[0] + 1, blocks.shape[1] - w3.shape[1] + 1
    if ny <= 0 or nx <= 0:
        return blocks, np.zeros((max(ny, 0), max(nx, 0)), np.float32)
    return blocks, _dense_kernel(blocks, w3, b)


def hog_blocks_image(img: np.ndarray, cell: int = CELL) -> np.ndarray:
    """Normalised HOG blocks (hc-1, wc-1, 36) of a whole grey image: gradients [-1, 0, 1] with the
    image's own neighbours (a window cut from the image sees its zero-padded version instead, so
    dense and per-window features differ only along window borders)."""
    x = np.asarray(img, np.float32)
    gx = cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    return _blocks(_cells(mag, ang, cell))


def hog_features(vectors: np.ndarray, cell: int = CELL) -> np.ndarray:
    """HOG of 37x43 windows (n, 1591) -> (n, N_HOG): each window at the HOG resolution of its cells
    (`hog_window_px`), unsigned orientations in 9 bins, cell-px cells, 2x2-cell blocks, L2-Hys;
    gradients zero on the border."""
    hw, hh = hog_window_px(cell)
    if (hw, hh) == (FACE_W, FACE_H) and isinstance(vectors, np.ndarray) and vectors.dtype == np.uint8:
        # raw windows at their own resolution: the gradients, then the cells and blocks, in two numba
        # calls around OpenCV's cartToPolar (the same arithmetic as below, without ~10 numpy passes)
        r = np.ascontiguousarray(vectors.reshape(-1, FACE_H * FACE_W))
        gx, gy = _window_gradients(r, FACE_H, FACE_W)
        mag, ang = cv2.cartToPolar(gx, gy)
        return _cells_blocks_kernel(mag, ang, len(r), FACE_H, cell)
    v = np.asarray(vectors, np.float32).reshape(-1, FACE_H, FACE_W)
    if (hw, hh) == (FACE_W, FACE_H):
        x = v
    else:
        x = np.stack([cv2.resize(w, (hw, hh), interpolation=cv2.INTER_AREA) for w in v]) if len(v) \
            else np.zeros((0, hh, hw), np.float32)
    gx = np.zeros_like(x)
    gy = np.zeros_like(x)
    gx[:, :, 1:-1] = x[:, :, 2:] - x[:, :, :-2]
    gy[:, 1:-1, :] = x[:, 2:, :] - x[:, :-2, :]
    mag, ang = cv2.cartToPolar(gx.reshape(-1, hw), gy.reshape(-1, hw))
    cells = _cells(mag.reshape(x.shape), ang.reshape(x.shape), cell)
    return _blocks(cells).reshape(len(x), -1)


def space_features(space: FaceSpace, vectors: np.ndarray) -> np.ndarray:
    """(n, k + 2): whitened coefficients, DFFS (RMS residual per pixel) and log DIFS of equalised
    windows."""
    c, dd = space.coefficients(np.atleast_2d(np.asarray(vectors, np.float32)))
    r2 = np.maximum(dd - (c * c).sum(-1), 0.0)
    dffs = np.sqrt(r2 / FACE_PIXELS)
    w = c / np.sqrt(np.maximum(space.eigenvalues, 1e-6))
    difs = np.log1p((w * w).sum(-1))
    return np.column_stack([w, dffs, difs]).astype(np.float32)


def window_features(space: FaceSpace, raw: np.ndarray, kind: str = "frame", cell: int = CELL) -> np.ndarray:
    """Verifier input for raw (resized, not equalised) uint8 37x43 windows (n, 1591), each taken as
    a picture of its own: its HOG ("frame": `raw_window_hog`, the features of verifiers trained since
    issue 11; "window": `hog_features`, the older per-window HOG), then the face-space statistics of
    its histogram-equalised version. (The pipeline describes windows inside whole frames instead:
    `frame_window_features`; inside a window the two differ only along its border.)"""
    r = np.atleast_2d(np.asarray(raw)).astype(np.uint8)
    hog = raw_window_hog(r) if kind == "frame" else hog_features(r, cell)
    return np.hstack([hog, space_features(space, equalize_rows(r))])


def raw_window_hog(raw: np.ndarray) -> np.ndarray:
    """Frame-level HOG rows (n, N_HOG) of raw 37x43 windows (n, 1591), each its own picture."""
    r = np.atleast_2d(np.asarray(raw)).astype(np.uint8).reshape(-1, FACE_H, FACE_W)
    whole = np.array([[0.0, 0.0, float(FACE_W)]])
    return np.vstack([frame_window_hog(orientation_channels(x), whole) for x in r]) if len(r) \
        else np.zeros((0, N_HOG), np.float32)


@dataclass(frozen=True)
class FaceVerifier:
    """Logistic face/non-face classifier on standardised `window_features`; `threshold` on the
    log-odds (0 = posterior 0.5) chosen at training time. Optional gate: a HOG-only logistic
    (`gate_weights` over the standardised HOG part, `gate_bias`) whose log-odds below
    `gate_threshold` reject a window before its face-space statistics are computed."""

    weights: np.ndarray      # (f,)
    bias: float
    feature_mean: np.ndarray  # (f,)
    feature_scale: np.ndarray  # (f,)
    threshold: float = 0.0
    gate_weights: np.ndarray | None = None   # (N_HOG,)
    gate_bias: float = 0.0
    gate_threshold: float = -np.inf
    features: str = "window"   # "frame": frame-level HOG (trained since issue 11); "window": per-window HOG
    cell_px: int = CELL        # "window": HOG cell size in pixels of the window at HOG resolution (hog_window_px)

    def decision(self, features: np.ndarray) -> np.ndarray:
        """Log-odds of face for feature rows (n, f)."""
        f = np.ascontiguousarray(np.atleast_2d(np.asarray(features, np.float32)))
        return _standardised_dot(f, np.ascontiguousarray(self.feature_mean, np.float32),
                                 np.ascontiguousarray(self.feature_scale, np.float32),
                                 np.ascontiguousarray(self.weights, np.float32), np.float32(self.bias))

    def score(self, space: FaceSpace, raw: np.ndarray) -> np.ndarray:
        """Log-odds of face for raw uint8 windows (n, 1591)."""
        return self.decision(window_features(space, raw, self.features, self.cell_px))

    def gate_linear(self) -> tuple[np.ndarray, float]:
        """The gate folded onto raw HOG features: (w (N_HOG,), b) with log-odds = hog @ w + b."""
        if self.gate_weights is None:
            raise ValueError("this verifier has no HOG gate")
        s, m = self.feature_scale[:N_HOG], self.feature_mean[:N_HOG]
        w = (self.gate_weights / s).astype(np.float32)
        return w, float(self.gate_bias - (m * w).sum())

    def gate(self, hog: np.ndarray) -> np.ndarray:
        """Gate log-odds of HOG feature rows (n, N_HOG)."""
        w, b = self.gate_linear()
        return np.asarray(hog, np.float32) @ w + b


def dense_hog_scores(blocks: np.ndarray, w: np.ndarray, b: float) -> np.ndarray:
    """Linear HOG score of every cell-aligned window over a block grid (hb, wb, 36): (hb-5, wb-4)
    array, entry (Y, X) the window whose top-left cell is (Y, X); w is (N_HOG,) as `gate_linear`.
    One numba loop (a BLAS product of the blocks with the 30 block weights, then shifted sums, was
    3-5x slower on these small grids)."""
    hb, wb, _ = blocks.shape
    ny, nx = hb - WIN_BLOCKS[0] + 1, wb - WIN_BLOCKS[1] + 1
    if ny <= 0 or nx <= 0:
        return np.zeros((max(ny, 0), max(nx, 0)), np.float32)
    w3 = np.ascontiguousarray(w, np.float32).reshape(WIN_BLOCKS[0], WIN_BLOCKS[1], BLOCK_DIM)
    return _dense_kernel(np.ascontiguousarray(blocks, np.float32), w3, np.float32(b))


@kernel("f4[:, :, ::1]", "f4[:, :, ::1]", "f4", fastmath=True)
def _dense_kernel(blocks, w3, b):
    ky, kx, d = w3.shape
    ny, nx = blocks.shape[0] - ky + 1, blocks.shape[1] - kx + 1
    out = np.empty((ny, nx), np.float32)
    for y in range(ny):
        for x in range(nx):
            acc = np.float32(0.0)
            for by in range(ky):
                for bx in range(kx):
                    for k in range(d):
                        acc += blocks[y + by, x + bx, k] * w3[by, bx, k]
            out[y, x] = acc + b
    return out


@kernel("u1[:, ::1]", "i8", "i8")
def _window_gradients(raw, h, w):
    """[-1, 0, 1] gradients (n * h, w) float32 of raw windows (n, h * w), zero on each window's border."""
    n = raw.shape[0]
    gx = np.zeros((n * h, w), np.float32)
    gy = np.zeros((n * h, w), np.float32)
    for i in range(n):
        for y in range(h):
            for x in range(w):
                if 0 < x < w - 1:
                    gx[i * h + y, x] = np.float32(raw[i, y * w + x + 1]) - np.float32(raw[i, y * w + x - 1])
                if 0 < y < h - 1:
                    gy[i * h + y, x] = np.float32(raw[i, (y + 1) * w + x]) - np.float32(raw[i, (y - 1) * w + x])
    return gx, gy


@kernel("f4[:, ::1]", "f4[:, ::1]", "i8", "i8", "i8")
def _cells_blocks_kernel(mag, ang, n, h, cell):
    """HOG rows (n, N_HOG) of n windows stacked as (n * h, w) magnitude and angle images."""
    w = mag.shape[1]
    hc, wc = h // cell, w // cell
    blocks = _blocks_kernel(_cells_kernel(mag.reshape(n, h, w), ang.reshape(n, h, w), hc, wc, cell))
    return blocks.reshape(n, -1)


def window_hog_from_blocks(blocks: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """HOG feature rows (n, N_HOG) of the windows with top-left cells (ys, xs) in a block grid."""
    return _gather_blocks(np.ascontiguousarray(blocks, np.float32), np.asarray(ys, np.int64),
                          np.asarray(xs, np.int64), WIN_BLOCKS[0], WIN_BLOCKS[1])


@kernel("f4[:, :, ::1]", "i8[::1]", "i8[::1]", "i8", "i8")
def _gather_blocks(blocks, ys, xs, ky, kx):
    d = blocks.shape[2]
    out = np.empty((len(ys), ky * kx * d), np.float32)
    for i in range(len(ys)):
        j = 0
        for by in range(ky):
            for bx in range(kx):
                for k in range(d):
                    out[i, j] = blocks[ys[i] + by, xs[i] + bx, k]
                    j += 1
    return out


@kernel("f4[:, ::1]", "f4[::1]", "f4[::1]", "f4[::1]", "f4", fastmath=True)
def _standardised_dot(f, mean, scale, w, b):
    """((f - mean) / scale) @ w + b per row of f (n, d), float32."""
    n, d = f.shape
    wz = np.empty(d, np.float32)
    off = np.float32(0.0)
    for j in range(d):
        wz[j] = w[j] / scale[j]
        off += mean[j] * wz[j]
    out = np.empty(n, np.float32)
    for i in range(n):
        acc = np.float32(0.0)
        for j in range(d):
            acc += f[i, j] * wz[j]
        out[i] = acc - off + b
    return out


# ---- frame-level features (issue 11): gradients and orientation channels once per frame; the cell
# histograms of any window size are area-resized crops of those channels, so every window of a scale
# shares one cell grid and the training windows are described exactly as the scanned ones.
def orientation_channels(grey: np.ndarray) -> list[np.ndarray]:
    """Gradient magnitude soft-binned (linear in angle) into BINS unsigned orientations at the
    image's own resolution: BINS (h, w) float32 images."""
    x = np.asarray(grey, np.float32)
    gx = cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    a = ang * np.float32(BINS / np.pi)               # [0, 2 BINS): fold the signed half onto [0, BINS)
    a = np.where(a >= BINS, a - BINS, a)
    chans = []
    for k in range(BINS):
        d = np.abs(a - np.float32(k))
        if k == 0:
            d = np.minimum(d, np.float32(BINS) - a)
        chans.append(np.maximum(np.float32(1) - d, np.float32(0)) * mag)
    return chans


def cell_grid(channels, x0: int, y0: int, x1: int, y1: int, nx: int, ny: int) -> np.ndarray:
    """(ny, nx, BINS) cell histograms (mean magnitude per pixel and bin) of the image rectangle
    [x0, x1) x [y0, y1) divided into nx x ny cells (area resampling of the orientation channels)."""
    parts = [cv2.resize(c[y0:y1, x0:x1], (nx, ny), interpolation=cv2.INTER_AREA) for c in channels]
    return np.stack(parts, -1).reshape(ny, nx, BINS)


def frame_blocks(channels, x0: int, y0: int, x1: int, y1: int, cell_px: float):
    """Normalised HOG blocks over an image rectangle with cells of about cell_px pixels, and the
    actual cell size (x, y) in pixels."""
    nx = max(int(round((x1 - x0) / cell_px)), 1)
    ny = max(int(round((y1 - y0) / cell_px)), 1)
    cells = cell_grid(channels, x0, y0, x1, y1, nx, ny)
    return _blocks(cells * np.float32(cell_px * cell_px)), ((x1 - x0) / nx, (y1 - y0) / ny)


def window_cell_px(window_w_px: float) -> float:
    """Cell size in image pixels of a central-face window of this width (6 px of the 37-px window)."""
    return window_w_px * CELL / FACE_W


def frame_window_hog(channels, windows: np.ndarray) -> np.ndarray:
    """HOG rows (n, N_HOG) of windows (n, 3: left, top, width in pixels) from the frame's
    orientation channels: each window's 6 x 7 cells (its top-left 36 x 42 of 37 x 43) resampled
    from the channels; windows must lie inside the image."""
    w = np.atleast_2d(np.asarray(windows, np.float64))
    out = np.empty((len(w), N_HOG), np.float32)
    nx, ny = WIN_CELLS[1], WIN_CELLS[0]
    for i, (lx, ty, ww) in enumerate(w):
        c = window_cell_px(ww)
        x0, y0 = int(round(lx)), int(round(ty))
        x1, y1 = x0 + max(int(round(nx * c)), nx), y0 + max(int(round(ny * c)), ny)
        cells = cell_grid(channels, x0, y0, x1, y1, nx, ny)
        out[i] = _blocks(cells * np.float32(c * c)).reshape(-1)
    return out


def frame_window_raw(grey: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Raw (resized, not equalised) uint8 37x43 vectors (n, 1591) of windows (n, 3: left, top,
    width) inside the image."""
    w = np.atleast_2d(np.asarray(windows, np.float64))
    out = np.empty((len(w), FACE_PIXELS), np.uint8)
    for i, (lx, ty, ww) in enumerate(w):
        x0, y0 = int(round(lx)), int(round(ty))
        x1 = x0 + max(int(round(ww)), 4)
        y1 = y0 + max(int(round(ww * FACE_H / FACE_W)), 4)
        out[i] = cv2.resize(grey[y0:y1, x0:x1], (FACE_W, FACE_H), interpolation=cv2.INTER_AREA).reshape(-1)
    return out


def frame_window_features(space: FaceSpace, grey: np.ndarray, windows: np.ndarray, channels=None) -> np.ndarray:
    """Verifier input (n, N_HOG + k + 2) of windows (n, 3: left, top, width) in a grey frame: the
    frame-level HOG, then the face-space statistics of the equalised window (what the pipeline
    computes for the windows its gate passes)."""
    ch = orientation_channels(grey) if channels is None else channels
    w = np.atleast_2d(np.asarray(windows, np.float64))
    if len(w) == 0:
        return np.zeros((0, N_HOG + space.n_components + 2), np.float32)
    return np.hstack([frame_window_hog(ch, w), space_features(space, equalize_rows(frame_window_raw(grey, w)))])


def windows_inside(windows: np.ndarray, width: int, height: int) -> np.ndarray:
    """Mask of windows (n, 3: left, top, width) whose 37:43 box and cell area lie inside the image."""
    w = np.atleast_2d(np.asarray(windows, np.float64))
    if len(w) == 0:
        return np.zeros(0, bool)
    h = w[:, 2] * FACE_H / FACE_W
    return ((np.rint(w[:, 0]) >= 0) & (np.rint(w[:, 1]) >= 0) & (np.rint(w[:, 0]) + np.ceil(w[:, 2]) <= width)
            & (np.rint(w[:, 1]) + np.ceil(h) <= height) & (w[:, 2] >= 8))
