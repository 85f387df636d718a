"""The anchoring framework's symbol side (paper, section 3): symbols with symbolic descriptions (sets
of unary predicates), the predicate grounding relation g and the function match."""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

Attributes = Mapping[str, Any]
"""A perceptual signature: attribute name -> value."""

GroundingRelation = Mapping[str, Callable[[Attributes], bool]]
"""g: predicate symbol -> test on attribute values (paper, section 3)."""


@dataclass(frozen=True)
class Symbol:
    """An individual symbol and its symbolic description (a set of predicate symbols)."""

    name: str
    description: frozenset[str] = field(default_factory=frozenset)

    def with_predicate(self, predicate: str) -> "Symbol":
        return Symbol(self.name, self.description | {predicate})


def match(description: frozenset[str], signature: Attributes, g: GroundingRelation) -> bool:
    """Paper, section 3: does the perceptual signature satisfy every predicate of the description
    under the grounding relation g? A predicate g does not know never matches."""
    return all(p in g and g[p](signature) for p in sorted(description))


def part_of(symbol_name: str) -> str:
    """The predicate part-of-S that ties a component to its composite object S (paper, section 4)."""
    return f"part-of-{symbol_name}"
