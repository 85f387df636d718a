"""Resident memory (issue 15): the anchoring service imports neither numba (its LLVM JIT) nor scipy,
and the base not scipy.optimize (only the leg tracker's assignment needs it, imported when the
tracker is on; numba only when its leg kernels are not compiled ahead of time, see
tests/test_leg_kernels_compiled.py). Each costs a process tens of MB. Checked on
sys.modules of a fresh interpreter after the service is built, which cannot flake (the resident
memory figures themselves are in `anchorbot bench latency`); and Zenoh sessions open without the
implicit shared-memory pool."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BUILD = {
    "anchoring": """
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryTransport
from anchorbot.services.anchoring.__main__ import AnchoringSettings
from anchorbot.services.anchoring.service import build
build(load_settings(AnchoringSettings, env={}), MemoryTransport())
""",
    "base": """
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryTransport
from anchorbot.services.base.service import BaseSettings, build_service
build_service(load_settings(BaseSettings, env={"ANCHORBOT_BASE__CAN__ENABLED": "false",
                                               "ANCHORBOT_BASE__PTZ__ENABLED": "false"}), MemoryTransport())
""",
}


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return set(json.loads(out.stdout.splitlines()[-1]))


def test_anchoring_imports_neither_numba_nor_scipy():
    mods = _modules_after(BUILD["anchoring"])
    assert "anchorbot.services.anchoring.supervisor" in mods
    assert sorted(m for m in mods if m.split(".")[0] in ("numba", "llvmlite", "scipy")) == []


def test_base_does_not_import_scipy_optimize():
    mods = _modules_after(BUILD["base"])
    assert "anchorbot.services.base.leg_detection" in mods
    assert sorted(m for m in mods if m.startswith("scipy.optimize")) == []


def test_zenoh_sessions_have_no_implicit_shared_memory_pool():
    """Zenoh's transport optimisation gives each publisher of payloads over 3 KB a 16 MiB shared
    memory pool that every local receiver maps resident too (17-51 MB per process in the soak)."""
    from anchorbot.common.transport import zenoh_config
    config = zenoh_config("peer", ["tcp/127.0.0.1:0"], [])
    assert config.get_json("transport/shared_memory/transport_optimization/enabled") == "false"
