"""The service runtime: one event loop per service between the transport and the service's handlers.

A service declares once what it reads and writes (`ServiceSpec(name, inputs={Topic: handler},
outputs=[Topic, ...])`). Transport threads only put raw payloads into one bounded queue per input:
sensor streams drop their oldest message when the service lags, commands are FIFO and never dropped
silently (a full command queue holds the transport thread up to `command_block_s`, then the command
is dropped and counted). A payload longer than its kind's maximum (anchorbot.common.codec.max_payload_bytes)
is counted as rejected on the transport thread and never queued. The loop thread decodes (anchorbot.common.codec; a `CodecError` is counted per key
and logged rate-limited, the service keeps running), calls the handler, runs the timers (`every`,
`after`), publishes Health, pings the systemd watchdog, and holds the service's liveliness token;
`watch_liveliness` hands other services' tokens coming and going to a handler in the loop.
SIGINT and SIGTERM stop it within a loop tick (<= 0.1 s) plus the shutdown (token, subscriptions).

Handlers get `(service, message)`; time comes from `service.clock` (the runtime is the shell that
reads the real clock; cores get it as an argument).

Simulated time: with `[runtime].clock = "sim"` (RuntimeOptions.clock) a Service built without an
explicit clock gets a `anchorbot.common.clock.BusClock`, and `start()` subscribes keys.SIM_CLOCK directly on
the transport (not through a queue, so the tick is set before the sensor data published after it
is handled): `service.now_ns()` and every stamp then follow the simulator. The services' timers
(`every`, `after`) run on the service clock: on the sim clock in simulated time (a timer due at
sim time t runs before tick t is acknowledged, so lockstep runs need no timer switched off), else on
`time.monotonic`; `timer_ns()` is that clock, for handlers that measure what their timers check.
The runtime's Health period and the systemd watchdog (`wall=True`) and heartbeat safety stay on
wall time in both modes.
On the sim clock sensor queues hold LOCKSTEP_SENSOR_DEPTH messages at least: a lockstep run must
not depend on whether a loaded machine made a queue drop a sample (the sim's gate bounds the backlog).
A service may also take SIM_CLOCK as an input of its own (queued like any sensor stream). And on
the sim clock all inputs and the ticks come through ONE subscription of the robot's keys: Zenoh
runs each subscriber's callback on a thread of its own, so with one subscription per key two
messages of one publisher (a tick and the scan after it, odometry and the leg percepts after it)
could be queued out of order; through one subscription they keep the order they were sent in.

The step barrier (lockstep, issue 13 item 2): on the sim clock the loop publishes a StepDone on
keys.STEP_DONE ("done with tick t": the newest tick, and per key the messages taken from each input
queue and published, cumulative) whenever a tick arrived or something was consumed or published
since the last one, once every input queue is empty, no handler or timer runs and every
`busy_while` check is false (a link with work on a thread of its own, e.g. the base's pan-tilt
link, which calls `wake()` when done). The simulator (common/step_barrier.py) advances only when
every lockstep service has acknowledged its tick and consumed everything published so far, so it
needs to know nothing of what any service publishes. Spontaneous work (timers) is acknowledged
the same way; a spec with lockstep_ack=False (the simulator itself) sends none.

Latency (issue 15): a service whose spec says `inline=True` (base, anchoring: short handlers on the
laser path) has a message that arrives while its loop is idle handled at once on the transport
thread, saving the hand-over to the loop thread (a wake-up and a GIL switch per hop). Handlers and
timers still run one at a time (the run lock) and in arrival order: whoever holds the run lock
takes the oldest queued message, so the outputs are those of the loop alone. Meanwhile another
message on the same key waits in the transport (a subscription delivers one at a time) instead
of queueing, so inline suits handlers of a millisecond or so, not vision's. Not on the sim clock
(lockstep keeps the one loop thread). After start-up the objects built so far are frozen out of the
garbage collector (gc.freeze): a full collection over them paused a handler by tens of ms.
"""
from __future__ import annotations

import collections
import gc
import heapq
import itertools
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from anchorbot.common import keys
from anchorbot.common.clock import BusClock, Clock, SystemClock
from anchorbot.common.clock_offset import ClockResponder
from anchorbot.common.codec import CodecError, decode, encode, max_payload_bytes
from anchorbot.common.keys import Topic
from anchorbot.common.messages import MAX_DETAIL, Health, Message, StepDone
from anchorbot.common.systemd_notifier import SystemdNotifier
from anchorbot.common.transport import Subscription, Token, Transport

