"""What the integration tests share: free TCP and UDP ports, and an inbox that collects messages from transport
threads and waits for a condition on them."""
from __future__ import annotations

import socket
import threading


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port nothing is bound to right now (CAN over udp_multicast, VISCA over IP)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("", 0))
        return sock.getsockname()[1]


class Inbox:
    """Items added by transport callbacks; wait(pred) blocks until pred(items) holds or times out."""

    def __init__(self):
        self.items = []
        self.cond = threading.Condition()

    def add(self, x):
        with self.cond:
            self.items.append(x)
            self.cond.notify_all()

    def wait(self, pred, timeout=10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: pred(self.items), timeout)

    def snapshot(self) -> list:
        with self.cond:
            return list(self.items)
