"""The skin lookup table (services/vision/skin_model.py) built from float32 squared Mahalanobis
distances gives every colour bin the owner that the probabilities exp(-d^2/2) give it."""
import numpy as np

from anchorbot.services.vision.face_model_file import load_skin_prior
from anchorbot.services.vision.skin_model import _BIN_RG, NO_MODEL, SkinGaussian, SkinSegmenter, TrackedModel, bin_index


def _reference_owners(seg: SkinSegmenter) -> np.ndarray:
    p = np.stack([g.probability(_BIN_RG) for g in [seg.global_model] + [m.gaussian for m in seg.models]])
    owner = p.argmax(0).astype(np.uint8)
    owner[p.max(0) < seg.threshold] = NO_MODEL
    return owner


def test_lut_owners_match_the_probabilities_with_several_models():
    locus, glob = load_skin_prior()
    seg = SkinSegmenter(locus, glob)
    assert np.mean(seg._build_lut() == _reference_owners(seg)) > 0.9999
    for k, (mean, cov) in enumerate([((0.45, 0.31), ((4e-4, 1e-4), (1e-4, 3e-4))),
                                     ((0.50, 0.29), ((1e-3, -2e-4), (-2e-4, 5e-4))),
                                     ((0.40, 0.33), ((2e-4, 0.0), (0.0, 2e-4)))]):
        seg.models.append(TrackedModel(k, SkinGaussian(np.array(mean), np.array(cov)), 0))
    ref = _reference_owners(seg)
    lut = seg._build_lut()
    assert len(set(ref.tolist())) == 5                     # all four models own bins, and some are not skin
    assert np.mean(lut == ref) > 0.9999                    # float32 vs float64 at the threshold only


def test_bin_index_packs_5_bits_per_channel():
    px = np.array([[[255, 0, 8], [7, 248, 16]]], np.uint8)
    idx = bin_index(px)
    assert idx.dtype == np.uint16
    assert idx.tolist() == [[(31 << 10) | (0 << 5) | 1, (0 << 10) | (31 << 5) | 2]]
