"""Every CLI input error is one clear line or paragraph and exit code 2, never a traceback
(issue 15): every subcommand with an empty, a missing-file and a garbage argument, and the cases
the tester found (eval faces on an empty folder, up --period -1, NaN stamps in up --scans).
Subprocesses, run in parallel; none of these inputs starts a service."""
from __future__ import annotations

import concurrent.futures
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.base.scan_file import write_scan_folder
from anchorbot.tools.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
# valid input for these, so not an input error: export-sequence OUT creates the folder it is given,
# follow DESCRIPTION sends any text as a description (and then needs a robot)
NOT_AN_ERROR = {("export-sequence", "missing"), ("export-sequence", "garbage"), ("export-sequence", "empty"),
                ("follow", "missing"), ("follow", "garbage")}


SERVICES = {"up", "base", "vision", "anchoring", "sim", "experiment", "record", "dashboard", "foxglove"}


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", *argv], cwd=cwd, capture_output=True, text=True,
                              timeout=90, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT),
                                               "ANCHORBOT_CONFIG": str(ROOT / "config" / "sim.toml")})
    except subprocess.TimeoutExpired as exc:
        return subprocess.CompletedProcess(argv, "timeout", exc.stdout or "", (exc.stderr or b"").decode()
                                           if isinstance(exc.stderr, bytes) else (exc.stderr or ""))


def _cases(tmp: Path) -> list[tuple[str, list[str]]]:
    (tmp / "empty").mkdir()
    (tmp / "garbage.bin").write_bytes(b"\x00\xffgarbage\x89MCAP")
    nan = tmp / "nan-scans"
    stamps = np.arange(20) * 0.1
    stamps[7] = np.nan
    write_scan_folder(nan, np.ones((20, 181)), stamps, angle_min_rad=-np.pi / 2, angle_increment_rad=np.pi / 180,
                      range_min_m=0.0, range_max_m=8.0)
    missing = str(tmp / "missing" / "file.mcap")
    args = {"empty": [""], "missing": [missing], "garbage": ["@@garbage%%\u00ff"]}
    cases = [(f"{c} {k}", [c, *a]) for c in COMMANDS if c not in SERVICES for k, a in args.items()
             if (c, k) not in NOT_AN_ERROR]
    # the services take no positional argument: the three at once (their imports cost seconds each)
    cases += [(f"{c} empty+missing+garbage", [c, *args["empty"], *args["missing"], *args["garbage"]])
              for c in sorted(SERVICES)]
    cases += [
        ("eval faces --identify empty folder", ["eval", "faces", "--identify", str(tmp / "empty")]),
        ("eval faces --detect empty folder", ["eval", "faces", "--detect", str(tmp / "empty")]),
        ("eval faces --detect a file", ["eval", "faces", "--detect", str(tmp / "garbage.bin")]),
        ("eval legs missing", ["eval", "legs", missing]),
        ("up --period -1", ["up", "--period", "-1"]),
        ("up --period nan", ["up", "--period", "nan"]),
        ("up --scans nan stamps", ["up", "--scans", str(nan)]),
        ("up --scans missing", ["up", "--scans", missing]),
        ("up --scans garbage file", ["up", "--scans", str(tmp / "garbage.bin")]),
        ("mcap-info garbage file", ["mcap-info", str(tmp / "garbage.bin")]),
        ("mcap-info a folder", ["mcap-info", str(tmp / "empty")]),
        ("replay garbage file", ["replay", str(tmp / "garbage.bin")]),
        ("train-legs empty folder", ["train-legs", str(tmp / "empty")]),
        ("enrol bad name", ["enrol", "@@"]),
        ("follow empty", ["follow", ""]),
        ("unknown command", ["no-such-command"]),
    ]
    return cases


@pytest.mark.slow  # about 60 subprocesses, 4 at a time: ~20 s of CPU
def test_every_input_error_is_a_clear_message_and_exit_code_2(tmp_path):
    cases = _cases(tmp_path)
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda c: (c[0], _run(c[1], tmp_path)), cases))
    bad = []
    for what, done in results:
        err = done.stderr.strip()
        if done.returncode != 2 or "Traceback" in err or not err or len(err.splitlines()) > 12:
            bad.append(f"{what}: exit {done.returncode}, {len(err.splitlines())} lines: {err[-300:]!r}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("argv", [["eval", "faces", "--identify", "{empty}"], ["up", "--period", "-1"]])
def test_the_testers_cases_name_the_problem(tmp_path, argv):
    (tmp_path / "empty").mkdir()
    done = _run([a.format(empty=tmp_path / "empty") for a in argv], tmp_path)
    assert done.returncode == 2 and ("no person folders" in done.stderr or "--period" in done.stderr), done.stderr
