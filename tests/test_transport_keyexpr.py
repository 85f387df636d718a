"""MemoryTransport's key-expression matching agrees with Zenoh's own (zenoh.KeyExpr.intersects)."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.common.transport import key_matches, validate_key_expr

zenoh = pytest.importorskip("zenoh")

concrete_chunk = st.sampled_from(["a", "b", "ab", "ba", "scan", "x1"])
pattern_chunk = st.one_of(concrete_chunk, st.just("*"), st.just("**"), st.sampled_from(["a$*", "$*b", "a$*b"]))


def _canonical(chunks: list[str]) -> str:
    out: list[str] = []
    for c in chunks:
        if c == "**" and out and out[-1] == "**":
            continue  # '**/**' is not canonical
        out.append(c)
    return "/".join(out)


@settings(max_examples=400, deadline=None)
@given(st.lists(pattern_chunk, min_size=1, max_size=5), st.lists(concrete_chunk, min_size=1, max_size=5))
def test_matching_agrees_with_zenoh(pattern, key):
    expr, k = _canonical(pattern), "/".join(key)
    try:
        zexpr = zenoh.KeyExpr(expr)
    except Exception:
        return  # zenoh rejects some non-canonical forms (e.g. '**/*'); autocanonize not needed here
    if str(zexpr) != expr:
        return
    assert key_matches(expr, k) == zexpr.intersects(zenoh.KeyExpr(k)), (expr, k)


@pytest.mark.parametrize("expr,key,expected", [
    ("a/*/c", "a/b/c", True), ("a/*/c", "a/c", False), ("a/**", "a", True), ("a/**/c", "a/c", True),
    ("a/**", "a/b/c", True), ("**", "a/b", True), ("a/b$*", "a/bcd", True), ("a/*", "a/@x", False),
])
def test_examples(expr, key, expected):
    assert key_matches(expr, key) is expected


@pytest.mark.parametrize("bad", ["", "/a", "a/", "a//b", "a b", "a/#", "a/b*", "a/$x"])
def test_invalid_expressions(bad):
    with pytest.raises(ValueError):
        validate_key_expr(bad)


def test_publish_checks_each_key_once_and_still_refuses_bad_ones(monkeypatch):
    """A publish validated its key every time (11 us on the laser path's hops, issue 15): now once
    per key; a bad key is refused on every attempt and never remembered."""
    from anchorbot.common import transport as tr
    calls: list[str] = []
    real = tr.validate_key_expr
    monkeypatch.setattr(tr, "validate_key_expr", lambda k, **kw: calls.append(k) or real(k, **kw))
    monkeypatch.setattr(tr, "_CONCRETE_KEYS", set())
    got: list[bytes] = []
    with tr.MemoryTransport() as t:
        t.subscribe("bench/**", lambda k, p: got.append(p))
        for i in range(3):
            t.publish("bench/once", b"%d" % i)
        for _ in range(2):
            with pytest.raises(ValueError):
                t.publish("bench/*", b"x")
            with pytest.raises(ValueError):
                t.publish("bench/a b", b"x")
    assert got == [b"0", b"1", b"2"]
    assert calls.count("bench/once") == 1 and calls.count("bench/*") == 2 and calls.count("bench/a b") == 2
