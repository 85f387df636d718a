"""A second SIGTERM that arrives while the first one's handler is inside threading.Event.set() (whose
lock is not re-entrant) must not deadlock the service: the handler stops once (a base that got four
SIGTERMs from its dead parent within 7 ms hung in CI)."""
from __future__ import annotations

import signal
import threading

from anchorbot.common import keys
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.transport import MemoryTransport


class _SignalInsideSet(threading.Event):
    """An Event whose set() takes its lock as threading.Event does and, inside it, lets a second
    signal handler run (what a signal delivered at that moment does)."""

    def __init__(self, on_inside) -> None:
        super().__init__()
        self.on_inside = on_inside

    def set(self) -> None:
        with self._cond:
            self._flag = True
            hook, self.on_inside = self.on_inside, None
            if hook is not None:
                hook()
            self._cond.notify_all()


def test_a_second_signal_inside_the_first_handler_does_not_deadlock():
    with MemoryTransport() as t:
        service = Service(ServiceSpec("demo", inputs={}, outputs=[keys.LEG_PERCEPTS]), t, "r")
        service._stop = _SignalInsideSet(lambda: service._on_signal(signal.SIGTERM, None))
        done = threading.Event()

        def first_signal() -> None:
            service._on_signal(signal.SIGTERM, None)
            done.set()

        threading.Thread(target=first_signal, daemon=True).start()
        assert done.wait(10.0), "the second signal's handler deadlocked in Event.set()"
        assert service.stopping
