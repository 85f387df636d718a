"""One spelling across the CLI (issue 13): `--setup 1|2` everywhere (the sim too), hyphens in every
name (bench vision-service), `anchorbot --version`."""
from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _anchorbot(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)


def test_version_is_the_projects():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    out = _anchorbot("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"anchorbot {version}"


def test_the_sim_takes_setup_1_as_every_other_command():
    from anchorbot.services.sim.__main__ import parser

    assert parser().parse_args(["--setup", "1"]).setup == "setup1"
    assert parser().parse_args(["--setup", "setup2"]).setup == "setup2"  # the settings' own spelling
    with pytest.raises(SystemExit):
        parser().parse_args(["--setup", "9"])


def test_bench_topics_are_hyphenated_and_the_old_spelling_still_works():
    from anchorbot.tools.bench import TOPICS

    assert all("_" not in name for name in TOPICS)
    for spelling in ("vision-service", "vision_service"):
        out = _anchorbot("bench", spelling, "--help")
        assert out.returncode == 0 and "anchorbot bench vision-service" in out.stdout


def test_every_option_of_every_command_is_hyphenated():
    import re

    found = []
    for path in [*ROOT.glob("tools/**/*.py"), *ROOT.glob("services/*/__main__.py"), *ROOT.glob("deploy/*.py")]:
        found += [(path.name, o) for o in re.findall(r"add_argument\(\s*\"(--[^\"]+)\"", path.read_text())]
    assert found and not [f for f in found if "_" in f[1]]
