"""The bus of `anchorbot up` on one machine: a Zenoh Unix socket that only this Unix user can reach.

Issue 14: over TCP on loopback any local process could put cmd/velocity, anchor/interest or op/**.
`up` (without --port) listens on unixsock-stream/<runtime dir>/bus-<robot>/zenoh.sock, in a 0700
directory of this user (the runtime dir of tools/ops/up.py: $XDG_RUNTIME_DIR/anchorbot, else
<tmp>/anchorbot-<uid>); every service is a client of it. `anchorbot follow|enrol` find it there
without flags. Not covered: the simulator's VISCA TCP port and its CAN bus (UDP multicast).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

SOCKET = "zenoh.sock"


class LocalBusError(RuntimeError):
    """The bus directory is not this user's alone."""


def bus_dir(robot: str, base: Path | None = None, create: bool = True) -> Path:
    """<runtime dir>/bus-<robot>, made 0700; refused if it (or the runtime dir) is another user's
    or open to others (a directory planted in /tmp by someone else)."""
    if base is None:
        from anchorbot.tools.ops.up import runtime_dir
        base = runtime_dir()
    folder = base / f"bus-{robot}"
    if create:
        base.mkdir(parents=True, exist_ok=True, mode=0o700)
        folder.mkdir(exist_ok=True, mode=0o700)
    for d in (base, folder):
        if not d.exists():
            continue
        st = d.lstat()
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            raise LocalBusError(f"{d} is not a directory of this user: refusing to put the robot's bus there")
        if st.st_mode & 0o077:
            if create:
                os.chmod(d, 0o700)
            else:
                raise LocalBusError(f"{d} is open to other users (mode {stat.S_IMODE(st.st_mode):o})")
    return folder


def endpoint(robot: str, base: Path | None = None) -> str:
    """The hub's listen endpoint (the directory is made; a stale socket of a dead run is removed:
    the caller holds the robot's lock, see tools/ops/up.py lock_robot)."""
    path = bus_dir(robot, base) / SOCKET
    if path.is_socket():
        path.unlink()
    return f"unixsock-stream/{path}"


def find(robot: str, base: Path | None = None) -> str | None:
    """The endpoint of a running `up` of `robot` for this user, or None."""
    try:
        path = bus_dir(robot, base, create=False) / SOCKET
    except LocalBusError:
        return None
    return f"unixsock-stream/{path}" if path.is_socket() else None
