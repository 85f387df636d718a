"""deploy/install.sh as an operator runs it (issue 15): its own `--destdir --skip-venv` example works
with no PYTHON set, a failure leaves the installed files as they were, a re-install keeps settings
the operator edited (the shipped version beside them as NAME.new), and Documentation= names a file
it installs.

Before: the example died on `No module named 'zenoh'` (it composed with the python3 on PATH) after
writing half the tree, and a re-install overwrote an edited /etc/anchorbot/robot-pc1.toml.

"python3" here is a wrapper without site-packages (so without zenoh), first on PATH, as on a robot
whose system Python has no zenoh; the checkout's .venv is the Python that has it.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "deploy" / "install.sh"
VENV_PY = ROOT / ".venv" / "bin" / "python"
if shutil.which("openssl") is None:
    pytest.skip("needs openssl for the routers' certificates", allow_module_level=True)
if not (VENV_PY.exists() and subprocess.run([str(VENV_PY), "-c", "import zenoh"], capture_output=True).returncode == 0):
    pytest.skip("needs the checkout's .venv with zenoh (the Python --skip-venv composes with)", allow_module_level=True)


@pytest.fixture(scope="module")
def bare_path(tmp_path_factory) -> str:
    """PATH whose python3 has the standard library only (no zenoh)."""
    d = tmp_path_factory.mktemp("bin")
    (d / "python3").write_text(f'#!/bin/sh\nexec "{sys.executable}" -S "$@"\n')
    (d / "python3").chmod(0o755)
    assert subprocess.run([str(d / "python3"), "-c", "import zenoh"], capture_output=True).returncode != 0
    return f"{d}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}"


def install(bare_path: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k != "PYTHON"}
    environ.update(PATH=bare_path, **env)
    return subprocess.run(["sh", str(INSTALL), *args], capture_output=True, text=True, timeout=300, env=environ)


def tree(root: Path) -> dict[str, tuple[int, bytes]]:
    """Every file and directory below root: (mode, content)."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): (stat.S_IMODE(p.stat().st_mode), b"" if p.is_dir() else p.read_bytes())
            for p in root.rglob("*")}


@pytest.fixture(scope="module")
def pc1(bare_path, tmp_path_factory) -> Path:
    """A pc1 staged by the usage text's own example (its /tmp/stage replaced by a temporary directory)."""
    example = re.search(r"^#\s+deploy/install\.sh (--machine pc1 --destdir (\S+) --skip-venv)\s", INSTALL.read_text(), re.M)
    assert example, "install.sh's usage lost its --destdir --skip-venv example"
    root = tmp_path_factory.mktemp("pc1") / "root"
    out = install(bare_path, *example.group(1).replace(example.group(2), str(root)).split())
    assert out.returncode == 0, out.stdout + out.stderr
    assert "No module named" not in out.stderr
    return root


def test_the_usage_example_stages_pc1_without_python_set(pc1):
    etc = pc1 / "etc" / "anchorbot"
    for unit, user in (("router", "router-pc1"), ("base", "base"), ("anchoring", "anchoring")):
        password = (etc / "secrets" / f"{user}.pw").read_text().strip()
        assert password in (etc / "credentials" / unit / "zenoh.json5").read_text(), unit
    assert (pc1 / "etc/systemd/system/anchorbot-pc1.target").exists()
    assert (etc / "secrets" / "pc2-bundle" / "tls" / "router-pc2.pem").exists()


def test_documentation_names_an_installed_file(pc1):
    units = sorted((pc1 / "etc/systemd/system").glob("anchorbot-*"))
    assert [u.name for u in units] == ["anchorbot-anchoring.service", "anchorbot-base.service",
                                       "anchorbot-pc1.target", "anchorbot-router.service"]
    for u in units:
        docs = [line.split("=", 1)[1] for line in u.read_text().splitlines() if line.startswith("Documentation=")]
        assert docs and all(d.startswith("file:///") for d in docs), u.name
        for d in docs:
            installed = pc1 / d[len("file:///"):]
            assert installed.is_file(), f"{u.name}: Documentation={d} is not installed"
    assert (pc1 / "usr/share/doc/anchorbot/README.md").read_text() == (ROOT / "README.md").read_text()


