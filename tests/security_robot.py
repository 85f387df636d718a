"""The secured robot of the access tests on loopback: pc1's and pc2's routers composed as install.sh
does (deploy/access_matrix.py, usrpwd dictionary, each router's user and certificate; pc2's router
opens a mutual-TLS link to pc1's) and client sessions of any user with any Zenoh id.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "deploy"))
import access_matrix  # noqa: E402
import router_certificates  # noqa: E402
from zenoh_secure_config import router_tls, secure_config_text  # noqa: E402

from anchorbot.tools.ops.router import Router, router_config  # noqa: E402
from tests.net_support import free_port  # noqa: E402

OPENSSL = shutil.which("openssl")


class SecureRobot:
    """Passwords, dictionary, certificates and the two routers; `client()` opens a session."""

    def __init__(self, tmp: Path, acl: dict | None = None):
        import zenoh

        self._zenoh = zenoh
        self.tmp = tmp
        self.passwords = {u: f"{u}-secret-{os.getpid()}" for u in access_matrix.USERS}
        self.dictionary = tmp / "zenoh-users.txt"
        self.dictionary.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        self.tls = tmp / "tls"
        ca_key, ca_pem = router_certificates.ensure_ca(self.tls)
        for machine in ("pc1", "pc2"):
            router_certificates.make_certificate(self.tls, access_matrix.ROUTER_USERS[machine], ["127.0.0.1"],
                                                 ca_key, ca_pem)
        self.acl = acl if acl is not None else access_matrix.access_control()
        self.port = {"pc1": free_port(), "pc2": free_port()}
        self.tls_port = free_port()
        self.routers: dict[str, Router] = {}
        self.start_router("pc1")
        self.start_router("pc2")

    def start_router(self, machine: str) -> Router:
        user = access_matrix.ROUTER_USERS[machine]
        connect = [f"tls/127.0.0.1:{self.tls_port}"] if machine == "pc2" else []
        text = secure_config_text(ROOT / "config" / f"zenoh-router-{machine}.json5", self.acl, user,
                                  self.passwords[user], self.dictionary, {"connect/endpoints": connect},
                                  tls=router_tls(self.tls, machine))
        path = self.tmp / f"zenoh-router-{machine}.json5"
        path.write_text(text)
        listen = [f"tcp/127.0.0.1:{self.port[machine]}"]
        if machine == "pc1":
            listen.append(f"tls/127.0.0.1:{self.tls_port}")
        self.routers[machine] = Router(router_config(path, listen=listen), watch="")
        return self.routers[machine]

    def client(self, user: str | None, machine: str = "pc1", zid: str | None = None,
               password: str | None = None, timeout_ms: int = 3000):
        """A client session at `machine`'s router as `user` (its password unless given), id `zid`."""
        zenoh = self._zenoh
        config = zenoh.Config.from_file(str(ROOT / "config" / "zenoh-dashboard.json5"))
        config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port[machine]}"]))
        config.insert_json5("connect/timeout_ms", str(timeout_ms))
        if zid is not None:
            config.insert_json5("id", json.dumps(zid))
        if user:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            config.insert_json5("transport/auth/usrpwd/password",
                                json.dumps(password if password is not None else self.passwords[user]))
        return zenoh.open(config)

    def linked(self, timeout_s: float = 10.0) -> bool:
        """Whether pc2's router has its link to pc1's (over TLS)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(True for _ in self.routers["pc2"].session.info.routers_zid()):
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        for r in self.routers.values():
            r.close()
        self.routers = {}
