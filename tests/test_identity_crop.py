"""The identification crop at the true face size (issue 11): a detected central window is mapped back
to the true central face with the detector preset's calibration before the identity window is cut;
re-measured here on ORL faces pasted into frames at known size, so a detector change that moves its
windows fails this test (then re-measure DETECTED_PER_TRUE in services/vision/identity_crop.py)."""
from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from services.vision.eigenface import identity_box
from services.vision.identity_crop import DETECTED_PER_TRUE, identity_crop_box, true_central_window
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
    from common.settings import load_settings
    from services.vision.service import VisionSettings, build_pipeline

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
