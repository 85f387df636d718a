"""The query half of the Transport contract (queryables and get: operator commands with replies),
on MemoryTransport and ZenohTransport alike (the fixtures of tests/test_transport_contract.py)."""
from __future__ import annotations

import threading

import pytest

from anchorbot.common.transport import TransportClosedError
from tests import test_transport_contract as contract
from tests.test_transport_contract import WAIT_S, Recorder

net, pair = contract.net, contract.pair   # the same fixtures: each transport, and two open sessions


def test_a_query_gets_every_reply_in_order_then_is_done(net, pair):
    a, b = pair
    seen = Recorder()

    def answer(q):
        seen(q.key, q.payload)
        q.reply(b"accepted")
        q.reply(b"done")  # same key, not merged with the first
        q.finish()

    b.declare_queryable("test/q/cmd", answer)
    net.settle()
    replies = Recorder()
    pending = a.get("test/q/cmd", b"\x00payload\xff", replies, timeout_s=WAIT_S)
    assert pending.wait(WAIT_S)
    assert seen.items == [("test/q/cmd", b"\x00payload\xff")]
    assert [r[0] for r in replies.items] == [b"accepted", b"done"] and pending.replies == 2


def test_a_query_can_be_answered_later_from_another_thread(net, pair):
    a, b = pair
    held = []
    got = threading.Event()

    def keep(q):
        held.append(q)
        got.set()

    b.declare_queryable("test/q/*", keep)
    net.settle()
    replies = Recorder()
    pending = a.get("test/q/slow", b"", replies, timeout_s=WAIT_S)
    assert got.wait(WAIT_S)
    held[0].reply(b"accepted")
    replies.wait_count(1)
    assert not pending.done
    threading.Thread(target=lambda: (held[0].reply(b"done"), held[0].finish())).start()
    assert pending.wait(WAIT_S)
    assert [r[0] for r in replies.items] == [b"accepted", b"done"]
    assert held[0].reply(b"late") is False  # finished: nothing more goes out


def test_a_query_nobody_answers_is_done_without_replies(net, pair):
    a, _ = pair
    replies = Recorder()
    pending = a.get("test/q/nobody", b"x", replies, timeout_s=WAIT_S)
    assert pending.wait(WAIT_S)
    assert replies.items == [] and pending.replies == 0


def test_an_unfinished_query_ends_at_the_timeout_and_later_replies_are_dropped(net, pair):
    a, b = pair
    held = []
    b.declare_queryable("test/q/hang", held.append)
    net.settle()
    replies = Recorder()
    pending = a.get("test/q/hang", b"", replies, timeout_s=0.3)
    assert pending.wait(WAIT_S)
    assert held, "the queryable never saw the query"
    held[0].reply(b"too late")
    held[0].finish()
    assert replies.items == []


def test_a_closed_queryable_answers_no_more(net, pair):
    a, b = pair
    calls = Recorder()
    q = b.declare_queryable("test/q/gone", lambda query: (calls(query.key), query.finish()))
    net.settle()
    assert a.get("test/q/gone", b"", Recorder(), WAIT_S).wait(WAIT_S)
    calls.wait_count(1)
    q.close()
    net.settle()
    assert a.get("test/q/gone", b"", Recorder(), WAIT_S).wait(WAIT_S)
    assert len(calls.items) == 1


def test_get_needs_a_concrete_key_and_an_open_transport(net):
    t = net.open()
    with pytest.raises(ValueError):
        t.get("test/q/*", b"", Recorder(), 1.0)
    t.close()
    with pytest.raises(TransportClosedError):
        t.get("test/q/x", b"", Recorder(), 1.0)
    with pytest.raises(TransportClosedError):
        t.declare_queryable("test/q/x", lambda q: None)
