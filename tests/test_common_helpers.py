"""The helpers shared through common/ (issue 13): one angle wrap with the copies' arithmetic, the
VISCA codec beside common/cia402.py so the simulator imports nothing of the base service."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from anchorbot.common import visca
from anchorbot.common.angle import wrap_angle

ROOT = Path(__file__).resolve().parents[1]


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_angle_is_bit_identical_to_the_copies_it_replaced(a):
    assert wrap_angle(a) == (a + math.pi) % (2 * math.pi) - math.pi
    assert -math.pi <= wrap_angle(a) < math.pi or math.isclose(wrap_angle(a), math.pi)
    arr = np.array([a, a + 1.0])
    assert np.array_equal(wrap_angle(arr), (arr + np.pi) % (2 * np.pi) - np.pi)


def test_wrap_angle_keeps_floats_floats_and_arrays_arrays():
    assert type(wrap_angle(7.0)) is float and wrap_angle(3 * math.pi) == -math.pi
    assert isinstance(wrap_angle([0.0, 7.0]), np.ndarray)


def test_the_sim_imports_nothing_of_the_base_service():
    code = ("import sys, anchorbot.services.sim.service, anchorbot.services.sim.__main__, anchorbot.services.sim.visca_camera\n"
            "print(sorted(m for m in sys.modules if m.startswith('anchorbot.services.base')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_base_client_re_exports_the_one_codec():
    from anchorbot.services.base import visca as base_visca

    for name in ("parse_command", "absolute_position", "encode_ip", "PanTiltUnits", "EVI_D31", "ViscaError"):
        assert getattr(base_visca, name) is getattr(visca, name)
    packet = visca.absolute_position(1, -100, 50)
    assert isinstance(visca.parse_command(packet), visca.AbsolutePositionCommand)
