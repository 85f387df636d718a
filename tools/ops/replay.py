"""`anchorbot replay FILE`: publish the raw channels of a recording back on Zenoh.

Timing follows the recorded receive times (log_time deltas), scaled by --speed or dropped with
--as-fast-as-possible. Chosen keys can get an extra fixed latency (--delay) or a random extra
latency up to a bound (--reorder, seeded), which reorders them against the rest. Payloads are
published bit-exact unless --restamp shifts every stamp_ns to the replay's clock. Commands (cmd/**,
anchor/interest, op/**) are skipped, and counted on stderr, unless --publish-motion-commands.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import msgpack
import numpy as np
from mcap.reader import make_reader

from anchorbot.common import keys
from anchorbot.common.transport import Transport, TransportError, key_matches, validate_key_expr
from anchorbot.tools.ops import bus_session
from anchorbot.tools.ops.mcap_recovery import MessageRecovery, RecoveryReport
from anchorbot.tools.ops.record import RAW_ENCODING
from anchorbot.tools.progress_line import ProgressLine
from anchorbot.tools.tool_shell import ToolError, run_tool, stop_on_signals


@dataclass(frozen=True)
class RawMessage:
    log_ns: int
    key: str
    data: bytes
    index: int  # position in the recording's log-time order


def recorded_robot(path: str | Path) -> str | None:
    with open(path, "rb") as f:
        try:
            for rec in make_reader(f).iter_metadata():
                if rec.name == "anchorbot" and rec.metadata.get("robot"):
                    return rec.metadata["robot"]
        except Exception:  # no summary (a crashed recorder): the metadata record is near the start
            recovery = MessageRecovery(path)
            for _ in recovery.messages():
                if "anchorbot" in recovery.report.metadata:
                    break
            return recovery.report.metadata.get("anchorbot", {}).get("robot") or None
    return None


def full_pattern(pattern: str, robot: str) -> str:
    """'percept/**' -> 'anchorbot/<robot>/percept/**'; a pattern starting with anchorbot/ is kept."""
    p = pattern if pattern.startswith(keys.PREFIX + "/") else f"{keys.robot_prefix(robot)}/{pattern}"
    return validate_key_expr(p)


def load_raw(path: str | Path, patterns: Sequence[str] = ()) -> list[RawMessage]:
    """The raw (msgpack) messages of a recording in log-time order, those on keys matching any of
    `patterns` (full key expressions) if given."""
    return load_raw_report(path, patterns)[0]


def load_raw_report(path: str | Path, patterns: Sequence[str] = ()) -> tuple[list[RawMessage], RecoveryReport]:
    """load_raw and how the reading went: a damaged recording (a crashed recorder) is read up to
    the damage (tools/ops/mcap_recovery.py), its messages sorted by log time (stable)."""
    def wanted(channel) -> bool:
        return channel.message_encoding == RAW_ENCODING and (
            not patterns or any(key_matches(p, channel.topic) for p in patterns))

    recovery = MessageRecovery(path)
    out: list[RawMessage] = []
    with open(path, "rb") as f:
        try:
            indexed = make_reader(f).get_summary() is not None
        except Exception:
            indexed = False
        if indexed:
            try:
                f.seek(0)
                for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                    if wanted(channel):
                        out.append(RawMessage(message.log_time, channel.topic, bytes(message.data), len(out)))
                recovery.report.finalised = recovery.report.complete = True
                recovery.report.messages = len(out)
                recovery.report.read_bytes = recovery.report.size_bytes
                return out, recovery.report
            except Exception:
                out = []
    found = [(message.log_time, channel.topic, bytes(message.data))
             for _, channel, message in recovery.messages() if wanted(channel)]
    found.sort(key=lambda e: e[0])  # stable: file order among equal log times
    return [RawMessage(t, k, d, i) for i, (t, k, d) in enumerate(found)], recovery.report


def parse_key_ms(items: Iterable[str], robot: str, what: str) -> list[tuple[str, float]]:
    """['percept/faces=150'] -> [('anchorbot/<robot>/percept/faces', 0.150)] (seconds)."""
    out = []
    for item in items:
        key, sep, ms = item.rpartition("=")
        if not sep or not key:
            raise ValueError(f"{what} {item!r}: expected KEY=MS, e.g. percept/faces=150")
        try:
            value = float(ms)
        except ValueError:
            raise ValueError(f"{what} {item!r}: {ms!r} is not a number of milliseconds") from None
        if value < 0:
            raise ValueError(f"{what} {item!r}: milliseconds must be >= 0")
        out.append((full_pattern(key, robot), value / 1e3))
    return out


def plan(messages: Sequence[RawMessage], speed: float = 1.0, as_fast_as_possible: bool = False,
         delays: Sequence[tuple[str, float]] = (), reorder: Sequence[tuple[str, float]] = (),
         rng: np.random.Generator | None = None) -> list[tuple[float, RawMessage]]:
    """(send time in s from the start, message), sorted by send time, ties in recorded order.

    Send time = (log_time - first log_time) / speed (0 with as_fast_as_possible) + the --delay of
    the first matching pattern + uniform(0, bound) of the first matching --reorder pattern.
    """
    if not messages:
        return []
    if speed <= 0:
        raise ValueError("speed must be > 0")
    rng = rng if rng is not None else np.random.default_rng(0)
    t0 = messages[0].log_ns
    out = []
    for msg in messages:
        t = 0.0 if as_fast_as_possible else (msg.log_ns - t0) / 1e9 / speed
        for pattern, d in delays:
            if key_matches(pattern, msg.key):
                t += d
                break
        for pattern, bound in reorder:
            if key_matches(pattern, msg.key):
                t += float(rng.uniform(0.0, bound))
                break
        out.append((t, msg))
    out.sort(key=lambda e: (e[0], e[1].index))
    return out


def restamp(payload: bytes, offset_ns: int) -> bytes:
    """Shift the top-level stamp_ns of an anchorbot payload by offset_ns (others unchanged)."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
        d = obj["d"]
        if isinstance(d.get("stamp_ns"), int):
            d["stamp_ns"] = max(d["stamp_ns"] + offset_ns, 0)
            return msgpack.packb(obj, use_bin_type=True)
    except Exception:
        pass
    return payload


