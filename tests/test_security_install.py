"""Issue 14: what deploy/install.sh stages for pc1 and pc2: one user per unit, each unit reading only
its own credentials (LoadCredential=), pc2 receiving only pc2's secrets, and the staged files,
handed over as systemd would, running a robot whose routers link over mutual TLS.

Before: one Unix user `anchorbot` for every unit, every password readable by it (0640
root:anchorbot), and the README's `scp -r /etc/anchorbot/secrets` copied all of them to pc2."""
from __future__ import annotations

import configparser
import json
import os
import shutil
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.zenoh
zenoh = pytest.importorskip("zenoh")
if shutil.which("openssl") is None:
    pytest.skip("needs openssl for the routers' certificates", allow_module_level=True)

from anchorbot.tools.ops.router import Router, router_config  # noqa: E402
from tests.net_support import free_port  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNITS = {"pc1": ("router", "base", "anchoring"), "pc2": ("router", "vision")}
RUN = "/run/credentials/anchorbot-router.service"


@pytest.fixture(scope="module")
def staged(tmp_path_factory):
    root = tmp_path_factory.mktemp("install")
    env = dict(os.environ, PYTHON=sys.executable)
    for machine, extra in (("pc1", []), ("pc2", ["--secrets", str(root / "pc1/etc/anchorbot/secrets/pc2-bundle")])):
        out = subprocess.run(["sh", str(DEPLOY / "install.sh"), "--machine", machine, "--destdir", str(root / machine),
                              "--skip-venv", *extra], capture_output=True, text=True, timeout=120, env=env)
        assert out.returncode == 0, out.stdout + out.stderr
    return {m: root / m / "etc" / "anchorbot" for m in ("pc1", "pc2")}


def _credentials(unit: str) -> dict[str, str]:
    """LoadCredential= of a unit: {credential name: source path}."""
    out = {}
    for line in (DEPLOY / f"anchorbot-{unit}.service").read_text().splitlines():
        if line.startswith("LoadCredential="):
            name, _, src = line[len("LoadCredential="):].partition(":")
            out[name] = src
    return out


def test_one_user_per_unit_each_reading_only_its_own_credentials(staged):
    users = set()
    for machine, units in UNITS.items():
        for u in units:
            cp = configparser.ConfigParser(strict=False, interpolation=None)
            cp.optionxform = str
            cp.read(DEPLOY / f"anchorbot-{u}.service")
            users.add(cp["Service"]["User"])
            creds = _credentials(u)
            folder = staged[machine] / "credentials" / u
            # the unit's credential folder holds exactly what it loads, root only
            assert {p.name for p in folder.iterdir()} == set(creds), (machine, u)
            assert all(src == f"/etc/anchorbot/credentials/{u}/{name}" for name, src in creds.items())
            assert stat.S_IMODE(folder.stat().st_mode) == 0o700
            for p in folder.iterdir():
                assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
            if u != "router":  # a service's file holds its own password and no other
                pws = {p.stem: p.read_text().strip() for p in (staged["pc1"] / "secrets").glob("*.pw")}
                text = (folder / "zenoh.json5").read_text()
                assert [n for n, pw in pws.items() if pw in text] == [u]
    assert len(users) == len({u for units in UNITS.values() for u in units}), users
    for machine in UNITS:  # every secret root only
        for p in (staged[machine] / "secrets").rglob("*"):
            mode = stat.S_IMODE(p.stat().st_mode)
            assert mode in ((0o700,) if p.is_dir() else (0o600, 0o644)), (p, oct(mode))
            assert mode != 0o644 or p.suffix == ".pem", p  # only certificates are readable


def test_pc2_receives_only_pc2s_secrets(staged):
    pws = {p.stem: p.read_text().strip() for p in (staged["pc1"] / "secrets").glob("*.pw")}
    ca_key = (staged["pc1"] / "secrets" / "tls" / "ca.key").read_text()
    pc1_key = (staged["pc1"] / "secrets" / "tls" / "router-pc1.key").read_text()
    found = {}
    for p in staged["pc2"].rglob("*"):
        if p.is_file():
            text = p.read_text(errors="replace")
            for name, pw in pws.items():
                if pw in text:
                    found.setdefault(name, p)
            assert ca_key not in text and pc1_key not in text, f"{p} holds a pc1 key"
    assert set(found) == {"vision", "operator", "dashboard", "recorder", "router-pc2"}, found


def _as_systemd_would(staged: Path, unit: str, into: Path, overrides: dict) -> Path:
    """The unit's credentials copied to `into` (its %d), the router's paths pointed there."""
    into.mkdir()
    for p in (staged / "credentials" / unit).iterdir():
        shutil.copy(p, into / p.name)
    path = into / "zenoh.json5"
    config = zenoh.Config.from_json5(path.read_text().replace(RUN, str(into)))
    for key, value in overrides.items():
        config.insert_json5(key, json.dumps(value))
    path.write_text(str(config))
    return path


def test_the_staged_robot_links_its_routers_and_enforces_the_matrix(staged, tmp_path):
    p1, p1_tls, p2 = free_port(), free_port(), free_port()
    r1 = Router(router_config(_as_systemd_would(staged["pc1"], "router", tmp_path / "r1", {}),
                              listen=[f"tcp/127.0.0.1:{p1}", f"tls/127.0.0.1:{p1_tls}"]), watch="")
    r2 = Router(router_config(_as_systemd_would(staged["pc2"], "router", tmp_path / "r2", {}),
                              listen=[f"tcp/127.0.0.1:{p2}"], connect=[f"tls/127.0.0.1:{p1_tls}"]), watch="")
    sessions = []
    try:
        def service(machine: str, unit: str, port: int):
            path = _as_systemd_would(staged[machine], unit, tmp_path / f"{unit}-creds",
                                     {"connect/endpoints": [f"tcp/127.0.0.1:{port}"]})
            s = zenoh.open(zenoh.Config.from_file(str(path)))
            sessions.append(s)
            return s
        base, vision = service("pc1", "base", p1), service("pc2", "vision", p2)
        got, cond = [], threading.Condition()

        def on_sample(sample):
            with cond:
                got.append(str(sample.key_expr))
                cond.notify_all()
        base.declare_subscriber("anchorbot/inst/**", on_sample)
        faces, cmd = "anchorbot/inst/percept/faces", "anchorbot/inst/cmd/velocity"
        end = time.monotonic() + 15
        with cond:
            while faces not in got and time.monotonic() < end:
                vision.put(cmd, b"forged")  # vision may not command: never arrives
                vision.put(faces, b"f")
                cond.wait(0.1)
        assert faces in got, "pc2's vision never reached pc1's base over the staged routers"
        assert cmd not in got
    finally:
        for s in sessions:
            s.close()
        r2.close()
        r1.close()
