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


def _segmenter_with_models() -> SkinSegmenter:
    locus, glob = load_skin_prior()
    seg = SkinSegmenter(locus, glob)
    for k, (mean, cov) in enumerate([((0.45, 0.31), ((4e-4, 1e-4), (1e-4, 3e-4))),
                                     ((0.50, 0.29), ((1e-3, -2e-4), (-2e-4, 5e-4)))]):
        seg.models.append(TrackedModel(k, SkinGaussian(np.array(mean), np.array(cov)), 0))
    return seg


def test_segment_owners_are_the_lookup_tables():
    """segment decides each colour bin in one pass over the frame (_owner_image): the same owners,
    mask and region models as the whole table looked up per pixel."""
    import cv2

    from anchorbot.services.vision.skin_model import _BIN_G, _BIN_R, _owner_image
    seg = _segmenter_with_models()
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (60, 80, 3), dtype=np.uint8), (7, 7), 3)
    img[10:30, 10:30] = (90, 130, 200)                     # a skin-coloured block
    ref = np.take(seg._build_lut(), bin_index(img))
    owner, mask = _owner_image(img, seg._params(), seg._max_d2(), _BIN_R, _BIN_G)
    assert np.array_equal(owner, ref)
    assert np.array_equal(mask, (ref != NO_MODEL).astype(np.uint8))
    assert len(set(ref.ravel().tolist())) >= 3              # several owners and non-skin in the frame
    mask2, labels, regions = seg.segment(img)
    assert np.array_equal(mask2, mask)
    ids = [-1] + [m.model_id for m in seg.models]
    for r in regions:
        sel = ref[labels == r.label]
        assert r.model_id == ids[int(np.argmax(np.bincount(sel, minlength=len(ids))[:len(ids)]))]


def test_local_gaussian_is_the_mean_and_covariance_of_the_locus_pixels():
    import cv2

    from anchorbot.services.vision.skin_model import chromaticity
    seg = _segmenter_with_models()
    rng = np.random.default_rng(4)
    img = np.clip(rng.normal((90, 130, 200), 12, (50, 60, 3)), 0, 255).astype(np.uint8)
    got = seg.local_gaussian(img, (30.0, 24.0), (12.0, 15.0))
    m = np.zeros((31, 25), np.uint8)
    cv2.ellipse(m, (12, 15), (12, 15), 0, 0, 360, 1, -1)
    rg = chromaticity(img[9:40, 18:43][m > 0])
    rg = rg[seg.locus.contains(rg[:, 0], rg[:, 1])]
    assert 100 < len(rg) < m.sum()                         # the locus drops some of the ellipse
    assert np.allclose(got.mean, rg.mean(0, dtype=np.float64), atol=1e-6)
    assert np.allclose(got.cov, np.cov(rg.T.astype(np.float64)) + np.eye(2) * 1e-6, rtol=1e-6, atol=1e-12)