# Keys that move the robot or command it (issue 14): a recording replayed next to a live robot
# would drive it. Never published unless --publish-motion-commands.
COMMAND_PATTERNS = tuple(f"{keys.PREFIX}/*/{s}" for s in ("cmd/**", keys.ANCHOR_OF_INTEREST.suffix, "op/**"))


def without_commands(messages: Sequence[RawMessage]) -> tuple[list[RawMessage], dict[str, int]]:
    """(the messages not on a command key, {skipped key: count})."""
    kept: list[RawMessage] = []
    skipped: dict[str, int] = {}
    for msg in messages:
        if any(key_matches(p, msg.key) for p in COMMAND_PATTERNS):
            skipped[msg.key] = skipped.get(msg.key, 0) + 1
        else:
            kept.append(msg)
    return kept, skipped


def rename_robot(key: str, robot: str | None) -> str:
    if robot is None:
        return key
    parts = key.split("/")
    if len(parts) > 2 and parts[0] == keys.PREFIX:
        parts[1] = robot
    return "/".join(parts)


class Progress:
    """A progress bar on stderr (tools/progress_line.py: redrawn every 0.2 s on a terminal, a plain
    line every 2 s when stderr is not a terminal)."""

    def __init__(self, total: int, duration_s: float, enabled: bool = True):
        self.total, self.duration_s, self.enabled = total, duration_s, enabled
        self.line = ProgressLine(enabled=enabled, tty_period_s=0.2, plain_period_s=2.0)

    def update(self, done: int, elapsed_s: float, final: bool = False) -> None:
        if not self.enabled:
            return
        frac = done / self.total if self.total else 1.0
        bar = "#" * int(frac * 30)
        text = (f"replay [{bar:<30}] {frac * 100:5.1f}% {done}/{self.total} msgs "
                f"{elapsed_s:6.1f}/{self.duration_s:.1f} s")
        if final:
            self.line.close(text)
        else:
            self.line.update(text)


