"""Conversion between the wire messages (anchorbot.common.messages) and the core's internal dataclasses."""
from __future__ import annotations

import math

import numpy as np

from anchorbot.common import messages as msg
from anchorbot.common.angle import wrap_angle
from anchorbot.services.anchoring.anchoring_core import AnchoringOutput
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.supervisor import PanTiltRequest


def pose_from_odometry(m: msg.Odometry) -> tuple[int, Pose2D]:
    return m.stamp_ns, Pose2D(m.x_m, m.y_m, m.yaw_rad)


def pan_tilt_from_state(m: msg.PanTiltState) -> tuple[int, PanTilt]:
    return m.stamp_ns, PanTilt(m.pan_rad, m.tilt_rad, m.fov_h_rad, m.fov_v_rad)


def legs_from_message(m: msg.LegPercepts) -> tuple[int, list[LegPercept]]:
    out = []
    for p in m.percepts:
        c = p.covariance
        out.append(LegPercept(p.x_m, p.y_m, ((c.xx_m2, c.xy_m2), (c.xy_m2, c.yy_m2)), p.is_pair, p.score,
                              p.track_id))
    return m.stamp_ns, out


def faces_from_message(m: msg.FacePercepts, fov: PanTilt | None = None) -> tuple[int, list[FacePercept], PanTilt]:
    """Faces and the pan-tilt state at the image's time (field of view from `fov`, the latest
    PanTiltState, since FacePercepts carries only pan and tilt)."""
    base = fov or PanTilt(0.0)
    pt = PanTilt(m.pan_rad, m.tilt_rad, base.fov_h_rad, base.fov_v_rad)
    out = [FacePercept(p.bearing_rad, p.distance_m, p.height_m, p.bearing_var_rad2, p.distance_var_m2,
                       identity=tuple((s.name, s.probability) for s in p.identity)) for p in m.percepts]
    return m.stamp_ns, out, pt


_INTS = (int, np.integer)
_STATES = frozenset(("find", "track", "reacquire"))
_PI = math.pi


def _finite(*xs) -> bool:
    return all(type(x) is float and x - x == 0.0 for x in xs)  # NaN and inf give NaN


def _stamp(x) -> bool:
    return x is None or (isinstance(x, _INTS) and not isinstance(x, bool))


def _anchor_values(v) -> dict | None:
    """A PersonAnchor's field values from a PersonView, as validation would leave them (exact
    float, int, bool and str types), or None when one would not validate."""
    (xx, xy), (_, yy) = v.cov_m2
    xx, xy, yy = max(float(xx), 0.0), float(xy), max(float(yy), 0.0)
    x, y, bearing = float(v.x_m), float(v.y_m), float(wrap_angle(v.bearing_rad))
    distance, confidence = max(float(v.distance_m), 0.0), min(max(float(v.confidence), 0.0), 1.0)
    if not (_finite(xx, xy, yy, x, y, bearing, distance, confidence) and -_PI <= bearing <= _PI
            and xy * xy <= xx * yy * (1 + 1e-6) + 1e-12):
        return None
    if not (_stamp(v.legs_last_stamp_ns) and _stamp(v.face_last_stamp_ns) and isinstance(v.anchor_id, _INTS)
            and v.anchor_id >= 0 and len(v.names) <= msg.MAX_NAMES):
        return None
    names = []
    for n, p in v.names:
        p = min(max(float(p), 0.0), 1.0)
        if not (type(n) is str and 1 <= len(n) <= msg.MAX_NAME and _finite(p)):
            return None
        names.append(msg.construct_trusted(msg.IdentityScore, {"name": n, "probability": p}, {}))
    flags = (v.grounded, v.legs_grounded, v.face_grounded)
    legs_state, face_state = v.legs_state.value, v.face_state.value
    if not (all(type(f) in (bool, np.bool_) for f in flags) and legs_state in _STATES and face_state in _STATES):
        return None
    return {"anchor_id": int(v.anchor_id), "x_m": x, "y_m": y,
            "covariance": msg.construct_trusted(msg.Covariance2, {"xx_m2": xx, "xy_m2": xy, "yy_m2": yy}, {}),
            "bearing_rad": bearing, "distance_m": distance,
            "height_m": None if v.height_m is None else float(v.height_m), "name": tuple(names),
            "grounded": bool(v.grounded), "legs_grounded": bool(v.legs_grounded),
            "face_grounded": bool(v.face_grounded),
            "legs_last_stamp_ns": None if v.legs_last_stamp_ns is None else int(v.legs_last_stamp_ns),
            "face_last_stamp_ns": None if v.face_last_stamp_ns is None else int(v.face_last_stamp_ns),
            "legs_state": legs_state, "face_state": face_state, "confidence": confidence}


