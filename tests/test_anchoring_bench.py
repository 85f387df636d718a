"""The supervisor benchmark runs and finds the exact optimum at every size (no timing asserted)."""
from __future__ import annotations

import json

from anchorbot.tools.bench import supervisor as bench


def test_bench_supervisor_runs_and_is_exact(capsys):
    assert bench.main(["--repeat", "1", "--scans", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["anchors"] for r in out["selection"]] == [2, 5, 10, 30, 30]
    assert all(r["exact"] for r in out["selection"])
    assert [r["recomputed"] for r in out["late_inserts"]] == [1, 4, 9, 16]