log = logging.getLogger(__name__)

Handler = Callable[["Service", Any], None]
TimerFn = Callable[["Service"], object]

LOCKSTEP_SENSOR_DEPTH = 1024
MAX_WAIT_S = 0.1  # the loop wakes at least this often, so a stop request is seen quickly


class UndeclaredOutputError(RuntimeError):
    """A publish on a Topic the ServiceSpec does not list as an output."""


@dataclass(frozen=True)
class ServiceSpec:
    """What a service reads (Topic -> handler) and writes (Topics), declared once."""

    name: str
    inputs: Mapping[Topic, Handler] = field(default_factory=dict)
    outputs: Sequence[Topic] = ()
    inline: bool = False  # handle a message arriving while the loop is idle on the transport thread
    lockstep_ack: bool = True  # on the sim clock, acknowledge every tick through the step barrier

    def __post_init__(self) -> None:
        keys.liveliness("x", self.name)  # validates the name
        for topic in list(self.inputs) + list(self.outputs):
            if not isinstance(topic, Topic):
                raise TypeError(f"{self.name}: inputs and outputs must be Topics, got {topic!r}")
        for topic, handler in self.inputs.items():
            if not callable(handler):
                raise TypeError(f"{self.name}: handler for {topic.suffix} is not callable")


@dataclass(frozen=True)
class RuntimeOptions:
    """Runtime knobs (anchorbot.common.settings.RuntimeSection and LogSection carry them from the TOML file)."""

    health_period_s: float = 1.0
    sensor_queue_depth: int = 4
    command_queue_depth: int = 64
    command_block_s: float = 0.5
    reject_log_period_s: float = 5.0
    clock: str = "system"  # "sim": stamps from the simulator's sim/clock ticks (BusClock)

    @classmethod
    def from_settings(cls, settings: Any) -> "RuntimeOptions":
        rt, lg = settings.runtime, settings.log
        return cls(rt.health_period_s, rt.sensor_queue_depth, rt.command_queue_depth,
                   rt.command_block_s, lg.reject_log_period_s, getattr(rt, "clock", "system"))


def make_clock(options: "RuntimeOptions") -> Clock:
    """The clock a service stamps with: SystemClock, or a BusClock when options.clock == "sim"."""
    return BusClock() if options.clock == "sim" else SystemClock()


class _Inbox:
    """The bounded queue of one input key."""

    def __init__(self, topic: Topic, key: str, handler: Handler, depth: int):
        self.topic = topic
        self.key = key
        self.handler = handler
        self.depth = depth
        self.max_bytes = max_payload_bytes(topic.message)  # longer payloads are refused unqueued
        self.items: collections.deque[bytes] = collections.deque()
        self.seqs: collections.deque[int] = collections.deque()  # arrival order, parallel to items
        self.dropped = 0
        self.taken = 0  # messages this queue is done with: handled, rejected or dropped (StepDone)


