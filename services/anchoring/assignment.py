"""Overall percept selection of the supervisor: the best list of assignments (paper, section 5).

Entry n of an assignment list is the percept chosen for anchor n, or NO_PERCEPT; percepts are
pairwise distinct; the total score is the sum. Found exactly by A* with an optimistic bound, after
gating impossible pairs (score <= 0 never beats "no percept", which scores 0) and splitting the
gated bipartite graph into independent clusters (its connected components)."""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass

import numpy as np

NO_PERCEPT = -1


@dataclass(frozen=True)
class Assignment:
    """The selected percept per anchor (NO_PERCEPT if none), its total score and search figures."""

    percept_of_anchor: tuple[int, ...]
    total_score: float
    clusters: int = 0
    expanded_nodes: int = 0
    fallback_clusters: int = 0  # clusters solved by linear_sum_assignment after the node budget


def _clusters(feasible: np.ndarray, pairs: list[tuple[int, int]] | None = None
              ) -> list[tuple[list[int], list[int]]]:
    """Connected components of the bipartite graph anchors--percepts with an edge per feasible pair
    (`pairs`: the feasible (anchor, percept) pairs in np.nonzero order, if already at hand)."""
    n, m = feasible.shape
    if pairs is None:
        rows, cols = np.nonzero(feasible)
        pairs = list(zip(rows.tolist(), cols.tolist()))
    parent = list(range(n + m))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in pairs:
        ra, rb = root(i), root(n + j)
        if ra != rb:
            parent[rb] = ra
    groups: dict[int, tuple[list[int], list[int]]] = {}
    for i in sorted({i for i, _ in pairs}):
        groups.setdefault(root(i), ([], []))[0].append(i)
    for j in sorted({j for _, j in pairs}):
        groups.setdefault(root(n + j), ([], []))[1].append(j)
    return [groups[k] for k in sorted(groups, key=lambda k: groups[k][0][0])]


def _astar_cluster(cands: list[list[tuple[float, int]]], node_budget: int
                   ) -> tuple[list[int], float, int] | None:
    """A* over partial assignment lists (paper, section 5). Node = first `level` anchors assigned;
    g = their score sum; h = for each remaining anchor its best score among percepts not yet used
    (never below the true remainder, so optimistic; it tightens the paper's bound, the sum of each
    remaining anchor's maximum score). h is consistent, so the first complete list popped is optimal
    and a (level, used percepts) state reached again with a lower g can be discarded."""
    k = len(cands)

    def h(level: int, used: int) -> float:
        total = 0.0
        for a in range(level, k):
            for s, p in cands[a]:
                if not used >> p & 1:
                    total += s
                    break
        return total

    counter = itertools.count()
    best_g: dict[tuple[int, int], float] = {(0, 0): 0.0}
    heap: list[tuple[float, int, int, int, float, tuple[int, ...]]] = [(-h(0, 0), next(counter), 0, 0, 0.0, ())]
    expanded = 0
    while heap:
        neg_f, _, level, used, g, picks = heapq.heappop(heap)
        if best_g.get((level, used), -np.inf) > g:
            continue
        if level == k:
            return list(picks), g, expanded
        expanded += 1
        if expanded > node_budget:
            return None
        children = [(used, g, picks + (NO_PERCEPT,))]
        for s, p in cands[level]:
            if not used >> p & 1:
                children.append((used | 1 << p, g + s, picks + (p,)))
        for c_used, c_g, c_picks in children:
            state = (level + 1, c_used)
            if best_g.get(state, -np.inf) >= c_g:
                continue
            best_g[state] = c_g
            heapq.heappush(heap, (-(c_g + h(level + 1, c_used)), next(counter), level + 1, c_used,
                                  c_g, c_picks))
    raise AssertionError("A* ran out of nodes without a complete list")  # unreachable


def assign(scores: np.ndarray, node_budget: int = 50_000) -> Assignment:
    """The assignment list with the maximum total score. `scores[n, j]` is anchor n's score for
    percept j (higher is better; -inf or NaN: impossible). Exact; a cluster that exceeds
    `node_budget` A* expansions is solved by linear_sum_assignment instead (also exact)."""
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2:
        raise ValueError("scores must be a 2-D anchors x percepts array")
    n, m = s.shape
    feasible = s > 0.0  # NaN compares False: impossible, as -inf
    result = [NO_PERCEPT] * n
    total = 0.0
    expanded = fallbacks = 0
    pairs: list[tuple[int, int]] = []
    if n and m:
        rows, cols = np.nonzero(feasible)
        pairs = list(zip(rows.tolist(), cols.tolist()))
    clusters = _clusters(feasible, pairs) if pairs else []
    if clusters:
        sl = s.tolist()  # the same floats, read without numpy scalar indexing
        feasible_of: dict[int, set[int]] = {}
        for i, j in pairs:
            feasible_of.setdefault(i, set()).add(j)
    for anchors, percepts in clusters:
        if len(anchors) == 1:  # trivial cluster: its best percept
            a = anchors[0]
            row = sl[a]
            j = max(percepts, key=lambda p: (row[p], -p))
            result[a] = j
            total += row[j]
            continue
        local = {p: i for i, p in enumerate(percepts)}
        # fewest candidates first keeps the tree narrow at the top
        order = sorted(anchors, key=lambda a: (len(feasible_of[a]), a))
        cands = [sorted(((sl[a][p], local[p]) for p in percepts if p in feasible_of[a]),
                        key=lambda t: (-t[0], t[1])) for a in order]
        found = _astar_cluster(cands, node_budget)
        if found is None:
            fallbacks += 1
            sub = s[np.ix_(anchors, percepts)]
            picks_global = _lsa_cluster(sub)
            for a, j in zip(anchors, picks_global):
                if j != NO_PERCEPT:
                    result[a] = percepts[j]
                    total += float(sub[anchors.index(a), j])
            continue
        picks, g, e = found
        expanded += e
        total += g
        for a, p in zip(order, picks):
            result[a] = NO_PERCEPT if p == NO_PERCEPT else percepts[p]
    return Assignment(tuple(result), total, len(clusters), expanded, fallbacks)


def _lsa_cluster(sub: np.ndarray) -> list[int]:
    """linear_sum_assignment with a "no percept" column per anchor; scipy is imported here only, as
    the service needs it only after a cluster exceeded the node budget (scipy.optimize costs the
    process ~45 MB resident, issue 15)."""
    from scipy.optimize import linear_sum_assignment

    n, m = sub.shape
    benefit = np.where(np.nan_to_num(sub, nan=-np.inf) > 0.0, sub, 0.0)
    cost = np.hstack([-benefit, np.zeros((n, n))])
    rows, cols = linear_sum_assignment(cost)
    out = [NO_PERCEPT] * n
    for r, c in zip(rows, cols):
        if c < m and benefit[r, c] > 0.0:
            out[r] = int(c)
    return out


def lsa_assignment(scores: np.ndarray) -> Assignment:
    """Baseline: linear_sum_assignment on the scores with one "no percept" column per anchor."""
    s = np.asarray(scores, dtype=float)
    picks = _lsa_cluster(s) if s.size else [NO_PERCEPT] * s.shape[0]
    total = float(sum(s[a, p] for a, p in enumerate(picks) if p != NO_PERCEPT))
    return Assignment(tuple(picks), total)
