"""Stored real-data tracking scores that fail the suite when they drop (issue 10): the development
suite of real scans (`anchorbot dev-suite`: real people composited into real backgrounds, built from
../shared/data) scored by `anchorbot eval track --suite dev` with config/robot-pc1.toml's pipeline in
Leigh et al.'s conventions: the moving robot (general, -80..12 deg, only tracks seen in the current
scan) and following (every anchor; legs seen in the last 0.5 s), pooled as the README reports them,
against tests/data/dev_suite_score_baseline.json. Better scores pass; after a change meant to move
them, re-measure and store: `.venv/bin/python tests/test_dev_suite_score_baseline.py --write`."""
from __future__ import annotations

import io
import json
import sys
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
BASELINE = Path(__file__).resolve().parent / "data" / "dev_suite_score_baseline.json"
needs_data = pytest.mark.skipif(not (DATA / "laser" / "leg_tracker" / "training").is_dir()
                                or not (DATA / "laser" / "carmen" / "intel-corrected.log").is_file(),
                                reason=f"real laser data not found at {DATA} (developer machines only)")

# case -> (eval track arguments, the pooled rows of its totals and the sequences whose scores count)
FOLLOWING = ("following-1", "following-2", "following-crowd-1", "following-crowd-2")
CASES = {"moving": (["--bearing-deg", "-80", "12", "--max-age", "scan"], ("moving", "real")),
         "following": (["--mode", "following"], FOLLOWING),
         "following-0.5s": (["--mode", "following", "--max-age", "0.5"], FOLLOWING)}
# how far a score may fall before it counts as a drop (the moving MOTA: 24 moving-robot sequences,
# 0.01 is about 30 of their scored person-frames gained or lost; following: ID switches and missed
# target frames of 300)
TOLERANCE = {"mota": 0.01, "num_switches": 1, "num_misses": 5}
HIGHER_IS_BETTER = {"mota"}


def measure(suite_dir: Path) -> dict:
    """case -> row (pooled or sequence) -> its scores that TOLERANCE names."""
    from anchorbot.tools.eval import track as eval_track

    out: dict = {}
    for case, (extra, rows) in CASES.items():
        buf = io.StringIO()
        with redirect_stdout(buf):
            rc = eval_track.main(["--suite", "dev", "--suite-dir", str(suite_dir), "--json", "--quiet", *extra])
        assert rc == 0, f"eval track --suite dev {extra} exited {rc}"
        got = json.loads(buf.getvalue())
        table = {**got["results"], **got.get("totals", {})}
        out[case] = {row: {k: table[row][k] for k in TOLERANCE if table[row].get(k) is not None} for row in rows}
    return out


@pytest.fixture(scope="module")
def measured():
    """Scored on build/dev-suite, the folder `eval track --suite dev` uses: ensure() regenerates it
    (under its lock) only when the generator or its settings changed, so a warm run skips the
    generation (about 60 s of CPU); the baseline's rows do not use the simulator sequences, whose
    staleness the folder's hash does not see."""
    from anchorbot.tools.eval import dev_suite

    dev_suite.ensure(dev_suite.DEFAULT_OUT, dev_suite.DEFAULT_CONFIG, DATA, progress=False)
    return measure(dev_suite.DEFAULT_OUT)


@needs_data
def test_real_data_tracking_scores_do_not_drop_below_the_stored_baseline(measured):
    from tests.test_track_score_baseline import drops

    stored = json.loads(BASELINE.read_text())["scores"]
    assert set(stored) == set(CASES)
    dropped = drops(measured, stored, TOLERANCE, HIGHER_IS_BETTER)
    assert not dropped, "real-data tracking scores dropped:\n" + "\n".join(dropped)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    sys.path.insert(0, str(ROOT))
    from anchorbot.tools.eval import dev_suite

    dev_suite.ensure(dev_suite.DEFAULT_OUT, dev_suite.DEFAULT_CONFIG, DATA, progress=False)
    scores = measure(dev_suite.DEFAULT_OUT)
    BASELINE.write_text(json.dumps({"how": "tests/test_dev_suite_score_baseline.py --write",
                                    "cases": {k: v[0] for k, v in CASES.items()}, "scores": scores},
                                   indent=1) + "\n")
    print(f"wrote {BASELINE}")
