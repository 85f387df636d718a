"""Identity as evidence (beyond the paper; issue 12): what the faces bound to one person anchor say
about who it is, kept apart from the fused name (paper 6.4) because it must be able to change: a
running mean of the face identifications that lets the newest faces dominate, started afresh when
the anchor's leg track jumped (its older faces may be someone else's)."""
from __future__ import annotations

from collections.abc import Iterable

from services.anchoring.fusion_model import UNKNOWN


class IdentityEvidence:
    """Mean identification per name over this anchor's faces since `since_ns`, the newest weighted
    at least `min_weight` (about the last 1/min_weight faces count)."""

    __slots__ = ("scores", "faces", "last_face_ns", "since_ns", "min_weight")

    def __init__(self, since_ns: int = 0, min_weight: float = 0.3) -> None:
        self.scores: dict[str, float] = {}
        self.faces = 0
        self.last_face_ns: int | None = None
        self.since_ns = since_ns
        self.min_weight = min_weight

    def add(self, stamp_ns: int, identity: Iterable[tuple[str, float]]) -> None:
        """One face bound to the anchor: its identification (name -> probability, 'unknown' included)."""
        obs = {k: max(0.0, float(p)) for k, p in identity}
        if not obs:
            return
        w = max(1.0 / (self.faces + 1), self.min_weight)
        for k in sorted(set(obs) | set(self.scores)):
            self.scores[k] = (1.0 - w) * self.scores.get(k, 0.0) + w * obs.get(k, 0.0)
        self.faces += 1
        self.last_face_ns = stamp_ns if self.last_face_ns is None else max(self.last_face_ns, stamp_ns)

    def reset(self, since_ns: int) -> None:
        """Forget every face: from now on the anchor may be someone else."""
        self.scores, self.faces, self.last_face_ns, self.since_ns = {}, 0, None, since_ns

    def p(self, name: str | None) -> float:
        return self.scores.get(name, 0.0) if name else 0.0

    def best_enrolled(self) -> tuple[str | None, float]:
        """The enrolled name (not 'unknown') with the highest mean, ties by name; (None, 0) without."""
        named = sorted((k, v) for k, v in self.scores.items() if k != UNKNOWN)
        if not named:
            return None, 0.0
        k, v = max(named, key=lambda kv: kv[1])
        return k, v

    def as_tuple(self) -> tuple[tuple[str, float], ...]:
        return tuple(sorted(self.scores.items()))
