"""The transport interface every service uses to move bytes, with a Zenoh and an in-memory implementation.

Services see only `Transport`: publish bytes on a key, subscribe a key expression, hold and watch
liveliness tokens, answer queries and send them (a command with its replies: accepted, refused,
done; tools/ops/operator.py), close. `ZenohTransport` is the real one (eclipse-zenoh 1.x); `MemoryTransport`
talks to other MemoryTransports on the same `MemoryBus` in one process, with Zenoh's key-expression
semantics (`*` one chunk, `**` any number of chunks, `$*` inside a chunk), for tests and replay.
Both pass the same contract suite (tests/test_transport_contract.py).

Guarantees of both: callbacks run on a transport thread (Zenoh) or the publisher's thread (memory),
an exception raised by a callback is logged and swallowed, no callback runs after the `close()` of
its subscription (or of the transport) has returned, and `close()` is idempotent and closes
everything the transport declared. Publishing on a closed transport raises `TransportClosedError`.
"""
from __future__ import annotations

import abc
import atexit
import json
import logging
import re
import threading
import weakref
from pathlib import Path
from typing import Any, Callable, Sequence

log = logging.getLogger(__name__)

SampleCallback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]
QueryCallback = Callable[["Query"], None]
ReplyCallback = Callable[[bytes], None]


class TransportError(RuntimeError):
    """The transport could not do what was asked (bad configuration, session failure...)."""


class TransportClosedError(TransportError):
    """An operation on a transport that has been closed."""


# ---------------------------------------------------------------- key expressions


_FORBIDDEN = re.compile(r"[#?\s]")


def validate_key_expr(key_expr: str, *, concrete: bool = False) -> str:
    """Check a key expression the way Zenoh does (simplified); with concrete=True, no wildcards."""
    if not isinstance(key_expr, str) or not key_expr:
        raise ValueError(f"key expression must be a non-empty string, got {key_expr!r}")
    if key_expr.startswith("/") or key_expr.endswith("/") or "//" in key_expr:
        raise ValueError(f"key expression {key_expr!r} has an empty chunk (leading, trailing or double '/')")
    if _FORBIDDEN.search(key_expr):
        raise ValueError(f"key expression {key_expr!r} contains a forbidden character (#, ? or space)")
    for chunk in key_expr.split("/"):
        if chunk in ("*", "**"):
            if concrete:
                raise ValueError(f"key {key_expr!r} must be concrete (no wildcards) here")
            continue
        if "*" in chunk.replace("$*", ""):
            raise ValueError(f"key expression {key_expr!r}: '*' must be a whole chunk ('$*' inside a chunk)")
        if "$*" in chunk and concrete:
            raise ValueError(f"key {key_expr!r} must be concrete (no wildcards) here")
        if "$" in chunk.replace("$*", ""):
            raise ValueError(f"key expression {key_expr!r}: '$' is only allowed as '$*'")
    return key_expr


_CONCRETE_KEYS: set[str] = set()   # keys publish has validated: each is checked once (11 us a time, issue 15)
_MAX_CONCRETE_KEYS = 4096          # beyond this many distinct keys, checked every time


def check_publish_key(key: str) -> None:
    """validate_key_expr(key, concrete=True), remembered for the keys that passed."""
    if type(key) is str and key in _CONCRETE_KEYS:
        return
    validate_key_expr(key, concrete=True)
    if len(_CONCRETE_KEYS) < _MAX_CONCRETE_KEYS:
        _CONCRETE_KEYS.add(key)


def _chunk_matches(pattern: str, chunk: str) -> bool:
    if chunk.startswith("@") or pattern.startswith("@"):
        return pattern == chunk  # verbatim chunks are never matched by wildcards
    if pattern == "*":
        return True
    if "$*" in pattern:
        regex = ".*".join(re.escape(part) for part in pattern.split("$*"))
        return re.fullmatch(regex, chunk) is not None
    return pattern == chunk


def key_matches(key_expr: str, key: str) -> bool:
    """Whether the concrete `key` is included in `key_expr` (Zenoh semantics for * , ** and $*)."""
    pattern = key_expr.split("/")
    chunks = key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(pattern):
            return j == len(chunks)
        if pattern[i] == "**":
            if match(i + 1, j):
                return True
            return j < len(chunks) and not chunks[j].startswith("@") and match(i, j + 1)
        if j == len(chunks):
            return False
        return _chunk_matches(pattern[i], chunks[j]) and match(i + 1, j + 1)

    return match(0, 0)


# ---------------------------------------------------------------- handles


