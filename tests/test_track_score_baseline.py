"""Stored tracking scores that fail the suite when they drop: two simulator sequences (exported as
`anchorbot export-sequence` does, deterministic per seed) scored by `anchorbot eval track` with the
robot's pipeline (config/robot-pc1.toml) and with the paper's leg rule, against
tests/data/track_score_baseline.json. Better scores pass; after a change that is meant to move
them, re-measure and store: `.venv/bin/python tests/test_track_score_baseline.py --write`."""
from __future__ import annotations

import io
import json
import sys
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BASELINE = Path(__file__).resolve().parent / "data" / "track_score_baseline.json"

# (folder name, export-sequence arguments)
SEQUENCES = {"sim-setup1-seed1": dict(setup=1, seed=1, duration_s=60.0),
             "sim-setup2-seed2": dict(setup=2, seed=2, duration_s=40.0)}
# case -> eval track arguments
CASES = {"robot-general": [], "robot-following": ["--mode", "following"],
         "paper-rule-general": ["--preset", "paper", "--tracker", "off"]}
# how far a score may fall before it counts as a drop (higher is better for mota/idf1; lower for the rest)
TOLERANCE = {"mota": 0.02, "idf1": 0.02, "motp": 0.01, "num_switches": 1, "misses_pct": 2.0}
HIGHER_IS_BETTER = {"mota", "idf1"}


def export(folder: Path) -> None:
    from anchorbot.tools.ops.export_sequence import export_sequence

    for name, kw in SEQUENCES.items():
        export_sequence(folder / name, **kw)


def measure(folder: Path) -> dict:
    """case -> sequence -> the scores TOLERANCE names that eval track reports for it."""
    from anchorbot.tools.eval import track as eval_track

    out: dict = {}
    for case, extra in CASES.items():
        buf = io.StringIO()
        with redirect_stdout(buf):
            rc = eval_track.main([*(str(folder / n) for n in SEQUENCES), "--json", "--quiet", *extra])
        assert rc == 0, f"eval track {extra} exited {rc}"
        results = json.loads(buf.getvalue())["results"]
        out[case] = {seq: {k: results[seq][k] for k in TOLERANCE if results[seq].get(k) is not None}
                     for seq in SEQUENCES}
    return out


def drops(measured: dict, stored: dict, tolerance: dict = TOLERANCE,
          higher_is_better: set = HIGHER_IS_BETTER) -> list[str]:
    """One line per score that fell by more than its tolerance (or is gone)."""
    out = []
    for case, seqs in stored.items():
        for seq, scores in seqs.items():
            for k, base in scores.items():
                now = measured.get(case, {}).get(seq, {}).get(k)
                if now is None:
                    out.append(f"{case} {seq} {k}: missing (stored {base})")
                    continue
                worse = base - now if k in higher_is_better else now - base
                if worse > tolerance[k] + 1e-9:
                    out.append(f"{case} {seq} {k}: {now:.4g}, stored {base:.4g} (tolerance {tolerance[k]})")
    return out


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    folder = tmp_path_factory.mktemp("baseline-sequences")
    export(folder)
    return measure(folder)


def test_tracking_scores_do_not_drop_below_the_stored_baseline(measured):
    stored = json.loads(BASELINE.read_text())["scores"]
    assert set(stored) == set(CASES) and all(set(v) == set(SEQUENCES) for v in stored.values())
    dropped = drops(measured, stored)
    assert not dropped, "tracking scores dropped:\n" + "\n".join(dropped)


def test_a_drop_beyond_the_tolerance_is_reported_and_a_gain_is_not():
    stored = {"c": {"s": {"mota": 0.60, "motp": 0.08, "num_switches": 1}}}
    assert drops({"c": {"s": {"mota": 0.59, "motp": 0.085, "num_switches": 2}}}, stored) == []
    assert drops({"c": {"s": {"mota": 0.70, "motp": 0.05, "num_switches": 0}}}, stored) == []
    lines = drops({"c": {"s": {"mota": 0.57, "motp": 0.095, "num_switches": 3}}}, stored)
    assert [x.split(":")[0] for x in lines] == ["c s mota", "c s motp", "c s num_switches"]
    assert drops({"c": {"s": {"mota": 0.6}}}, stored)[0] == "c s motp: missing (stored 0.08)"


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    import tempfile

    sys.path.insert(0, str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        export(Path(tmp))
        scores = measure(Path(tmp))
    BASELINE.parent.mkdir(exist_ok=True)
    BASELINE.write_text(json.dumps({"how": "tests/test_track_score_baseline.py --write", "sequences": SEQUENCES,
                                    "cases": CASES, "scores": scores}, indent=1) + "\n")
    print(f"wrote {BASELINE}")
