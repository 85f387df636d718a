"""tools/bench/latency.py's analysis on synthetic probe records: each latency is attributed to the
right scan or image (face stamps shifted by a few us of clock correction still match), phases are
split by acquisition time, and the percentiles are what was put in."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from anchorbot.tools.bench.latency import _pct, analyse, table

GO = 1_000.0  # s
MS = 1_000_000


def test_analyse_attributes_latencies_to_scans_and_images():
    phases = [("1x", 1.0, 11.0, 4.6, 3.1)]
    t0 = int((GO + 2.0) * 1e9)
    legs, faces, anchors = [], [], []
    for i in range(50):
        s = t0 + i * 100 * MS  # scans every 100 ms
        legs.append((s + 1 * MS, s, 200_000, 1))
        anchors.append((s + (2 + i % 2) * MS, s, [], 1, 0))  # 2 or 3 ms
        anchors.append((s + 9 * MS, s, [], 1, 0))  # a repeat of the same stamp: not counted again
    for j in range(20):
        img = t0 + 50 * MS + j * 300 * MS
        faces.append((img + 5 * MS, img, 4 * MS, 1))
        # anchoring's clock correction moved the stamp by 3 us; first seen 12 ms after acquisition
        anchors.append((img + 12 * MS, img + 60 * MS, [img - 3_000], 1, 1))
        anchors.append((img + 20 * MS, img + 70 * MS, [img - 3_000], 1, 1))
    anchors.append((t0 + 99 * MS, t0 + 98 * MS, [t0 + 97 * MS], 1, 1))  # a face stamp of no image: ignored
    scans = [(t0 + i * 100 * MS + 500_000, t0 + i * 100 * MS) for i in range(50)]  # the scan's own hop: 0.5 ms
    out = analyse({"legs": legs, "faces": faces, "anchors": anchors, "scans": scans}, phases, GO)["1x"]
    assert out["laser_to_scan_n"] == 50 and out["laser_to_scan_p50_ms"] == 0.5
    assert out["scans"] == 50 and out["laser_to_person_n"] == 50
    assert out["laser_to_person_p50_ms"] in (2.0, 3.0) and out["laser_to_person_p99_ms"] == 3.0
    assert out["laser_to_legs_p50_ms"] == 1.0 and out["detect_p50_ms"] == 0.2
    # the anchoring stage: first anchors minus the leg percepts' arrival, at the probe
    assert out["legs_to_person_p50_ms"] in (1.0, 2.0) and out["legs_to_person_p99_ms"] == 2.0
    text = table({"setup": "loopback", "fallback_reason": None, "zenoh_rtt_p50_ms": 0.5, "zenoh_rtt_p99_ms": 1.0,
                  "pings": 3, "phases": {"1x": dict(out, rtt_at_rate_p50_ms=1.5, rtt_at_rate_p99_ms=4.0,
                                                    rtt_at_rate_n=40)},
                  "stage_costs_us": {}, "targets": {"rss_mb": 150.0}, "rss": {}})
    assert "leg percepts -> anchors (pc2)" in text and "round trip between scans" in text
    assert "laser -> the scan itself (pc2)" in text
    assert out["face_updates"] == 20 and out["image_to_face_update_p50_ms"] == 12.0
    assert out["image_to_faces_p99_ms"] == 5.0 and out["vision_processing_p50_ms"] == 4.0


def test_percentiles_and_the_settling_half_second():
    assert _pct([], 0.5) is None
    assert _pct([5.0, 1.0, 3.0], 0.5) == 3.0 and _pct(list(map(float, range(101))), 0.99) == 99.0
    phases = [("10x", 0.0, 2.0, 46.0, 31.0)]
    s_early, s_late = int((GO + 0.2) * 1e9), int((GO + 1.0) * 1e9)
    probe = {"legs": [(s_early + MS, s_early, 0, 1), (s_late + MS, s_late, 0, 1)], "faces": [],
             "anchors": [(s_early + 2 * MS, s_early, [], 1, 0), (s_late + 4 * MS, s_late, [], 1, 0)]}
    out = analyse(probe, phases, GO)["10x"]
    assert out["laser_to_person_n"] == 1 and out["laser_to_person_p50_ms"] == 4.0
    assert out["face_updates"] == 0 and out["image_to_face_update_p50_ms"] is None


def test_memory_rows_name_the_heavy_libraries_a_service_loaded():
    """bench latency's memory rows say which of numba, scipy and scikit-learn a service mapped
    (issue 15: the libraries behind its resident memory), from /proc/<pid>/maps."""
    code = ("import json, os; from anchorbot.tools.bench import latency as l; a = l._heavy_libs(os.getpid()); "
            "import scipy.linalg; print(json.dumps([a, l._heavy_libs(os.getpid()), l._heavy_libs(2**22 + 12345)]))")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    before, after, gone = json.loads(out.stdout.strip().splitlines()[-1])
    assert before == [] and after == ["scipy"] and gone == []
    r = {"setup": "loopback", "fallback_reason": None, "zenoh_rtt_p50_ms": 0.5, "zenoh_rtt_p99_ms": 1.0, "pings": 3,
         "phases": {}, "stage_costs_us": {}, "kernels": "kernels compiled ahead of time (up to date)",
         "targets": {"rss_mb": 150.0},
         "rss": {"base": {"start_rss_mb": 180.0, "rss_mb": 189.0, "peak_rss_mb": 189.0, "heavy_libs": ["numba", "scipy"]},
                 "vision": {"start_rss_mb": 88.0, "rss_mb": 96.0, "peak_rss_mb": 96.0, "heavy_libs": []}}}
    text = table(r)
    assert "OVER by 39 MB" in text and "loaded: numba, scipy" in text and "no numba, scipy or sklearn" in text
    assert "kernels compiled ahead of time" in text


def test_table_gives_the_ratio_to_the_round_trip_after_the_scans_idle_gap_too():
    """The baseline measured as the scans are (one round trip per laser period, issue 15): the
    table shows p50 / hot round trip and, in brackets, p50 / round trip after the idle gap."""
    ph = {"laser_hz": 4.6, "camera_hz": 3.1, "scans": 10, "images": 0, "laser_to_person_n": 10,
          "laser_to_person_p50_ms": 2.0, "laser_to_person_p99_ms": 3.0}
    for k in ("laser_to_legs", "legs_to_person", "image_to_face_update", "image_to_faces"):
        ph.update({f"{k}_p50_ms": None, f"{k}_p99_ms": None})
    ph.update(face_updates=0, detect_p50_ms=None, vision_processing_p50_ms=None, legs_grounded_fraction=1.0,
              face_grounded_fraction=0.0)
    r = {"setup": "loopback", "fallback_reason": None, "zenoh_rtt_p50_ms": 0.5, "zenoh_rtt_p99_ms": 1.0, "pings": 3,
         "zenoh_rtt_idle_p50_ms": 1.0, "zenoh_rtt_idle_p99_ms": 1.5, "idle_pings": 20,
         "phases": {"1x": ph}, "stage_costs_us": {}, "targets": {"rss_mb": 150.0}, "rss": {}}
    line = next(ln for ln in table(r).splitlines() if ln.startswith("laser -> person anchors"))
    assert "4.0 (2.0)" in line
    assert "after the scans' idle gap" in table(r)


def test_without_the_probes_leg_percepts_the_scans_are_the_stamps_the_source_sent():
    """The probe no longer subscribes the leg percepts by default (a second subscriber of the
    base's put delays anchoring's copy): laser -> person is taken per scan the source sent."""
    phases = [("1x", 1.0, 11.0, 4.6, 3.1)]
    t0 = int((GO + 2.0) * 1e9)
    sent = [t0 + i * 217 * MS for i in range(40)]
    anchors = [(s + 3 * MS, s, [], 1, 0) for s in sent[:30]]  # the last 10 scans gave no anchors
    out = analyse({"legs": [], "faces": [], "anchors": anchors}, phases, GO, sent)["1x"]
    assert out["scans"] == 40 and out["laser_to_person_n"] == 30 and out["laser_to_person_p50_ms"] == 3.0
    assert out["laser_to_legs_p50_ms"] is None and out["legs_to_person_p50_ms"] is None
    assert analyse({"legs": [], "faces": [], "anchors": anchors}, phases, GO)["1x"]["laser_to_person_n"] == 0


def test_bad_cpus_and_realtime_arguments_are_one_line_and_exit_code_2():
    for argv in (["--cpus", "x"], ["--cpus", ""], ["--realtime", "200"]):
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.bench.latency", *argv],
                             cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, (argv, out.stderr)
        assert len(out.stderr.strip().splitlines()) == 1 and "anchorbot bench latency: --" in out.stderr, out.stderr
