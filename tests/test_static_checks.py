"""Static checks as part of the suite: ruff (pyflakes, statement errors, import order, bugbear) on the
whole tree and mypy on common/ and the pure cores, both configured in pyproject.toml."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    if importlib.util.find_spec(tool) is None:
        pytest.skip(f"{tool} is not installed in this venv (it is a test dependency in requirements.lock)")
    return subprocess.run([sys.executable, "-m", tool, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=240)


def test_ruff_finds_nothing():
    out = _run("ruff", "check", "--no-cache", "--output-format", "concise", ".")
    if out.returncode != 0:
        pytest.fail(f"ruff check . found problems (`ruff check --fix FILE` sorts imports):\n{out.stdout}{out.stderr}",
                    pytrace=False)


def test_mypy_finds_nothing():
    out = _run("mypy")  # files, plugin and leniency from [tool.mypy]
    if out.returncode != 0:
        pytest.fail(f"mypy found problems:\n{out.stdout}{out.stderr}", pytrace=False)
