"""The base service end to end: a real `python -m anchorbot.services.base` process over a real Zenoh session."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common.codec import decode, encode
from anchorbot.common.messages import Health, LaserScan, LegPercepts
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport, ZenohTransport
from anchorbot.services.base.service import BaseSettings, build_service, make_replay
from anchorbot.tools.ops import launcher
from tests.net_support import Inbox, free_port

ROOT = Path(__file__).resolve().parents[1]


def leg_ranges(legs=((1.5, 0.15), (1.5, -0.15)), radius=0.06, n=361, inc=math.radians(0.5), bg=6.0):
    """Ray-cast two circular legs in front of a wall at `bg` metres."""
    a = -inc * (n - 1) / 2 + inc * np.arange(n)
    r = np.full(n, bg)
    d = np.stack([np.cos(a), np.sin(a)], 1)
    for cx, cy in legs:
        c = np.array([cx, cy])
        b = d @ c
        disc = b * b - (c @ c - radius ** 2)
        hit = disc > 0
        t = b - np.sqrt(np.where(hit, disc, 0.0))
        r = np.where(hit & (t < r), t, r)
    return float(a[0]), inc, r


def leg_scan(seq: int) -> LaserScan:
    a0, inc, r = leg_ranges()
    return LaserScan(stamp_ns=1_000 + seq, seq=seq, angle_min_rad=a0, angle_increment_rad=inc,
                     range_max_m=10.0, ranges_m=r)


def write_config(tmp_path: Path, robot: str, listen: list[str], connect: list[str]) -> Path:
    p = tmp_path / "base.toml"
    p.write_text(f'[robot]\nname = "{robot}"\n[zenoh]\nmode = "peer"\nlisten = {json.dumps(listen)}\n'
                 f'connect = {json.dumps(connect)}\nmulticast_scouting = false\n'
                 f'[runtime]\nhealth_period_s = 0.2\nsensor_queue_depth = 16\n[log]\nlevel = "INFO"\n'
                 # the synthetic legs are clean circles, like the simulator's: the paper rule finds
                 # them, the learned preset (trained on real scans) does not; legs only, no hardware
                 f'[base]\nleg_preset = "paper"\n[base.can]\nenabled = false\n[base.ptz]\nenabled = false\n')
    return p




@pytest.mark.zenoh
def test_base_process_publishes_leg_percepts_counts_garbage_and_stops_on_sigterm(tmp_path):
    robot = "t" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_config(tmp_path, robot, listen=[endpoint], connect=[])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = launcher.spawn(launcher.service_argv("base", "--config", str(config)), subprocess.PIPE, env, ROOT,
                           new_session=False, stdin=None, stderr=subprocess.PIPE, text=True)
    percepts, health, alive = Inbox(), Inbox(), Inbox()
    scan_key = keys.LASER_SCAN.key(robot)
    try:
        with ZenohTransport(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint],
                            multicast_scouting=False) as t:
            t.subscribe(keys.LEG_PERCEPTS.key(robot), lambda k, p: percepts.add(decode(p, LegPercepts, k)))
            t.subscribe(keys.health_status(robot, "base"), lambda k, p: health.add(decode(p, Health, k)))
            t.subscribe_liveliness(keys.liveliness_all(robot), lambda k, a: alive.add((k, a)))
            assert alive.wait(lambda xs: (keys.liveliness(robot, "base"), True) in xs), \
                f"service never came up: {child.stderr.read() if child.poll() is not None else ''}"
            time.sleep(0.3)  # let our publisher learn the service's subscription
            t.publish(scan_key, b"garbage \x00\xff")
            bad = encode(leg_scan(0)).replace(b"angle_increment_rad", b"angle_incrementxrad")
            t.publish(scan_key, bad)
            for seq in range(1, 6):
                t.publish(scan_key, encode(leg_scan(seq)))
                time.sleep(0.02)
            assert percepts.wait(lambda xs: len(xs) >= 5), percepts.items
            assert health.wait(lambda xs: any(h.rejected.get(scan_key) == 2 and h.handled.get(scan_key) == 5
                                              for h in xs)), health.items[-1:]
            t0 = time.monotonic()
            child.send_signal(signal.SIGTERM)
            rc = child.wait(5)
            exit_s = time.monotonic() - t0
            assert alive.wait(lambda xs: (keys.liveliness(robot, "base"), False) in xs, timeout=5)
    finally:
        if child.poll() is None:
            child.kill()
    err = child.stderr.read()
    assert rc == 0, err
    assert exit_s < 1.5, f"base took {exit_s:.3f} s to exit"
    assert "rejected message on" in err and scan_key in err  # the log names the key
    msgs = percepts.items
    assert [m.scan_seq for m in msgs] == [1, 2, 3, 4, 5]
    for m in msgs:
        pairs = [p for p in m.percepts if p.is_pair]
        # the pair stands 1.45 m ahead of the laser, which is mounted 0.10 m ahead of the axle
        assert len(pairs) == 1 and abs(pairs[0].x_m - 1.55) < 0.1 and abs(pairs[0].y_m) < 0.05
        assert m.processing_ns > 0 and m.stamp_ns == 1_000 + m.scan_seq
    final = health.items[-1]
    assert final.service == "base" and final.state == "stopping"


def write_scan_folder(folder: Path, n: int = 4, bad_row: int | None = None) -> Path:
    folder.mkdir()
    a0, inc, r = leg_ranges(n=361)
    meta = {"scans": {"frame_id": "laser", "angle_min": a0, "angle_increment": inc, "range_min": 0.02,
                      "range_max": 10.0, "n_ranges": len(r), "n_scans": n, "file": "scans.csv"}}
    (folder / "meta.json").write_text(json.dumps(meta))
    rows = ["idx,stamp,bag_time," + ",".join(f"r{i}" for i in range(len(r)))]
    for k in range(n):
        rows.append(f"{k},{100 + 0.1 * k:.3f},{100 + 0.1 * k:.3f}," + ",".join(f"{x:.4f}" for x in r))
    (folder / "scans.csv").write_text("\n".join(rows) + "\n")
    return folder


def test_replay_publishes_scans_and_percepts_in_process(tmp_path):
    folder = write_scan_folder(tmp_path / "scans", n=4)
    settings = load_settings(BaseSettings, write_config(tmp_path, "rp", [], []), env={})
    bus = MemoryBus()
    got_scans, got_percepts = [], []
    with MemoryTransport(bus) as watcher, MemoryTransport(bus) as t:
        watcher.subscribe(keys.LASER_SCAN.key("rp"), lambda k, p: got_scans.append(decode(p, LaserScan, k)))
        watcher.subscribe(keys.LEG_PERCEPTS.key("rp"), lambda k, p: got_percepts.append(decode(p, LegPercepts, k)))
        replay = make_replay(settings, folder, rate=10.0, stop_when_done=True)
        service = build_service(settings, t, replay=replay)
        t0 = time.monotonic()
        assert service.run(install_signals=False) == 0
        elapsed = time.monotonic() - t0
    assert [s.seq for s in got_scans] == [0, 1, 2, 3]
    assert [p.scan_seq for p in got_percepts] == [0, 1, 2, 3]
    assert all(any(x.is_pair for x in p.percepts) for p in got_percepts)
    assert elapsed >= 0.03  # 3 recorded intervals of 0.1 s at rate 10 were waited for


def test_cli_rejects_bad_settings_with_one_paragraph(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[base.legs]\njump_m = -1\n")
    r = subprocess.run([sys.executable, "-m", "anchorbot.services.base", "--config", str(p)], cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "base.legs.jump_m" in r.stderr and "-1" in r.stderr and str(p) in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_replays_a_folder_and_exits_when_done(tmp_path):
    folder = write_scan_folder(tmp_path / "scans", n=3)
    config = write_config(tmp_path, "cli" + uuid.uuid4().hex[:6], ["tcp/127.0.0.1:0"], [])
    r = subprocess.run([sys.executable, "-m", "anchorbot.services.base", "--config", str(config), "--scans", str(folder),
                        "--rate", "20", "--exit-when-done"], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "3 scans published" in r.stderr