class _Timer:
    def __init__(self, due_ns: int, period_ns: int | None, fn: TimerFn, name: str, wall: bool):
        self.due_ns = due_ns
        self.period_ns = period_ns
        self.fn = fn
        self.name = name
        self.wall = wall  # on time.monotonic even when the service's timers run in simulated time
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class _RateLimitedLog:
    """One warning per key and period; the suppressed ones are summarised in the next line."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = collections.defaultdict(int)

    def warn(self, key: str, text: str, now: float, total: int) -> None:
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._suppressed[key] += 1
            return
        more = self._suppressed.pop(key, 0)
        extra = f" (+{more} more since the last report)" if more else ""
        log.warning("rejected message on %s: %s%s [%d rejected on this key so far]", key, text, extra, total)
        self._last[key] = now


class Service:
    """Runs one ServiceSpec on a transport: queues, loop, timers, health, liveliness, signals."""

    def __init__(self, spec: ServiceSpec, transport: Transport, robot: str,
                 clock: Clock | None = None, options: RuntimeOptions | None = None,
                 notifier: SystemdNotifier | None = None):
        self.spec = spec
        self.transport = transport
        self.robot = robot
        self.options = options if options is not None else RuntimeOptions()
        self.clock: Clock = clock if clock is not None else make_clock(self.options)
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self.name = spec.name
        self.health_key = keys.health_status(robot, spec.name)
        self.liveliness_key = keys.liveliness(robot, spec.name)
        self._outputs = {t: t.key(robot) for t in spec.outputs}
        self._cond = threading.Condition()  # RLock inside: a signal handler may re-enter
        self._run_lock = threading.Lock()  # held while a handler or timer runs: one at a time
        self._inline = spec.inline and self.options.clock != "sim"
        self._loop_running = False  # inline handling only while run() loops (not for inject before)
        self._inboxes: list[_Inbox] = []
        for topic, handler in spec.inputs.items():
            depth = self.options.sensor_queue_depth if topic.sensor_stream else self.options.command_queue_depth
            if topic.sensor_stream and self.options.clock == "sim":
                depth = max(depth, LOCKSTEP_SENSOR_DEPTH)
            self._inboxes.append(_Inbox(topic, topic.key(robot), handler, depth))
        self._arrival = itertools.count()
        # due timers by clock: wall (time.monotonic_ns) and the service's (timer_ns)
        self._timers: dict[bool, list[tuple[int, int, _Timer]]] = {True: [], False: []}
        self._sim_timers = self.options.clock == "sim"  # the service's timers run in simulated time
        self._sim_started = False  # the first tick seen (simulated-time timers set before count from 0)
        self._timer_seq = itertools.count()
        self._stop = threading.Event()
        self._subs: list[Subscription] = []
        self._liveliness_watches: list[tuple[str, Callable[["Service", str, bool], None]]] = []
        self._token: Token | None = None
        self.handled: dict[str, int] = collections.defaultdict(int)
        self.rejected: dict[str, int] = collections.defaultdict(int)
        self.published: dict[str, int] = collections.defaultdict(int)
        self.errors = 0
        self._errors_at_last_health = 0
        self.state: str = "starting"
        self.detail = ""
        self.degraded = ""  # set by a handler: Health says "degraded" with this reason until cleared
        self._reject_log = _RateLimitedLog(self.options.reject_log_period_s)
        self.stopped_in_s: float | None = None
        self._stop_requested_at: float | None = None
        # the step barrier (module docstring): acknowledge ticks on the sim clock
        self._acks = self.options.clock == "sim" and spec.lockstep_ack
        self._ack_due = self._acks  # something to acknowledge (a first StepDone at start)
        self._ack_key = keys.STEP_DONE.key(robot)
        self._busy_checks: list[Callable[[], bool]] = []
        self._wakes = 0  # wake() calls: the loop does not sleep through one that came after its check
        self.incarnation = os.getpid()

    # ------------------------------------------------------------------ what handlers use

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def publish(self, topic: Topic, msg: Message) -> None:
        """Encode and publish `msg` on a declared output Topic (thread-safe)."""
        key = self._outputs.get(topic)
        if key is None:
            raise UndeclaredOutputError(
                f"service {self.name!r} publishes on {topic.suffix!r}, which its ServiceSpec does not "
                f"declare as an output (outputs: {[t.suffix for t in self.spec.outputs]})")
        if not isinstance(msg, topic.message):
            raise TypeError(f"{topic.suffix} carries {topic.message.__name__}, got {type(msg).__name__}")
        self.transport.publish(key, encode(msg))
        with self._cond:
            self.published[key] += 1
            self._ack_due = self._acks

    def reject(self, key: str, reason: str) -> None:
        """Count a message the handler found unusable (e.g. a scan with impossible geometry)."""
        self.rejected[key] += 1
        self._reject_log.warn(key, reason, time.monotonic(), self.rejected[key])

    def timer_ns(self) -> int:
        """What the service's timers measure (module docstring): simulated time on the sim clock, else
        the service clock's monotonic reading (time.monotonic for the system and bus clocks)."""
        return self.clock.now_ns() if self._sim_timers else self.clock.monotonic_ns()

    def _due_base_ns(self, wall: bool) -> int:
        """Now on a timer's clock; simulated-time timers set before the first tick count from 0 and
        are moved to the first tick's time once it is seen (_sim_time_known)."""
        if wall or not self._sim_timers:
            return time.monotonic_ns()
        return self.clock.now_ns() if self._sim_started else 0

    def _sim_time_known(self) -> bool:
        """Simulated-time timers: once the first tick is seen, move the ones set before it (from 0)."""
        if self._sim_started:
            return True
        if getattr(self.clock, "ticks", 1) == 0:
            return False  # a BusClock before its first tick: no sim time yet, no timer due
        with self._cond:
            if not self._sim_started:
                start = self.clock.now_ns()
                self._timers[False] = [(due + start, seq, t) for due, seq, t in self._timers[False]]
                for _, _, t in self._timers[False]:
                    t.due_ns += start
                heapq.heapify(self._timers[False])
                self._sim_started = True
        return True

    def every(self, period_s: float, fn: TimerFn, name: str = "", first_in_s: float | None = None,
              wall: bool = False) -> _Timer:
        """Call fn(service) every period_s seconds in the loop (first after first_in_s, default one
        period), on the service clock (timer_ns; wall=True: always wall time)."""
        if not period_s > 0:
            raise ValueError(f"timer period must be > 0 s, got {period_s}")
        delay = period_s if first_in_s is None else first_in_s
        with self._cond:  # the base and the push at once (the first tick may move the heap meanwhile)
            return self._schedule(_Timer(self._due_base_ns(wall) + int(delay * 1e9), max(int(period_s * 1e9), 1),
                                         fn, name or getattr(fn, "__name__", "timer"), wall))

    def after(self, delay_s: float, fn: TimerFn, name: str = "", wall: bool = False) -> _Timer:
        """Call fn(service) once, delay_s seconds from now on the service clock, in the loop."""
        with self._cond:
            return self._schedule(_Timer(self._due_base_ns(wall) + int(max(delay_s, 0.0) * 1e9), None, fn,
                                         name or getattr(fn, "__name__", "once"), wall))

    def watch_liveliness(self, key_expr: str, fn: Callable[["Service", str, bool], None]) -> None:
        """Call fn(service, key, alive) in the loop when a liveliness token matching key_expr
        appears or goes (another service started or died); subscribed by start(), with history."""
        self._liveliness_watches.append((key_expr, fn))
        if self.state != "starting":
            self._subs.append(self._subscribe_liveliness(key_expr, fn))

    def _subscribe_liveliness(self, key_expr: str, fn: Callable[["Service", str, bool], None]) -> Subscription:
        def on_token(key: str, alive: bool) -> None:  # transport thread: hand over to the loop
            if not self._stop.is_set():
                self.after(0.0, lambda s: fn(s, key, alive), name=f"liveliness {key}")
        return self.transport.subscribe_liveliness(key_expr, on_token, history=True)

    def busy_while(self, check: Callable[[], bool]) -> None:
        """Step barrier: no StepDone while check() is true (work of this service on another thread,
        whose publications must be counted before the tick is acknowledged); call wake() when done."""
        self._busy_checks.append(check)

    def wake(self) -> None:
        """Thread-safe: work on another thread finished; the loop acknowledges the tick once idle."""
        with self._cond:
            self._ack_due = self._acks
            self._wakes += 1
            self._cond.notify_all()

    def stop(self) -> None:
        """Ask the loop to finish (thread-safe and safe in a signal handler)."""
        self._stop.set()
        try:
            with self._cond:
                self._cond.notify_all()
        except RuntimeError:
            pass

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # ------------------------------------------------------------------ counters

    @property
    def dropped(self) -> dict[str, int]:
        with self._cond:
            return {i.key: i.dropped for i in self._inboxes if i.dropped}

    def queue_lengths(self) -> dict[str, int]:
        with self._cond:
            return {i.key: len(i.items) for i in self._inboxes}

    def health(self) -> Health:
        degraded = self.errors > self._errors_at_last_health or bool(self.degraded)
        state = self.state if self.state != "running" or not degraded else "degraded"
        detail = f"{self.degraded}; {self.detail}" if self.degraded and self.detail else (self.degraded or self.detail)
        if len(detail) > MAX_DETAIL:
            detail = detail[:MAX_DETAIL - 3] + "..."
        return Health(stamp_ns=self.clock.now_ns(), service=self.name, state=state,
                      handled=dict(self.handled), rejected=dict(self.rejected), dropped=self.dropped,
                      queued=self.queue_lengths(), detail=detail)

    def publish_health(self) -> None:
        msg = self.health()
        self._errors_at_last_health = self.errors
        try:
            self.transport.publish(self.health_key, encode(msg))
        except Exception as exc:  # a closed transport at shutdown must not mask the real problem
            log.debug("health publish failed: %s", exc)

    # ------------------------------------------------------------------ receiving

    def _on_payload(self, inbox: _Inbox, payload: bytes) -> None:
        """Transport thread: queue the raw payload according to the Topic's policy; one longer
        than its kind's maximum is counted as rejected here, never queued nor decoded."""
        with self._cond:
            if self._stop.is_set():
                return
            if len(payload) > inbox.max_bytes:
                self.rejected[inbox.key] += 1
                inbox.taken += 1
                self._ack_due = self._acks
                self._reject_log.warn(inbox.key, f"payload of {len(payload)} bytes, a {inbox.topic.message.kind} "
                                                 f"has at most {inbox.max_bytes}", time.monotonic(),
                                      self.rejected[inbox.key])
                return
            if inbox.topic.sensor_stream:
                if len(inbox.items) >= inbox.depth:
                    inbox.items.popleft()
                    inbox.seqs.popleft()
                    inbox.dropped += 1
                    inbox.taken += 1
            elif len(inbox.items) >= inbox.depth:
                deadline = time.monotonic() + self.options.command_block_s
                while len(inbox.items) >= inbox.depth and not self._stop.is_set():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
                if len(inbox.items) >= inbox.depth:
                    inbox.dropped += 1
                    inbox.taken += 1
                    self._ack_due = self._acks
                    log.error("command queue of %s full for %.2f s: command dropped (%d so far)",
                              inbox.key, self.options.command_block_s, inbox.dropped)
                    return
            inbox.items.append(payload)
            inbox.seqs.append(next(self._arrival))
            if not (self._inline and self._loop_running):
                self._cond.notify_all()
                return
        if self._run_lock.acquire(blocking=False):  # the loop is idle: handle it here, now
            try:
                self._process_queued()
            finally:
                self._run_lock.release()
        with self._cond:
            if any(i.seqs for i in self._inboxes):  # not handled here (busy or stopping): the loop's
                self._cond.notify_all()

    def _process_queued(self, limit: int | None = None) -> int:
        """Handle queued messages, oldest first, until none is left (or `limit`); the caller holds
        the run lock, so no handler or timer runs meanwhile. Returns how many were handled."""
        n = 0
        while limit is None or n < limit:
            with self._cond:
                item = None if self._stop.is_set() else self._pop()
            if item is None:
                break
            self._process(*item)
            n += 1
        return n

    def inject(self, topic: Topic, payload: bytes) -> None:
        """Queue a payload as if it had arrived on `topic` (tests, in-process feeders)."""
        for inbox in self._inboxes:
            if inbox.topic == topic:
                self._on_payload(inbox, payload)
                return
        raise KeyError(f"{topic.suffix} is not an input of {self.name}")

    def _pop(self) -> tuple[_Inbox, bytes] | None:
        """The oldest queued message over all inputs: handled in arrival order, so a replay of the
        same stream gives the same outputs even when the loop falls behind."""
        best: _Inbox | None = None
        for inbox in self._inboxes:
            if inbox.seqs and (best is None or inbox.seqs[0] < best.seqs[0]):
                best = inbox
        if best is None:
            return None
        best.seqs.popleft()
        payload = best.items.popleft()
        best.taken += 1  # counted as done once handled: the loop acknowledges only when idle
        self._ack_due = self._acks
        if not best.topic.sensor_stream:
            self._cond.notify_all()  # a transport thread may wait for room
        return best, payload

    def _process(self, inbox: _Inbox, payload: bytes) -> None:
        try:
            msg = decode(payload, inbox.topic.message, key=inbox.key)
        except CodecError as exc:
            self.reject(inbox.key, exc.reason)
            return
        rejected_before = self.rejected[inbox.key]
        try:
            inbox.handler(self, msg)
        except Exception as exc:
            self.errors += 1
            self.rejected[inbox.key] += 1
            if self.errors <= 3:  # the first ones with a traceback, then rate-limited lines
                log.exception("handler for %s raised %s; message skipped", inbox.key, type(exc).__name__)
            else:
                self._reject_log.warn(inbox.key, f"handler raised {type(exc).__name__}: {exc}",
                                      time.monotonic(), self.rejected[inbox.key])
            return
        if self.rejected[inbox.key] == rejected_before:  # a handler that rejected it did not handle it
            self.handled[inbox.key] += 1

    # ------------------------------------------------------------------ timers

    def _schedule(self, timer: _Timer) -> _Timer:
        with self._cond:
            heapq.heappush(self._timers[timer.wall or not self._sim_timers],
                           (timer.due_ns, next(self._timer_seq), timer))
            self._cond.notify_all()
        return timer

    def _run_due_timers(self) -> int:
        """Run the timers due now, wall ones first; returns the service clock's reading they ran at
        (a lockstep acknowledgement is of that time: its timers have run)."""
        if self._sim_timers:
            self._sim_time_known()  # before the first tick sim time is 0: only timers due at 0 run
        service_now = self._due_base_ns(False)
        for wall, now in ((True, time.monotonic_ns()), (False, service_now)):
            if wall is False and not self._sim_timers:
                break  # one clock: all timers are in the wall heap
            heap = self._timers[wall]
            while True:
                with self._cond:
                    if not heap or heap[0][0] > now:
                        break
                    _, _, timer = heapq.heappop(heap)
                if timer.cancelled:
                    continue
                try:
                    timer.fn(self)
                except Exception:
                    self.errors += 1
                    log.exception("timer %s raised", timer.name)
                if timer.period_ns is not None and not timer.cancelled:
                    timer.due_ns += timer.period_ns
                    if timer.due_ns < now:  # fell behind: skip the missed ticks rather than bursting
                        timer.due_ns = now + timer.period_ns
                    self._schedule(timer)
                if self._stop.is_set():
                    return service_now
        return service_now

    def _wait_s(self) -> float:
        """How long the loop may sleep: until the next wall timer (simulated-time timers become due
        with a tick, which wakes the loop)."""
        heap = self._timers[True]
        if heap:
            return min(max((heap[0][0] - time.monotonic_ns()) * 1e-9, 0.0), MAX_WAIT_S)
        return MAX_WAIT_S

    # ------------------------------------------------------------------ the loop

    def start(self) -> None:
        """Declare subscriptions, the liveliness token and the runtime timers (called by run())."""
        if self.options.clock == "sim":
            self._subs.append(self._subscribe_ordered())
        else:
            if isinstance(self.clock, BusClock):
                self._subs.append(follow_sim_clock(self.transport, self.robot, self.clock))
            for inbox in self._inboxes:
                self._subs.append(self.transport.subscribe(
                    inbox.key, lambda key, payload, _i=inbox: self._on_payload(_i, payload)))  # type: ignore[misc]
        self._token = self.transport.declare_liveliness(self.liveliness_key)
        for key_expr, fn in self._liveliness_watches:
            self._subs.append(self._subscribe_liveliness(key_expr, fn))
        self._clock_responder = ClockResponder.attach(self)  # every service answers clock-offset pings
        self.every(self.options.health_period_s, lambda s: s.publish_health(), name="health", first_in_s=0.0,
                   wall=True)
        if self.notifier.watchdog_interval_s:
            self.every(self.notifier.watchdog_interval_s, lambda s: s.notifier.watchdog(), name="watchdog",
                       first_in_s=0.0, wall=True)
        self.state = "running"
        self.notifier.ready(f"{self.name} running")
        log.info("service %s running on robot %s: inputs %s, outputs %s", self.name, self.robot,
                 [i.key for i in self._inboxes], sorted(self._outputs.values()))

    def _subscribe_ordered(self) -> Subscription:
        """Sim clock: one subscription of all the robot's keys, ticks and inputs in sending order."""
        by_key = {i.key: i for i in self._inboxes}
        tick_key = keys.SIM_CLOCK.key(self.robot)
        bus_clock = self.clock if isinstance(self.clock, BusClock) else None

        def on_any(key: str, payload: bytes) -> None:
            if key == tick_key and bus_clock is not None:
                try:
                    bus_clock.set_ns(decode(payload, keys.SIM_CLOCK.message, key=key).stamp_ns)
                except CodecError as exc:
                    log.warning("bad sim clock tick on %s: %s", key, exc.reason)
                if self._acks and key not in by_key:  # a tick to acknowledge (an input: once handled)
                    self.wake()
            inbox = by_key.get(key)
            if inbox is not None:
                self._on_payload(inbox, payload)

        if bus_clock is not None:
            log.info("stamping with the simulator's clock from %s", tick_key)
        return self.transport.subscribe(keys.robot_prefix(self.robot) + "/**", on_any)

    def run(self, install_signals: bool = True) -> int:
        """Run until stop(), SIGINT or SIGTERM; return 0. Only the main thread installs signal handlers."""
        previous: dict[int, Any] = {}
        process_main = install_signals and threading.current_thread() is threading.main_thread()
        if process_main:
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, self._on_signal)
        try:
            self.start()
            if process_main:  # the service's process (not a test running services in threads)
                gc.collect()
                gc.freeze()  # start-up objects out of every later collection (module docstring)
            self._loop_running = True
            while not self._stop.is_set():
                wakes = self._wakes
                with self._run_lock:
                    timers_at = self._run_due_timers()
                if self._acks:
                    self._acknowledge(timers_at)
                with self._cond:
                    if not self._stop.is_set() and not any(i.seqs for i in self._inboxes) and wakes == self._wakes:
                        self._cond.wait(self._wait_s())
                with self._run_lock:
                    self._process_queued(limit=1)
        finally:
            self._loop_running = False
            self._shutdown()
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        return 0

    def _acknowledge(self, stamp_ns: int) -> None:
        """Step barrier: publish StepDone for tick stamp_ns (the sim time the due timers ran at) if
        something happened since the last one and the service is idle: every input queue empty, no
        handler or timer running (the caller is the loop thread between them), no busy_while check
        true (module docstring)."""
        if not self._ack_due or any(check() for check in self._busy_checks):
            return  # a busy link calls wake() when done
        with self._cond:
            if not self._ack_due or self._stop.is_set() or any(i.seqs for i in self._inboxes):
                return
            if self.clock.now_ns() != stamp_ns:  # a tick came after the timers ran: run them first
                return
            self._ack_due = False
            prefix = keys.robot_prefix(self.robot) + "/"
            msg = StepDone(stamp_ns=stamp_ns, service=self.name, incarnation=self.incarnation,
                           consumed={i.topic.suffix: i.taken for i in self._inboxes},
                           published={k[len(prefix):]: n for k, n in self.published.items()})
        try:
            self.transport.publish(self._ack_key, encode(msg))
        except Exception as exc:  # a closed transport at shutdown
            log.debug("step acknowledgement failed: %s", exc)

    def _on_signal(self, signum: int, frame: Any) -> None:
        """SIGINT / SIGTERM: stop, once. A second signal can arrive while the first one's handler is
        inside threading.Event.set(), whose lock is not re-entrant: handling it again deadlocked the
        process (a base that got four SIGTERMs from its dead parent in 7 ms never stopped)."""
        if self._stop_requested_at is not None:
            return
        self._stop_requested_at = time.monotonic()
        log.info("service %s: %s, stopping", self.name, signal.Signals(signum).name)
        self.stop()

    def _shutdown(self) -> None:
        t0 = self._stop_requested_at or time.monotonic()
        self.stop()  # also wakes transport threads waiting for room in a command queue
        with self._run_lock:  # a handler running inline on a transport thread finishes first
            pass
        self.state = "stopping"
        self.notifier.stopping(f"{self.name} stopping")
        self.publish_health()
        for sub in self._subs:
            sub.close()
        if getattr(self, "_clock_responder", None) is not None:
            self._clock_responder.close()
        if self._token is not None:
            self._token.close()
        with self._cond:
            left = {i.key: len(i.items) for i in self._inboxes if i.items}
            for i in self._inboxes:
                i.items.clear()
                i.seqs.clear()
            self._cond.notify_all()
        self.stopped_in_s = time.monotonic() - t0
        log.info("service %s stopped in %.3f s; handled %s, rejected %s, dropped %s%s", self.name,
                 self.stopped_in_s, dict(self.handled), dict(self.rejected), self.dropped,
                 f", discarded queued {left}" if left else "")


def follow_sim_clock(transport: Transport, robot: str, clock: BusClock) -> Subscription:
    """Subscribe keys.SIM_CLOCK and set `clock` from every tick (on the transport thread)."""
    key = keys.SIM_CLOCK.key(robot)

    def on_tick(k: str, payload: bytes) -> None:
        try:
            clock.set_ns(decode(payload, keys.SIM_CLOCK.message, key=k).stamp_ns)
        except CodecError as exc:
            log.warning("bad sim clock tick on %s: %s", k, exc.reason)

    log.info("stamping with the simulator's clock from %s", key)
    return transport.subscribe(key, on_tick)


def configure_logging(level: str = "INFO") -> None:
    """One log format for every service (stderr, journald adds the time)."""
    logging.basicConfig(level=getattr(logging, level, logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
