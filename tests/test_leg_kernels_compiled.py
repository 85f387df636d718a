"""The base's leg kernels in one compiled call per scan (issue 15: base <= 150 MB resident, leg
detection <= 40 us per 361-beam scan): leg_segments.scan_kernel gives what the three kernels gave
value by value, and with the kernels compiled ahead of time the base's perception (detector, leg
tracker, occupancy grid) runs without numba or llvmlite and computes what numba computes."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.services.base.leg_tracker import LegTrackerParams, with_candidate_threshold
from tests.kernel_build import build_kernels_or_skip
from tests.synthetic_scans import leg_scan

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data"
TRAIN = DATA / "laser" / "leg_tracker" / "training"


def _scans() -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """(ranges, angles, range_min, range_max): real scans when the data is there, else synthetic."""
    out = []
    if TRAIN.is_dir():
        from anchorbot.services.base.scan_file import read_scans
        for name in ("positive_4_extracted", "negative_2", "positive_1_extracted"):
            s = read_scans(TRAIN / name)[0]
            a = s.angles_rad().astype(np.float64)
            out += [(np.array(r, np.float64), a, s.range_min_m, s.range_max_m) for r in s.ranges_m[:60]]
    rng = np.random.default_rng(3)
    angles = np.linspace(-1.57, 1.57, 361)
    for _ in range(40):
        people = [(rng.uniform(0.8, 3.0), rng.uniform(-1.0, 1.0)) for _ in range(rng.integers(0, 4))]
        legs = [(d * np.cos(b) - side * np.sin(b), d * np.sin(b) + side * np.cos(b))
                for d, b in people for side in (-0.1, 0.1)]
        r = leg_scan(angles, legs)
        r[rng.random(r.size) < 0.05] = np.nan
        out.append((r, angles, 0.02, 30.0))
    return out


def _detectors():
    learned = make_detector("learned")
    return {"paper": make_detector("paper"), "learned": learned,
            "learned+candidates": with_candidate_threshold(learned, LegTrackerParams()),
            "paper all features": type(learned)(all_features=True)}


def _same(a, b, what: str) -> None:
    assert type(a) is type(b), what
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous == b.flags.c_contiguous, what
        assert np.array_equal(a, b, equal_nan=True), what
    else:
        assert a == b, what


@pytest.mark.parametrize("name", ["paper", "learned", "learned+candidates", "paper all features"])
def test_one_compiled_call_per_scan_gives_what_the_three_kernels_gave(name):
    """Every field of every LegDetection (segments, gated and kept rows, scores, is_leg, pairs,
    percepts) as the per-kernel path computes them, on real and synthetic scans."""
    det = _detectors()[name]
    assert det._scan_kernel is not None
    one_call = det._scan_kernel
    scans = _scans()
    n_legs = 0
    for k, (r, a, lo, hi) in enumerate(scans):
        det._scan_kernel = one_call
        got = det.detect_detail(r, a, lo, hi)
        det._scan_kernel = None
        want = det.detect_detail(r, a, lo, hi)
        for field in ("first", "last", "features", "centre_xy", "gated"):
            _same(getattr(got.segments, field), getattr(want.segments, field), f"scan {k} segments.{field}")
        for field in ("leg_index", "leg_xy", "leg_score", "is_leg", "pairs", "percepts"):
            _same(getattr(got, field), getattr(want, field), f"scan {k} {field}")
        n_legs += len(want.leg_index)
    assert n_legs > 20   # the scans had legs to find, score and pair


def test_scan_kernel_outputs_do_not_alias_its_buffers():
    """A detection kept while the next scans run keeps its values (the kernel's buffers are reused)."""
    det = make_detector("learned")
    scans = _scans()
    first = det.detect_detail(*scans[0])
    kept = (first.segments.features.copy(), first.leg_score.copy(), first.segments.first.copy())
    for s in scans[1:20]:
        det.detect_detail(*s)
    assert np.array_equal(first.segments.features, kept[0]) and np.array_equal(first.leg_score, kept[1])
    assert np.array_equal(first.segments.first, kept[2])


BASE = r'''
import hashlib, json, sys
import numpy as np
from anchorbot.common import kernel_library as kl
import anchorbot.services.base.service  # the base service's imports, as the process has them
from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.services.base.leg_tracker import LegTracker, LegTrackerParams, with_candidate_threshold
from anchorbot.services.base.service import LegPerception
from anchorbot.common.messages import LaserScan
from tests.test_leg_kernels_compiled import _scans
params = LegTrackerParams()
perception = LegPerception(with_candidate_threshold(make_detector("learned"), params), 0.1, LegTracker(params))
h = hashlib.sha256()
n = 0
for k, (r, a, lo, hi) in enumerate(_scans()):
    scan = LaserScan(stamp_ns=(k + 1) * 100_000_000, seq=k, angle_min_rad=float(a[0]),
                     angle_increment_rad=float(a[1] - a[0]), range_min_m=lo, range_max_m=hi, ranges_m=r)
    out = perception._track(scan)
    n += len(out)
    h.update(repr([(p.x_m, p.y_m, p.covariance, p.score, p.track_id) for p in out]).encode())
rss = [int(l.split()[1]) / 1024 for l in open("/proc/self/status") if l.startswith("VmRSS")][0]
print(json.dumps({"digest": h.hexdigest(), "percepts": n, "rss_mb": rss,
                  "files": {m: f.compiled is not None for m, f in kl.FILES.items()},
                  "fallbacks": sum((f.fallbacks for f in kl.FILES.values()), []),
                  "heavy": sorted(m for m in sys.modules if m.split(".")[0] in ("numba", "llvmlite"))}))
'''


def _run_base(env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", BASE], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_base_perception_with_compiled_kernels_imports_no_numba():
    """Built if stale (once per change of the kernels' files), the base's perception runs without
    numba or llvmlite, with numba's results: about 61 MB resident instead of 150-190 (the leg
    tracker's scipy.optimize adds 37 MB: 99 MB here)."""
    env = build_kernels_or_skip()
    aot = _run_base(env)
    assert {"anchorbot.services.base.leg_segments", "anchorbot.services.base.occupancy_grid"} <= set(aot["files"])
    assert all(aot["files"].values()), aot["files"]
    assert aot["fallbacks"] == [] and aot["heavy"] == []
    assert aot["rss_mb"] < 150.0
    jit = _run_base({**env, "ANCHORBOT_KERNELS": "jit"})
    assert "numba" in jit["heavy"]
    assert aot["percepts"] > 20 and (aot["digest"], aot["percepts"]) == (jit["digest"], jit["percepts"])
