"""The verified preset in video (services/vision/face_pipeline.py, issue 11): a skin region that held
verified faces in the previous frame is not scanned at window sizes much smaller than theirs (the
costliest sizes: the region is upsampled to 37-px windows), and every `verify_full_every` frames (and
without a face there last frame) at every size plausible for the region."""
from dataclasses import replace

import pytest

from anchorbot.services.vision.face_model_file import load_face_model, load_face_verifier, load_skin_prior
from anchorbot.services.vision.face_pipeline import FacePipeline, PipelineConfig
from anchorbot.services.vision.skin_model import SkinSegmenter
from tests.vision_frames import ORL, orl_frame

pytestmark = pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL} (../shared/data)")


class SizeSpy(FacePipeline):
    """Records the window sizes scanned per frame."""

    def _verified_window(self, grey, mask, regions):
        self.sizes.append([])
        return super()._verified_window(grey, mask, regions)

    def _dense_scale_window(self, grey, integ, reg, wpx, gate):
        self.sizes[-1].append(round(wpx, 2))
        return super()._dense_scale_window(grey, integ, reg, wpx, gate)


def _pipeline(**cfg) -> SizeSpy:
    spaces = load_face_model()
    locus, glob = load_skin_prior()
    p = SizeSpy(spaces["detect"], SkinSegmenter(locus, glob), config=replace(PipelineConfig(preset="verified"), **cfg),
                verifier=load_face_verifier())
    p.sizes = []
    return p


def test_a_tracked_face_is_scanned_near_its_size_and_the_full_ladder_returns():
    frame = orl_frame("s1", 1, face_w=64)
    pipe = _pipeline()
    dets = [pipe.process(frame, 0.0, 0.0, k) for k in range(6)]
    assert [len(d) for d in dets] == [1] * 6
    cold = pipe.sizes[0]
    assert len(cold) >= 5 and min(cold) < 20                # cold: every plausible size, down to 16 px
    span = 1.25 ** 1.5
    for k in range(1, 5):                                   # tracked: none much smaller than last frame's face
        w = dets[k - 1][0].window_w_px
        assert 1 <= len(pipe.sizes[k]) < len(cold) - 1, pipe.sizes[k]
        assert min(pipe.sizes[k]) >= w / span - 0.01, (w, pipe.sizes[k])
        assert abs(dets[k][0].window_w_px - dets[0][0].window_w_px) < 0.2 * dets[0][0].window_w_px
    assert len(pipe.sizes[5]) >= 5 and min(pipe.sizes[5]) < 20   # every 5th frame: new faces of any size


def test_without_tracking_every_frame_scans_every_size():
    frame = orl_frame("s1", 1, face_w=64)
    pipe = _pipeline(verify_track_steps=-1)
    for k in range(3):
        pipe.process(frame, 0.0, 0.0, k)
    assert all(len(sz) >= 5 for sz in pipe.sizes), pipe.sizes


def test_a_tracked_face_identity_crop_is_refined_near_last_frames_size():
    """The identity crop's refinement (identity_crop.py) in video tries only the sizes next to the one
    chosen for the face in the previous frame (9 crops instead of 24), every 5th frame all of them;
    on a still face it picks the box the full search picks."""
    import numpy as np

    from anchorbot.services.vision import identity_crop
    from anchorbot.services.vision.eigenface import STANDARDIZE, preprocess
    from anchorbot.services.vision.identification import FaceIdentifier
    from tests.vision_frames import orl_image

    spaces = load_face_model()
    ident = FaceIdentifier(spaces["identify"].eigenvalues)
    ident.enrol("s1", spaces["identify"].project(np.stack([preprocess(orl_image("s1", k), STANDARDIZE)
                                                           for k in range(2, 7)])), np.random.default_rng(0))
    crops, boxes = [], []

    class CropSpy(type(spaces["identify"])):
        def prepare_many(self, patches):
            crops[-1].append(len(patches))
            return super().prepare_many(patches)

    space = CropSpy(**{f: getattr(spaces["identify"], f) for f in
                       ("mean", "basis", "eigenvalues", "residual_threshold", "preprocessing", "meta")})
    frame = orl_frame("s1", 1, face_w=64)
    pipe = _pipeline()
    pipe.identify_space, pipe.identifier = space, ident
    orig = identity_crop.refined_identity_choice

    def spy(*a, **k):
        out = orig(*a, **k)
        boxes.append((out[0], orig(*a[:6])[0]))           # the box chosen, and the full search's
        return out

    import anchorbot.services.vision.face_pipeline as fp
    fp.refined_identity_choice = spy
    try:
        for k in range(6):
            crops.append([])
            assert pipe.process(frame, 0.0, 0.0, k)[0].identity is not None
    finally:
        fp.refined_identity_choice = orig
    per_frame = [c[0] for c in crops]                       # the first call each frame is the pipeline's
    assert per_frame[0] == per_frame[5] == 24
    assert all(n <= 9 for n in per_frame[1:5]), per_frame
    assert all(a == b for a, b in boxes)
