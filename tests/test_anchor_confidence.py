"""A person anchor's confidence: the leg percepts' scores carried through the anchoring core."""
from __future__ import annotations

import json

from anchorbot.common import messages as m
from anchorbot.common.codec import decode, encode
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.message_mapping import anchors_message, legs_from_message
from anchorbot.services.anchoring.percept import LegPercept, Pose2D

MS = 1_000_000
COV = m.Covariance2(xx_m2=0.01, yy_m2=0.01)


def _legs(stamp_ns: int, score: float) -> m.LegPercepts:
    return m.LegPercepts(stamp_ns=stamp_ns, percepts=(m.LegPercept(
        bearing_rad=0.0, range_m=1.5, is_pair=True, x_m=1.5, y_m=0.0, covariance=COV, score=score),))


def test_scores_become_the_anchor_confidence_and_travel_on_the_wire():
    core = AnchoringCore()
    for k, score in enumerate((0.4, 0.7)):
        stamp, percepts = legs_from_message(_legs(k * 100 * MS, score))
        core.on_legs(stamp, percepts, Pose2D(0.0, 0.0, 0.0))
        out = core.step(stamp)
        assert len(out.persons) == 1 and out.persons[0].confidence == score
    msg = anchors_message(out)
    assert msg.anchors[0].confidence == 0.7
    assert decode(encode(msg), m.PersonAnchors).anchors[0].confidence == 0.7


def test_paper_scores_of_one_give_confidence_one_and_json_dumps_as_before():
    core = AnchoringCore()
    core.on_legs(0, [LegPercept(1.5, 0.0)], Pose2D(0.0, 0.0, 0.0))
    msg = anchors_message(core.step(0))
    assert msg.anchors[0].confidence == 1.0
    assert "confidence" not in json.loads(msg.model_dump_json())["anchors"][0]
    assert decode(encode(msg), m.PersonAnchors) == msg
