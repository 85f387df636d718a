"""`anchorbot soak` (issue 15, Bounds): the fuzz load it sends is refused by the codec where it
must be, its verdict rules on given samples, bad arguments exit 2, and a half-minute soak of the
real stack writes its plot, its summary and a verdict."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode
from anchorbot.tools.ops import soak

ROOT = Path(__file__).resolve().parents[1]
NOW = 1_800_000_000 * 10**9


def test_every_malformed_payload_is_refused_and_no_command_is_valid():
    load = soak.FuzzLoad("soaktest", seed=3)
    for _ in range(1200):
        key, payload = load.next(NOW, {"base", "anchoring", "vision"})
        topic = next(t for t in soak.FUZZ_KEYS if key.endswith("/" + t.suffix))
        try:
            decode(payload, topic.message, key)
        except CodecError:
            continue
        assert topic in soak.ODD_KEYS, f"a valid {topic.message.__name__} on {key}"
    assert sum(load.malformed_sent.values()) == sum(n for k, n in load.kinds.items() if k in soak.MALFORMED)
    assert load.kinds["oversize"] > 0 and any(k.startswith("largest_") for k in load.kinds)
    assert set(load.kinds) >= set(soak.MALFORMED)
    # every malformed payload counts for each service that reads its key
    assert load.malformed_to[("vision", "anchorbot/soaktest/anchor/interest")] == \
        load.malformed_to[("base", "anchorbot/soaktest/anchor/interest")] == \
        load.malformed_sent["anchorbot/soaktest/anchor/interest"]


def test_an_oversize_payload_is_one_byte_past_its_kinds_maximum():
    from anchorbot.common.codec import max_payload_bytes
    payload = soak.malformed(m.LegPercepts, "oversize", np.random.default_rng(0), NOW)
    assert len(payload) == max_payload_bytes(m.LegPercepts) + 1


def test_memory_is_flat_within_ten_percent_after_the_warm_up():
    times = list(range(100))
    grows = [100.0 + (50.0 if t < 10 else 0.0) + 0.2 * t for t in times]  # warm-up bump, then a slow leak
    flat = [120.0 + (5.0 if t < 10 else 0.0) + (1.0 if t % 2 else 0.0) for t in times]
    v = soak.memory_verdict(times, {"leaky": grows, "flat": flat, "gone": [None] * 100}, warmup_end_s=10)
    assert v["flat"]["flat"] and v["flat"]["ratio"] == pytest.approx(1.0, abs=0.01)
    assert not v["leaky"]["flat"] and v["leaky"]["ratio"] > 1.1
    assert v["gone"]["flat"] is None


def _log(tracked_at: list[bool], in_region: bool = True, dt: float = 0.25) -> list[tuple]:
    return [(i * dt, 2, (0, 1), t, in_region, 1 if t else None) for i, t in enumerate(tracked_at)]


def test_p1_untracked_for_two_seconds_in_view_is_lost_but_out_of_view_is_not():
    ok = soak.anchor_verdict(_log([False] * 8 + [True] * 40 + [False] * 4 + [True] * 20), end_s=18.0)
    assert ok["p1_tracked"] and not ok["lost"] and ok["longest_gap_in_region_s"] == pytest.approx(1.0)
    lost = soak.anchor_verdict(_log([True] * 10 + [False] * 12 + [True] * 10), end_s=8.0)
    assert lost["lost"] == [(2.5, 3.0)]
    away = soak.anchor_verdict(_log([True] * 10) + [(2.5 + 0.25 * i, 0, (), False, False, None) for i in range(20)],
                               end_s=7.5)
    assert not away["lost"]
    tail = soak.anchor_verdict(_log([True] * 10 + [False] * 2), end_s=10.0)  # anchors stop coming
    assert tail["lost"] and tail["lost"][0][1] == pytest.approx(7.5)
    never = soak.anchor_verdict(_log([False] * 10), end_s=3.0)
    assert not never["p1_tracked"] and "never" in never["reason"]


def test_p1_is_tracked_by_a_grounded_anchor_within_the_match_radius():
    truth = m.GroundTruth(stamp_ns=NOW, robot_x_m=1.0, robot_y_m=2.0, robot_yaw_rad=np.pi / 2,
                          people=(m.TruePerson(person_id="P1", x_m=1.0, y_m=3.5, yaw_rad=0.0, height_m=1.8),
                                  m.TruePerson(person_id="P2", x_m=3.0, y_m=2.0, yaw_rad=0.0, height_m=1.7)))
    near = soak.PERSON.model_copy(update={"anchor_id": 7, "bearing_rad": 0.05, "distance_m": 1.4})
    far = soak.PERSON.model_copy(update={"anchor_id": 8, "bearing_rad": -np.pi / 2, "distance_m": 2.0})
    assert soak.p1_status(m.PersonAnchors(stamp_ns=NOW, anchors=(far, near)), truth)[:3] == (True, True, 7)
    ungrounded = near.model_copy(update={"grounded": False})
    assert soak.p1_status(m.PersonAnchors(stamp_ns=NOW, anchors=(far, ungrounded)), truth)[:3] == (False, True, None)


def test_a_bad_argument_exits_2_with_one_clear_message():
    done = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "soak", "--minutes", "-1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == "anchorbot soak: --minutes must be in [0.2, 1440]"


@pytest.mark.parametrize("argv", [["--minutes", "nan"], ["--minutes", "1", "--fuzz-hz", "1e9"],
                                  ["--minutes", "1", "--sample-s", "0"], ["--minutes", "1", "--warmup-s", "60"],
                                  ["--minutes", "1", "--out", "/proc/nope"]])
def test_bad_values_are_refused_before_anything_starts(argv, capsys):
    assert soak.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("anchorbot soak: "), err


@pytest.mark.parametrize("argv", [[], ["--minutes", "x"], ["--minutes", "1", "stray"]])
def test_argparse_errors_exit_2(argv):
    with pytest.raises(SystemExit) as exc:
        soak.main(argv)
    assert exc.value.code == 2


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.timeout(180)
def test_a_half_minute_soak_writes_its_plot_summary_and_verdict(tmp_path):
    out = tmp_path / "soak"
    done = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "soak", "--minutes", "0.5", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=170)
    assert done.returncode in (0, 1), done.stderr[-3000:]
    assert "soak verdict: " in done.stdout, done.stdout + done.stderr[-2000:]
    assert (out / "soak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "soak.json").read_text())
    assert summary["verdict"] == ("good" if done.returncode == 0 else "bad")
    assert set(summary["checks"]) == {"memory_flat", "no_lost_anchors", "services_stayed_up", "rejects_counted"}
    assert summary["fuzz"]["sent"] > 0 and summary["samples"]
    assert {"base", "anchoring", "vision", "sim", "record", "dashboard"} <= set(summary["samples"][-1]["rss_mb"])
    assert (out / "soak.mcap").stat().st_size > 0
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)  # up and record name it
    assert left.stdout.strip() == "", "a process of the soak outlived it"


def test_cpu_use_is_measured_per_process_that_kept_its_pid():
    samples = [{"t_s": 0.0, "pids": {"a": 1, "b": 2}, "cpu_s": {"a": 0.0, "b": 0.0}},
               {"t_s": 10.0, "pids": {"a": 1, "b": 2}, "cpu_s": {"a": 1.0, "b": 3.0}},
               {"t_s": 20.0, "pids": {"a": 1, "b": 3}, "cpu_s": {"a": 3.0, "b": 0.5}}]
    assert soak.cpu_percent(samples, 5.0) == {"a": 20.0}
    assert soak.cpu_percent(samples, 25.0) == {}
