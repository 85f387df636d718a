"""The distribution outside the checkout (issue 13 item 7): the wheel built offline with the locked
setuptools, installed into a fresh venv, puts only `anchorbot` at the top level, carries the default
configs and data files, and `anchorbot up --duration 5` runs from an unrelated directory.

The fresh venv gets the dependencies, not the project, from the project venv: a .pth file lists the
project venv's site-packages. Directories a .pth file adds are not site directories (their own .pth
files are not processed), so the project's editable-install hook does not come along."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import pytest

from tests.net_support import free_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # a wheel build, a venv and a short run of the whole stack: about a minute
SOURCES = ("anchorbot", "common", "services", "tools", "config", "pyproject.toml", "README.md")
DATA_FILES = ("anchorbot/config/sim.toml", "anchorbot/config/robot-pc1.toml", "anchorbot/config/zenoh-sim.json5",
              "anchorbot/common/system.toml", "anchorbot/services/base/leg_model.npz",
              "anchorbot/services/vision/face_model.npz", "anchorbot/services/vision/skin_locus.json",
              "anchorbot/tools/ops/dashboard_static/index.html")


def _run(argv: list[str], cwd: Path, env: dict[str, str] | None = None, timeout: float = 120):
    out = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{' '.join(map(str, argv))} failed:\n{out.stdout[-3000:]}{out.stderr[-3000:]}"
    return out


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy: the build's build/ and egg-info stay out of the checkout
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
        else:
            shutil.copy2(p, src / name)
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
          "-w", str(tmp / "dist"), str(src)], cwd=tmp, timeout=300)
    wheel, = (tmp / "dist").glob("anchorbot-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"anchorbot"}, tops
    assert not [f for f in DATA_FILES if f not in names], "data files missing from the wheel"

    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    _run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--no-deps",
          "--no-index", "-q", str(wheel)], cwd=tmp, timeout=300)
    site = Path(_run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=tmp).stdout.strip())
    deps = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    (site / "project-venv-dependencies.pth").write_text("".join(f"{d}\n" for d in deps))
    return venv


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "ANCHORBOT_", "VIRTUAL_ENV"))}


def test_the_fresh_venv_has_only_the_anchorbot_namespace(fresh_venv, tmp_path):
    py = str(fresh_venv / "bin" / "python")
    site = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path).stdout.strip()
    where = _run([py, "-c", "import anchorbot.common.settings as s, anchorbot.tools.cli; print(s.__file__); "
                  "print(s.DEFAULT_CONFIG); import anchorbot; print(anchorbot.IMPORT_ROOT)"], tmp_path, _env()).stdout.split()
    assert where[0].startswith(site), f"anchorbot.common came from {where[0]}, not the fresh venv's {site}"
    assert where[2] == site, f"children would get PYTHONPATH={where[2]}, not site-packages"
    assert Path(where[1]).is_file() and where[1].startswith(site), where[1]
    for old in ("common", "services", "tools", "config"):
        out = subprocess.run([py, "-c", f"import {old}"], cwd=tmp_path, env=_env(), capture_output=True, text=True)
        assert out.returncode != 0 and "ModuleNotFoundError" in out.stderr, f"`import {old}` worked: {out.stderr}"


def test_anchorbot_up_runs_from_any_directory(fresh_venv, tmp_path):
    can, visca = _udp_port(), _udp_port()
    env = dict(_env(), ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
               ANCHORBOT_SIM__CAN_CHANNEL="239.74.165.11", ANCHORBOT_BASE__CAN__CHANNEL="239.74.165.11",
               ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
               ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"), ANCHORBOT_ROBOT__NAME=f"wheel{os.getpid()}")
    # the kernels compiled ahead of time (keyed by their source's bytes, the same in the wheel): the
    # checkout's, where built; else `up` compiles them here first (minutes)
    kernels = tmp_path / "kernels"
    kernels.mkdir()
    for so in ROOT.glob("services/*/__pycache__/*_aot_*.so"):
        shutil.copy2(so, kernels / so.name)
    env["ANCHORBOT_KERNEL_DIR"] = str(kernels)
    logs = tmp_path / "logs"
    up = subprocess.Popen([str(fresh_venv / "bin" / "anchorbot"), "up", "--duration", "5", "--headless",
                           "--port", str(free_port()), "--log-dir", str(logs)], cwd=tmp_path, env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cwds: dict[int, str] = {}
    try:
        while up.poll() is None and len(cwds) < 4:  # the services' working directories, while they run
            cwds.update(_children_cwd(up.pid))
            time.sleep(0.05)
        out, err = up.communicate(timeout=900)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    tails = "".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(logs.glob("*.log")))
    assert up.returncode == 0, f"{out[-2000:]}{err[-2000:]}\n{tails}"
    assert sorted(p.stem for p in logs.glob("*.log")) == ["anchoring", "base", "sim", "vision"], tails
    assert "Traceback" not in tails + err, tails + err
    # a child's working directory is its sys.path[0] (python -m): inside the installed package it
    # would make common/, tools/, config/ importable at the top level again
    assert cwds and set(cwds.values()) == {str(tmp_path)}, cwds


def _children_cwd(parent: int) -> dict[int, str]:
    found = {}
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and f"PPid:\t{parent}\n" in (d / "status").read_text():
                found[int(d.name)] = os.readlink(d / "cwd")
        except OSError:
            continue
    return found
