"""The systemd notify protocol (sd_notify): READY=1, WATCHDOG=1, STOPPING=1 datagrams to $NOTIFY_SOCKET.

A few lines instead of a dependency. Supports filesystem sockets and abstract-namespace sockets
('@name'). The watchdog period is half of $WATCHDOG_USEC (as sd_watchdog_enabled advises), and only
if $WATCHDOG_PID is unset or names this process. Without NOTIFY_SOCKET every call does nothing.
"""
from __future__ import annotations

import logging
import os
import socket
from typing import Mapping

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Sends state lines to the service manager; errors are logged, never raised."""

    def __init__(self, env: Mapping[str, str] | None = None):
        env = os.environ if env is None else env
        self.address: str | None = None
        self._sock: socket.socket | None = None
        self.watchdog_interval_s: float | None = None
        raw = env.get("NOTIFY_SOCKET", "")
        if raw:
            if raw.startswith("@"):
                self.address = "\0" + raw[1:]
            elif raw.startswith("/"):
                self.address = raw
            else:
                log.warning("NOTIFY_SOCKET=%r is neither a path nor '@abstract'; not notifying", raw)
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
            if usec:
                try:
                    if (not pid or int(pid) == os.getpid()) and int(usec) > 0:
                        self.watchdog_interval_s = int(usec) / 2 / 1e6
                except ValueError:
                    log.warning("ignoring WATCHDOG_USEC=%r / WATCHDOG_PID=%r", usec, pid)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *lines: str) -> bool:
        """Send the lines as one datagram; True if it was sent."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto("\n".join(lines).encode(), self.address)
            return True
        except OSError as exc:
            log.debug("sd_notify %s failed: %s", lines, exc)
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
