"""The anchoring service: the thin shell around AnchoringCore (paper 4-6).

Inputs: leg percepts, face percepts, odometry, pan-tilt state, interest commands (the operator's
as queries with replies, common/operator_query.py: accepted, refused and why, then done when the
description is bound to an anchor, or failed; recorded ones as publications). Outputs: all
person anchors, the anchor of interest and pan-tilt commands. The core steps at the acquisition
time of each percept message, so replaying the same inputs gives the same outputs; a timer steps
it on the wall clock only while no percept arrives (a dead sensor must unground the persons); in
lockstep that timer and its idle time are in simulated time (the runtime's timer clock), so it
steps only when no percept came for idle_step_s of sim time, the same on every run.

Time that cannot be poisoned (issue 15): a stamp outside [now - fusion horizon, now +
stamp_tolerance_s] of this computer's clock (face stamps after vision's measured offset) is
rejected, counted on its key, and Health says degraded with the reason for stamp_degraded_s; the
core steps at the newest admitted stamp and starts afresh when the clock stepped back behind it
(services/anchoring/stamp_window.py). [anchoring].stamp_window = false for replays of old stamps.
Vision's and the base's liveliness tokens are watched: when one goes, that component of every
person is ungrounded at once (AnchoringCore.on_source_lost) and the persons stay on the other.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import typing

import msgpack
from pydantic import create_model

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.clock_offset import ClockProbe
from anchorbot.common.operator_query import Ticket, answer_commands
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.settings import Section
from anchorbot.services.anchoring import message_mapping as mm
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.description import description_refusal, parse_description
from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.stamp_window import StampWindow

log = logging.getLogger(__name__)

NAME = "anchoring"

GEOMETRY_PARAMETERS = ("camera_height_m",)  # the robot's body: [robot.geometry], not [anchoring]

AnchoringSection = create_model(  # type: ignore[call-overload]  # [anchoring] in the TOML file: every AnchoringParameters field
    "AnchoringSection", __base__=Section,
    idle_step_s=(float, 0.5),
    clock_probe_period_s=(float, 1.0),  # ping the other services' clocks (anchorbot.common.clock_offset)
    clock_correction=(bool, True),      # shift face stamps by vision's measured clock offset
    clock_deadband_s=(float, 0.002),    # ...only when it exceeds this (on one clock the estimate is noise)
    stamp_window=(bool, True),          # reject stamps outside [now - fusion horizon, now + tolerance]
    stamp_tolerance_s=(float, 0.5),     # ...how far ahead of this computer's clock a stamp may be
    stamp_degraded_s=(float, 5.0),      # Health says degraded this long after a rejected stamp
    **{f.name: (typing.get_type_hints(AnchoringParameters)[f.name], f.default)
       for f in dataclasses.fields(AnchoringParameters) if f.name not in GEOMETRY_PARAMETERS},
)


def parameters_from_section(section, geometry: RobotGeometry = PAPER_ROBOT) -> AnchoringParameters:
    """The core's parameters: [anchoring] plus the robot's camera height ([robot.geometry])."""
    values = section.model_dump()
    for shell_only in ("idle_step_s", "clock_probe_period_s", "clock_correction", "clock_deadband_s",
                       "stamp_window", "stamp_tolerance_s", "stamp_degraded_s"):
        values.pop(shell_only)
    return AnchoringParameters(**values, camera_height_m=geometry.camera_height_m)


class AnchoringService:
    """Feeds messages to the core and publishes what each step returns."""

    OUTPUTS = (keys.PERSON_ANCHORS, keys.ANCHOR_OF_INTEREST, keys.PAN_TILT_COMMAND)
    SOURCES = {"vision": "faces", "base": "legs"}  # service -> the component its percepts ground
    SOURCE_OF = {c: s for s, c in SOURCES.items()}  # component -> the service whose percepts ground it

    def __init__(self, params: AnchoringParameters, idle_step_s: float = 0.5, window: StampWindow | None = None):
        self.core = AnchoringCore(params, window)
        self.idle_step_s = idle_step_s
        self._degraded_since_ns = 0  # receiving clock at the last rejected stamp
        self._idle_since_mono_ns: int | None = None
        self.clock_probe: ClockProbe | None = None  # set by build(); reports offsets in Health
        self.clock_correction = True
        self.clock_deadband_ns = 2_000_000
        self.alive: dict[str, bool] = {}  # percept sources by liveliness token (watch_liveliness)
        self.known_names: set[str] = set()  # enrolled names, from the faces' identity scores
        self.follow: tuple[Ticket, str, int] | None = None  # the follow command awaiting its anchor, deadline
        self.follow_reply_s = 15.0  # ...after which it is answered "failed" (the search goes on)
        self.names_query_s = 1.0  # how long to wait for vision's enrolled names

    def spec(self) -> ServiceSpec:
        return ServiceSpec(NAME, inputs={
            keys.LEG_PERCEPTS: self.on_legs,
            keys.FACE_PERCEPTS: self.on_faces,
            keys.ODOMETRY: self.on_odometry,
            keys.PAN_TILT_STATE: self.on_pan_tilt,
            keys.INTEREST_COMMAND: self.on_interest,
        }, outputs=self.OUTPUTS, inline=True)  # short handlers: no hand-over to the loop (issue 15)

    @property
    def latest_ns(self) -> int:
        """The newest acquisition time admitted on any input (0 before the first)."""
        return self.core.newest_ns or 0

    # ------------------------------------------------------------------ inputs
    def _admit(self, service: Service, topic, source: str, stamp_ns: int, percept: bool = True) -> bool:
        """The stamp window on the receiving clock: a stamp outside it is rejected, counted on
        its key, and Health says degraded with the reason for stamp_degraded_s (receiving clock)."""
        reason = self.core.admit(source, stamp_ns, service.clock.now_ns(), percept)
        if reason is None:
            return True
        service.degraded = f"{source} {reason}"
        self._degraded_since_ns = service.clock.now_ns()
        service.reject(topic.key(service.robot), f"{source}: {reason}")  # last: tests wait on the count
        return False

    def on_odometry(self, service: Service, msg: m.Odometry) -> None:
        if self._admit(service, keys.ODOMETRY, "odometry", msg.stamp_ns, percept=False):
            self.core.on_odometry(*mm.pose_from_odometry(msg))

    def on_pan_tilt(self, service: Service, msg: m.PanTiltState) -> None:
        if self._admit(service, keys.PAN_TILT_STATE, "pan_tilt", msg.stamp_ns, percept=False):
            self.core.on_pan_tilt(*mm.pan_tilt_from_state(msg))

    def _source_gone(self, service: Service, topic, component: str) -> bool:
        """A percept still in flight from a source whose liveliness token is gone must not ground
        again the component that the token's loss ungrounded (on_liveliness): refused and counted,
        until the token is back."""
        source = self.SOURCE_OF[component]
        if self.alive.get(source) is not False:
            return False
        service.reject(topic.key(service.robot), f"{component}: {source}'s liveliness token is gone")
        return True

    def on_legs(self, service: Service, msg: m.LegPercepts) -> None:
        if self._source_gone(service, keys.LEG_PERCEPTS, "legs"):
            return
        if not self._admit(service, keys.LEG_PERCEPTS, "legs", msg.stamp_ns):
            return
        self.core.on_legs(*mm.legs_from_message(msg))
        self._step(service)

    def on_faces(self, service: Service, msg: m.FacePercepts) -> None:
        if self._source_gone(service, keys.FACE_PERCEPTS, "faces"):
            return
        if self.clock_probe is not None and self.clock_correction:  # vision's clock -> ours
            offset = round(self.clock_probe.offset_ns("vision"))
            if abs(offset) > self.clock_deadband_ns:
                msg = msg.model_copy(update={"stamp_ns": max(msg.stamp_ns - offset, 0)})
        if not self._admit(service, keys.FACE_PERCEPTS, "faces", msg.stamp_ns):
            return
        self.known_names.update(s.name for f in msg.percepts for s in f.identity if s.name != "unknown")
        stamp, faces, pan_tilt = mm.faces_from_message(msg, self.core.pan_tilts.latest())
        self.core.on_faces(stamp, faces, pan_tilt=pan_tilt)
        self._step(service)

    def on_interest(self, service: Service, msg: m.InterestCommand, ticket: Ticket | None = None) -> None:
        """An operator's command; its stamp (another computer's clock) counts only inside the window.
        A description that is not understood, names nobody enrolled (the names seen in faces, else
        asked of vision: keys.enrolled_people) or an anchor that does not exist is refused with the
        reason; an accepted one is answered `done` once an anchor is bound to it."""
        ticket = ticket or Ticket(service, keys.INTEREST_COMMAND.key(service.robot))
        log.info("interest command from %r: %r", msg.operator, msg.description)
        name = parse_description(msg.description).name if msg.description.strip() else None
        if name is None or name in {n.lower() for n in self.known_names}:
            self._decide_interest(service, msg, ticket, None)
            return
        answers: list[list[str]] = []

        def on_names(payload: bytes) -> None:
            try:
                answers.append([str(n) for n in msgpack.unpackb(payload, raw=False)["names"]])
            except Exception:
                pass
        pending = service.transport.get(keys.enrolled_people(service.robot), b"", on_names, self.names_query_s)
        if pending.done:  # nobody answers (in-process runs): decide now, in order
            self._decide_interest(service, msg, ticket, answers[0] if answers else None)
            return

        def wait() -> None:  # vision answers on a transport thread: decide in the loop
            pending.wait(self.names_query_s + 0.5)
            service.after(0.0, lambda sv: self._decide_interest(sv, msg, ticket, answers[0] if answers else None),
                          name="interest after names")
        threading.Thread(target=wait, name="enrolled-names", daemon=True).start()

    def _decide_interest(self, service: Service, msg: m.InterestCommand, ticket: Ticket,
                         vision_names: list[str] | None) -> None:
        no_source = vision_names is None and not self.known_names  # nobody can say who is enrolled
        refusal = description_refusal(msg.description, None if no_source else self.known_names | set(vision_names or ()),
                                      set(self.core.supervisor.persons))
        name = parse_description(msg.description).name if refusal is None and no_source else None
        if name is not None:
            refusal = (f"cannot follow {name!r} by name: no enrolled face seen yet and vision does not say who "
                       f"is enrolled (is vision running?)")
        if refusal is not None:
            ticket.refuse(refusal)
            return
        if self.follow is not None:
            self.follow[0].fail(f"superseded by {msg.description!r}")
        now = service.clock.now_ns()
        self.core.observe_clock(now)
        stamp = self.core.newest_ns if self.core.newest_ns is not None else now
        if self.core.window.reason(msg.stamp_ns, now) is None:
            stamp = max(stamp, msg.stamp_ns)
        self.core.on_interest_command(stamp, msg.description, sorted(self.known_names | set(vision_names or ())))
        if parse_description(msg.description).clear:
            self.follow = None
            ticket.accept(f"following nobody ({msg.description!r})")
            ticket.done("following nobody: the robot stops")
        else:
            ticket.accept(f"looking for {msg.description!r}")
            self.follow = (ticket, msg.description, service.clock.monotonic_ns() + int(self.follow_reply_s * 1e9))
        self._step(service, stamp)

    def _answer_follow(self, service: Service) -> None:
        """The follow command's final answer: bound to an anchor, the search given up, or no match in time."""
        if self.follow is None:
            return
        ticket, text, deadline_ns = self.follow
        sup = self.core.supervisor
        if not ticket.open:
            self.follow = None
        elif sup.aoi_id is not None and sup.pending is None and not sup.search.active:
            ticket.done(f"following anchor {sup.aoi_id} ({sup.aoi_reason})", anchor_id=sup.aoi_id)
            self.follow = None
        elif sup.aoi_id is None and sup.pending is None and not sup.search.active:
            ticket.fail(f"nobody matching {text!r} found ({sup.aoi_reason or 'no match'})")
            self.follow = None
        elif service.clock.monotonic_ns() > deadline_ns:
            ticket.fail(f"nobody matching {text!r} found within {self.follow_reply_s:g} s; still looking "
                        f"({sup.aoi_reason or 'search'}); 'anchorbot follow none' stops")
            self.follow = None

    def on_liveliness(self, service: Service, key: str, alive: bool) -> None:
        """A percept source's token came or went: when vision dies its faces are ungrounded at once
        (not when the fusion horizon runs out), the persons stay tracked on legs (issue 11, item 4)."""
        source = key.rsplit("/", 1)[-1]
        was = self.alive.get(source)
        self.alive[source] = alive
        component = self.SOURCES.get(source)
        if alive or component is None or was is False:
            return
        now = self.latest_ns or service.clock.now_ns()
        log.warning("%s's liveliness token is gone: %s components ungrounded", source, component)
        self.core.on_source_lost(component, now)
        if service.options.clock != "sim":  # lockstep: the next step shows it (a token goes at a wall-clock moment)
            self._publish(service, self.core.step(now))

    # ------------------------------------------------------------------ outputs
    def _step(self, service: Service, stamp_ns: int | None = None) -> None:
        """Step the core at the newest admitted stamp (or `stamp_ns` before the first)."""
        self._idle_since_mono_ns = service.timer_ns()  # the idle timer's clock (sim time in lockstep)
        at = self.core.newest_ns if self.core.newest_ns is not None else (stamp_ns or 0)
        self._publish(service, self.core.step(at))

    def _publish(self, service: Service, out) -> None:
        if len(out.persons) > m.MAX_ANCHORS:  # the message's bound: the nearest ones, the one of interest first
            keep = sorted(out.persons, key=lambda v: (v.anchor_id != out.interest.anchor_id, v.distance_m))
            out = dataclasses.replace(out, persons=tuple(keep[:m.MAX_ANCHORS]),
                                      counters=dict(out.counters, anchors_not_published=len(keep) - m.MAX_ANCHORS))
        # the pan-tilt command first: whoever has the anchor of interest of a step (the lockstep
        # sim) has also heard that step's pan-tilt command, if any (one publisher: in order)
        if out.pan_tilt_request is not None:
            service.publish(keys.PAN_TILT_COMMAND, mm.pan_tilt_command(out.pan_tilt_request, out.stamp_ns))
        service.publish(keys.PERSON_ANCHORS, mm.anchors_message(out))
        service.publish(keys.ANCHOR_OF_INTEREST, mm.interest_message(out))
        service.detail = ", ".join(f"{k}={v}" for k, v in sorted(out.counters.items()) if v)
        if service.degraded and not 0 <= service.clock.now_ns() - self._degraded_since_ns \
                < self.core.window.degraded_for_s * 1e9:  # (or the clock stepped back)
            service.degraded = ""
        if self.clock_probe is not None and (clock := self.clock_probe.summary()):
            service.detail = f"{service.detail}, {clock}" if service.detail else clock
        self._answer_follow(service)

    def idle_step(self, service: Service) -> None:
        """No percept for idle_step_s: step on the wall clock so stale persons unground and go."""
        mono = service.timer_ns()
        if self._idle_since_mono_ns is None or mono - self._idle_since_mono_ns < self.idle_step_s * 1e9:
            return
        now = service.clock.now_ns()
        self.core.observe_clock(now)  # a clock stepped back while idle: start afresh
        self._publish(service, self.core.step(max(now, self.latest_ns)))