def anchors_message(out: AnchoringOutput) -> msg.PersonAnchors:
    """All person anchors of a step. Built without pydantic's validation when every value already
    satisfies the message's constraints (the core computed them: 30-136 us a message on the laser
    path, issue 15); else validated as before, which raises for the value that does not. Receivers
    validate in the codec as for any payload. Equal, and encoded to the same bytes, either way
    (tests/test_anchors_message.py)."""
    dropped = out.counters.get("fusion_rejected_late", 0)
    if (isinstance(out.stamp_ns, _INTS) and out.stamp_ns >= 0 and isinstance(dropped, _INTS) and dropped >= 0
            and len(out.persons) <= msg.MAX_ANCHORS):
        anchors = []
        try:
            for v in out.persons:
                values = _anchor_values(v)
                if values is None:
                    break
                anchors.append(msg.construct_trusted(msg.PersonAnchor, values, {}))
            else:
                return msg.construct_trusted(msg.PersonAnchors, {"stamp_ns": int(out.stamp_ns), "anchors": tuple(anchors),
                                                                 "dropped_late_total": int(dropped)}, {})
        except (TypeError, ValueError, AttributeError):  # not a number where one belongs: validation says so
            pass
    return validated_anchors_message(out)


def validated_anchors_message(out: AnchoringOutput) -> msg.PersonAnchors:
    """anchors_message through pydantic's validation of every field."""
    anchors = []
    for v in out.persons:
        (xx, xy), (_, yy) = v.cov_m2
        anchors.append(msg.PersonAnchor(
            anchor_id=v.anchor_id, x_m=v.x_m, y_m=v.y_m,
            covariance=msg.Covariance2(xx_m2=max(xx, 0.0), xy_m2=xy, yy_m2=max(yy, 0.0)),
            bearing_rad=wrap_angle(v.bearing_rad), distance_m=max(v.distance_m, 0.0), height_m=v.height_m,
            name=tuple(msg.IdentityScore(name=n, probability=min(max(p, 0.0), 1.0)) for n, p in v.names),
            grounded=v.grounded, legs_grounded=v.legs_grounded, face_grounded=v.face_grounded,
            legs_last_stamp_ns=v.legs_last_stamp_ns, face_last_stamp_ns=v.face_last_stamp_ns,
            legs_state=v.legs_state.value, face_state=v.face_state.value,
            confidence=min(max(v.confidence, 0.0), 1.0)))
    return msg.PersonAnchors(stamp_ns=out.stamp_ns, anchors=tuple(anchors),
                             dropped_late_total=out.counters.get("fusion_rejected_late", 0))


def interest_message(out: AnchoringOutput) -> msg.AnchorOfInterest:
    aoi = out.interest
    v = next((p for p in out.persons if p.anchor_id == aoi.anchor_id), None)
    wanted = getattr(aoi, "wanted_name", None)
    wanted = wanted[:msg.MAX_NAME] if wanted else None
    if v is None:
        return msg.AnchorOfInterest(stamp_ns=out.stamp_ns, anchor_id=None, reason=aoi.reason,
                                    searching=aoi.searching, target_name=aoi.target_name, wanted_name=wanted)
    ident = aoi.target_name[:msg.MAX_NAME] if aoi.target_name else None
    return msg.AnchorOfInterest(stamp_ns=out.stamp_ns, anchor_id=v.anchor_id, reason=aoi.reason,
                                searching=aoi.searching, target_name=aoi.target_name, x_m=v.x_m,
                                y_m=v.y_m, bearing_rad=wrap_angle(v.bearing_rad), distance_m=v.distance_m,
                                legs_last_stamp_ns=v.legs_last_stamp_ns, face_last_stamp_ns=v.face_last_stamp_ns,
                                identity_name=ident,
                                identity_p=min(max(v.identity_p(ident), 0.0), 1.0) if ident else None,
                                identity_face_ns=v.identity_last_face_ns if ident else None, wanted_name=wanted)


def pan_tilt_command(req: PanTiltRequest, stamp_ns: int) -> msg.PanTiltCommand:
    return msg.PanTiltCommand(stamp_ns=stamp_ns, pan_rad=wrap_angle(req.pan_rad),
                              tilt_rad=min(max(req.tilt_rad, -math.pi / 2), math.pi / 2), anchor_id=req.anchor_id,
                              searching=req.reason == "search")
