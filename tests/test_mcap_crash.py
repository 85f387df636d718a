"""Recordings survive crashes (issue 15): a recorder killed with SIGKILL leaves a file whose flushed
chunks read back, and mcap-info / replay read a file cut anywhere up to the cut and say how many
messages were recovered and that the rest was lost (they refused a file cut at 50 % before)."""
from __future__ import annotations

import collections
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common import keys
from anchorbot.tools.ops import mcap_info, replay
from anchorbot.tools.ops.record import McapRecorder
from tests.mcap_support import scenario_payloads, zenoh_hub

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def finalised(tmp_path_factory) -> tuple[Path, list[tuple[int, str, bytes]]]:
    """A finalised recording of the scenario with small chunks (many of them), written in-process."""
    path = tmp_path_factory.mktemp("crash") / "whole.mcap"
    stream = scenario_payloads(6.0)
    rec = McapRecorder(path, "sim", chunk_size=8 * 1024, flush_s=0)
    rec.start()
    for _, key, payload in stream:
        rec.on_sample(key, payload)
    rec.stop()
    return path, stream


def _cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def test_the_whole_file_reads_as_before(finalised):
    path, stream = finalised
    info = mcap_info.read_info(path)
    assert info.finalised and info.complete and info.recovery == ""
    assert sum(c.count for c in info.channels if c.message_encoding == "msgpack") == len(stream)
    raw, report = replay.load_raw_report(path)
    assert report.complete and [r.data for r in raw] == [p for _, _, p in stream]


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9, 0.999])
def test_a_file_cut_anywhere_is_read_up_to_the_cut(finalised, tmp_path, fraction):
    path, stream = finalised
    cut = _cut(path, tmp_path / f"cut-{fraction}.mcap", fraction)
    info = mcap_info.read_info(cut)
    assert not info.finalised and not info.complete
    raw_counts = {c.topic: c.count for c in info.channels if c.message_encoding == "msgpack"}
    recovered = sum(raw_counts.values())
    assert 0 < recovered <= len(stream)
    if fraction > 0.99:  # only the summary was cut: every message is still there
        assert recovered == len(stream)
    whole = collections.Counter(k for _, k, _ in stream)
    assert all(n <= whole[k] for k, n in raw_counts.items())
    assert "recovered" in info.recovery and "lost" in info.recovery
    assert info.metadata["anchorbot"]["robot"] == "sim"
    # replay reads the same messages, bit-exact, in log-time order
    raw, report = replay.load_raw_report(cut)
    assert not report.complete and len(raw) == recovered
    sent = collections.Counter(p for _, _, p in stream)
    assert all(sent[r.data] > 0 for r in raw)
    assert [r.log_ns for r in raw] == sorted(r.log_ns for r in raw)
    assert replay.recorded_robot(cut) == "sim"


def test_cli_on_a_cut_file_says_what_was_recovered_and_lost(finalised, tmp_path):
    path, _ = finalised
    cut = _cut(path, tmp_path / "half.mcap", 0.5)
    done = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.mcap_info", str(cut)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "DAMAGED" in done.stdout and "recovered" in done.stderr and "lost" in done.stderr
    assert "Traceback" not in done.stderr
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all")
    done = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.mcap_info", str(garbage)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and "not a readable MCAP file" in done.stderr and "Traceback" not in done.stderr


class _Lines:
    """The recorder's stderr lines, collected on a thread."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()

    def wait_for(self, pred, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: any(pred(x) for x in self.lines), timeout)


def _on_disk(line: str) -> int:
    return int(line.rsplit("on disk ", 1)[1].split()[0].rstrip(",")) if "on disk " in line else -1


def _received(line: str) -> int:
    return int(line.split(" s, ", 1)[1].split(" msgs", 1)[0]) if " msgs (" in line else -1


@pytest.mark.zenoh
def test_a_recorder_killed_with_sigkill_leaves_every_flushed_message_readable(tmp_path):
    out = tmp_path / "killed.mcap"
    probe_key, end_key = "anchorbot/sim/test/probe", "anchorbot/sim/test/end"
    with zenoh_hub() as (hub, endpoint):
        proc = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.ops.record", "--connect", endpoint, "-o", str(out),
                                 "--progress-s", "0.1", "--flush-s", "0.2"], cwd=ROOT,
                                stderr=subprocess.PIPE, text=True)
        lines = _Lines(proc.stderr)
        try:
            probes = 0
            deadline = time.monotonic() + 20
            while not lines.wait_for(lambda x: _received(x) > 0, 0.1):  # its subscription is up
                assert time.monotonic() < deadline and proc.poll() is None, "".join(lines.lines)
                hub.publish(probe_key, b"probe")
                probes += 1
            stream = scenario_payloads(3.0)
            for _, key, payload in stream:
                hub.publish(key, payload)
            hub.publish(end_key, b"end")  # after the stream (one publisher: in order)

            def end_on_disk() -> bool:  # read the live file as a crash would leave it
                return bool(replay.load_raw_report(out, [end_key])[0]) if out.exists() else False

            deadline = time.monotonic() + 20
            while not end_on_disk():
                assert time.monotonic() < deadline and proc.poll() is None, "".join(lines.lines[-3:])
                lines.wait_for(lambda x: False, 0.05)
        finally:
            proc.kill()  # SIGKILL: no summary, no index, no goodbye
            proc.wait(10)
    info = mcap_info.read_info(out)
    assert not info.finalised and "recovered" in info.recovery
    raw = {c.topic: c.count for c in info.channels if c.message_encoding == "msgpack"}
    recovered = sum(n for k, n in raw.items() if k not in (probe_key, end_key))
    assert recovered == len(stream), (recovered, len(stream), info.recovery)
    assert max(_on_disk(x) for x in lines.lines) <= sum(raw.values())
    raw_msgs, report = replay.load_raw_report(out, [keys.robot_prefix("sim") + "/percept/**"])
    want = [p for _, k, p in stream if "/percept/" in k]
    assert sorted(r.data for r in raw_msgs) == sorted(want)
