"""The verified preset scans windows larger than a small skin region (issue 11): a face only partly
skin-coloured (shade, or the simulator's 12-20 px faces) leaves a skin region smaller than its
window, so windows up to 1.5x the region are scanned in a box that holds them
(`verify_max_region_ratio`, `verify_small_region_pad`). Measured on the labelled simulator frames
(tools/eval/sim_face_frames.py, 20 faces): 6 found with them, 3 with the earlier 1.15x and no extra
room; no false positives either way."""
from __future__ import annotations

from dataclasses import replace

import pytest

from anchorbot.common.face_split import ORL_DIR

pytestmark = [pytest.mark.skipif(not ORL_DIR.is_dir(), reason=f"ORL photos of the simulator's people not found at {ORL_DIR}"),
              pytest.mark.slow]     # 60 simulator frames: 3 s of CPU alone, 30 s in a loaded suite


def _found(frames, **cfg) -> tuple[int, int]:
    from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
    from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
    from anchorbot.services.vision.skin_model import SkinSegmenter
    from anchorbot.tools.eval.face_detection import match
    detect, verifier, (locus, glob) = load_face_model()["detect"], load_face_verifier(), load_skin_prior()
    tp = fp = 0
    for li in frames:      # a fresh pipeline (skin models) per frame, as eval faces --detect-sim
        pipe = FacePipeline(detect, SkinSegmenter(locus, glob), verifier=verifier,
                            config=replace(PipelineConfig(preset="verified"), **cfg))
        found, f = match([d.box for d in pipe.process(li.bgr, 0.0, 0.0, 0)], li.boxes, li.ignore)
        tp += len(found)
        fp += f
    return tp, fp


def test_small_skin_regions_get_windows_larger_than_themselves():
    from anchorbot.tools.eval.sim_face_frames import sim_frames
    frames = [li for li in sim_frames(60, 0) if not all(li.ignore)]
    tp, fp = _found(frames)
    tp_before, fp_before = _found(frames, verify_max_region_ratio=1.15, verify_small_region_pad=0.0)
    assert tp >= 5 and fp == 0
    assert tp >= tp_before + 2
