"""Shared pieces of the MCAP and Foxglove tests: a Zenoh hub on a free port, a collecting
subscriber, a strict JSON-schema check, the scenario stream as (arrival, key, payload)."""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Any, Iterator

from common.codec import encode
from common.transport import ZenohTransport
from tests import anchoring_scenario as scenario
from tests.net_support import free_port


@contextmanager
def zenoh_hub() -> Iterator[tuple[ZenohTransport, str]]:
    """A peer listening on a free local port: (transport, endpoint) for others to connect to."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = ZenohTransport(mode="peer", listen=(endpoint,))
    try:
        yield hub, endpoint
    finally:
        hub.close()


def peer(endpoint: str) -> ZenohTransport:
    return ZenohTransport(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(endpoint,))


class Collector:
    """Collects (receive time, key, payload) from a subscription, waits for a count."""

    def __init__(self) -> None:
        self.items: list[tuple[int, str, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, key: str, payload: bytes) -> None:
        with self.cond:
            self.items.append((time.monotonic_ns(), key, bytes(payload)))
            self.cond.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: len(self.items) >= n, timeout)

    def count(self, pred=lambda key: True) -> int:
        with self.cond:
            return sum(1 for _, k, _ in self.items if pred(k))


def scenario_payloads(duration_s: float = 14.0, robot: str = "sim") -> list[tuple[int, str, bytes]]:
    return [(arrival, topic.key(robot), encode(msg)) for arrival, topic, msg in scenario.inputs(duration_s)]


def validate(instance: Any, schema: dict[str, Any]) -> None:
    """jsonschema's Draft 2020-12 validator when installed, else a checker for the subset of JSON
    Schema the foxglove schemas use (type, properties, additionalProperties, items, oneOf/const,
    minimum, maximum). Raises AssertionError naming the path."""
    try:
        import jsonschema
    except ImportError:
        _check(instance, schema, "$")
        return
    jsonschema.Draft202012Validator(schema).validate(instance)


_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def _check(x: Any, s: dict[str, Any], path: str) -> None:
    if "const" in s:
        assert x == s["const"], f"{path}: {x!r} != const {s['const']!r}"
    if "oneOf" in s:
        ok = 0
        for sub in s["oneOf"]:
            try:
                _check(x, sub, path)
                ok += 1
            except AssertionError:
                pass
        assert ok == 1, f"{path}: {x!r} matches {ok} of the oneOf alternatives"
    t = s.get("type")
    if t in _TYPES:
        assert isinstance(x, _TYPES[t]), f"{path}: expected {t}, got {type(x).__name__}"
    elif t == "number":
        assert isinstance(x, (int, float)) and not isinstance(x, bool), f"{path}: expected number, got {x!r}"
    elif t == "integer":
        assert isinstance(x, int) and not isinstance(x, bool), f"{path}: expected integer, got {x!r}"
    if "minimum" in s:
        assert x >= s["minimum"], f"{path}: {x} < minimum {s['minimum']}"
    if "maximum" in s:
        assert x <= s["maximum"], f"{path}: {x} > maximum {s['maximum']}"
    if isinstance(x, dict):
        props = s.get("properties", {})
        if s.get("additionalProperties") is False:
            extra = set(x) - set(props)
            assert not extra, f"{path}: unknown fields {sorted(extra)}"
        for k, v in x.items():
            if k in props:
                _check(v, props[k], f"{path}.{k}")
    if isinstance(x, list) and "items" in s:
        for i, v in enumerate(x):
            _check(v, s["items"], f"{path}[{i}]")
