"""Operator commands as Zenoh queries with replies (issue 12, item 4): `anchorbot follow|enrol` send
the InterestCommand / EnrolCommand as the payload of a query on anchorbot/<robot>/op/interest|enrol;
the service answering it replies `accepted` (with what it will do), or `refused` with the reason,
and later `done` (enrolled, with the samples kept; following anchor N) or `failed` (timed out,
superseded), then finishes the query. The querier knows at once when no service answers.

A command that arrives as a plain publication on the same key (a recording replayed, a lockstep
test, the soak's fuzz) goes through the same handler with a ticket that only counts and logs.
Replies are plain msgpack maps, like the clock pings of common/clock_offset.py.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Literal

import msgpack

from anchorbot.common.codec import CodecError, decode
from anchorbot.common.keys import Topic

log = logging.getLogger(__name__)

Status = Literal["accepted", "refused", "done", "failed"]
FINAL: tuple[str, ...] = ("refused", "done", "failed")


@dataclass(frozen=True)
class CommandReply:
    """One reply of `service` to an operator command: `text` says what it does, why it refused, or
    what came of it; `detail` carries numbers (samples_kept, frames, anchor_id)."""

    service: str
    status: Status
    text: str = ""
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def final(self) -> bool:
        return self.status in FINAL

    def encode(self) -> bytes:
        return msgpack.packb(asdict(self), use_bin_type=True)

    @classmethod
    def decode(cls, payload: bytes) -> "CommandReply | None":
        """The reply, or None for anything that is not one (never raises)."""
        try:
            d = msgpack.unpackb(payload, raw=False)
            status = str(d["status"])
            if status not in ("accepted", *FINAL):
                return None
            detail = {str(k)[:64]: v for k, v in dict(d.get("detail") or {}).items()
                      if isinstance(v, (int, float, str, bool)) and not isinstance(v, bytes)}
            return cls(service=str(d["service"])[:64], status=status,  # type: ignore[arg-type]
                       text=str(d.get("text", ""))[:512], detail=detail)
        except Exception:
            return None


class Ticket:
    """The answer channel of one command inside a service: accept, refuse, done, fail. A refusal is
    counted and logged on the service (Health.rejected) whichever way the command came; over a
    query every call is also a reply, and the final one finishes the query."""

    def __init__(self, service: Any, key: str, query: Any = None):
        self.service = service
        self.key = key
        self.query = query
        self.status: Status | None = None
        self._lock = threading.Lock()

    @property
    def open(self) -> bool:
        """Not answered finally yet."""
        return self.status is None or self.status == "accepted"

    def _send(self, status: Status, text: str, detail: dict[str, Any]) -> None:
        with self._lock:
            if not self.open:
                return
            self.status = status
        if self.query is not None:
            self.query.reply(CommandReply(self.service.name, status, text, detail).encode())
            if status in FINAL:
                self.query.finish()

    def accept(self, text: str = "", **detail: Any) -> None:
        if self.query is not None and self.status is None:  # counted handled once (a publication: by the runtime)
            self.service.handled[self.key] += 1
        self._send("accepted", text, detail)

    def refuse(self, reason: str) -> None:
        self.service.reject(self.key, f"refused: {reason}")
        self._send("refused", reason, {})

    def done(self, text: str = "", **detail: Any) -> None:
        if self.query is None:
            log.info("%s: %s", self.key, text)
        self._send("done", text, detail)

    def fail(self, reason: str) -> None:
        log.warning("%s: %s", self.key, reason)
        self._send("failed", reason, {})


CommandHandler = Callable[[Any, Any, Ticket], None]


def answer_commands(service: Any, topic: Topic, handler: CommandHandler) -> Any:
    """Declare a queryable on `topic`'s key for the runtime Service: each query's payload is decoded
    as topic.message (an undecodable one is refused and counted on the transport thread) and
    handed to handler(service, message, ticket) in the service's loop, one at a time with its other
    handlers; it counts as handled when accepted, as rejected when refused. Returns the queryable
    (closed with the transport)."""
    key = topic.key(service.robot)

    def on_query(query: Any) -> None:  # transport thread
        ticket = Ticket(service, key, query)
        if service.stopping:
            ticket.fail(f"{service.name} is stopping")
            return
        try:  # (the codec refuses a payload longer than the message's maximum before decoding)
            msg = decode(query.payload, topic.message, key=key)
        except CodecError as exc:
            ticket.refuse(f"not a {topic.message.__name__}: {exc.reason}")
            return

        service.after(0.0, lambda sv: handler(sv, msg, ticket), name=f"query {key}")

    return service.transport.declare_queryable(key, on_query)


def send_command(transport: Any, key: str, payload: bytes, on_reply: Callable[[CommandReply], None],
                 timeout_s: float, answered_within_s: float = 5.0, until_final: bool = True) -> tuple[bool, bool]:
    """Send one command as a query, retrying while no service answers (the robot still starting)
    for up to answered_within_s; each reply goes to on_reply until a final one (or, until_final
    False, the first one) or timeout_s. Returns (answered by a service, a final reply came)."""
    final = threading.Event()
    got = threading.Event()

    def on_bytes(payload: bytes) -> None:
        reply = CommandReply.decode(payload)
        if reply is None:
            return
        got.set()
        on_reply(reply)
        if reply.final:
            final.set()

    deadline = time.monotonic() + answered_within_s
    while True:
        t0 = time.monotonic()
        pending = transport.get(key, payload, on_bytes, timeout_s)
        while not pending.wait(0.05) and not final.is_set() and (until_final or not got.is_set()):
            pass
        nobody = not got.is_set() and time.monotonic() - t0 < timeout_s * 0.9  # finished: no queryable
        if not nobody or time.monotonic() >= deadline:
            return got.is_set(), final.is_set()
        time.sleep(0.2)
