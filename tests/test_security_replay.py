"""Issue 14: `anchorbot replay` next to a live robot must not drive it. Commands (cmd/**), the anchor
of interest and operator commands (op/**) are replayed only with --publish-motion-commands, and
what was skipped is said on stderr."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from tests.mcap_support import Collector, zenoh_hub

pytestmark = pytest.mark.zenoh

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000
COMMANDS = {
    keys.VELOCITY_COMMAND: m.VelocityCommand(stamp_ns=1, linear_mps=0.5, angular_radps=1.0, source="rec"),
    keys.PAN_TILT_COMMAND: m.PanTiltCommand(stamp_ns=1, pan_rad=0.5, tilt_rad=0.0),
    keys.ANCHOR_OF_INTEREST: m.AnchorOfInterest(stamp_ns=1, anchor_id=3, bearing_rad=1.5, distance_m=3.0),
    keys.INTEREST_COMMAND: m.InterestCommand(stamp_ns=1, description="nearest", operator="rec"),
    keys.ENROL_COMMAND: m.EnrolCommand(stamp_ns=1, name="Alice", anchor_id=3, operator="rec"),
}
ODOM = keys.ODOMETRY.key("sim")


def write_recording(path: Path, rounds: int = 6) -> None:
    """Odometry and every command key, interleaved, odometry last."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("anchorbot", {"robot": "sim"})
        channels = {t: w.register_channel(t.key("sim"), "msgpack", 0) for t in (keys.ODOMETRY, *COMMANDS)}
        t = T0
        for i in range(rounds):
            for topic, msg in COMMANDS.items():
                w.add_message(channels[topic], log_time=t, data=encode(msg), publish_time=1)
                t += 1_000_000
            odom = m.Odometry(stamp_ns=i, x_m=float(i), y_m=0.0, yaw_rad=0.0)
            w.add_message(channels[keys.ODOMETRY], log_time=t, data=encode(odom), publish_time=1)
            t += 1_000_000
        w.finish()


def _replay(path: Path, *flags: str) -> tuple[subprocess.CompletedProcess, Collector]:
    with zenoh_hub() as (hub, endpoint):
        got = Collector()
        hub.subscribe("anchorbot/sim/**", got)
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.replay", str(path), "--connect", endpoint,
                              "--as-fast-as-possible", "--wait-s", "0.3", "--quiet", *flags],
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        want = 6 * (1 + (len(COMMANDS) if flags else 0))
        assert got.wait_for(want, 5), f"{len(got.items)} of {want} arrived"
    return out, got


def test_replay_skips_commands_and_says_so(tmp_path):
    path = tmp_path / "run.mcap"
    write_recording(path)
    out, got = _replay(path)
    assert {k for _, k, _ in got.items} == {ODOM}, "replay published a command"
    assert "published 6 of 6" in out.stderr
    skipped = [line for line in out.stderr.splitlines() if "skipped" in line]
    assert skipped, out.stderr
    for topic in COMMANDS:
        assert topic.key("sim") in skipped[0]
    assert "30 messages" in skipped[0] and "--publish-motion-commands" in skipped[0]


def test_the_flag_replays_them(tmp_path):
    path = tmp_path / "run.mcap"
    write_recording(path)
    out, got = _replay(path, "--publish-motion-commands")
    assert {k for _, k, _ in got.items} == {ODOM} | {t.key("sim") for t in COMMANDS}
    assert "published 36 of 36" in out.stderr
    assert "skipped" not in out.stderr
