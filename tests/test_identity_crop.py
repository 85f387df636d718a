"""The identification crop at the true face size (issue 11): a detected central window is mapped back
to the true central face with the detector preset's calibration before the identity window is cut;
re-measured here on ORL faces pasted into frames at known size, so a detector change that moves its
windows fails this test (then re-measure DETECTED_PER_TRUE in services/vision/identity_crop.py)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from anchorbot.services.vision.eigenface import identity_box
from anchorbot.services.vision.identity_crop import DETECTED_PER_TRUE, identity_crop_box, true_central_window
from tests.vision_frames import ORL, orl_frame


def test_true_window_undoes_the_calibrated_size_and_offset():
    ratio, dx, dy = DETECTED_PER_TRUE["paper"]
    cx, cy, w = true_central_window(100.0, 80.0, 40.0 * ratio, "paper")
    assert w == pytest.approx(40.0)
    assert (cx, cy) == pytest.approx((100.0 - dx * 40.0, 80.0 - dy * 40.0))
    assert true_central_window(100.0, 80.0, 40.0, None) == (100.0, 80.0, 40.0)
    assert true_central_window(100.0, 80.0, 40.0, "no such preset") == (100.0, 80.0, 40.0)
    assert identity_crop_box(100.0, 80.0, 40.0 * ratio, "paper") == pytest.approx(identity_box(cx, cy, 40.0))


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
@pytest.mark.parametrize("preset", ["paper"])   # verified's window size is bimodal (0.63-1.35x): see identity_crop.py
def test_calibration_matches_the_detector(preset):
    from anchorbot.common.settings import load_settings
    from anchorbot.services.vision.service import VisionSettings, build_pipeline

    vs = load_settings(VisionSettings, env={}).vision
    pipeline, _ = build_pipeline(vs.model_copy(update={"preset": preset}))
    if pipeline.preset != preset:
        pytest.skip(f"preset {preset} not available with the shipped model")
    widths, dys = [], []
    with threadpool_limits(1):
        for person in ("s2", "s5", "s12", "s21", "s33", "s38"):
            for k, fw in ((1, 56), (6, 72)):
                img = orl_frame(person, k, face_w=fw, seed=k)
                pipeline.process(img, 0.0, 0.0, 0)          # the adaptive skin model locks on first
                dets = pipeline.process(img, 0.0, 0.0, 1)
                if not dets:
                    continue
                d = max(dets, key=lambda x: x.window_w_px)
                cx, cy, w = true_central_window(*d.centre_px, d.window_w_px, preset)
                true_w = 56 / 92 * fw
                true_cy = int(240 * 0.15) + (36 + 65 / 2) / 112 * (fw * 112 / 92)
                widths.append(w / true_w)
                dys.append((cy - true_cy) / true_w)
    assert len(widths) >= 8, f"{preset}: faces found in only {len(widths)} of 12 frames"
    # the calibrated crop is the true face within 12 % in size and 0.12 face widths in height
    assert abs(float(np.median(widths)) - 1) < 0.12, (preset, np.median(widths))
    assert abs(float(np.median(dys))) < 0.12, (preset, np.median(dys))


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
@pytest.mark.parametrize("wrong", [0.7, 1.3])
def test_refined_window_recovers_the_true_size_from_a_wrong_one(wrong):
    """Issue 12: the paper preset's window is often the wrong size (a simulated tall person close to
    the camera: 26-30 px windows for a 27-48 px face), and the crop then holds the face zoomed in or
    out. The refined window, given a detection of `wrong` times the true size, is the true one
    within 15 % in size and 0.12 widths in height (the calibrated window alone is off by 30 %)."""
    from anchorbot.services.vision.face_model_file import load_face_model
    from anchorbot.services.vision.identity_crop import REFINE_SCALES, refined_identity_box

    assert min(REFINE_SCALES) < 1 / 1.3 * 1.1 and max(REFINE_SCALES) > 1 / 0.7
    space = load_face_model()["identify"]
    ratio, dx, dy = DETECTED_PER_TRUE["paper"]
    errs = []
    for person, k in (("s2", 1), ("s12", 3), ("s33", 6)):
        fw = 80
        grey = cv2.cvtColor(orl_frame(person, k, face_w=fw, seed=k), cv2.COLOR_BGR2GRAY)
        true_w = 56 / 92 * fw
        true_cx = 320 / 2
        true_cy = int(240 * 0.15) + (36 + 65 / 2) / 112 * (fw * 112 / 92)
        w = wrong * true_w
        det_w, det_cx, det_cy = ratio * w, true_cx + dx * w, true_cy + dy * w
        want = identity_box(true_cx, true_cy, true_w)
        got = refined_identity_box(grey, det_cx, det_cy, det_w, "paper", space)
        plain = identity_crop_box(det_cx, det_cy, det_w, "paper")
        assert abs(plain[2] / want[2] - 1) > 0.25
        errs.append((got[2] / want[2] - 1, (got[1] + got[3] / 2 - want[1] - want[3] / 2) / want[2]))
    size_err, height_err = np.median(np.array(errs), axis=0)
    assert abs(size_err) < 0.15 and abs(height_err) < 0.12, errs


def test_refined_window_is_the_calibrated_one_when_no_candidate_fits_the_frame():
    from anchorbot.services.vision.face_model_file import load_face_model
    from anchorbot.services.vision.identity_crop import refined_identity_box

    space = load_face_model()["identify"]
    grey = np.full((30, 30), 128, np.uint8)
    assert refined_identity_box(grey, 15.0, 15.0, 60.0, "paper", space) == identity_crop_box(15.0, 15.0, 60.0, "paper")