class Subscription:
    """A declared subscriber; `close()` stops delivery (idempotent, safe from inside the callback)."""

    def __init__(self, key_expr: str, deliver: Callable[..., None], undeclare: Callable[[], object]):
        self.key_expr = key_expr
        self._deliver = deliver
        self._undeclare = undeclare
        self._lock = threading.RLock()  # held while delivering, so close() waits for a running callback
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def _dispatch(self, *args: Any) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                self._deliver(*args)
            except Exception:  # a bad callback must not kill a transport thread
                log.exception("callback for %s raised; message dropped", self.key_expr)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._undeclare()
        except Exception as exc:  # the session may already be gone
            log.debug("undeclare of %s failed: %s", self.key_expr, exc)

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Token:
    """A declared liveliness token; `close()` withdraws it (idempotent)."""

    def __init__(self, key: str, undeclare: Callable[[], None]):
        self.key = key
        self._undeclare = undeclare
        self._lock = threading.Lock()
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._undeclare()
        except Exception as exc:
            log.debug("undeclare of token %s failed: %s", self.key, exc)

    def __enter__(self) -> "Token":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Query:
    """A query a queryable received: its concrete key and payload. `reply` may be called any number
    of times, from any thread, until `finish` (idempotent), which ends the querier's wait; a query
    nobody finishes ends at the querier's timeout."""

    def __init__(self, key: str, payload: bytes, send: Callable[[bytes], None], end: Callable[[], None]):
        self.key = key
        self.payload = payload
        self._send = send
        self._end = end
        self._lock = threading.RLock()
        self._finished = False

    @property
    def finished(self) -> bool:
        return self._finished

    def reply(self, payload: bytes) -> bool:
        """Send one reply; False (nothing sent) once finished or when the session is gone."""
        with self._lock:
            if self._finished:
                return False
            try:
                self._send(bytes(payload))
            except Exception as exc:  # the session may be closed, the querier gone
                log.debug("reply to %s failed: %s", self.key, exc)
                return False
            return True

    def finish(self) -> None:
        with self._lock:
            if self._finished:
                return
            self._finished = True
        try:
            self._end()
        except Exception as exc:
            log.debug("finishing query %s failed: %s", self.key, exc)


class PendingGet:
    """A query in flight (Transport.get): its replies go to the callback until every queryable
    that received it has finished, or the timeout passed; never after `done`."""

    def __init__(self, on_reply: ReplyCallback, outstanding: int = 1):
        self._on_reply = on_reply
        self._lock = threading.RLock()  # held while delivering: after done, no callback runs
        self._done = threading.Event()
        self._outstanding = outstanding
        self.replies = 0
        if outstanding <= 0:
            self._done.set()

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Until done (True) or timeout_s passed (False)."""
        return self._done.wait(timeout_s)

    def _deliver(self, payload: bytes) -> None:
        with self._lock:
            if self._done.is_set():
                return
            self.replies += 1
            try:
                self._on_reply(payload)
            except Exception:
                log.exception("reply callback raised; reply dropped")

    def _one_finished(self) -> None:
        with self._lock:
            self._outstanding -= 1
            if self._outstanding <= 0:
                self._done.set()

    def _expire(self) -> None:
        with self._lock:
            self._done.set()


# ---------------------------------------------------------------- the interface


class Transport(abc.ABC):
    """Bytes on keys, liveliness tokens, close. Implementations: ZenohTransport, MemoryTransport."""

    name = "transport"

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._closed = False
        self._handles: list[Subscription | Token] = []

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise TransportClosedError(f"{what} on a closed {self.name} transport")

    def _track(self, handle: Subscription | Token) -> None:
        with self._lock:
            self._handles = [h for h in self._handles if not h.closed]
            self._handles.append(handle)

    # -- operations

    @abc.abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send `payload` on the concrete `key`."""

    @abc.abstractmethod
    def subscribe(self, key_expr: str, callback: SampleCallback) -> Subscription:
        """Call `callback(key, payload)` for every publication on a key included in `key_expr`."""

    @abc.abstractmethod
    def declare_liveliness(self, key: str) -> Token:
        """Declare a liveliness token on the concrete `key` (withdrawn by close or process death)."""

    @abc.abstractmethod
    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback,
                             history: bool = True) -> Subscription:
        """Call `callback(key, alive)` when a token matching `key_expr` appears or goes;
        with history=True also for the tokens that already exist."""

    @abc.abstractmethod
    def declare_queryable(self, key_expr: str, callback: QueryCallback) -> Subscription:
        """Call `callback(query)` for every query on a concrete key included in `key_expr`; the
        callback (or whoever it hands the Query to) replies and finishes it. close() undeclares."""

    @abc.abstractmethod
    def get(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout_s: float) -> PendingGet:
        """Send a query with `payload` to every queryable of the concrete `key`; each reply's payload
        goes to `on_reply` (every reply, none merged) until all of them finished or timeout_s passed.
        A query no queryable matches is done at once (or, over Zenoh, as soon as the network says so)."""

    def close(self) -> None:
        """Close every subscription and token, then the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
        for handle in reversed(handles):
            handle.close()
        self._close_session()

    def _close_session(self) -> None:  # noqa: B027 (an optional hook, not abstract)
        pass

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- in memory


class MemoryBus:
    """The shared medium of MemoryTransports in one process: subscribers and live tokens."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.subscribers: list[Subscription] = []
        self.liveliness_subscribers: list[Subscription] = []
        self.queryables: list[Subscription] = []
        self.tokens: dict[str, int] = {}  # key -> number of live tokens on it

    def _matching(self, subs: list[Subscription], key: str) -> list[Subscription]:
        with self.lock:
            return [s for s in subs if not s.closed and key_matches(s.key_expr, key)]

    def deliver(self, key: str, payload: bytes) -> None:
        for sub in self._matching(self.subscribers, key):
            sub._dispatch(key, payload)

    def token_changed(self, key: str, alive: bool) -> None:
        for sub in self._matching(self.liveliness_subscribers, key):
            sub._dispatch(key, alive)


