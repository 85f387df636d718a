"""common/stamped_series.py, the one time-series buffer of base, vision and anchoring: its policies,
and the three histories built on it answer bit for bit what their own implementations answered
before (kept here as oracles: tests/stamped_history_oracles.py)."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common.stamped_series import StampedSeries
from anchorbot.services.anchoring.percept import PanTilt, Pose2D
from anchorbot.services.anchoring.pose_history import PanTiltHistory as AnchoringPanTilts
from anchorbot.services.anchoring.pose_history import PoseHistory as AnchoringPoses
from anchorbot.services.base.follow import PoseHistory as BasePoses
from anchorbot.services.vision.pan_tilt_history import PanTiltHistory as VisionPanTilts
from tests import stamped_history_oracles as old


def test_policies_late_insert_or_drop_span_and_outside_queries():
    s = StampedSeries(10, late="insert")
    for t, v in ((5, "b"), (1, "a"), (9, "c"), (5, "B")):
        assert s.add(t, v)
    assert [s.lookup(t).older for t in (1, 5, 9)] == ["a", "B", "c"] and len(s) == 3
    lk = s.lookup(7)
    assert (lk.kind, lk.older, lk.newer, lk.weight) == ("inside", "B", "c", 0.5)
    assert s.lookup(0).kind == "before" and s.lookup(0).older == "a" and s.lookup(99).older == "c"
    assert s.clamped_count == 3  # three lookups outside the span
    s.add(30, "d")  # 30 - 10 = 20: everything older is forgotten
    assert len(s) == 1 and s.latest() == (30, "d")
    d = StampedSeries(10, late="drop", before="none", after="clamp")
    assert d.add(5, 1) and not d.add(5, 2) and not d.add(3, 3) and d.late_dropped == 2
    assert d.lookup(4).older is None and d.refused_count == 1 and d.lookup(6).older == 1
    assert StampedSeries(10).lookup(1).kind == "empty"
    with pytest.raises(ValueError):
        StampedSeries(0)
    with pytest.raises(ValueError):
        StampedSeries(10, late="sometimes")  # type: ignore[arg-type]


stamps = st.integers(min_value=0, max_value=60)
events = st.lists(st.tuples(st.booleans(), stamps, st.floats(-4.0, 4.0, allow_nan=False)), max_size=40)


def _same(a, b) -> bool:
    """Equal bit for bit (floats compared by repr, so -0.0 and 0.0 differ), tuples element-wise."""
    if a is None or b is None:
        return a is b
    return repr(a) == repr(b)


@settings(max_examples=300, deadline=None)
@given(events, st.integers(5, 40))
def test_base_pose_history_answers_as_before(ev, span):
    new, ref = BasePoses(span), old.BasePoseHistory(span)
    for is_add, t, v in ev:
        if is_add:
            new.add(t, v, -v, v * 2.0)
            ref.add(t, v, -v, v * 2.0)
        else:
            assert _same(new.at(t), ref.at(t)), t
        assert _same(new.latest(), ref.latest())


@settings(max_examples=300, deadline=None)
@given(events, st.integers(5, 40))
def test_vision_pan_tilt_history_answers_as_before(ev, span):
    new, ref = VisionPanTilts(span), old.VisionPanTiltHistory(span)
    for is_add, t, v in ev:
        if is_add:
            new.add(t, v, v / 3.0, None if v > 0 else 0.9)
            ref.add(t, v, v / 3.0, None if v > 0 else 0.9)
        else:
            assert _same(new.at(t), ref.at(t)), t
        assert len(new) == len(ref)


@settings(max_examples=300, deadline=None)
@given(events, st.integers(5, 40))
def test_anchoring_histories_answer_as_before(ev, span):
    poses, poses_ref = AnchoringPoses(span), old.AnchoringPoseHistory(span)
    pts, pts_ref = AnchoringPanTilts(span), old.AnchoringPanTiltHistory(span)
    for is_add, t, v in ev:
        if is_add:
            poses.add(t, Pose2D(v, -v, math.fmod(v * 3.0, math.pi)))
            poses_ref.add(t, Pose2D(v, -v, math.fmod(v * 3.0, math.pi)))
            pts.add(t, PanTilt(v, v / 4.0))
            pts_ref.add(t, PanTilt(v, v / 4.0))
        else:
            assert _same(poses.at(t), poses_ref.at(t)) and _same(pts.at(t), pts_ref.at(t)), t
        assert _same(poses.latest(), poses_ref.latest()) and len(pts) == len(pts_ref)
    assert poses.clamped_count == poses_ref.clamped_count and pts.clamped_count == pts_ref.clamped_count
