"""One contract for every Transport: the same tests run on MemoryTransport and on ZenohTransport.

Zenoh runs two sessions in this process, connected over explicit tcp/127.0.0.1 endpoints on a free
port with multicast scouting off (so parallel test runs on one machine do not see each other).
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import pytest

from anchorbot.common.transport import MemoryBus, MemoryTransport, Transport, TransportClosedError, ZenohTransport
from tests.net_support import free_port

WAIT_S = 5.0


class Recorder:
    """Collects callback arguments; wait_for blocks until a predicate over them holds."""

    def __init__(self) -> None:
        self.items: list[tuple] = []
        self.cond = threading.Condition()

    def __call__(self, *args) -> None:
        with self.cond:
            self.items.append(args)
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[list[tuple]], bool], timeout: float = WAIT_S) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self.items), timeout)

    def wait_count(self, n: int, timeout: float = WAIT_S) -> list[tuple]:
        assert self.wait_for(lambda items: len(items) >= n, timeout), f"got only {self.items}"
        return list(self.items)


class Net:
    """Opens transports that can all talk to each other, and closes them at the end."""

    def __init__(self, kind: str):
        self.kind = kind
        self.bus = MemoryBus()
        self.port = free_port()
        self.opened: list[Transport] = []
        # time for a new declaration to reach the other session (zenoh propagates asynchronously)
        self.settle_s = 0.3 if kind == "zenoh" else 0.0

    def open(self) -> Transport:
        if self.kind == "memory":
            t: Transport = MemoryTransport(self.bus)
        else:
            endpoint = f"tcp/127.0.0.1:{self.port}"
            if not self.opened:
                t = ZenohTransport(mode="peer", listen=[endpoint], multicast_scouting=False)
            else:
                t = ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint],
                                   multicast_scouting=False)
        self.opened.append(t)
        return t

    def settle(self) -> None:
        time.sleep(self.settle_s)

    def close(self) -> None:
        for t in self.opened:
            t.close()


@pytest.fixture(params=["memory", pytest.param("zenoh", marks=pytest.mark.zenoh)])
def net(request):
    n = Net(request.param)
    yield n
    n.close()


@pytest.fixture
def pair(net):
    a, b = net.open(), net.open()
    net.settle()
    return a, b


# ---------------------------------------------------------------- publish / subscribe


def test_publish_subscribe_in_one_session(net):
    t = net.open()
    rec = Recorder()
    t.subscribe("test/one/x", rec)
    net.settle()
    t.publish("test/one/x", b"\x00\x01binary\xff")
    assert rec.wait_count(1) == [("test/one/x", b"\x00\x01binary\xff")]


def test_two_sessions_talk_both_ways(net, pair):
    a, b = pair
    at_a, at_b = Recorder(), Recorder()
    a.subscribe("test/to_a", at_a)
    b.subscribe("test/to_b", at_b)
    net.settle()
    big = bytes(range(256)) * 400  # 100 kB
    a.publish("test/to_b", big)
    a.publish("test/to_b", b"")
    b.publish("test/to_a", b"reply")
    assert at_b.wait_count(2) == [("test/to_b", big), ("test/to_b", b"")]
    assert at_a.wait_count(1) == [("test/to_a", b"reply")]


def test_order_is_kept_per_publisher(net, pair):
    a, b = pair
    rec = Recorder()
    b.subscribe("test/seq", rec)
    net.settle()
    for i in range(200):
        a.publish("test/seq", str(i).encode())
    items = rec.wait_count(200)
    assert [int(p) for _, p in items] == list(range(200))


def _published_then_sentinel(net, a, b, key_expr: str, keys: list[str], sentinel: str) -> list[str]:
    rec = Recorder()
    b.subscribe(key_expr, rec)
    net.settle()
    for k in keys:
        a.publish(k, k.encode())
    a.publish(sentinel, b"end")
    assert rec.wait_for(lambda items: any(k == sentinel for k, _ in items)), rec.items
    return [k for k, _ in rec.items if k != sentinel]


def test_single_star_matches_exactly_one_chunk(net, pair):
    a, b = pair
    keys = ["w/a/scan", "w/b/scan", "w/a/b/scan", "w/scan", "w/a/scanx", "v/a/scan"]
    got = _published_then_sentinel(net, a, b, "w/*/scan", keys, sentinel="w/zz/scan")
    assert got == ["w/a/scan", "w/b/scan"]


def test_double_star_matches_any_number_of_chunks(net, pair):
    a, b = pair
    keys = ["d/a", "d/a/b", "d/a/b/c", "dd/a", "x/d/a"]
    got = _published_then_sentinel(net, a, b, "d/**", keys, sentinel="d/zz")
    assert got == ["d/a", "d/a/b", "d/a/b/c"]


def test_double_star_in_the_middle_matches_zero_chunks_too(net, pair):
    a, b = pair
    keys = ["m/scan", "m/a/scan", "m/a/b/scan", "m/a/b", "m/a/scan/x"]
    got = _published_then_sentinel(net, a, b, "m/**/scan", keys, sentinel="m/zz/scan")
    assert got == ["m/scan", "m/a/scan", "m/a/b/scan"]


def test_anchorbot_everything_expression(net, pair):
    a, b = pair
    keys = ["anchorbot/sim/sensor/laser/scan", "anchorbot/sim/health/status/base",
            "anchorbot/other/sensor/laser/scan"]
    got = _published_then_sentinel(net, a, b, "anchorbot/sim/**", keys, sentinel="anchorbot/sim/zz")
    assert got == keys[:2]


def test_no_delivery_after_subscription_close(net, pair):
    a, b = pair
    closed, still = Recorder(), Recorder()
    sub = b.subscribe("test/c/**", closed)
    b.subscribe("test/c/**", still)
    net.settle()
    a.publish("test/c/1", b"1")
    closed.wait_count(1)
    sub.close()
    sub.close()  # idempotent
    assert sub.closed
    a.publish("test/c/2", b"2")
    a.publish("test/c/3", b"3")
    still.wait_count(3)
    time.sleep(net.settle_s / 3)
    assert closed.items == [("test/c/1", b"1")]


def test_subscription_can_close_itself_from_its_callback(net, pair):
    a, b = pair
    got: list[bytes] = []
    holder = []
    done = threading.Event()

    def once(key: str, payload: bytes) -> None:
        got.append(payload)
        holder[0].close()
        done.set()

    holder.append(b.subscribe("test/self", once))
    net.settle()
    for i in range(5):
        a.publish("test/self", bytes([i]))
    assert done.wait(WAIT_S)
    time.sleep(net.settle_s / 3)
    assert got == [b"\x00"]


def test_a_raising_callback_does_not_stop_delivery(net, pair):
    a, b = pair
    rec = Recorder()

    def bad(key: str, payload: bytes) -> None:
        rec(key, payload)
        if payload == b"boom":
            raise RuntimeError("callback bug")

    b.subscribe("test/bad", bad)
    net.settle()
    a.publish("test/bad", b"boom")
    a.publish("test/bad", b"after")
    assert [p for _, p in rec.wait_count(2)] == [b"boom", b"after"]


def test_invalid_keys_are_rejected(net):
    t = net.open()
    for bad in ("", "/a", "a/", "a//b", "a/#", "a?b"):
        with pytest.raises(ValueError):
            t.publish(bad, b"x")
    with pytest.raises(ValueError):
        t.publish("a/*", b"x")  # publications go to concrete keys
    with pytest.raises(ValueError):
        t.declare_liveliness("a/**")
    with pytest.raises(ValueError):
        t.subscribe("a//b", lambda k, p: None)


# ---------------------------------------------------------------- liveliness


def test_token_appears_and_disappears(net, pair):
    a, b = pair
    rec = Recorder()
    b.subscribe_liveliness("test/alive/*", rec)
    net.settle()
    token = a.declare_liveliness("test/alive/base")
    assert rec.wait_count(1) == [("test/alive/base", True)]
    token.close()
    token.close()  # idempotent
    assert rec.wait_count(2) == [("test/alive/base", True), ("test/alive/base", False)]


def test_history_sees_existing_tokens(net, pair):
    a, b = pair
    a.declare_liveliness("test/hist/base")
    a.declare_liveliness("test/hist/vision")
    a.declare_liveliness("test/other/x")
    net.settle()
    rec = Recorder()
    b.subscribe_liveliness("test/hist/*", rec, history=True)
    items = rec.wait_count(2)
    assert sorted(items) == [("test/hist/base", True), ("test/hist/vision", True)]


def test_without_history_existing_tokens_are_not_reported(net, pair):
    a, b = pair
    a.declare_liveliness("test/nohist/old")
    net.settle()
    rec = Recorder()
    b.subscribe_liveliness("test/nohist/*", rec, history=False)
    net.settle()
    a.declare_liveliness("test/nohist/new")
    items = rec.wait_count(1)
    time.sleep(net.settle_s / 3)
    assert rec.items == [("test/nohist/new", True)] == items


def test_closing_a_transport_withdraws_its_tokens(net, pair):
    a, b = pair
    rec = Recorder()
    b.subscribe_liveliness("test/gone/*", rec)
    a.declare_liveliness("test/gone/a")
    assert rec.wait_for(lambda items: ("test/gone/a", True) in items)
    a.close()
    assert rec.wait_for(lambda items: ("test/gone/a", False) in items)


def test_closed_liveliness_subscription_stops_reporting(net, pair):
    a, b = pair
    rec = Recorder()
    sub = b.subscribe_liveliness("test/lsub/*", rec)
    net.settle()
    a.declare_liveliness("test/lsub/1")
    rec.wait_count(1)
    sub.close()
    a.declare_liveliness("test/lsub/2")
    time.sleep(max(net.settle_s, 0.05))
    assert rec.items == [("test/lsub/1", True)]


# ---------------------------------------------------------------- close


def test_close_is_idempotent_and_later_use_raises(net):
    t = net.open()
    sub = t.subscribe("test/closed", lambda k, p: None)
    token = t.declare_liveliness("test/closed/token")
    t.close()
    t.close()
    assert t.closed and sub.closed and token.closed
    sub.close()  # harmless after the transport is gone
    with pytest.raises(TransportClosedError, match="closed"):
        t.publish("test/closed", b"x")
    with pytest.raises(TransportClosedError):
        t.subscribe("test/closed", lambda k, p: None)
    with pytest.raises(TransportClosedError):
        t.declare_liveliness("test/closed/again")
    with pytest.raises(TransportClosedError):
        t.subscribe_liveliness("test/**", lambda k, a: None)


def test_context_manager_closes(net):
    with net.open() as t:
        sub = t.subscribe("test/cm", lambda k, p: None)
    assert t.closed and sub.closed


def test_closed_transport_receives_nothing(net, pair):
    a, b = pair
    rec, other = Recorder(), Recorder()
    b.subscribe("test/rx", rec)
    c = net.open()
    c.subscribe("test/rx", other)
    net.settle()
    a.publish("test/rx", b"1")
    rec.wait_count(1)
    b.close()
    a.publish("test/rx", b"2")
    other.wait_count(2)
    assert rec.items == [("test/rx", b"1")]
