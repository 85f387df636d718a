"""Symbolic descriptions from users (beyond the paper; its future work "follow the small person
with the red shirt"): "follow <name>", "follow the nearest person", "follow the tallest person",
"anchor:<id>", "none", resolved through a grounding relation over the person attributes."""
from __future__ import annotations

import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass

from anchorbot.services.anchoring.parameters import AnchoringParameters
from anchorbot.services.anchoring.person_anchor import PersonView
from anchorbot.services.anchoring.symbol import GroundingRelation, match

SUPERLATIVES = {"nearest": ("distance_m", min), "closest": ("distance_m", min),
                "tallest": ("height_m", max), "smallest": ("height_m", min), "shortest": ("height_m", min)}
UNARY = ("small", "tall", "short")
FILLER = {"follow", "the", "person", "please", "track", "look", "at", "a", "one", "who", "is"}


@dataclass(frozen=True)
class Description:
    """A user's description of the person of interest: unary predicates, at most one superlative,
    a name, an explicit anchor id, or `clear` (nobody)."""

    text: str
    predicates: frozenset[str] = frozenset()
    superlative: str | None = None
    name: str | None = None
    anchor_id: int | None = None
    clear: bool = False


def parse_description(text: str) -> Description:
    """Words to predicates: 'follow the tallest person' -> superlative tallest; 'follow alice' ->
    name alice; 'anchor:3' -> id 3; 'none' -> clear."""
    t = text.strip().lower()
    if t in ("none", "nobody", "stop", "clear"):
        return Description(text, clear=True)
    m = re.fullmatch(r"anchor[:\s]*(\d+)", t)
    if m:
        return Description(text, anchor_id=int(m.group(1)))
    words = [w for w in re.findall(r"[a-z0-9_.\-]+", t) if w not in FILLER]
    preds: set[str] = set()
    sup = None
    names = []
    for w in words:
        if w in SUPERLATIVES:
            sup = w
        elif w in UNARY:
            preds.add("small" if w == "short" else w)
        else:
            names.append(w)
    name = " ".join(names) if names else None
    if name is not None:
        preds.add(f"named:{name}")
    return Description(text, frozenset(preds), sup, name)


ALLOWED = re.compile(r"^[A-Za-z0-9 _.:\-]+$")  # what an operator types; anything else is refused
MAX_NAME_WORDS = 3


def description_refusal(text: str, names: Collection[str] | None = None,
                        anchor_ids: Collection[int] | None = None) -> str | None:
    """Why an interest command's description is refused (None: it is understood). Issue 14: a
    command is validated for meaning, not only type. `names`: the enrolled names if known (from the
    faces' identity scores), `anchor_ids`: the anchors that exist now, if known; None skips the check."""
    t = text.strip()
    if not t:
        return "empty description"
    if not ALLOWED.match(t):
        bad = next(c for c in t if not ALLOWED.match(c))
        return f"unexpected character {bad!r} in {text!r} (letters, digits, space, _ . : -)"
    desc = parse_description(t)
    if desc.clear:
        return None
    low = t.lower()
    if desc.anchor_id is None and re.match(r"^anchor\b", low):
        return f"{text!r}: an anchor is named anchor:<id> with a whole number id >= 0"
    if desc.anchor_id is not None:
        if anchor_ids is not None and desc.anchor_id not in anchor_ids:
            now = ", ".join(map(str, sorted(anchor_ids))) or "none"
            return f"anchor {desc.anchor_id} does not exist (anchors now: {now})"
        return None
    words = [w for w in re.findall(r"[a-z0-9_.\-]+", low) if w not in FILLER]
    if sum(w in SUPERLATIVES for w in words) > 1:
        return f"{text!r}: more than one of {', '.join(SUPERLATIVES)}"
    if not desc.predicates and desc.superlative is None:
        return (f"{text!r} names nobody: say a name, 'nearest', 'tallest', 'smallest', 'small', 'tall', "
                f"'anchor:<id>' or 'none'")
    if desc.name is not None:
        if len(desc.name.split()) > MAX_NAME_WORDS:
            return f"{text!r}: {desc.name!r} is not a name (words not understood)"
        if names is not None and desc.name not in {n.lower() for n in names}:
            known = ", ".join(sorted(names)) or "nobody"
            return f"nobody called {desc.name!r} is enrolled (enrolled: {known})"
    return None


def grounding_relation(params: AnchoringParameters, names: Sequence[str] = ()) -> GroundingRelation:
    """g over person attributes: small / tall by the face height, named:<x> by the name distribution."""
    g: dict = {
        "small": lambda a: a["height_m"] is not None and a["height_m"] < params.small_person_max_m,
        "tall": lambda a: a["height_m"] is not None and a["height_m"] >= params.tall_person_min_m,
    }
    for n in names:
        g[f"named:{n}"] = (lambda who: lambda a: a["name"] == who and a["name_p"] >= params.identity_confident_p)(n)
    return g


def resolve_description(desc: Description, persons: Sequence[PersonView],
                        params: AnchoringParameters) -> int | None:
    """The anchor id the description denotes among the persons, or None if nobody matches."""
    if desc.anchor_id is not None:
        return desc.anchor_id if any(p.anchor_id == desc.anchor_id for p in persons) else None
    if desc.clear:
        return None
    names = [desc.name] if desc.name else []
    g = grounding_relation(params, names)
    matching = [p for p in persons if match(desc.predicates, p.attributes(), g)]
    if desc.superlative:
        attr, pick = SUPERLATIVES[desc.superlative]
        matching = [p for p in matching if p.attributes()[attr] is not None]
        if not matching:
            return None
        value = pick(p.attributes()[attr] for p in matching)  # type: ignore[type-var]  # numbers, None filtered
        return min(p.anchor_id for p in matching if p.attributes()[attr] == value)
    if not matching or not desc.predicates:
        return None
    if desc.name:  # the most certain one
        return max(matching, key=lambda p: (p.attributes()["name_p"], -p.anchor_id)).anchor_id
    return min(matching, key=lambda p: (p.distance_m, p.anchor_id)).anchor_id
