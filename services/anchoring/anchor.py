"""The anchor structure (paper, section 3): symbol, percept at t (if grounded) and signature."""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

from anchorbot.services.anchoring.symbol import Symbol

P = TypeVar("P")
S = TypeVar("S")


class Functionality(str, Enum):
    """Which of the three main functionalities an anchoring process performs next (paper, 3)."""

    FIND = "find"
    TRACK = "track"
    REACQUIRE = "reacquire"


@dataclass(frozen=True)
class Anchor(Generic[P, S]):
    """alpha(t): grounded if it holds the percept perceived at t and the updated signature;
    ungrounded keeps no percept, but the signature is still the best available estimate."""

    symbol: Symbol
    stamp_ns: int
    percept: P | None
    signature: S | None

    @property
    def grounded(self) -> bool:
        return self.percept is not None
