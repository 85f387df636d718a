"""Identity as evidence (beyond the paper; issue 12): what the faces bound to one person anchor say
about who it is, kept apart from the fused name (paper 6.4) because it must be able to change: a
running mean of the face identifications (shown to the operator) and decaying counts of the
confident ones (a face whose best name has p >= confident_p), which decide. A face the identifier
calls 'unknown' says nothing against anyone; the newest faces dominate."""
from __future__ import annotations

import math
from collections.abc import Iterable

from anchorbot.services.anchoring.fusion_model import UNKNOWN


class IdentityEvidence:
    """Mean identification per name over this anchor's faces since `since_ns`, the newest weighted
    at least `min_weight` (about the last 1/min_weight faces count)."""

    __slots__ = ("scores", "counts", "faces", "last_face_ns", "since_ns", "min_weight", "decay", "confident_p",
                 "fade_s")

    def __init__(self, since_ns: int = 0, min_weight: float = 0.3, decay: float = 0.85,
                 confident_p: float = 0.6, fade_s: float = 0.0) -> None:
        self.scores: dict[str, float] = {}
        self.counts: dict[str, float] = {}  # confident identifications per name, each face decays them
        self.faces = 0
        self.last_face_ns: int | None = None
        self.since_ns = since_ns
        self.min_weight = min_weight
        self.decay = decay
        self.confident_p = confident_p
        # the counts also fade with the time between faces (time constant fade_s; 0: per face only): an
        # anchor's old identifications (faces of someone who stood at its bearing long ago) must not
        # name a person that a face just seen says nothing about (setup 3: a crosser's anchor that
        # once got P1's faces was bound as P1 on its next, unknown face)
        self.fade_s = fade_s

    def add(self, stamp_ns: int, identity: Iterable[tuple[str, float]]) -> None:
        """One face bound to the anchor: its identification (name -> probability, 'unknown' included)."""
        obs = {k: max(0.0, float(p)) for k, p in identity}
        if not obs:
            return
        w = max(1.0 / (self.faces + 1), self.min_weight)
        for k in sorted(set(obs) | set(self.scores)):
            self.scores[k] = (1.0 - w) * self.scores.get(k, 0.0) + w * obs.get(k, 0.0)
        fade = self.decay
        if self.fade_s > 0 and self.last_face_ns is not None and stamp_ns > self.last_face_ns:
            fade *= math.exp(-(stamp_ns - self.last_face_ns) / 1e9 / self.fade_s)
        for k in self.counts:
            self.counts[k] *= fade
        best = max(sorted(obs), key=lambda k: obs[k])
        if obs[best] >= self.confident_p and best != UNKNOWN:
            self.counts[best] = self.counts.get(best, 0.0) + 1.0
        self.faces += 1
        self.last_face_ns = stamp_ns if self.last_face_ns is None else max(self.last_face_ns, stamp_ns)

    def reset(self, since_ns: int) -> None:
        """Forget every face: from now on the anchor may be someone else."""
        self.scores, self.counts, self.faces, self.last_face_ns, self.since_ns = {}, {}, 0, None, since_ns

    def count(self, name: str | None) -> float:
        return self.counts.get(name, 0.0) if name else 0.0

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

    def counts_tuple(self) -> tuple[tuple[str, float], ...]:
        return tuple(sorted(self.counts.items()))


def says(counts: Iterable[tuple[str, float]], name: str | None, min_count: float, ratio: float) -> bool:
    """Do the confident identifications say `name`: at least min_count (decayed) of them, and
    `ratio` times as many as for anyone else enrolled?"""
    c = dict(counts)
    mine = c.get(name, 0.0) if name else 0.0
    other = max((v for k, v in c.items() if k != name), default=0.0)
    return mine >= min_count and mine >= ratio * other
