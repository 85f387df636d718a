"""The anchoring service's PersonAnchors message is built without pydantic's validation when the
core's values already satisfy it (issue 15: 30-136 us a message on the laser path): the message
must be equal to the validated one, encode to the same bytes, hold the same Python types and
fields-set, and fall back to validation (which raises) for a value that would not validate."""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from pydantic import ValidationError

from anchorbot.common import messages as m
from anchorbot.common.codec import decode, encode
from anchorbot.services.anchoring import message_mapping as mm
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D

MS = 1_000_000


def _types(obj):
    """The Python type of every value, recursively (the wire bytes depend on int vs float)."""
    if isinstance(obj, (m.BaseModel,)):
        return (type(obj).__name__, sorted(obj.model_fields_set),
                tuple((k, _types(v)) for k, v in obj.__dict__.items()))
    if isinstance(obj, tuple):
        return tuple(_types(v) for v in obj)
    return type(obj).__name__


@functools.lru_cache(maxsize=1)
def _outputs():
    """Steps of the core with three people walking, faces with names every third scan."""
    core = AnchoringCore()
    rng = np.random.default_rng(4)
    outs = []
    for k in range(80):
        stamp = k * 100 * MS
        people = [(1.5 + 0.01 * k, -1.0 + 0.02 * k), (2.5, 1.0 - 0.01 * k), (4.0 - 0.02 * k, 0.3)]
        legs = [LegPercept(x + rng.normal(0, 0.02), y + rng.normal(0, 0.02), ((0.01, 0.001), (0.001, 0.02)),
                           score=float(rng.uniform(0.3, 1.0))) for x, y in people]
        core.on_legs(stamp, legs, Pose2D(0.01 * k, 0.0, 0.001 * k))
        outs.append(core.step(stamp))
        if k % 3 == 0:
            faces = [FacePercept(math.atan2(y, x), math.hypot(x, y), 1.7, identity=(("ann", 0.7), ("bob", 0.2),
                                                                                  ("unknown", 0.1)))
                     for x, y in people[:2]]
            core.on_faces(stamp + 30 * MS, faces, Pose2D(0.01 * k, 0.0, 0.001 * k), PanTilt(0.0))
            outs.append(core.step(stamp + 30 * MS))
    return tuple(outs)


def test_unvalidated_message_equals_the_validated_one_byte_for_byte():
    outs = _outputs()
    assert sum(len(o.persons) for o in outs) > 150
    assert any(a.names for o in outs for a in o.persons)
    for out in outs:
        fast, slow = mm.anchors_message(out), mm.validated_anchors_message(out)
        assert fast == slow
        assert encode(fast) == encode(slow)
        assert _types(fast) == _types(slow)
        assert decode(encode(fast), m.PersonAnchors) == slow


def test_numpy_values_are_converted_as_validation_converts_them():
    out = next(o for o in _outputs() if o.persons and o.persons[0].names)
    v = out.persons[0]
    v = dataclasses.replace(v, anchor_id=np.int64(v.anchor_id), x_m=np.float64(v.x_m), y_m=np.float32(v.y_m),
                            distance_m=np.float64(v.distance_m), grounded=np.bool_(v.grounded),
                            legs_last_stamp_ns=np.int64(7), height_m=np.float64(1.7), confidence=np.float64(0.5),
                            names=tuple((n, np.float64(p)) for n, p in v.names))
    out = dataclasses.replace(out, persons=(v,), stamp_ns=np.int64(out.stamp_ns))
    fast, slow = mm.anchors_message(out), mm.validated_anchors_message(out)
    assert _types(fast) == _types(slow) and encode(fast) == encode(slow)


@pytest.mark.parametrize("change", [
    {"x_m": float("nan")}, {"y_m": float("inf")}, {"distance_m": float("nan")}, {"confidence": float("nan")},
    {"cov_m2": ((0.01, 0.5), (0.5, 0.01))}, {"anchor_id": -1}, {"names": (("", 0.5),)},
    {"names": (("x" * (m.MAX_NAME + 1), 0.5),)}, {"names": (("ann", float("nan")),)}, {"legs_last_stamp_ns": 1.5},
    {"x_m": "a"},
])
def test_a_value_that_would_not_validate_is_validated_and_refused(change):
    out = next(o for o in _outputs() if o.persons)
    out = dataclasses.replace(out, persons=(dataclasses.replace(out.persons[0], **change),))
    with pytest.raises(ValidationError):
        mm.validated_anchors_message(out)
    with pytest.raises(ValidationError):
        mm.anchors_message(out)
