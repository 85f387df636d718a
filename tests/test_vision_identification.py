"""The vision service with `[vision] identification = "lighting_normalised"` (issue 11): enrolment
and identification end to end on real ORL photos of people its space never saw (common/face_split.py's
SIM_PEOPLE), strangers come out unknown, and faces under a strong lamp are never given the other
person's name; the paper's identifier stays the default (config/sim.toml, which the experiment runs);
a missing model file is a one-line start-up error."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from anchorbot.common.service_main import StartupError
from anchorbot.common.settings import load_settings
from anchorbot.services.vision.service import VisionSection, VisionSettings, build_pipeline
from tests.test_vision_service import Running, enrol_ann_and_bob, names_by_seq, needs_orl, wait_faces
from tests.vision_frames import background, orl_frame, orl_image, paste_face

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def vision(tmp_path):
    """Start vision services (tests/test_vision_service.py's harness); closed at the end."""
    made = []

    def start(**kw):
        made.append(Running(tmp_path, **kw))
        return made[-1]

    yield start
    for r in made:
        if r.thread.is_alive():
            r.close()


def lit_frame(person: str, k: int, seed: int) -> np.ndarray:
    """An ORL face under a strong side or top lamp (tools/train/face_relighting.py), in a frame."""
    from anchorbot.tools.train.face_relighting import relight
    face = relight(orl_image(person, k), np.random.default_rng(seed), "strong")
    return paste_face(background(320, 240, seed), face, 160, 36, 64)


def identify_frames(r, frames, seq0):
    n0 = len(r.faces.items)
    for i, f in enumerate(frames):
        r.image(f, 10_000 + seq0 + i, seq0 + i)
    msgs = wait_faces(r, n0 + len(frames))[n0:]
    return [n for ns in names_by_seq(msgs).values() for n in ns]


@needs_orl
def test_lighting_normalised_identifier_enrols_identifies_and_rejects_strangers_end_to_end(vision):
    r = vision(identification="lighting_normalised")
    assert r.service.shell.pipeline.identify_space.preprocessing == "tan_triggs_hog"
    enrol_ann_and_bob(r)                          # s3 and s7, images 1..5, as the paper identifier's test
    ann = identify_frames(r, [orl_frame("s3", k, seed=k) for k in range(6, 11)], 100)
    bob = identify_frames(r, [orl_frame("s7", k, seed=k) for k in range(6, 11)], 200)
    strangers = identify_frames(r, [orl_frame(f"s{p}", k, seed=k) for p in (1, 2, 4, 5) for k in (6, 8)], 300)
    # measured: Ann 5/5, Bob 5/5, strangers 8/8 unknown
    assert ann.count("Ann") >= 4 and "Bob" not in ann, ann
    assert bob.count("Bob") >= 4 and "Ann" not in bob, bob
    assert strangers.count("unknown") >= 7, strangers
    # under a strong lamp the service's crops mostly come out unknown (measured Ann 0/5, Bob 1/5; the
    # paper identifier 0/5, 0/5), never as the other person
    ann_lit = identify_frames(r, [lit_frame("s3", k, seed=k) for k in range(6, 11)], 400)
    bob_lit = identify_frames(r, [lit_frame("s7", k, seed=k) for k in range(6, 11)], 500)
    assert "Bob" not in ann_lit and "Ann" not in bob_lit, (ann_lit, bob_lit)
    assert r.service.errors == 0


def test_the_papers_identifier_stays_the_default_and_the_simulators():
    assert VisionSection().identification == "paper"
    sim = load_settings(VisionSettings, ROOT / "config" / "sim.toml", env={}).vision
    assert sim.identification == "paper"
    pipeline, _ = build_pipeline(sim)
    assert pipeline.identify_space.preprocessing == "standardize"
    pc2 = load_settings(VisionSettings, ROOT / "config" / "robot-pc2.toml", env={}).vision
    assert pc2.identification == "lighting_normalised"


def test_a_missing_identification_model_is_a_one_line_startup_error(tmp_path, monkeypatch):
    import anchorbot.services.vision.identity_model_file as f
    monkeypatch.setattr(f, "LIGHTING_NORMALISED_MODEL", tmp_path / "absent.npz")
    with pytest.raises(StartupError, match="cannot read the lighting_normalised identification model") as e:
        build_pipeline(VisionSection(identification="lighting_normalised"))
    assert "\n" not in str(e.value)
