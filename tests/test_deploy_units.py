"""systemd units and targets of deploy/: `systemd-analyze verify` accepts them, the hardening and
notify settings are there, targets and units agree, and install.sh stages the files.

`systemd-analyze verify` checks that ExecStart's binary exists, so it runs on temporary copies whose
ExecStart points to an executable that exists here (the project's .venv/bin/anchorbot if present,
else /bin/true); --man=no skips the Documentation= man-page lookup. Any line it prints (an unknown
key is only a warning with exit code 0) fails the test. Nothing here starts systemd or a unit.
"""
from __future__ import annotations

import configparser
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
SERVICES = ("base", "vision", "anchoring", "sim")
TARGETS = {"pc1": ("base", "anchoring"), "pc2": ("vision",)}
EXPOSURE = {"anchoring": 1.6, "sim": 1.6, "router": 1.6, "vision": 1.8, "base": 2.0}  # at most today's
ANALYZE = shutil.which("systemd-analyze") or ("/usr/bin/systemd-analyze" if Path("/usr/bin/systemd-analyze").exists() else None)
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed (apt install systemd)")


def unit(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    cp.optionxform = str  # keys are case-sensitive
    cp.read(path)
    return cp


def multi(path: Path, section: str, key: str) -> list[str]:
    """Every value of a key that may repeat (configparser keeps only the last)."""
    out, current = [], None
    for line in path.read_text().splitlines():
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section and line.startswith(key + "="):
            out.append(line[len(key) + 1:])
    return out


@pytest.fixture(scope="module")
def verify_copies(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("units")
    exe = ROOT / ".venv" / "bin" / "anchorbot"
    target = str(exe) if exe.exists() and os.access(exe, os.X_OK) else "/bin/true"
    for src in DEPLOY.glob("anchorbot-*"):
        (d / src.name).write_text(src.read_text().replace("/opt/anchorbot/venv/bin/anchorbot", target))
    return d


@needs_analyze
@pytest.mark.parametrize("name", [f"anchorbot-{s}.service" for s in (*SERVICES, "router")] +
                         [f"anchorbot-{m}.target" for m in TARGETS])
def test_systemd_analyze_verify_accepts_the_unit(verify_copies, name):
    out = subprocess.run([ANALYZE, "verify", "--man=no", f"./{name}"], cwd=verify_copies,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and not (out.stdout + out.stderr).strip(), out.stdout + out.stderr


@needs_analyze
def test_verify_would_catch_a_typo(verify_copies):
    """The check above can fail: an unknown key is reported."""
    bad = verify_copies / "anchorbot-typo.service"
    bad.write_text((verify_copies / "anchorbot-base.service").read_text().replace("Restart=", "Restartt="))
    out = subprocess.run([ANALYZE, "verify", "--man=no", "./anchorbot-typo.service"], cwd=verify_copies,
                         capture_output=True, text=True, timeout=60)
    assert "Unknown key" in out.stdout + out.stderr


@needs_analyze
@pytest.mark.parametrize("service", (*SERVICES, "router"))
def test_security_exposure_is_low(verify_copies, service):
    out = subprocess.run([ANALYZE, "security", "--offline=yes", "--no-pager", f"./anchorbot-{service}.service"],
                         cwd=verify_copies, capture_output=True, text=True, timeout=60)
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout + out.stderr)
    if found is None:
        pytest.skip(f"this systemd-analyze has no offline security report: {out.stderr.strip()[:200]}")
    # measured (systemd 252) 1.6 (anchoring, sim, router), 1.8 (vision: the camera), 2.0 (base: serial
    # port and AF_CAN); before AF_CAN was limited to base, 1.8 / 2.0 / 2.0
    assert float(found.group(1)) <= EXPOSURE[service]


@pytest.mark.parametrize("service", SERVICES)
def test_unit_settings(service):
    path = DEPLOY / f"anchorbot-{service}.service"
    s = unit(path)["Service"]
    assert (s["Type"], s["NotifyAccess"], s["Restart"], s["User"]) == ("notify", "main", "on-failure", f"anchorbot-{service}")
    assert s["WatchdogSec"] == "5s" and s["RestartSec"]
    assert s["ExecStart"] == f"/opt/anchorbot/venv/bin/anchorbot {service}"
    sys.path.insert(0, str(ROOT))
    from anchorbot.tools.cli import COMMANDS
    assert service in COMMANDS
    assert s["StateDirectory"] == f"anchorbot/{service}" and f"/var/lib/anchorbot/{service}" in s["ReadWritePaths"]
    for key, value in {"NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes",
                       "PrivateTmp": "yes", "CapabilityBoundingSet": ""}.items():
        assert s[key] == value, key
    # CAN sockets only for the unit that drives the wheels over SocketCAN
    assert set(s["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"} | (
        {"AF_CAN"} if service == "base" else set())
    assert "@system-service" in multi(path, "Service", "SystemCallFilter")
    env = dict(e.split("=", 1) for e in multi(path, "Service", "Environment"))
    machine = {"base": "pc1", "anchoring": "pc1", "vision": "pc2", "sim": "sim"}[service]
    toml = "sim.toml" if machine == "sim" else f"robot-{machine}.toml"
    assert env["ANCHORBOT_CONFIG"] == f"/etc/anchorbot/{toml}" and (ROOT / "config" / toml).exists()
    # its own zenoh file (user and password) is its credential, nobody else's (issue 14)
    assert env["ANCHORBOT_ZENOH__CONFIG_FILE"] == "%d/zenoh.json5"
    assert f"zenoh.json5:/etc/anchorbot/credentials/{service}/zenoh.json5" in multi(path, "Service", "LoadCredential")


def test_router_unit():
    """The router: Type=notify like the services, runs `anchorbot router` on the composed file, and
    every pc1/pc2 service and target requires it and starts after it."""
    path = DEPLOY / "anchorbot-router.service"
    s = unit(path)["Service"]
    assert (s["Type"], s["NotifyAccess"], s["Restart"], s["User"], s["WatchdogSec"]) == \
        ("notify", "main", "on-failure", "anchorbot-router", "5s")
    assert s["ExecStart"] == "/opt/anchorbot/venv/bin/anchorbot router --config %d/zenoh.json5"
    assert s["PrivateDevices"] == "yes" and s["CapabilityBoundingSet"] == "" and s["ProtectSystem"] == "strict"
    sys.path.insert(0, str(ROOT))
    from anchorbot.tools.cli import COMMANDS
    assert "router" in COMMANDS
    for machine, services in TARGETS.items():
        t = unit(DEPLOY / f"anchorbot-{machine}.target")["Unit"]
        assert "anchorbot-router.service" in t["Requires"].split() and "anchorbot-router.service" in t["After"].split()
        for svc in services:
            u = unit(DEPLOY / f"anchorbot-{svc}.service")["Unit"]
            assert u["Requires"] == "anchorbot-router.service" and "anchorbot-router.service" in u["After"].split()


def test_af_can_only_where_can_is_used():
    """Before: every unit, the router included, could open CAN sockets (AF_CAN)."""
    families = {s: unit(DEPLOY / f"anchorbot-{s}.service")["Service"]["RestrictAddressFamilies"].split()
                for s in (*SERVICES, "router")}
    assert [s for s, f in families.items() if "AF_CAN" in f] == ["base"]


@pytest.mark.parametrize("machine", TARGETS)
def test_stopping_a_target_stops_its_router(machine):
    """The target Requires= the router (the router's stop stops the target, not the other way): the
    router must be PartOf= the target, or `systemctl stop anchorbot-pcN.target` leaves it running."""
    router = unit(DEPLOY / "anchorbot-router.service")["Unit"]
    assert f"anchorbot-{machine}.target" in router["PartOf"].split()


def test_documentation_is_a_file_install_sh_writes():
    """Before: file:///opt/anchorbot/src/README.md, which nothing installed."""
    script = (DEPLOY / "install.sh").read_text()
    for path in DEPLOY.glob("anchorbot-*"):
        docs = unit(path)["Unit"]["Documentation"].split()
        assert docs == ["file:///usr/share/doc/anchorbot/README.md"], path.name
    assert "usr/share/doc/anchorbot" in script


def test_devices_only_where_hardware_is():
    allow = {s: multi(DEPLOY / f"anchorbot-{s}.service", "Service", "DeviceAllow") for s in SERVICES}
    assert any("tty" in a for a in allow["base"]) and any("video" in a for a in allow["vision"])
    assert allow["anchoring"] == [] and allow["sim"] == []
    assert multi(DEPLOY / "anchorbot-router.service", "Service", "DeviceAllow") == []
    assert unit(DEPLOY / "anchorbot-anchoring.service")["Service"]["PrivateDevices"] == "yes"


@pytest.mark.parametrize("machine", TARGETS)
def test_targets_want_their_services_and_the_services_are_part_of_them(machine):
    t = unit(DEPLOY / f"anchorbot-{machine}.target")
    assert set(t["Unit"]["Wants"].split()) == {f"anchorbot-{s}.service" for s in TARGETS[machine]}
    assert t["Install"]["WantedBy"] == "multi-user.target"
    for s in TARGETS[machine]:
        u = unit(DEPLOY / f"anchorbot-{s}.service")
        assert u["Unit"]["PartOf"] == f"anchorbot-{machine}.target"
        assert u["Install"]["WantedBy"] == f"anchorbot-{machine}.target"


def test_install_dry_run_prints_the_steps_and_changes_nothing(tmp_path):
    out = subprocess.run(["sh", str(DEPLOY / "install.sh"), "--machine", "pc1", "--dry-run", "--destdir",
                          str(tmp_path / "root")], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for step in ("useradd --system", "--require-hashes -r", "requirements.lock", "robot-pc1.toml",
                 "credentials/base/zenoh.json5", "credentials/anchoring/zenoh.json5", "credentials/router/zenoh.json5",
                 "anchorbot-router.service", "pc2-bundle",
                 "anchorbot-pc1.target",
                 "systemctl daemon-reload", "systemctl enable anchorbot-pc1.target"):
        assert step in text, step
    assert "anchorbot-vision.service" not in text
    assert list((tmp_path / "root").rglob("*")) == []


def test_install_stages_the_files_for_pc2(tmp_path):
    zenoh = pytest.importorskip("zenoh")
    root = tmp_path / "root"
    out = subprocess.run(["sh", str(DEPLOY / "install.sh"), "--machine", "pc2", "--destdir", str(root),
                          "--skip-venv"], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHON=sys.executable))
    assert out.returncode == 0, out.stdout + out.stderr
    etc = root / "etc" / "anchorbot"
    assert (etc / "robot-pc2.toml").read_text() == (ROOT / "config" / "robot-pc2.toml").read_text()
    assert (root / "etc/systemd/system/anchorbot-vision.service").exists()
    assert (root / "etc/systemd/system/anchorbot-pc2.target").exists()
    assert (root / "etc/systemd/system/anchorbot-router.service").exists()
    assert not (root / "etc/systemd/system/anchorbot-base.service").exists()
    creds = etc / "credentials"
    dictionary = creds / "router" / "zenoh-users.txt"  # pc2's router checks the users that connect at pc2
    users = dict(line.split(":", 1) for line in dictionary.read_text().splitlines())
    assert set(users) == {"vision", "operator", "dashboard", "recorder"} and all(users.values())
    assert dictionary.stat().st_mode & 0o777 == 0o600  # root only: systemd hands it to the router
    config = zenoh.Config.from_file(str(creds / "vision" / "zenoh.json5"))  # a client of the local router
    assert config.get_json("transport/auth/usrpwd/user") == '"vision"'
    assert config.get_json("mode") == '"client"' and config.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'
    router = zenoh.Config.from_file(str(creds / "router" / "zenoh.json5"))  # ACL, dictionary, its user and certificate
    assert router.get_json("mode") == '"router"' and router.get_json("access_control/enabled") == "true"
    assert router.get_json("transport/auth/usrpwd/user") == '"router-pc2"'
    run = "/run/credentials/anchorbot-router.service"
    assert router.get_json("transport/auth/usrpwd/dictionary_file") == f'"{run}/zenoh-users.txt"'
    assert router.get_json("transport/link/tls/connect_certificate") == f'"{run}/router.pem"'
    assert router.get_json("connect/endpoints") == '["tls/10.77.0.1:7448"]'
    assert router.get_json("transport/link/tx/lease") == "1000"
    assert "systemctl enable anchorbot-pc2.target" in out.stdout  # printed, not run, under --destdir
    # a second run keeps the passwords (pc1 and pc2 must share them)
    subprocess.run(["sh", str(DEPLOY / "install.sh"), "--machine", "pc2", "--destdir", str(root), "--skip-venv"],
                   capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHON=sys.executable), check=True)
    assert dict(line.split(":", 1) for line in dictionary.read_text().splitlines()) == users
