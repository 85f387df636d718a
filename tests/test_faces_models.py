"""Unit and property tests: skin model maths, eigenface reconstruction, coefficient round trip,
the steepest-descent search, attributes, identification scoring, bad frames."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from anchorbot.services.vision.eigenface import (
    FACE_H,
    FACE_PIXELS,
    FACE_W,
    coefficients_to_image,
    preprocess,
    search_face,
)
from anchorbot.services.vision.face_attributes import CameraModel, face_attributes
from anchorbot.services.vision.face_model_file import load_face_model, load_skin_prior
from anchorbot.services.vision.face_pipeline import BadFrame, FacePipeline
from anchorbot.services.vision.identification import UNKNOWN, FaceIdentifier, IdentifierConfig
from anchorbot.services.vision.skin_model import SkinGaussian, SkinLocus, SkinSegmenter, blend, chromaticity

ORL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "faces" / "orl"

spd = st.tuples(st.floats(1e-4, 1e-2), st.floats(1e-4, 1e-2), st.floats(-0.9, 0.9))


def _cov(t):
    a, b, rho = t
    return np.array([[a, rho * math.sqrt(a * b)], [rho * math.sqrt(a * b), b]])


@given(spd, spd, st.floats(0, 1), st.tuples(st.floats(0.2, 0.6), st.floats(0.2, 0.4)),
       st.tuples(st.floats(0.2, 0.6), st.floats(0.2, 0.4)))
@settings(max_examples=60, deadline=None)
def test_blend_is_the_papers_convex_update(c_old, c_loc, gamma, m_old, m_loc):
    old = SkinGaussian(np.array(m_old), _cov(c_old))
    loc = SkinGaussian(np.array(m_loc), _cov(c_loc))
    new = blend(old, loc, gamma)
    np.testing.assert_allclose(new.mean, gamma * np.array(m_loc) + (1 - gamma) * np.array(m_old))
    np.testing.assert_allclose(new.cov, gamma * _cov(c_loc) + (1 - gamma) * _cov(c_old))
    assert np.all(np.linalg.eigvalsh(new.cov) > 0)          # stays a covariance


def test_unnormalised_probability_is_one_at_mean_and_02_at_179_sigma():
    g = SkinGaussian(np.array([0.43, 0.30]), np.diag([1e-3, 4e-4]))
    assert g.probability(g.mean) == pytest.approx(1.0)
    d = math.sqrt(-2 * math.log(0.2))
    assert g.probability(g.mean + np.array([d * math.sqrt(1e-3), 0])) == pytest.approx(0.2)


def test_update_moves_model_towards_face_colour_and_new_models_are_dropped():
    locus, glob = load_skin_prior()
    seg = SkinSegmenter(locus, glob, max_idle_frames=2)
    img = np.full((60, 60, 3), (40, 90, 200), np.uint8)       # reddish skin, r ~ 0.6
    _, _, regions = seg.segment(img)
    rg = chromaticity(img[:1, :1])[0, 0]
    mid = seg.update_face(img, regions[0] if regions else None, (30, 30), (10, 12))
    if mid is None:
        pytest.skip("colour outside the locus")
    m = seg.models[0].gaussian
    np.testing.assert_allclose(m.mean, 0.6 * rg + 0.4 * glob.mean, atol=1e-5)
    for _ in range(4):
        seg.segment(img)
        seg.end_frame()
    assert seg.models == []


def test_skin_lut_matches_exact_probability():
    locus, glob = load_skin_prior()
    seg = SkinSegmenter(locus, glob)
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (80, 80, 3), dtype=np.uint8)
    mask, _, _ = seg.segment(img)
    exact = seg.probability(img) >= 0.2
    assert np.mean(mask.astype(bool) == exact) > 0.97        # 5-bit quantisation disagrees at edges


def test_locus_contains_typical_skin_not_grey_or_blue():
    loc = SkinLocus()
    assert loc.contains(np.array(0.43), np.array(0.30))
    assert not loc.contains(np.array(1 / 3), np.array(1 / 3))
    assert not loc.contains(np.array(0.15), np.array(0.3))   # bluish


@pytest.fixture(scope="module")
def spaces():
    return load_face_model()


def test_shipped_model_is_small_and_sane(spaces):
    d = spaces["detect"]
    assert d.basis.shape[1] == FACE_PIXELS and d.n_components >= 10
    np.testing.assert_allclose(d.basis @ d.basis.T, np.eye(d.n_components), atol=1e-4)
    assert np.isfinite(d.residual_threshold) and 20 < d.residual_threshold < 100
    assert Path("services/vision/face_model.npz").stat().st_size < 1_000_000


def test_reconstruction_exact_inside_space_and_residual_identity(spaces):
    s = spaces["detect"]
    rng = np.random.default_rng(0)
    c = rng.normal(size=s.n_components) * np.sqrt(s.eigenvalues)
    x = s.reconstruct(c)
    np.testing.assert_allclose(s.project(x), c, atol=1e-2)
    assert s.residual(x) < 0.05    # float32 |d|^2 - |c|^2 cancellation
    noise = rng.normal(size=FACE_PIXELS).astype(np.float32) * 10
    r = s.residual(x + noise)
    # residual^2 * N = |noise|^2 - |projection of noise|^2
    pn = noise @ s.basis.T
    assert r ** 2 * FACE_PIXELS == pytest.approx(float(noise @ noise - pn @ pn), rel=1e-3)


@given(st.lists(st.floats(-1.5, 1.5), min_size=5, max_size=5))
@settings(max_examples=30, deadline=None)
def test_coefficients_to_image_round_trip(z):
    s = load_face_model()["detect"]
    c = np.zeros(s.n_components)
    c[:5] = np.array(z) * np.sqrt(s.eigenvalues[:5])
    img = coefficients_to_image(s, c)
    assert img.shape == (FACE_H, FACE_W) and img.dtype == np.uint8
    raw = s.reconstruct(c.astype(np.float32))
    # clipping to 0..255 loses what lies outside (z = [-1.5, 0, 1, -1.5, 0] clips 122 coefficient units
    # away): the round trip holds for the faces the range can hold
    assume(((raw > -0.5) & (raw < 255.5)).mean() > 0.99)
    back = s.project(img.reshape(-1).astype(np.float32))
    # rounding/clipping to uint8 costs little: coefficients come back within a few grey levels' worth
    assert np.abs(back[:5] - c[:5]).max() < 0.1 * np.sqrt(s.eigenvalues[0]) + 3


def test_search_finds_planted_face(spaces):
    pytest.importorskip("cv2")
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")
    import cv2
    s = spaces["detect"]
    face = cv2.imread(str(ORL / "s3" / "4.pgm"), cv2.IMREAD_GRAYSCALE)
    rng = np.random.default_rng(0)
    grey = rng.integers(60, 200, (200, 240), dtype=np.uint8)
    grey = cv2.GaussianBlur(grey, (0, 0), 3)
    big = cv2.resize(face, (92, 112))
    grey[40:152, 70:162] = big
    true_c = (70 + 18 + 28, 40 + 36 + 32.5)      # centre of the central box
    hit = search_face(s, grey, (true_c[0] + 9, true_c[1] - 7), 56.0)
    assert hit.is_face
    assert abs(hit.cx - true_c[0]) < 10 and abs(hit.cy - true_c[1]) < 10
    # a window on the background is not a face
    miss = search_face(s, grey, (30, 170), 40.0, scales=(1.0,))
    assert miss.residual > hit.residual


def test_attributes_geometry():
    cam = CameraModel(hfov_rad=math.radians(60), camera_height_m=1.4, face_width_m=0.115)
    a = face_attributes(cam, 159.5, 119.5, 30, 320, 240, pan_rad=0.3, tilt_rad=0.0)
    assert a.bearing_rad == pytest.approx(0.3) and a.height_m == pytest.approx(1.4)
    f = 160 / math.tan(math.radians(30))
    assert a.distance_m == pytest.approx(0.115 * f / 30)
    left = face_attributes(cam, 0, 119.5, 30, 320, 240, 0.0, 0.0)
    assert left.bearing_rad == pytest.approx(math.radians(30), abs=0.01)    # CCW positive
    up = face_attributes(cam, 159.5, 119.5, 30, 320, 240, 0.0, math.radians(10))
    assert up.height_m == pytest.approx(1.4 + a.distance_m * math.sin(math.radians(10)))
    far = face_attributes(cam, 159.5, 119.5, 15, 320, 240, 0.0, 0.0)
    assert far.distance_m == pytest.approx(2 * a.distance_m)


def test_identifier_separates_synthetic_people_and_rejects_strangers():
    rng = np.random.default_rng(0)
    ev = np.ones(10)
    ident = FaceIdentifier(ev, IdentifierConfig(n_dims=10, reject_below=0.5))
    centres = {n: rng.normal(size=10) * 3 for n in ("ann", "bob")}
    for n, c in centres.items():
        ident.enrol(n, c + rng.normal(size=(20, 10)) * 0.2, rng)
    assert ident.identify(centres["ann"]).name == "ann"
    assert ident.identify(centres["bob"]).name == "bob"
    assert ident.identify(rng.normal(size=10) * 3 + 20).name == UNKNOWN
    post = ident.identify(centres["ann"]).posteriors
    assert sum(post.values()) == pytest.approx(1.0)
    ident.enrol("ann", rng.normal(size=(60, 10)), rng)
    assert len(ident.samples["ann"]) == 50        # up to 50 samples kept
    assert 4 <= len(ident.models["ann"].weights) <= 6


def _pipeline(spaces):
    locus, glob = load_skin_prior()
    return FacePipeline(spaces["detect"], SkinSegmenter(locus, glob))


@pytest.mark.parametrize("frame", [np.zeros((240, 320, 3), np.uint8), np.full((240, 320, 3), 255, np.uint8),
                                   np.full((240, 320, 3), (60, 110, 190), np.uint8)])
def test_black_saturated_and_flat_skin_frames_give_no_crash(spaces, frame):
    faces = _pipeline(spaces).process(frame, 0.0, 0.0, 0)
    assert isinstance(faces, list)


@pytest.mark.parametrize("frame", [np.zeros((240, 320, 3), np.float32), np.zeros((240, 320), np.uint8),
                                   np.zeros((10, 10, 3), np.uint8), "not an image"])
def test_bad_frames_raise_badframe(spaces, frame):
    with pytest.raises(BadFrame):
        _pipeline(spaces).process(frame, 0.0, 0.0, 0)


def test_preprocess_rejects_wrong_dtype():
    with pytest.raises(ValueError):
        preprocess(np.zeros((43, 37), np.float32))
    v = preprocess(np.zeros((50, 40), np.uint8))
    assert v.shape == (FACE_PIXELS,) and np.isfinite(v).all()


def test_identity_store_round_trip(tmp_path):
    from anchorbot.services.vision.identity_store import load_identities, save_identities
    rng = np.random.default_rng(0)
    ev = np.linspace(3, 1, 10)
    a = FaceIdentifier(ev, IdentifierConfig(n_dims=10))
    a.enrol("ann", rng.normal(size=(12, 10)), rng)
    a.enrol("bob", rng.normal(size=(12, 10)) + 3, rng)
    save_identities(tmp_path / "people.npz", a)
    b = load_identities(tmp_path / "people.npz", FaceIdentifier(ev, IdentifierConfig(n_dims=10)))
    x = rng.normal(size=(5, 10))
    np.testing.assert_allclose(a.posteriors(x)[1], b.posteriors(x)[1])
    with pytest.raises(ValueError):
        load_identities(tmp_path / "people.npz", FaceIdentifier(ev * 2, IdentifierConfig(n_dims=10)))


# ---- second-stage verifier, batched equalisation, NMS, identity space
def test_equalize_rows_matches_opencv_within_one_level():
    import cv2

    from anchorbot.services.vision.eigenface import equalize_rows
    rng = np.random.default_rng(3)
    w = cv2.GaussianBlur(rng.integers(0, 256, (60, FACE_H, FACE_W)).astype(np.uint8), (5, 5), 1)
    w = w.reshape(60, -1)
    w[0] = 77                                                  # constant window stays constant
    ref = np.stack([cv2.equalizeHist(x.reshape(FACE_H, FACE_W)).ravel() for x in w])
    out = equalize_rows(w)
    assert np.abs(out - ref).max() <= 1 and np.mean(out != ref) < 0.01


@given(st.floats(0.3, 3.0), st.floats(-40, 40))
@settings(max_examples=20, deadline=None)
def test_hog_is_invariant_to_contrast(gain, offset):
    from anchorbot.services.vision.face_verifier import N_HOG, hog_features
    rng = np.random.default_rng(0)
    x = rng.uniform(60, 180, (2, FACE_PIXELS)).astype(np.float32)
    h = hog_features(x)
    assert h.shape == (2, N_HOG) and np.isfinite(h).all()
    np.testing.assert_allclose(hog_features(x * gain + offset), h, atol=0.02)


def test_shipped_verifier_scores_faces_above_nonfaces(spaces):
    import cv2

    from anchorbot.services.vision.eigenface import crop_orl_central
    from anchorbot.services.vision.face_model_file import load_face_verifier
    ver = load_face_verifier()
    assert ver is not None and np.isfinite(ver.threshold) and ver.gate_weights is not None
    if not ORL.is_dir():
        pytest.skip("../shared/data/faces/orl absent")

    def raw(p):
        return cv2.resize(p, (FACE_W, FACE_H), interpolation=cv2.INTER_AREA).reshape(-1)
    faces = np.stack([raw(crop_orl_central(cv2.imread(str(ORL / f"s{i}" / "1.pgm"), 0))) for i in range(1, 11)])
    rng = np.random.default_rng(0)
    noise = np.stack([raw(cv2.GaussianBlur(rng.integers(0, 256, (43, 37)).astype(np.uint8), (0, 0), 2))
                      for _ in range(10)])
    s = spaces["detect"]
    assert np.median(ver.score(s, faces)) > ver.threshold > np.median(ver.score(s, noise))
    from anchorbot.services.vision.face_verifier import N_HOG, window_features
    assert np.mean(ver.gate(window_features(s, faces, ver.features)[:, :N_HOG]) >= ver.gate_threshold) >= 0.8


@pytest.mark.parametrize("cell", [6, 4])
def test_dense_hog_of_a_window_equals_the_window_hog(cell):
    """The cell grid over an image is the per-window HOG where the window is the whole image (the
    [-1, 0, 1] gradient with reflected borders is zero on the border, as for a cut window), with the
    window at the HOG resolution of its cells (6 px: 37x43; 4 px: 25x29)."""
    import cv2

    from anchorbot.services.vision.face_verifier import (
        hog_blocks_and_scores,
        hog_blocks_image,
        hog_features,
        hog_window_px,
    )
    rng = np.random.default_rng(1)
    w = cv2.GaussianBlur(rng.integers(0, 256, (FACE_H, FACE_W)).astype(np.uint8), (0, 0), 1.5)
    hw, hh = hog_window_px(cell)
    assert (hw, hh) == ((37, 43) if cell == 6 else (25, 29))
    half = cv2.resize(w.astype(np.float32), (hw, hh), interpolation=cv2.INTER_AREA)
    want = hog_features(w.reshape(1, -1), cell)[0]
    np.testing.assert_allclose(hog_blocks_image(half, cell).reshape(-1), want, atol=1e-5)
    gw = rng.normal(0, 1, want.size).astype(np.float32)
    blocks, score = hog_blocks_and_scores(half, gw, 0.25, cell)
    assert score.shape == (1, 1)
    np.testing.assert_allclose(score[0, 0], want @ gw + 0.25, rtol=1e-4, atol=1e-3)


def test_dense_scores_equal_gathered_window_features():
    import cv2

    from anchorbot.services.vision.face_verifier import (
        N_HOG,
        dense_hog_scores,
        hog_blocks_image,
        window_hog_from_blocks,
    )
    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur(rng.integers(0, 256, (90, 70)).astype(np.uint8), (0, 0), 2)
    blocks = hog_blocks_image(img)
    w = rng.normal(0, 1, N_HOG).astype(np.float32)
    s = dense_hog_scores(blocks, w, 0.5)
    ys, xs = np.nonzero(np.ones_like(s, bool))
    np.testing.assert_allclose(s[ys, xs], window_hog_from_blocks(blocks, ys, xs) @ w + 0.5, rtol=1e-4, atol=1e-4)


def test_nms_merges_overlapping_hits_keeping_the_best():
    from anchorbot.services.vision.eigenface import FaceHit
    from anchorbot.services.vision.face_pipeline import _nms
    a = FaceHit(50, 50, 30, -5.0, True, 0)
    b = FaceHit(55, 52, 33, -3.0, True, 0)        # overlaps a, worse
    c = FaceHit(150, 50, 30, -1.0, True, 0)       # elsewhere
    kept = [h for h, _ in _nms([(b, None), (c, None), (a, None)], 0.3)]
    assert kept == [a, c]


def test_auto_preset_is_verified_with_a_verifier_and_paper_without(spaces):
    from anchorbot.services.vision.face_model_file import load_face_verifier
    from anchorbot.services.vision.face_pipeline import PipelineConfig
    locus, glob = load_skin_prior()
    assert FacePipeline(spaces["detect"], SkinSegmenter(locus, glob)).preset == "paper"
    assert FacePipeline(spaces["detect"], SkinSegmenter(locus, glob),
                        verifier=load_face_verifier()).preset == "verified"
    with pytest.raises(ValueError):
        _ = FacePipeline(spaces["detect"], SkinSegmenter(locus, glob),
                         config=PipelineConfig(preset="verified")).preset


def test_identity_space_lda_projection_is_consistent():
    from anchorbot.services.vision.eigenface import fit_identity_space
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 30, (25, FACE_PIXELS))
    x = np.vstack([c + rng.normal(0, 5, (4, FACE_PIXELS)) for c in centres]).astype(np.float32)
    y = np.repeat(np.arange(25), 4)
    s = fit_identity_space(x, y, 40)
    assert s.meta["projection"] == "pca+lda" and s.n_components == 24
    p = s.project(x)
    np.testing.assert_allclose(p.var(0), s.eigenvalues, rtol=1e-3)
    assert fit_identity_space(x[:36], y[:36], 20).meta["projection"] == "pca"     # 9 people: PCA


def test_preprocess_many_is_preprocess_of_each_patch():
    """The identity-crop refinement's batch (views into one frame) gives what preprocess gives each crop."""
    from anchorbot.services.vision.eigenface import EQUALIZE, STANDARDIZE, preprocess, preprocess_many
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    patches = [frame[5:5 + h, 9:9 + w] for w, h in ((30, 36), (61, 73), (92, 112), (37, 43))]
    for mode in (STANDARDIZE, EQUALIZE):
        want = np.stack([preprocess(np.ascontiguousarray(p), mode) for p in patches])
        assert np.array_equal(preprocess_many(patches, mode), want)
    assert preprocess_many([], STANDARDIZE).shape == (0, 1591)


def test_hog_of_raw_windows_in_numba_equals_the_numpy_path():
    """hog_features of uint8 windows (the refinement's batches: gradients in one numba pass) gives the
    float path's values exactly."""
    from anchorbot.services.vision.face_verifier import hog_features
    raw = np.random.default_rng(6).integers(0, 256, (7, FACE_H * FACE_W), dtype=np.uint8)
    fast = hog_features(raw)
    assert np.array_equal(fast, hog_features(raw.astype(np.float32)))
    assert np.array_equal(fast[3], hog_features(raw[3:4])[0])