def test_without_a_python_that_has_zenoh_nothing_is_written(bare_path, tmp_path):
    root = tmp_path / "root"
    out = install(bare_path, "--machine", "pc1", "--destdir", str(root), "--skip-venv", PYTHON="python3")
    assert out.returncode != 0
    message = out.stderr.strip().splitlines()
    assert len(message) == 1 and "zenoh" in message[0] and "PYTHON" in message[0], out.stderr
    assert tree(root) == {}, "a failed install left files behind"


def test_a_failed_reinstall_leaves_the_installed_files_as_they_were(bare_path, pc1, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(pc1, root)
    bad = root / "etc/anchorbot/zenoh-pc1.json5"
    bad.write_text("{ this is not json5 ")  # the operator's edit breaks the composition
    before = tree(root)
    out = install(bare_path, "--machine", "pc1", "--destdir", str(root), "--skip-venv")
    assert out.returncode != 0
    assert "as it was" in out.stderr and "zenoh-pc1.json5" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 2, out.stderr  # zenoh's error in one line, then install.sh's
    assert tree(root) == before


def test_a_reinstall_keeps_edited_settings_and_writes_the_shipped_ones_beside_them(bare_path, pc1, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(pc1, root)
    etc = root / "etc" / "anchorbot"
    edited = {"robot-pc1.toml": "\n# the operator's change\n", "zenoh-router-pc1.json5": "\n// the operator's change\n"}
    for name, extra in edited.items():
        (etc / name).write_text((etc / name).read_text() + extra)
    passwords = {p.name: p.read_text() for p in (etc / "secrets").glob("*.pw")}
    for _ in range(2):  # and again: still kept, the .new rewritten
        out = install(bare_path, "--machine", "pc1", "--destdir", str(root), "--skip-venv")
        assert out.returncode == 0, out.stdout + out.stderr
        for name, extra in edited.items():
            assert (etc / name).read_text() == (ROOT / "config" / name).read_text() + extra
            assert (etc / f"{name}.new").read_text() == (ROOT / "config" / name).read_text()
            assert f"kept your edited {etc / name}; the shipped version is {etc / name}.new" in out.stdout
        assert not (etc / "zenoh-pc1.json5.new").exists()  # not edited: no .new
    assert {p.name: p.read_text() for p in (etc / "secrets").glob("*.pw")} == passwords


def test_unedited_settings_follow_the_shipped_version(bare_path, pc1, tmp_path):
    """A file as the last install wrote it (its checksum in shipped.sha256) is replaced silently."""
    root = tmp_path / "root"
    shutil.copytree(pc1, root)
    etc = root / "etc" / "anchorbot"
    old = "# what an older anchorbot shipped\n"
    (etc / "robot-pc1.toml").write_text(old)
    sums = etc / "shipped.sha256"
    sums.write_text(re.sub(r"^\S+(  robot-pc1\.toml)$", hashlib.sha256(old.encode()).hexdigest() + r"\1",
                           sums.read_text(), flags=re.M))
    out = install(bare_path, "--machine", "pc1", "--destdir", str(root), "--skip-venv")
    assert out.returncode == 0, out.stdout + out.stderr
    assert (etc / "robot-pc1.toml").read_text() == (ROOT / "config" / "robot-pc1.toml").read_text()
    assert not list(etc.glob("*.new")) and "kept your edited" not in out.stdout


def test_sim_installs_with_the_same_example(bare_path, tmp_path):
    root = tmp_path / "root"
    out = install(bare_path, "--machine", "sim", "--destdir", str(root), "--skip-venv")
    assert out.returncode == 0, out.stdout + out.stderr
    assert (root / "etc/anchorbot/credentials/sim/zenoh.json5").exists()
    assert (root / "etc/systemd/system/anchorbot-sim.service").exists()
