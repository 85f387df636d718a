"""Tests that need the project's kernels compiled ahead of time: build them if stale, else skip."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def build_kernels_or_skip() -> dict[str, str]:
    """`python -m anchorbot.common.kernel_library` (builds what is stale; once per change of the kernels'
    files) in an environment without ANCHORBOT_* overrides, which it returns; skips without a C compiler."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANCHORBOT_")}
    build = subprocess.run([sys.executable, "-m", "anchorbot.common.kernel_library"], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=900)
    if build.returncode == 1 and "compiler" in build.stderr.lower():
        pytest.skip(f"no C compiler to build the kernels: {build.stderr.strip()[-300:]}")
    assert build.returncode == 0, build.stderr[-3000:]
    return env
