"""tools/bench/stage_trace.py (bench latency --trace): the breakdown cuts each scan's path into the
steps between the processes' stamps, attributes events to the right scan, and takes a receiver's
first event after the sender's put started (it may come before the put returned); install() wraps
the runtime's steps, so a message handled by a service leaves its stamps."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from anchorbot.tools.bench.stage_trace import breakdown, breakdown_table

US = 1_000
PATH = (("acquired", "source", "acquire", ""),
        ("source: build", "source", "put>", "scan"),
        ("source: put (aside)", "source", "put<", "scan"),
        ("hop", "base", "rx", "scan"),
        ("base: handle", "base", "handle<", "scan"))


def test_breakdown_of_synthetic_traces():
    source, base = [], []
    acq = []
    for i in range(10):
        a = 1_000_000_000 + i * 217_000_000
        acq.append(a)
        source += [(a, "acquire", "1x", 1), (a + 100 * US, "put>", "r/scan", 1), (a + 300 * US, "put<", "r/scan", 1)]
        rx = a + (250 if i % 2 else 400) * US  # every other scan arrives before the source's put returned
        base += [(rx, "rx", "r/scan", 7), (rx + 50 * US, "handle<", "r/scan", 7)]
        base += [(a + 150_000_000, "rx", "r/scan", 7)]  # later in the window: not this scan's first
    source.append((acq[-1] + 5 * US, "put>", "r/other", 1))  # another key: ignored
    b = breakdown({"source": source, "base": base}, acq, path=PATH)
    assert b["scans"] == 10
    assert b["steps_us"]["source: build"]["p50"] == 100.0 and b["steps_us"]["source: put (aside)"]["p50"] == 200.0
    # the hop from the put's start (its return is aside: the receiver may preempt the sender in it)
    assert sorted({b["steps_us"]["hop"]["p50"], b["steps_us"]["hop"]["p90"]}) == [150.0, 300.0]
    assert b["total_p50_us"] in (300.0, 450.0) and b["total_p90_us"] == 450.0
    assert b["sum_of_p50s_us"] == 100.0 + 225.0 + 50.0  # medians (225: of five 150s and five 300s), no aside
    assert "source: put" in breakdown_table(b)


def test_a_scan_with_a_missing_step_counts_only_up_to_it():
    acq = [0, 217_000_000]
    source = [(0, "acquire", "1x", 1), (10 * US, "put>", "r/scan", 1), (20 * US, "put<", "r/scan", 1),
              (acq[1], "acquire", "1x", 1), (acq[1] + 10 * US, "put>", "r/scan", 1),
              (acq[1] + 20 * US, "put<", "r/scan", 1)]
    base = [(30 * US, "rx", "r/scan", 3), (90 * US, "handle<", "r/scan", 3)]  # the second scan never arrived
    b = breakdown({"source": source, "base": base}, acq, path=PATH)
    assert b["scans"] == 1 and b["steps_us"]["source: put (aside)"]["n"] == 2 and b["steps_us"]["hop"]["n"] == 1
    assert b["total_p50_us"] == 90.0 and b["steps_us"]["hop"]["p50"] == 20.0


def test_install_stamps_the_runtime_steps_of_a_handled_message():
    code = r"""
import json, threading
from anchorbot.tools.bench import stage_trace
stage_trace.install()
import numpy as np
from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.common.messages import LaserScan
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.transport import MemoryBus, MemoryTransport
bus = MemoryBus()
done = threading.Event()
spec = ServiceSpec("base", inputs={keys.LASER_SCAN: lambda s, m: done.set()}, inline=True)
svc = Service(spec, MemoryTransport(bus), "r")
th = threading.Thread(target=svc.run, kwargs={"install_signals": False}, daemon=True)
th.start()
while svc.state != "running":
    threading.Event().wait(0.01)
scan = LaserScan(stamp_ns=1, angle_min_rad=-1.0, angle_increment_rad=0.01, range_max_m=10.0,
                 ranges_m=np.ones(100, np.float32))
MemoryTransport(bus).publish(keys.LASER_SCAN.key("r"), encode(scan))
assert done.wait(10)
svc.stop(); th.join(10)
print(json.dumps(sorted({(e[1], e[2]) for e in stage_trace.events() if "laser" in e[2] or e[2] == "laser_scan"})))
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    seen = {tuple(x) for x in json.loads(out.stdout.strip().splitlines()[-1])}
    key = "anchorbot/r/sensor/laser/scan"
    for label in ("rx", "queue>", "handle>", "decode>", "decode<", "handle<"):
        assert (label, key) in seen, (label, sorted(seen))
