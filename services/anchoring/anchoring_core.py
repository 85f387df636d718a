"""The pure anchoring core the service adapter drives: time comes in as arguments; percepts
relative to the robot are placed in the odometry frame with the robot pose interpolated at their
acquisition time and the pan-tilt state at the image's time (paper, sections 4-6)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from anchorbot.services.anchoring.motion_model import NS_PER_S
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.services.anchoring.person_anchor import PersonView
from anchorbot.services.anchoring.pose_history import PanTiltHistory, PoseHistory
from anchorbot.services.anchoring.stamp_window import StampWindow
from anchorbot.services.anchoring.supervisor import PanTiltRequest, Supervisor


@dataclass(frozen=True)
class AnchorOfInterestView:
    anchor_id: int | None
    reason: str
    target_name: str | None
    searching: bool
    wanted_name: str | None = None  # a lost anchor of interest's identity, re-identified by face (issue 12)


@dataclass(frozen=True)
class AnchoringOutput:
    """What one step publishes: every person anchor, the anchor of interest, a camera request."""

    stamp_ns: int
    persons: tuple[PersonView, ...]
    interest: AnchorOfInterestView
    pan_tilt_request: PanTiltRequest | None
    counters: dict[str, int] = field(default_factory=dict)


class AnchoringCore:
    """Legs + face anchoring of persons with the supervisor; no clock, no I/O."""

    def __init__(self, params: AnchoringParameters | None = None, window: StampWindow | None = None) -> None:
        self.params = params or AnchoringParameters()
        self.window = window or StampWindow(past_s=self.params.fusion_horizon_s)
        self.newest_ns: int | None = None  # the newest admitted stamp: the time the shell steps at
        span = int(self.params.pose_history_s * NS_PER_S)
        self.poses = PoseHistory(span)
        self.pan_tilts = PanTiltHistory(span)
        self.supervisor = Supervisor(self.params)
        self._last_scan_ns: dict[str, int] = {}
        self.counts: dict[str, int] = {"duplicate_scans": 0, "stale_scans": 0, "time_resets": 0,
                                       "no_pose": 0, "clock_steps_back": 0}

    # ------------------------------------------------------------------ time
    def admit(self, source: str, stamp_ns: int, now_ns: int, percept: bool = True) -> str | None:
        """Check stamp_ns against the window around the receiving clock's now_ns: None if the
        message may go in (newest_ns follows a percept's stamp), else the reason (counted per source). When the
        receiving clock has stepped back behind what the core holds, the core starts afresh."""
        self.observe_clock(now_ns)
        reason = self.window.reason(stamp_ns, now_ns)
        if reason is not None:
            key = f"stamps_rejected_{source}"
            self.counts[key] = self.counts.get(key, 0) + 1
            return reason
        if percept:
            self.newest_ns = stamp_ns if self.newest_ns is None else max(self.newest_ns, stamp_ns)
        return None

    def observe_clock(self, now_ns: int) -> None:
        """The receiving clock reads now_ns: if it is behind what the core holds by more than the
        window's tolerance, it stepped back, and the core starts afresh (counted)."""
        if self.newest_ns is not None and self.newest_ns > now_ns + self.window.future_ns:
            self.reset()
            self.counts["clock_steps_back"] += 1

    def on_source_lost(self, component: str, now_ns: int) -> None:
        """A percept source went away (its service's liveliness token is gone): every person's
        `component` ("faces" or "legs") is ungrounded now instead of when the fusion horizon runs
        out; the persons stay tracked on their other component (paper, section 4)."""
        name = {"faces": "face", "legs": "legs"}.get(component, component)
        for person in self.supervisor.persons.values():
            comp = person.component(name)
            if comp.grounded:
                comp.miss(now_ns)
        key = f"{component}_lost"
        self.counts[key] = self.counts.get(key, 0) + 1

    # ------------------------------------------------------------------ inputs
    def on_odometry(self, stamp_ns: int, pose: Pose2D) -> None:
        self._check_backwards(stamp_ns)
        self._last_scan_ns["odometry"] = max(stamp_ns, self._last_scan_ns.get("odometry", stamp_ns))
        self.poses.add(stamp_ns, pose)

    def on_pan_tilt(self, stamp_ns: int, state: PanTilt) -> None:
        self.pan_tilts.add(stamp_ns, state)

    def _check_backwards(self, stamp_ns: int) -> None:
        """A jump back in time larger than the reset threshold (a restarted replay, a clock step)
        resets every anchor and history instead of mixing two timelines."""
        newest = max(self._last_scan_ns.values(), default=None)
        if newest is not None and stamp_ns < newest - int(self.params.reset_after_backwards_s * NS_PER_S):
            self.reset()
            self.counts["time_resets"] += 1

    def reset(self) -> None:
        self.poses.clear()
        self.pan_tilts.clear()
        self.supervisor = Supervisor(self.params)
        self._last_scan_ns.clear()
        self.newest_ns = None

    def _accept_scan(self, source: str, stamp_ns: int) -> bool:
        """A scan of the same stamp again is a duplicate; one older than the last of its sensor is
        stale (small backward steps); both are counted and ignored."""
        self._check_backwards(stamp_ns)
        last = self._last_scan_ns.get(source)
        if last is not None and stamp_ns == last:
            self.counts["duplicate_scans"] += 1
            return False
        if last is not None and stamp_ns < last:
            self.counts["stale_scans"] += 1
            return False
        self._last_scan_ns[source] = stamp_ns
        return True

    def _pose_at(self, stamp_ns: int, pose: Pose2D | None) -> Pose2D:
        if pose is not None:
            return pose
        p = self.poses.at(stamp_ns)
        if p is None:
            self.counts["no_pose"] += 1
            return Pose2D(0.0, 0.0, 0.0)
        return p

    def on_legs(self, stamp_ns: int, percepts: Sequence[LegPercept], robot_pose: Pose2D | None = None) -> None:
        """Leg percepts of one scan (robot frame at stamp_ns); the pose defaults to the history's."""
        if self._accept_scan("legs", stamp_ns):
            self.supervisor.process_legs(stamp_ns, list(percepts), self._pose_at(stamp_ns, robot_pose))

    def on_faces(self, stamp_ns: int, percepts: Sequence[FacePercept], robot_pose: Pose2D | None = None,
                 pan_tilt: PanTilt | None = None) -> None:
        """Face percepts of one image (bearings relative to the robot, pan included), with the
        pan-tilt state at the image's time (from the history if not given)."""
        if self._accept_scan("faces", stamp_ns):
            pt = pan_tilt if pan_tilt is not None else self.pan_tilts.at(stamp_ns)
            self.supervisor.process_faces(stamp_ns, list(percepts), self._pose_at(stamp_ns, robot_pose), pt)

    def on_interest_command(self, stamp_ns: int, description: str, names: Sequence[str] = ()) -> None:
        """'follow <name>', 'follow the nearest person', 'tallest', 'anchor:<id>', 'none'; `names`:
        the enrolled names, to match a name regardless of case."""
        self.supervisor.command(stamp_ns, description, names)

    # ------------------------------------------------------------------ output
    def step(self, now_ns: int) -> AnchoringOutput:
        pose = self.poses.at(now_ns) or Pose2D(0.0, 0.0, 0.0)
        pan_tilt = self.pan_tilts.at(now_ns)
        views, request = self.supervisor.step(now_ns, pose, pan_tilt)
        sup = self.supervisor
        dropped = sum(pp.fusion.dropped_count for pp in sup.persons.values())
        rejected = sum(pp.fusion.rejected_count for pp in sup.persons.values())
        counters = dict(self.counts, anchors_created=sup.counters.anchors_created,
                        anchors_removed=sup.counters.anchors_removed, fusion_dropped=dropped,
                        fusion_rejected_late=rejected, assignment_fallbacks=sup.counters.assignment_fallbacks)
        return AnchoringOutput(now_ns, tuple(views),
                               AnchorOfInterestView(sup.aoi_id, sup.aoi_reason, sup.target_name, sup.search.active,
                                                    sup.wanted_name),
                               request, counters)