class MemoryTransport(Transport):
    """In-process transport; transports sharing one MemoryBus see each other's data and tokens.

    Delivery is synchronous, on the publisher's thread.
    """

    name = "memory"

    def __init__(self, bus: MemoryBus | None = None):
        super().__init__()
        self.bus = bus if bus is not None else MemoryBus()

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open(f"publish on {key!r}")
        check_publish_key(key)
        self.bus.deliver(key, bytes(payload))

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Subscription:
        self._check_open(f"subscribe to {key_expr!r}")
        validate_key_expr(key_expr)
        bus = self.bus
        sub: Subscription

        def undeclare() -> None:
            with bus.lock:
                if sub in bus.subscribers:
                    bus.subscribers.remove(sub)

        sub = Subscription(key_expr, callback, undeclare)
        with bus.lock:
            bus.subscribers.append(sub)
        self._track(sub)
        return sub

    def declare_liveliness(self, key: str) -> Token:
        self._check_open(f"declare liveliness token {key!r}")
        validate_key_expr(key, concrete=True)
        bus = self.bus

        def undeclare() -> None:
            with bus.lock:
                n = bus.tokens.get(key, 0) - 1
                if n > 0:
                    bus.tokens[key] = n
                else:
                    bus.tokens.pop(key, None)
            bus.token_changed(key, False)

        token = Token(key, undeclare)
        with bus.lock:
            bus.tokens[key] = bus.tokens.get(key, 0) + 1
        self._track(token)
        bus.token_changed(key, True)
        return token

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback,
                             history: bool = True) -> Subscription:
        self._check_open(f"subscribe liveliness {key_expr!r}")
        validate_key_expr(key_expr)
        bus = self.bus
        sub: Subscription

        def undeclare() -> None:
            with bus.lock:
                if sub in bus.liveliness_subscribers:
                    bus.liveliness_subscribers.remove(sub)

        sub = Subscription(key_expr, callback, undeclare)
        with bus.lock:
            bus.liveliness_subscribers.append(sub)
            existing = [k for k in bus.tokens if key_matches(key_expr, k)] if history else []
        self._track(sub)
        for key in existing:
            sub._dispatch(key, True)
        return sub

    def declare_queryable(self, key_expr: str, callback: QueryCallback) -> Subscription:
        self._check_open(f"declare queryable {key_expr!r}")
        validate_key_expr(key_expr)
        bus = self.bus
        sub: Subscription

        def undeclare() -> None:
            with bus.lock:
                if sub in bus.queryables:
                    bus.queryables.remove(sub)

        sub = Subscription(key_expr, callback, undeclare)
        with bus.lock:
            bus.queryables.append(sub)
        self._track(sub)
        return sub

    def get(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout_s: float) -> PendingGet:
        self._check_open(f"get {key!r}")
        validate_key_expr(key, concrete=True)
        matching = self.bus._matching(self.bus.queryables, key)
        pending = PendingGet(on_reply, len(matching))
        if matching:
            timer = threading.Timer(max(timeout_s, 0.0), pending._expire)
            timer.daemon = True
            timer.start()
        for sub in matching:
            sub._dispatch(Query(key, bytes(payload), pending._deliver, pending._one_finished))
        return pending


