"""Face detection evaluation beyond dlib_train (issue 11): the simulator's labelled detection frames,
`eval faces --detect-sim`, and the BlazeFace baseline's anchors, suppression and (where its weights
are installed) detections."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorbot.services.vision.eigenface import FACE_H, FACE_W

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"


# ---- simulator frames
def test_simulator_frames_label_the_faces_the_renderer_draws():
    from anchorbot.tools.eval.sim_face_frames import sim_frames
    frames = sim_frames(6, seed=0, faces="placeholder")
    assert len(frames) == 6 and all(f.bgr.shape == (139, 189, 3) for f in frames)
    labelled = [(f, b) for f in frames for b, ig in zip(f.boxes, f.ignore) if not ig]
    assert labelled, "no frame of the first six shows a face turned to the camera"
    for f, (l, t, w, h) in labelled:
        patch = f.bgr[max(t, 0):t + h, max(l, 0):l + w].astype(np.int32)
        # skin: red above green above blue over most of the box
        assert np.mean((patch[..., 2] > patch[..., 1]) & (patch[..., 1] > patch[..., 0])) > 0.5


def test_eval_faces_detect_sim_runs_every_method(capsys):
    from anchorbot.tools.eval import faces as eval_faces
    assert eval_faces.main(["--detect-sim", "2", "--sim-faces", "placeholder", "--json"]) == 0
    import json
    out = json.loads(capsys.readouterr().out)
    methods = out["detect_sim"]["methods"]
    assert "Haar cascade" in methods and "skin+eigenface (verified)" in methods
    assert out["detect_sim"]["images"] == 2


def test_eval_faces_refuses_a_missing_folder(capsys):
    from anchorbot.tools.eval import faces as eval_faces
    with pytest.raises(SystemExit) as e:
        eval_faces.main(["--detect", "/nonexistent/faces"])
    assert e.value.code == 2
    assert "no such folder" in capsys.readouterr().err


# ---- BlazeFace baseline
def test_blazeface_anchor_layout_matches_mediapipe():
    from anchorbot.tools.eval.blazeface_baseline import MODELS, ssd_anchors
    short = ssd_anchors(128, MODELS["short"]["strides"], MODELS["short"]["interpolated"])
    full = ssd_anchors(192, MODELS["full"]["strides"], MODELS["full"]["interpolated"])
    assert short.shape == (896, 2) and full.shape == (2304, 2)
    assert np.allclose(full[0], (0.5 / 48, 0.5 / 48)) and np.allclose(short[0], short[1])


def test_weighted_nms_merges_overlapping_boxes():
    from anchorbot.tools.eval.blazeface_baseline import weighted_nms
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], np.float32)
    out = weighted_nms(boxes, np.array([0.9, 0.9, 0.6]), 0.3)
    assert len(out) == 2 and np.allclose(out[0][0], [0.5, 0, 10.5, 10]) and out[1][1] == pytest.approx(0.6)


def test_blazeface_finds_a_face_when_its_weights_are_installed():
    from anchorbot.tools.eval.blazeface_baseline import BlazeFace, BlazeFaceUnavailable
    try:
        det = BlazeFace("full")
    except BlazeFaceUnavailable as exc:
        pytest.skip(str(exc))
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")
    face = cv2.imread(str(ORL / "s1" / "1.pgm"), cv2.IMREAD_GRAYSCALE)
    canvas = np.full((240, 320, 3), 128, np.uint8)
    canvas[60:172, 114:206] = cv2.cvtColor(face, cv2.COLOR_GRAY2BGR)
    boxes = det(canvas)
    assert any(114 <= x + w / 2 <= 206 and 60 <= y + h / 2 <= 172 for x, y, w, h in boxes)
    assert FACE_W == 37 and FACE_H == 43
