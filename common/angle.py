"""Angle wrapping into [-pi, pi): the one helper for what used to be copied across the sim, the
evaluation tools and anchoring (issue 13). The same arithmetic as every copy, (a + pi) % 2pi - pi,
so results stay bit-identical; (atan2(sin a, cos a) rounds differently and is not this helper)."""
from __future__ import annotations

import math
from typing import Any

import numpy as np


def wrap_angle(a: Any) -> Any:
    """`a` radians into [-pi, pi): a float for a float, an ndarray for an array-like."""
    if isinstance(a, (int, float)):
        return (a + math.pi) % (2 * math.pi) - math.pi
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
