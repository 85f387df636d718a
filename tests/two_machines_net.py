"""The two-machine harness of tests/test_two_machines*.py: pc1 and pc2 as network namespaces joined by
a veth pair (pc1 10.77.0.1, pc2 10.77.0.2), with the deployment's router topology and files.

One `anchorbot router` per namespace (config/zenoh-router-pcN.json5 + deploy/access_matrix.py
+ usrpwd + the routers' certificates, composed by deploy/zenoh_secure_config.py as install.sh does); every service an
authenticated client of its namespace's router; monitors (tests/two_machines_monitor.py) are
dashboard-user clients printing JSON events with CLOCK_MONOTONIC times, which namespaces share.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from anchorbot.tools.ops import launcher
from tests.synthetic_scans import write_scan_folder

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "deploy"))
import access_matrix  # noqa: E402
import router_certificates  # noqa: E402
from zenoh_secure_config import router_tls, secure_config_text  # noqa: E402

IP = shutil.which("ip")
USERS = ("router-pc1", "router-pc2", "base", "anchoring", "vision", "sim", "operator", "dashboard")


def netns_unusable() -> str | None:
    """Why network namespaces cannot be used here (None: they can)."""
    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    if IP is None:
        return "needs iproute2's `ip`"
    probe = f"abprobe{uuid.uuid4().hex[:6]}"
    out = subprocess.run([IP, "netns", "add", probe], capture_output=True, text=True)
    if out.returncode != 0:
        return f"`ip netns add` fails here: {out.stderr.strip()}"
    subprocess.run([IP, "netns", "del", probe], capture_output=True)
    return None


def sh(*args: str) -> None:
    subprocess.run([IP, *args], check=True, capture_output=True, text=True)


class Proc:
    """A process in a namespace; stdout lines (JSON for monitors) collected by a thread."""

    def __init__(self, ns: str, name: str, argv: list[str], env: dict[str, str], log_dir: Path):
        self.name = name
        self.log = open(log_dir / f"{name}.log", "w")
        self.p = launcher.spawn([sys.executable, *argv], subprocess.PIPE, env, ROOT, new_session=False,
                                stdin=None, stderr=self.log, prefix=(IP, "netns", "exec", ns), text=True)
        self.events: list[dict] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            try:
                self.events.append(json.loads(line))
            except ValueError:
                pass

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.log.close()


class Robot:
    """world "scans": pc1's base replays synthetic scans, the settings are config/robot-pcN.toml;
    world "sim": the simulator runs on pc1 (laser, camera, drives over CAN, pan-tilt) and every
    service uses config/sim.toml, with the zenoh settings of the router topology."""

    def __init__(self, tmp: Path, world: str = "scans"):
        self.world = world
        tag = uuid.uuid4().hex[:6]
        self.ns1, self.ns2 = f"ab-pc1-{tag}", f"ab-pc2-{tag}"
        self.if1, self.if2 = f"abv1{tag}", f"abv2{tag}"
        self.robot = f"two{tag}"
        self.tmp = tmp
        self.procs: dict[str, Proc] = {}
        self.scans = write_scan_folder(tmp / "scans", n_scans=60)
        self.zenoh_files = self._compose_zenoh_files()

    def _compose_zenoh_files(self) -> dict[str, Path]:
        """What install.sh writes to /etc/anchorbot: the routers' and each client's zenoh file."""
        passwords = {u: f"{u}-{uuid.uuid4().hex[:12]}" for u in USERS}
        dictionary = self.tmp / "zenoh-users.txt"
        dictionary.write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
        files = {}
        tls = self.tmp / "tls"
        ca_key, ca_pem = router_certificates.ensure_ca(tls)
        for machine, ip in (("pc1", "10.77.0.1"), ("pc2", "10.77.0.2")):
            router_certificates.make_certificate(tls, f"router-{machine}", [ip], ca_key, ca_pem)
            files[f"router-{machine}"] = (ROOT / "config" / f"zenoh-router-{machine}.json5",
                                          access_matrix.access_control(), f"router-{machine}", dictionary,
                                          router_tls(tls, machine))
        for user, machine in (("base", "pc1"), ("anchoring", "pc1"), ("vision", "pc2"), ("sim", "pc1"),
                              ("dashboard", "pc1")):
            files[user] = (ROOT / "config" / f"zenoh-{machine}.json5", None, user, None, None)
        out = {}
        for name, (source, acl, user, dic, tls_files) in files.items():
            path = self.tmp / f"zenoh-{name}.json5"
            path.write_text(secure_config_text(source, acl, user, passwords[user], dic, tls=tls_files))
            out[name] = path
        return out

    def net_up(self) -> None:
        sh("netns", "add", self.ns1)
        sh("netns", "add", self.ns2)
        sh("link", "add", self.if1, "type", "veth", "peer", "name", self.if2)
        sh("link", "set", self.if1, "netns", self.ns1)
        sh("link", "set", self.if2, "netns", self.ns2)
        sh("-n", self.ns1, "addr", "add", "10.77.0.1/24", "dev", self.if1)
        sh("-n", self.ns2, "addr", "add", "10.77.0.2/24", "dev", self.if2)
        for ns, dev in ((self.ns1, self.if1), (self.ns2, self.if2)):
            sh("-n", ns, "link", "set", "lo", "up")
            sh("-n", ns, "link", "set", dev, "up")
        # the simulator's CAN bus is UDP multicast on loopback (config/sim.toml can_interface)
        sh("-n", self.ns1, "link", "set", "lo", "multicast", "on")
        sh("-n", self.ns1, "route", "add", "224.0.0.0/4", "dev", "lo")

    def net_down(self) -> None:
        for ns in (self.ns1, self.ns2):
            subprocess.run([IP, "netns", "del", ns], capture_output=True)

    def env(self, machine: str, user: str, **extra: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("ANCHORBOT_", "NOTIFY_SOCKET", "WATCHDOG"))}
        env.update(PYTHONPATH=str(ROOT), ANCHORBOT_CONFIG=str(ROOT / "config" / f"robot-{machine}.toml"),
                   ANCHORBOT_ZENOH__CONFIG_FILE=str(self.zenoh_files[user]),
                   ANCHORBOT_ROBOT__NAME=self.robot, ANCHORBOT_LOG__LEVEL="INFO")
        if self.world == "sim":  # sim.toml's peer endpoints replaced by the client of the local router
            env.update(ANCHORBOT_CONFIG=str(ROOT / "config" / "sim.toml"), ANCHORBOT_ZENOH__MODE="client",
                       ANCHORBOT_ZENOH__LISTEN="[]", ANCHORBOT_ZENOH__CONNECT='["tcp/127.0.0.1:7447"]',
                       ANCHORBOT_VISION__IDENTITIES_FILE=str(self.tmp / "identities.npz"))
        env.update(extra)
        return env

    def start(self, name: str) -> Proc:
        ns1 = self.ns1
        if name in ("router1", "router2"):
            ns, machine = (ns1, "pc1") if name == "router1" else (self.ns2, "pc2")
            proc = Proc(ns, name, ["-m", "anchorbot.tools.ops.router", "--config", str(self.zenoh_files[f"router-{machine}"])],
                        self.env(machine, "base"), self.tmp)
        elif self.world == "sim" and name in ("sim", "base", "anchoring"):
            proc = Proc(ns1, name, ["-m", f"anchorbot.services.{name}"], self.env("pc1", name), self.tmp)
        elif self.world == "sim" and name == "vision":  # the real vision service, on the sim's frames
            proc = Proc(self.ns2, name, ["-m", "anchorbot.services.vision"], self.env("pc2", "vision"), self.tmp)
        elif name == "base":
            from anchorbot.services.base.service import BaseSection
            extra = {}
            fields = BaseSection.model_fields
            if "can" in fields:
                extra["ANCHORBOT_BASE__CAN__ENABLED"] = "false"  # no drives on this test robot
            if "leg_preset" in fields:
                extra["ANCHORBOT_BASE__LEG_PRESET"] = "paper"  # the paper's rule: no model file needed
            if "ptz" in fields:
                extra["ANCHORBOT_BASE__PTZ__ENABLED"] = "false"
            proc = Proc(ns1, name, ["-m", "anchorbot.services.base", "--scans", str(self.scans), "--loop"],
                        self.env("pc1", "base", **extra), self.tmp)
        elif name.startswith("anchoring"):
            correction = "false" if name.endswith("-uncorrected") else "true"
            proc = Proc(ns1, name, ["-m", "anchorbot.services.anchoring"],
                        self.env("pc1", "anchoring", ANCHORBOT_ANCHORING__CLOCK_CORRECTION=correction), self.tmp)
        elif name.startswith("vision"):
            offset = name.split("+", 1)[1] if "+" in name else "0"
            proc = Proc(self.ns2, name, ["-m", "tests.two_machines_faces"],
                        self.env("pc2", "vision", ANCHORBOT_TEST_CLOCK_OFFSET_NS=offset), self.tmp)
        elif name in ("monitor1", "monitor2"):  # dashboards: clients of their machine's router
            ns, machine = (ns1, "pc1") if name == "monitor1" else (self.ns2, "pc2")
            proc = Proc(ns, name, ["-m", "tests.two_machines_monitor"], self.env(machine, "dashboard"), self.tmp)
        else:
            raise ValueError(name)
        self.procs[name] = proc
        return proc

    def stop_all(self) -> None:
        for p in self.procs.values():
            p.stop()

    def logs(self) -> str:
        out = []
        for name in self.procs:
            path = self.tmp / f"{name}.log"
            if path.exists():
                out.append(f"--- {name}\n" + "\n".join(path.read_text().splitlines()[-15:]))
        return "\n".join(out)


def wait(pred, timeout_s: float, what: str, robot: Robot):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.02)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{robot.logs()}")


def persons_since(mon: Proc, t0: float) -> list[dict]:
    return [e for e in list(mon.events) if "persons" in e and e["t"] >= t0]


def liveliness(mon: Proc, service: str, up: bool, t0: float) -> dict | None:
    return next((e for e in list(mon.events) if e.get("alive") == service and e["up"] is up and e["t"] >= t0), None)


def tracked(mon: Proc, t0: float, face: bool = True) -> bool:
    recent = persons_since(mon, t0)
    return len(recent) >= 3 and all(e["legs"] and (e["face"] or not face) for e in recent[-3:])


def data_since(mon: Proc, kind: str, t0: float) -> int:
    return sum(1 for e in list(mon.events) if e.get("data") == kind and e["t"] >= t0)