def run(transport: Transport, schedule: Sequence[tuple[float, RawMessage]], *, restamp_clock: bool = False,
        robot: str | None = None, stop: threading.Event | None = None,
        progress: Progress | None = None, on_publish: Callable[[RawMessage], None] | None = None) -> int:
    """Publish `schedule` at its times (monotonic clock); returns the number published."""
    stop = stop or threading.Event()
    start = time.monotonic()
    offset_ns = 0
    if restamp_clock and schedule:
        offset_ns = time.time_ns() - min(m.log_ns for _, m in schedule)
    done = 0
    for t, msg in schedule:
        while True:
            left = start + t - time.monotonic()
            if left <= 0 or stop.is_set():
                break
            stop.wait(min(left, 0.1))
            if progress:
                progress.update(done, time.monotonic() - start)
        if stop.is_set():
            break
        data = restamp(msg.data, offset_ns) if restamp_clock else msg.data
        transport.publish(rename_robot(msg.key, robot), data)
        done += 1
        if on_publish:
            on_publish(msg)
        if progress:
            progress.update(done, time.monotonic() - start)
    if progress:
        progress.update(done, time.monotonic() - start, final=True)
    return done


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot replay",
        description="Publish the raw channels of an `anchorbot record` file back on Zenoh at the "
                    "recorded timing (receive-time deltas), faster or slower, with injected latency "
                    "or reordering of chosen keys. Payloads are bit-exact unless --restamp.",
        epilog="KEY patterns are Zenoh key expressions, absolute (anchorbot/sim/percept/**) or relative "
               "to anchorbot/<robot>/ (percept/**, sensor/odom). Example: replay only the anchoring "
               "service's inputs with faces 150 ms later: anchorbot replay run.mcap --keys 'percept/**' "
               "--keys sensor/odom --keys sensor/ptz/state --delay percept/faces=150")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale: 2 = twice as fast (default 1)")
    p.add_argument("--as-fast-as-possible", action="store_true", help="no waiting between messages")
    p.add_argument("--keys", action="append", default=[], metavar="PATTERN",
                   help="replay only keys matching PATTERN (repeatable: union)")
    p.add_argument("--delay", action="append", default=[], metavar="KEY=MS",
                   help="publish messages on KEY (a pattern) MS milliseconds later (repeatable)")
    p.add_argument("--reorder", action="append", default=[], metavar="KEY=MS",
                   help="add a random delay uniform in [0, MS] ms to each message on KEY, reordering it "
                        "against the rest (repeatable; --seed)")
    p.add_argument("--seed", type=int, default=0, help="seed of --reorder's random delays (default 0)")
    p.add_argument("--restamp", action="store_true",
                   help="shift every stamp_ns by (now - first receive time), so live consumers see fresh "
                        "stamps (payloads are then re-encoded; off by default: bit-exact)")
    p.add_argument("--publish-motion-commands", action="store_true",
                   help="also publish the recorded cmd/**, anchor/interest and op/** messages: velocity, "
                        "pan-tilt and operator commands that MOVE a live robot on the same bus (off by "
                        "default: they are skipped and counted on stderr)")
    p.add_argument("--as-robot", metavar="NAME", help="publish under anchorbot/NAME/... instead of the recorded robot")
    p.add_argument("--wait-s", type=float, default=0.5, metavar="S",
                   help="wait after joining Zenoh before the first message, so subscribers are known (default 0.5)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    bus_session.add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), replay, argv)


def replay(args: argparse.Namespace) -> int:
    if not Path(args.file).is_file():
        raise ToolError(f"{args.file}: no such file")
    settings, _, _ = bus_session.load(args)
    robot = args.robot or recorded_robot(args.file) or settings.robot.name
    try:
        patterns = [full_pattern(k, robot) for k in args.keys]
        delays = parse_key_ms(args.delay, robot, "--delay")
        reorder = parse_key_ms(args.reorder, robot, "--reorder")
        if args.speed <= 0:
            raise ValueError("--speed must be > 0")
    except ValueError as exc:
        raise ToolError(str(exc)) from exc
    try:
        messages, report = load_raw_report(args.file, patterns)
    except Exception as exc:
        raise ToolError(f"{args.file}: cannot read ({type(exc).__name__}: {exc})", exit_code=1) from exc
    if not report.complete and report.read_bytes == 0:
        raise ToolError(f"{args.file}: not a readable MCAP file ({report.damage})")
    if not report.complete:
        print(f"anchorbot replay: {args.file}: {report.lost_line()}", file=sys.stderr)
    if not args.publish_motion_commands:
        messages, skipped = without_commands(messages)
        if skipped:
            print(f"anchorbot replay: skipped {sum(skipped.values())} messages on "
                  f"{', '.join(sorted(skipped))}: commands that would move a live robot "
                  f"(--publish-motion-commands to replay them)", file=sys.stderr)
    schedule = plan(messages, args.speed, args.as_fast_as_possible, delays, reorder,
                    np.random.default_rng(args.seed))
    if not schedule:
        print(f"anchorbot replay: nothing to replay in {args.file}"
              + (f" on {patterns}" if patterns else ""), file=sys.stderr)
        return 1
    with stop_on_signals() as stop:
        try:
            transport = bus_session.open_transport(args, settings)
        except TransportError as exc:
            raise ToolError(str(exc), exit_code=1) from exc
        with transport:
            stop.wait(max(args.wait_s, 0.0))
            duration = schedule[-1][0]
            keys_n = len({m.key for _, m in schedule})
            print(f"anchorbot replay: {len(schedule)} messages on {keys_n} keys over {duration:.1f} s "
                  f"from {args.file}", file=sys.stderr)
            n = run(transport, schedule, restamp_clock=args.restamp, robot=args.as_robot, stop=stop,
                    progress=Progress(len(schedule), duration, not args.quiet))
    print(f"anchorbot replay: published {n} of {len(schedule)} messages"
          + (" (stopped)" if stop.is_set() else ""), file=sys.stderr)
    return 0 if n == len(schedule) or stop.is_set() else 1


if __name__ == "__main__":
    sys.exit(main())
