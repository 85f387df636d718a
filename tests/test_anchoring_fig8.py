"""The paper's Fig. 8 (section 6.4): six time steps at the start of anchoring one person."""
from __future__ import annotations

import math

from anchorbot.services.anchoring.anchor import Functionality as F
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D

MS = 1_000_000


def _person(core: AnchoringCore):
    (pp,) = core.supervisor.persons.values()
    return pp


def test_fig8_six_steps():
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(pan_rad=0.0))

    # t1: legs anchored for the first time -> track; person initialised and grounded; the face
    # find points the camera at the person (the camera does not see it yet)
    core.on_legs(100 * MS, [LegPercept(0.70, 0.40, is_pair=True)])
    out = core.step(100 * MS)
    p = _person(core)
    assert (p.legs.functionality, p.face.functionality) == (F.TRACK, F.FIND)
    assert p.legs.grounded and not p.face.grounded and p.grounded
    assert len(p.fusion) == 1
    req = out.pan_tilt_request
    assert req is not None and req.reason == "find" and req.anchor_id == p.anchor_id
    assert math.isclose(req.pan_rad, math.atan2(0.40, 0.70), abs_tol=1e-6)

    # t2: the camera looks there; a face percept -> face grounded, find -> track, person updated
    core.on_pan_tilt(150 * MS, PanTilt(pan_rad=req.pan_rad))
    core.on_faces(200 * MS, [FacePercept(math.atan2(0.41, 0.70), 0.82, 1.72, identity=(("alice", 0.8), ("unknown", 0.2)))])
    core.step(200 * MS)
    assert (p.legs.functionality, p.face.functionality) == (F.TRACK, F.TRACK)
    assert p.face.grounded and p.grounded and len(p.fusion) == 2
    assert p.fusion.latest().height_m == 1.72

    # t3: a leg percept again -> track updates legs and person
    core.on_legs(300 * MS, [LegPercept(0.72, 0.41, is_pair=True)])
    core.step(300 * MS)
    assert (p.legs.functionality, p.face.functionality) == (F.TRACK, F.TRACK)
    assert p.legs.grounded and len(p.fusion) == 3

    # t4: laser data without a matching leg percept -> legs track -> reacquire; person not updated
    core.on_legs(500 * MS, [LegPercept(2.5, -1.5, is_pair=False)])
    core.step(500 * MS)
    assert (p.legs.functionality, p.face.functionality) == (F.REACQUIRE, F.TRACK)
    assert not p.legs.grounded and p.face.grounded and p.grounded and len(p.fusion) == 3

    # t5: an image without a face matching the prediction -> face reacquire; person ungrounded
    core.on_faces(600 * MS, [])
    out = core.step(600 * MS)
    assert (p.legs.functionality, p.face.functionality) == (F.REACQUIRE, F.REACQUIRE)
    assert not p.legs.grounded and not p.face.grounded and not p.grounded and len(p.fusion) == 3
    assert not out.persons[0].grounded

    # t6: a leg percept matching the predicted person position -> legs and person grounded again
    core.on_legs(700 * MS, [LegPercept(0.75, 0.42, is_pair=True)])
    out = core.step(700 * MS)
    assert (p.legs.functionality, p.face.functionality) == (F.TRACK, F.REACQUIRE)
    assert p.legs.grounded and p.grounded and len(p.fusion) == 4
    assert len(core.supervisor.persons) == 1  # nothing else was founded on the way
    v = out.persons[0]
    assert v.legs_grounded and not v.face_grounded and v.legs_last_stamp_ns == 700 * MS
    assert v.face_last_stamp_ns == 200 * MS
