"""ZenohTransport publishes through one declared publisher per key (issue 15: session.put resolved
the key and its routes on every call): declared once per key, in order with the others, bounded
(MAX_PUBLISHERS, then session.put), undeclared by close, and a publish after close still raises."""
from __future__ import annotations

import threading
import time

import pytest
import zenoh

from anchorbot.common import transport as tr
from anchorbot.common.transport import TransportClosedError, ZenohTransport
from tests.net_support import free_port

pytestmark = pytest.mark.zenoh


class CountingSession:
    """The real session, counting declare_publisher and put calls."""

    def __init__(self, session):
        self._session = session
        self.declared: list[str] = []
        self.session_puts = 0

    def declare_publisher(self, key, *a, **k):
        self.declared.append(str(key))
        return self._session.declare_publisher(key, *a, **k)

    def put(self, *a, **k):
        self.session_puts += 1
        return self._session.put(*a, **k)

    def __getattr__(self, name):
        return getattr(self._session, name)


def test_one_publisher_per_key_in_order_bounded_and_undeclared_at_close(monkeypatch):
    port = free_port()
    a = ZenohTransport(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])
    b = ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[f"tcp/127.0.0.1:{port}"])
    try:
        got: list[tuple[str, bytes]] = []
        cond = threading.Condition()

        def on(key, payload):
            with cond:
                got.append((key, payload))
                cond.notify_all()
        b.subscribe("pubs/**", on)
        time.sleep(0.3)  # the subscription reaches a's session
        counting = CountingSession(a._session)
        a._session = counting
        monkeypatch.setattr(tr, "MAX_PUBLISHERS", 2)
        sent = [("pubs/x", b"1"), ("pubs/y", b"2"), ("pubs/x", b"3"), ("pubs/z", b"4"), ("pubs/y", b"5"),
                ("pubs/z", b"6")]
        for key, payload in sent:
            a.publish(key, payload)
        with cond:
            assert cond.wait_for(lambda: len(got) >= len(sent), 5.0), got
        assert got == sent
        assert counting.declared == ["pubs/x", "pubs/y"]  # once each; pubs/z beyond the bound
        assert counting.session_puts == 2
        publishers = list(a._publishers.values())
        a._session = counting._session
        a.close()
        assert a._publishers == {}
        with pytest.raises(zenoh.ZError):  # undeclared: zenoh refuses to put on them
            publishers[0].put(b"late")
        with pytest.raises(TransportClosedError):
            a.publish("pubs/x", b"after close")
    finally:
        a.close()
        b.close()
