"""Frame-level verifier features (issue 11): orientation channels once per frame, cell grids of any
window size resampled from them, so the scanned windows and the training windows are described alike;
the simulator's labelled detection frames; the BlazeFace baseline's anchors and suppression."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorbot.services.vision.eigenface import FACE_W

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"


def _picture(seed=0, shape=(120, 160)):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.uint8), (0, 0), 1.5)


def test_orientation_channels_split_the_gradient_magnitude():
    from anchorbot.services.vision.face_verifier import BINS, orientation_channels
    g = _picture()
    ch = orientation_channels(g)
    assert len(ch) == BINS and all(c.shape == g.shape for c in ch)
    x = g.astype(np.float32)
    mag = np.hypot(cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=1), cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=1))
    np.testing.assert_allclose(sum(ch), mag, rtol=1e-4, atol=1e-3)
    assert min(float(c.min()) for c in ch) >= 0


def test_a_vertical_edge_lands_in_the_horizontal_gradient_bin():
    from anchorbot.services.vision.face_verifier import orientation_channels
    g = np.zeros((20, 20), np.uint8)
    g[:, 10:] = 200
    ch = orientation_channels(g)
    totals = [float(c.sum()) for c in ch]
    assert int(np.argmax(totals)) == 0 and totals[0] > 0.99 * sum(totals)


def test_dense_grid_windows_equal_the_per_window_features():
    """A window on the frame's cell grid gets (nearly) the HOG that frame_window_hog computes for it
    alone, which is what the verifier was trained on."""
    from anchorbot.services.vision.face_verifier import (
        CELL,
        frame_blocks,
        frame_window_hog,
        orientation_channels,
        window_cell_px,
        window_hog_from_blocks,
    )
    g = _picture(1, (150, 200))
    ch = orientation_channels(g)
    wpx = 30.0
    blocks, (cx, cy) = frame_blocks(ch, 0, 0, 200, 150, window_cell_px(wpx))
    ys, xs = np.array([0, 3, 7]), np.array([0, 5, 9])
    dense = window_hog_from_blocks(blocks, ys, xs)
    wins = np.column_stack([xs * cx, ys * cy, np.full(3, cx * FACE_W / CELL)])
    single = frame_window_hog(ch, wins)
    cos = (dense * single).sum(1) / np.linalg.norm(dense, axis=1) / np.linalg.norm(single, axis=1)
    assert cos.min() > 0.97


def test_windows_inside_rejects_windows_leaving_the_image():
    from anchorbot.services.vision.face_verifier import windows_inside
    w = np.array([[0, 0, 37.0], [-1, 0, 37], [100 - 37, 50 - 43, 37], [100 - 36, 0, 37]])
    assert windows_inside(w, 100, 50).tolist() == [True, False, True, False]


def test_pipeline_scans_every_region_once_per_size_and_finds_a_pasted_face():
    """The verified preset on a frame with one ORL face tinted to skin colour: found, in place."""
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")
    from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
    from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
    from anchorbot.services.vision.skin_model import SkinSegmenter
    from anchorbot.tools.bench.faces import compose_frame
    face = cv2.imread(str(ORL / "s1" / "1.pgm"), cv2.IMREAD_GRAYSCALE)
    frame = compose_frame(320, 240, [face], 0)
    locus, glob = load_skin_prior()
    pipe = FacePipeline(load_face_model()["detect"], SkinSegmenter(locus, glob),
                        config=PipelineConfig(preset="verified"), verifier=load_face_verifier())
    dets = pipe.process(frame, 0.0, 0.0, 0)
    fw = max(24, 320 // 6)
    x0, y0 = int(0.5 * 320 - fw / 2), int(240 * 0.15)
    assert any(x0 <= d.centre_px[0] <= x0 + fw and y0 <= d.centre_px[1] <= y0 + fw * 112 / 92 for d in dets)
    assert all(d.verifier_log_odds is not None for d in dets)


def test_overlapping_region_boxes_share_one_grid():
    from anchorbot.services.vision.face_pipeline import _overlapping_groups
    m = [("a", (0, 0, 10, 10)), ("b", (50, 50, 60, 60)), ("c", (8, 8, 20, 20))]
    groups = sorted(sorted(r for r, _ in g) for g in _overlapping_groups(m))
    assert groups == [["a", "c"], ["b"]]


def test_training_pools_describe_windows_as_the_pipeline_scans_them():
    """tools/train/face_verifier: the mining/threshold pool's windows carry the same HOG the
    scanned grid gives, and the face-space statistics of their equalised windows."""
    from anchorbot.services.vision.eigenface import FaceSpace
    from anchorbot.services.vision.face_verifier import N_HOG, frame_window_features, orientation_channels
    from anchorbot.tools.train.face_verifier import dense_picture_features
    rng = np.random.default_rng(4)
    basis = np.linalg.qr(rng.normal(size=(FACE_W * 43, 5)))[0].T.astype(np.float32)
    space = FaceSpace(np.full(FACE_W * 43, 128, np.float32), basis, np.ones(5, np.float32))
    g = _picture(5, (90, 120))
    f = dense_picture_features(space, g, 30.0)
    assert f.shape[1] == N_HOG + 5 + 2 and len(f) > 10
    from anchorbot.services.vision.face_verifier import CELL, frame_blocks, window_cell_px
    _, (cx, cy) = frame_blocks(orientation_channels(g), 0, 0, 120, 90, window_cell_px(30.0))
    one = frame_window_features(space, g, np.array([[0.0, 0.0, cx * FACE_W / CELL]]))
    cos = float(f[0, :N_HOG] @ one[0, :N_HOG] / np.linalg.norm(f[0, :N_HOG]) / np.linalg.norm(one[0, :N_HOG]))
    assert cos > 0.97
    # DFFS and DIFS alike (the coefficients of a noise texture shift with the sub-pixel resampling)
    np.testing.assert_allclose(f[0, -2:], one[0, -2:], rtol=0.05)


def test_platt_calibration_orders_and_centres_the_scores():
    from anchorbot.tools.train.face_verifier import platt
    rng = np.random.default_rng(0)
    a, b = platt(rng.normal(4, 1, 500), np.r_[rng.normal(-4, 1, 5000), -np.inf])
    assert a > 0 and abs(b / a) < 1.0          # the calibrated log-odds cross 0 between the classes


def test_frame_feature_path_scans_tiles_and_refines():
    """A verifier marked features="frame" takes the tiled frame-level path: channels per tile of
    overlapping regions, one grid per size, a batched refinement; every detection keeps its score."""
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")
    from dataclasses import replace

    from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
    from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
    from anchorbot.services.vision.skin_model import SkinSegmenter
    from anchorbot.tools.bench.faces import compose_frame
    faces = [cv2.imread(str(ORL / f"s{i}" / "1.pgm"), cv2.IMREAD_GRAYSCALE) for i in (1, 2, 3)]
    frame = compose_frame(320, 240, faces, 1)
    locus, glob = load_skin_prior()
    ver = load_face_verifier()
    frame_ver = replace(ver, features="frame", threshold=-1e9)      # accept everything the gate passes
    pipe = FacePipeline(load_face_model()["detect"], SkinSegmenter(locus, glob),
                        config=PipelineConfig(preset="verified"), verifier=frame_ver)
    dets = pipe.process(frame, 0.0, 0.0, 0)
    assert pipe._tiles and dets and all(np.isfinite(d.verifier_log_odds) for d in dets)
    for t in pipe._tiles:                        # every tile inside the frame
        assert 0 <= t[1] < t[3] <= 320 and 0 <= t[2] < t[4] <= 240


def test_the_robot_runs_the_verified_preset_with_the_shipped_verifier():
    """config/robot-pc2.toml: the real robot's vision verifies faces (issue 11: the paper preset's
    residual test alone passes wooden furniture as faces)."""
    from anchorbot.common.settings import load_settings, service_settings
    from anchorbot.services.vision.service import VisionSection, build_pipeline
    cfg = Path(__file__).resolve().parents[1] / "config" / "robot-pc2.toml"
    vision = load_settings(service_settings("vision", VisionSection), cfg, env={}).vision
    assert vision.preset == "verified"
    pipeline, _ = build_pipeline(vision)
    assert pipeline.preset == "verified" and pipeline.verifier is not None
