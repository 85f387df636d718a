"""`anchorbot bench legs`: microseconds per scan of the leg detector vs the plain-Python reference,
and codec encode+decode of LaserScan messages, all measured in the same run on one core.

Scans: real ones from ../shared/data (768 beams of the leg_tracker sets; the 361-beam case is the
central 361 beams of the same scans at their native 0.35 deg step); synthetic scans with two legs
in front of a wall when the data folder is absent.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import LaserScan
from anchorbot.services.base.leg_detection_reference import detect_legs_reference, tree_score
from anchorbot.services.base.leg_model_file import make_detector
from anchorbot.tools.train.leg_dataset import DATA_ROOT


def synthetic_scans(n_beams: int, n_scans: int, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
    """A wall at 4 m with two 6 cm-radius legs at random bearings and 1-3 m, range noise 1 cm."""
    inc = math.radians(0.5) if n_beams <= 400 else math.radians(270.0) / n_beams
    amin = -0.5 * inc * (n_beams - 1)
    a = amin + inc * np.arange(n_beams)
    out = np.empty((n_scans, n_beams))
    for k in range(n_scans):
        r = np.full(n_beams, 4.0) + rng.normal(0, 0.01, n_beams)
        for _ in range(2):
            b, d = rng.uniform(-1, 1), rng.uniform(1, 3)
            cx, cy, rad = d * math.cos(b), d * math.sin(b), 0.06
            # ray-circle intersection
            proj = cx * np.cos(a) + cy * np.sin(a)
            disc = proj ** 2 - (cx * cx + cy * cy - rad * rad)
            hit = (disc > 0) & (proj > 0)
            r[hit] = np.minimum(r[hit], proj[hit] - np.sqrt(disc[hit]))
        out[k] = r
    return out, amin, inc


def real_scans(n_beams: int, limit: int = 200) -> tuple[np.ndarray, float, float, float, float] | None:
    from anchorbot.services.base.scan_file import read_scans
    base = DATA_ROOT / "laser" / "leg_tracker" / "training"
    paths = [base / "positive_4_extracted", base / "negative_2"]
    if not all(p.exists() for p in paths):
        return None
    rows = []
    s0 = None
    for p in paths:
        for s in read_scans(p):
            s0 = s0 or s
            rows.append(s.ranges_m[: limit // 4])
    R = np.vstack(rows)
    assert s0 is not None
    if n_beams >= R.shape[1]:
        return R, s0.angle_min_rad, s0.angle_increment_rad, s0.range_min_m, s0.range_max_m
    lo = (R.shape[1] - n_beams) // 2
    return (np.ascontiguousarray(R[:, lo:lo + n_beams]), s0.angle_min_rad + lo * s0.angle_increment_rad,
            s0.angle_increment_rad, s0.range_min_m, s0.range_max_m)


def _time(fn, items, min_s: float) -> float:
    """CPU seconds (this process, one core) per item: repeat passes over items until min_s of CPU
    time, best of the passes. CPU time, not wall time: the machine is shared, and a busy neighbour
    would otherwise inflate the figures several-fold."""
    best = math.inf
    total = 0.0
    while total < min_s:
        t0 = time.process_time()
        for it in items:
            fn(it)
        dt = time.process_time() - t0
        total += dt
        best = min(best, dt / len(items))
    return best


SCAN_PERIOD_NS = 133_200_000  # the shared sets' 7.5 Hz: a detector with motion columns finds its earlier scans


def bench(min_s: float = 1.0, progress: bool = True, model_path: Path | None = None) -> dict:
    rng = np.random.default_rng(0)
    results: dict = {"detector": [], "codec": []}
    presets = {"paper": make_detector("paper")}
    try:
        presets["learned"] = make_detector("learned", model_path) if model_path else make_detector("learned")
    except ValueError as exc:
        print(f"learned preset unavailable: {exc}", file=sys.stderr)
    for n_beams in (361, 768):
        got = real_scans(n_beams)
        if got is not None:
            R, amin, inc, rmin, rmax = got
            source = "real"
        else:
            R, amin, inc = synthetic_scans(n_beams, 100, rng)
            rmin, rmax, source = 0.0, 30.0, "synthetic"
        scans = [LaserScan(stamp_ns=(i + 1) * SCAN_PERIOD_NS, angle_min_rad=amin, angle_increment_rad=inc, range_min_m=rmin,
                           range_max_m=rmax, ranges_m=R[i]) for i in range(len(R))]
        angles = (amin + inc * np.arange(n_beams)).tolist()
        lists = [list(map(float, s.ranges_m)) for s in scans]
        for name, det in presets.items():
            if progress:
                print(f"timing {name} on {n_beams}-beam {source} scans", file=sys.stderr)
            fast = _time(det.detect, scans, min_s)
            clf = tree_score(det.classifier) if det.classifier is not None else None
            p = det.params
            ref = _time(lambda r: detect_legs_reference(r, angles, p, clf, rmin, rmax), lists[:40], min_s)
            results["detector"].append({"preset": name, "beams": n_beams, "source": source,
                                        "us_per_scan": fast * 1e6, "reference_us_per_scan": ref * 1e6,
                                        "speedup": ref / fast})
        if progress:
            print(f"timing codec on {n_beams}-beam scans", file=sys.stderr)
        enc = _time(encode, scans, min_s / 2)
        payloads = [encode(s) for s in scans]
        dec = _time(lambda b: decode(b, LaserScan, key="bench"), payloads, min_s / 2)
        results["codec"].append({"beams": n_beams, "encode_us": enc * 1e6, "decode_us": dec * 1e6,
                                 "msgs_per_s": 1.0 / (enc + dec), "bytes": len(payloads[0])})
    if progress:
        print("timing numba compile (fresh cache dir) and cached load", file=sys.stderr)
    results["compile"] = compile_times()
    results["targets"] = {"us_per_361_beam_scan": 40.0, "codec_msgs_per_s": 50000.0}
    return results


def compile_times() -> dict:
    """Seconds to compile the leg kernels in a fresh process with an empty NUMBA_CACHE_DIR, then to
    load them from that cache in a second process (what a service start costs after the first)."""
    import os
    import subprocess
    import tempfile

    code = "from anchorbot.services.base.leg_segments import compile_kernels; print(compile_kernels())"
    root = Path(__file__).resolve().parents[2]
    out = {}
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "NUMBA_CACHE_DIR": d}
        for key in ("cold_s", "cached_s"):
            r = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
            out[key] = float(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else float("nan")
    return out


def format_table(res: dict) -> str:
    lines = ["CPU microseconds per scan on one core (process time), detect(LaserScan) -> percepts",
             f"{'preset':<9}{'beams':>6} {'source':<10}{'us/scan':>10}{'reference us':>14}{'speedup':>9}"]
    for r in res["detector"]:
        lines.append(f"{r['preset']:<9}{r['beams']:>6} {r['source']:<10}{r['us_per_scan']:>10.1f}"
                     f"{r['reference_us_per_scan']:>14.1f}{r['speedup']:>8.1f}x")
    lines.append("")
    lines.append(f"{'codec':<9}{'beams':>6}{'encode us':>11}{'decode us':>11}{'msgs/s':>10}{'bytes':>7}")
    for c in res["codec"]:
        lines.append(f"{'LaserScan':<9}{c['beams']:>6}{c['encode_us']:>11.1f}{c['decode_us']:>11.1f}"
                     f"{c['msgs_per_s']:>10.0f}{c['bytes']:>7}")
    if "compile" in res:
        c = res["compile"]
        lines.append(f"numba kernels: compile {c['cold_s']:.2f} s (first run, empty cache), "
                     f"load from cache {c['cached_s']:.2f} s (later processes)")
    lines.append(f"targets: <= {res['targets']['us_per_361_beam_scan']:.0f} us per 361-beam scan, "
                 f">= {res['targets']['codec_msgs_per_s']:.0f} LaserScan msgs/s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="anchorbot bench legs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="machine-readable results")
    ap.add_argument("--seconds", type=float, default=1.0, help="minimum timing per measurement (default 1)")
    ap.add_argument("--model", type=Path, help="the learned preset's model file (default: the shipped one)")
    args = ap.parse_args(argv)
    if args.model is not None and not args.model.is_file():
        print(f"bench legs: no model file {args.model}", file=sys.stderr)
        return 2
    res = bench(args.seconds, model_path=args.model)
    print(json.dumps(res, indent=1) if args.json else format_table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