# ---------------------------------------------------------------- zenoh


def zenoh_config(mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast_scouting: bool = False, config_file: str | Path | None = None,
                 listen_exit_on_failure: bool = True) -> Any:
    """A zenoh.Config: the json5 file (if any) overlaid with the given mode, endpoints and scouting.

    Empty endpoint lists leave the file's endpoints alone. Zenoh's implicit shared-memory transport is
    off (transport/shared_memory/transport_optimization): it gives every publisher of a payload over
    3 KB a 16 MiB pool, mapped resident by each local receiver too, 17-51 MB per process in the soak
    (issue 15); our payloads are small enough to copy.
    """
    import zenoh

    if mode not in ("peer", "client"):
        raise ValueError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    try:
        if config_file:
            config = zenoh.Config.from_file(str(config_file))
        else:
            config = zenoh.Config()
        config.insert_json5("mode", json.dumps(mode))
        if listen:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        config.insert_json5("listen/exit_on_failure", json.dumps(bool(listen_exit_on_failure)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
        config.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    except zenoh.ZError as exc:
        raise TransportError(f"bad zenoh configuration (file {config_file or 'none'}): {exc}") from None
    return config


_open_zenoh: "weakref.WeakSet[ZenohTransport]" = weakref.WeakSet()
MAX_PUBLISHERS = 256  # keys a ZenohTransport keeps a declared publisher for; others go through session.put


@atexit.register
def _close_leftover_sessions() -> None:  # safety net: an open session with callbacks blocks exit
    for transport in list(_open_zenoh):
        try:
            transport.close()
        except Exception:
            pass


class ZenohTransport(Transport):
    """A Zenoh session (eclipse-zenoh 1.x) behind the Transport interface.

    Publications go through one declared publisher per key (up to MAX_PUBLISHERS keys), not
    session.put, which resolves the key and its routes on every call (issue 15: 20-25 us less per
    put, hot and after an idle gap alike); same defaults (congestion control drop, priority data).
    """

    name = "zenoh"

    def __init__(self, mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast_scouting: bool = False, config_file: str | Path | None = None,
                 listen_exit_on_failure: bool = True):
        super().__init__()
        import zenoh

        self._zenoh = zenoh
        config = zenoh_config(mode, listen, connect, multicast_scouting, config_file, listen_exit_on_failure)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(
                f"cannot open a zenoh {mode} session (listen {list(listen)}, connect {list(connect)}, "
                f"config file {config_file or 'none'}): {exc}") from None
        self.endpoints = list(listen)
        self._publishers: dict[str, Any] = {}
        _open_zenoh.add(self)

    @classmethod
    def from_config(cls, config: Any, failure: str = "cannot open a zenoh session") -> "ZenohTransport":
        """A transport on a prepared zenoh.Config (the operator's authenticated client session);
        TransportError '<failure>: <zenoh's reason>' when it cannot be opened."""
        import zenoh

        self = cls.__new__(cls)
        Transport.__init__(self)
        self._zenoh = zenoh
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(f"{failure}: {exc}") from None
        self.endpoints = []
        self._publishers = {}
        _open_zenoh.add(self)
        return self

    @classmethod
    def from_settings(cls, zenoh_section: Any) -> "ZenohTransport":
        """Open a session from a settings section with mode, listen, connect, multicast_scouting,
        config_file and listen_exit_on_failure attributes (anchorbot.common.settings.ZenohSection)."""
        return cls(mode=zenoh_section.mode, listen=tuple(zenoh_section.listen),
                   connect=tuple(zenoh_section.connect),
                   multicast_scouting=zenoh_section.multicast_scouting,
                   config_file=zenoh_section.config_file or None,
                   listen_exit_on_failure=getattr(zenoh_section, "listen_exit_on_failure", True))

    @property
    def session(self) -> Any:
        return self._session

    def _wrap(self, exc: Exception, what: str) -> TransportError:
        if self._closed or self._session.is_closed():
            return TransportClosedError(f"{what} on a closed zenoh transport")
        return TransportError(f"{what} failed: {exc}")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open(f"publish on {key!r}")
        publisher = self._publishers.get(key) if type(key) is str else None
        try:
            if publisher is None:
                publisher = self._publisher(key)
            if publisher is None:
                self._session.put(key, bytes(payload))
            else:
                publisher.put(bytes(payload))
        except self._zenoh.ZError as exc:
            raise self._wrap(exc, f"publish on {key!r}") from None

    def _publisher(self, key: str) -> Any:
        """The declared publisher of a concrete key (validated once), None beyond MAX_PUBLISHERS."""
        check_publish_key(key)
        with self._lock:
            self._check_open(f"publish on {key!r}")
            publisher = self._publishers.get(key)
            if publisher is None and len(self._publishers) < MAX_PUBLISHERS:
                publisher = self._publishers[key] = self._session.declare_publisher(key)
            return publisher

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Subscription:
        self._check_open(f"subscribe to {key_expr!r}")
        validate_key_expr(key_expr)
        holder: list[Any] = []
        sub = Subscription(key_expr, callback, lambda: holder and holder[0].undeclare())

        def on_sample(sample: Any) -> None:
            sub._dispatch(str(sample.key_expr), sample.payload.to_bytes())

        try:
            holder.append(self._session.declare_subscriber(key_expr, on_sample))
        except self._zenoh.ZError as exc:
            raise self._wrap(exc, f"subscribe to {key_expr!r}") from None
        self._track(sub)
        return sub

    def declare_liveliness(self, key: str) -> Token:
        self._check_open(f"declare liveliness token {key!r}")
        validate_key_expr(key, concrete=True)
        try:
            zt = self._session.liveliness().declare_token(key)
        except self._zenoh.ZError as exc:
            raise self._wrap(exc, f"declare liveliness token {key!r}") from None
        token = Token(key, zt.undeclare)
        self._track(token)
        return token

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback,
                             history: bool = True) -> Subscription:
        self._check_open(f"subscribe liveliness {key_expr!r}")
        validate_key_expr(key_expr)
        put = self._zenoh.SampleKind.PUT
        holder: list[Any] = []
        sub = Subscription(key_expr, callback, lambda: holder and holder[0].undeclare())

        def on_sample(sample: Any) -> None:
            sub._dispatch(str(sample.key_expr), sample.kind == put)

        try:
            holder.append(self._session.liveliness().declare_subscriber(key_expr, on_sample,
                                                                        history=bool(history)))
        except self._zenoh.ZError as exc:
            raise self._wrap(exc, f"subscribe liveliness {key_expr!r}") from None
        self._track(sub)
        return sub

    def declare_queryable(self, key_expr: str, callback: QueryCallback) -> Subscription:
        self._check_open(f"declare queryable {key_expr!r}")
        validate_key_expr(key_expr)
        holder: list[Any] = []
        sub = Subscription(key_expr, callback, lambda: holder and holder[0].undeclare())

        def on_query(q: Any) -> None:
            key = str(q.key_expr)
            payload = q.payload.to_bytes() if q.payload is not None else b""
            sub._dispatch(Query(key, payload, lambda p: q.reply(key, p), q.drop))

        try:
            holder.append(self._session.declare_queryable(key_expr, on_query))
        except self._zenoh.ZError as exc:
            raise self._wrap(exc, f"declare queryable {key_expr!r}") from None
        self._track(sub)
        return sub

    def get(self, key: str, payload: bytes, on_reply: ReplyCallback, timeout_s: float) -> PendingGet:
        self._check_open(f"get {key!r}")
        validate_key_expr(key, concrete=True)
        z = self._zenoh
        pending = PendingGet(on_reply)

        def on_zenoh_reply(reply: Any) -> None:
            if reply.ok is not None:
                pending._deliver(reply.ok.payload.to_bytes())

        try:  # every reply of every queryable (no consolidation: "accepted" and "done" share a key)
            self._session.get(key, z.handlers.Callback(on_zenoh_reply, pending._one_finished), payload=bytes(payload),
                              target=z.QueryTarget.ALL, consolidation=z.ConsolidationMode.NONE,
                              timeout=max(float(timeout_s), 0.001))
        except z.ZError as exc:
            raise self._wrap(exc, f"get {key!r}") from None
        return pending

    def _close_session(self) -> None:
        _open_zenoh.discard(self)
        with self._lock:
            publishers, self._publishers = list(self._publishers.values()), {}
        for publisher in publishers:
            try:
                publisher.undeclare()
            except Exception as exc:  # the session may already be gone
                log.debug("undeclare of a publisher failed: %s", exc)
        try:
            self._session.close()
        except Exception as exc:
            log.debug("zenoh session close failed: %s", exc)


def open_transport(kind: str, zenoh_section: Any = None, bus: MemoryBus | None = None) -> Transport:
    """'zenoh' (from a settings section) or 'memory' (on `bus`)."""
    if kind == "memory":
        return MemoryTransport(bus)
    if kind == "zenoh":
        if zenoh_section is None:
            return ZenohTransport()
        return ZenohTransport.from_settings(zenoh_section)
    raise ValueError(f"transport must be 'zenoh' or 'memory', got {kind!r}")
