"""The access matrix as observed, before and after issue 14: the matrix test's harness
(tests/test_security_access_matrix.py) against the routers of commit 001189c (ACL with the routers'
fixed ids ab00a1/ab00a2, user `router`, tcp link) or of the working tree. Prints, per login and
Zenoh id, which motion/operator/percept keys a put of theirs reached pc1's base receiver with.

    .venv/bin/python -m tests.security_matrix_before before   # pc1's router only (an id ab00a1 would
    .venv/bin/python -m tests.security_matrix_before after    # collide with the router's own id)
"""
from __future__ import annotations

import collections
import subprocess
import sys
import tempfile
from pathlib import Path

import tests.test_security_access_matrix as t
from tests.security_robot import ROOT, Router, SecureRobot, router_config, secure_config_text

BEFORE = "001189c"


class OldRobot(SecureRobot):
    """pc1's router as deploy/ composed it at BEFORE."""

    def start_router(self, machine: str):
        if machine != "pc1":
            return None
        old = Path(tempfile.mkdtemp())
        for src, dst in (("config/zenoh-router-pc1.json5", "router.json5"), ("deploy/zenoh-access-control.json5", "acl.json5")):
            (old / dst).write_text(subprocess.run(["git", "show", f"{BEFORE}:{src}"], cwd=ROOT, check=True,
                                                  capture_output=True, text=True).stdout)
        with open(self.dictionary, "a") as f:
            f.write("router:router-pw\n")
        text = secure_config_text(old / "router.json5", old / "acl.json5", "router", "router-pw", self.dictionary,
                                  {"connect/endpoints": []}, zid="ab00a1")
        (old / "composed.json5").write_text(text)
        self.routers[machine] = Router(router_config(old / "composed.json5",
                                                     listen=[f"tcp/127.0.0.1:{self.port[machine]}"]), watch="")
        return self.routers[machine]


def main(mode: str) -> int:
    if mode == "before":
        t.MACHINES, t.ZIDS = ("pc1",), ("ab00a2", None)
    t.LOGINS = tuple(login for login in t.LOGINS if login in t.access_matrix.CLIENT_USERS)
    robot = (OldRobot if mode == "before" else SecureRobot)(Path(tempfile.mkdtemp()))
    try:
        got, _ = t.observe(robot)
    finally:
        robot.close()
    rows = collections.defaultdict(set)
    for rx, at, login, zid, key in got:
        if rx == at == "pc1":
            rows[(login, zid)].add(key.split(f"/{t.ROBOT}/")[1])
    for login in t.LOGINS:
        for zid in (z or "ordinary" for z in t.ZIDS):
            keys = sorted(k for k in rows.get((login, zid), ()) if k.startswith(("cmd", "op", "anchor/interest", "percept")))
            print(f"{login:10} id {zid:9} {' '.join(keys) or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "after"))
