"""The lockstep step barrier, the simulator's side (issue 13 item 2): it advances when every lockstep
service has acknowledged "done with tick t" and everything published so far has been consumed.

Each service on the sim clock publishes a StepDone whenever it is idle after a tick or after
consuming or publishing something (common/runtime.py): the newest tick it has seen and, per key,
how many messages it has taken from its input queues and published, cumulative. The barrier keeps
the newest StepDone of each service and is settled at tick t when every service it waits for
(`services`: the system graph's publishers of keys.STEP_DONE, while they hold their liveliness
token) has acknowledged a tick >= t, and has taken from each of its input queues at least as many
messages as were published on that key (by the simulator, counted live, and by every service as
it last acknowledged). No service's message counts or protocol are known here: a scan the sim
publishes is settled once the base consumed it, the leg percepts the base published for it once
anchoring consumed them, the anchor of interest once the base and vision consumed it, and so on.

Why the counts suffice: an acknowledgement is only sent by an idle service, a service publishes
only while handling a message it consumed (or in a timer, itself acknowledged), each key has one
publisher and keeps its order on the one subscription a lockstep service receives through, and the
simulator's own counts are always current. Then any message not yet consumed by a subscriber,
or consumed after its last acknowledgement, leaves some subscriber's count short: the earliest
such message was either counted by its publisher (its subscriber's count is short) or published
after its publisher's last acknowledgement while handling a message that is itself such a message.

Restarts and late joiners: a service whose token appears after `begin()` (time 0), or a second
incarnation of one (a restarted process, StepDone.incarnation), starts from the counts published
when its first acknowledgement arrives (it never received what came before its subscription).
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, Iterable, Mapping

from anchorbot.common import keys
from anchorbot.common.codec import CodecError, decode
from anchorbot.common.messages import StepDone
from anchorbot.common.transport import Transport

log = logging.getLogger(__name__)


class StepBarrier:
    """Acknowledgements of the lockstep services (transport threads) and the simulator's wait."""

    def __init__(self, transport: Transport, robot: str, services: Iterable[str],
                 own_published: Callable[[], Mapping[str, int]]):
        self.services = tuple(services)  # who must acknowledge (while alive)
        self.own_published = own_published  # the simulator's counts per key suffix, live
        self.cond = threading.Condition()
        self.alive: set[str] = set()
        self.latest: dict[str, StepDone] = {}  # service -> its newest acknowledgement
        self._published: dict[tuple[str, int], Mapping[str, int]] = {}  # (service, incarnation) -> counts
        self._baseline: dict[str, dict[str, int]] = {}  # late joiner / restart -> counts it never got
        self._late: set[str] = set()  # tokens that appeared after begin()
        self._begun = False
        self.rejected = 0
        self._subs = [transport.subscribe_liveliness(keys.liveliness_all(robot), self._on_alive),
                      transport.subscribe(keys.STEP_DONE.key(robot), self._on_done)]

    def begin(self) -> None:
        """Time 0: services that show up from now on are late joiners (module docstring)."""
        with self.cond:
            self._begun = True

    def _on_alive(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        with self.cond:
            if alive:
                self.alive.add(name)
                if self._begun:
                    self._late.add(name)
            else:
                self.alive.discard(name)
            self.cond.notify_all()

    def _on_done(self, key: str, payload: bytes) -> None:
        try:
            msg = decode(payload, StepDone, key=key)
        except CodecError as exc:
            with self.cond:
                self.rejected += 1
            log.warning("lockstep: bad step acknowledgement on %s: %s", key, exc.reason)
            return
        with self.cond:
            prev = self.latest.get(msg.service)
            restarted = prev is not None and prev.incarnation != msg.incarnation
            if (restarted or (prev is None and msg.service in self._late)) and \
                    (msg.service, msg.incarnation) not in self._published:
                totals = self.published_totals()
                self._baseline[msg.service] = {k: max(n - msg.consumed.get(k, 0), 0) for k, n in totals.items()}
            self.latest[msg.service] = msg
            self._published[(msg.service, msg.incarnation)] = msg.published
            self.cond.notify_all()

    def published_totals(self) -> dict[str, int]:
        """Messages published per key suffix: the simulator's now, every service's as last acknowledged."""
        totals: dict[str, int] = collections.Counter(self.own_published())
        for counts in self._published.values():
            for k, n in counts.items():
                totals[k] += n
        return totals

    def service_publications(self) -> int:
        """How many messages the services have published in all, as last acknowledged."""
        with self.cond:
            return sum(n for counts in self._published.values() for n in counts.values())

    def waiting_for(self, stamp_ns: int) -> list[str]:
        """Who holds tick stamp_ns up and why (empty: settled). Call with `cond` held."""
        totals = self.published_totals()
        holding: list[str] = []
        for name in self.services:
            if name not in self.alive:
                continue
            ack = self.latest.get(name)
            if ack is None or ack.stamp_ns < stamp_ns:
                holding.append(f"{name} (no acknowledgement of this tick)")
                continue
            base = self._baseline.get(name, {})
            short = [f"{k} {n} of {totals[k] - base.get(k, 0)}" for k, n in ack.consumed.items()
                     if n + base.get(k, 0) < totals.get(k, 0)]
            if short:
                holding.append(f"{name} (consumed {', '.join(short)})")
        return holding

    def wait(self, stamp_ns: int, timeout_s: float, keepalive: Callable[[], None],
             stopping: Callable[[], bool]) -> list[str]:
        """Until settled at stamp_ns (returns []) or timeout_s of wall time (returns who held it up),
        calling keepalive() every few ms meanwhile (the drives' heartbeats, the VISCA server)."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.cond:
                holding = self.waiting_for(stamp_ns)
                if not holding:
                    return []
                left = deadline - time.monotonic()
                if left <= 0 or stopping():
                    return holding
                self.cond.wait(min(left, 0.002))
            keepalive()

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