def build(settings, transport, clock=None) -> Service:
    """Composition: settings -> core -> runtime Service (not yet running)."""
    from anchorbot.common.runtime import RuntimeOptions
    section = settings.anchoring
    params = parameters_from_section(section, settings.robot.geometry)
    window = (StampWindow(params.fusion_horizon_s, section.stamp_tolerance_s, section.stamp_degraded_s)
              if section.stamp_window else StampWindow(float("inf"), float("inf"), section.stamp_degraded_s))
    shell = AnchoringService(params, section.idle_step_s, window)
    service = Service(shell.spec(), transport, settings.robot.name, clock=clock,
                      options=RuntimeOptions.from_settings(settings))
    service.every(section.idle_step_s / 2, shell.idle_step, name="idle-step")
    shell.clock_probe = ClockProbe.attach(service, section.clock_probe_period_s)
    answer_commands(service, keys.INTEREST_COMMAND, shell.on_interest)  # the operator's queries
    for source in shell.SOURCES:
        service.watch_liveliness(keys.liveliness(settings.robot.name, source), shell.on_liveliness)
    # on the sim clock every service stamps with the same ticks: a measured "offset" would only be
    # the ticks that passed during a ping, and shifting face stamps by it would make runs differ
    shell.clock_correction = section.clock_correction and service.options.clock != "sim"
    shell.clock_deadband_ns = int(section.clock_deadband_s * 1e9)
    service.shell = shell  # type: ignore[attr-defined]
    return service
