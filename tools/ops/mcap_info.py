"""`anchorbot mcap-info FILE`: what a recording holds: channels, counts, rates, times, metadata.

Reads every message record once (per-channel first/last times are not in the MCAP summary), so it
also works on a file whose summary is missing or that ends in the middle of a record (a recorder
killed with SIGKILL, a power cut): tools/ops/mcap_recovery reads it up to the damage, and the output
says how many messages were recovered and that the rest was lost.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from anchorbot.tools.ops.mcap_recovery import MessageRecovery
from anchorbot.tools.tool_shell import ToolError, run_tool


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema: str
    schema_encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    bytes: int = 0
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (self.last_ns - self.first_ns) / 1e9 if self.count > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        return (self.count - 1) / self.duration_s if self.duration_s > 0 else 0.0


@dataclass
class RecordingInfo:
    path: str
    size_bytes: int
    channels: list[ChannelInfo]
    metadata: dict[str, dict[str, str]]
    first_ns: int | None
    last_ns: int | None
    messages: int
    finalised: bool
    complete: bool = True   # read to the end; False: recovered up to the damage, the rest lost
    read_bytes: int = 0
    damage: str = ""
    recovery: str = ""      # the one-line account of a damaged file

    @property
    def duration_s(self) -> float:
        return (self.last_ns - self.first_ns) / 1e9 if self.first_ns is not None and self.last_ns is not None else 0.0

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["duration_s"] = self.duration_s
        for c, cj in zip(self.channels, d["channels"]):
            cj["duration_s"], cj["rate_hz"] = c.duration_s, c.rate_hz
        return d


def read_info(path: str | Path) -> RecordingInfo:
    path = Path(path)
    channels: dict[int, ChannelInfo] = {}
    metadata: dict[str, dict[str, str]] = {}
    first = last = None
    total = 0
    recovery = MessageRecovery(path)
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception:
            summary = None
        for schema, channel, message in recovery.messages():
            info = channels.get(channel.id)
            if info is None:
                info = channels[channel.id] = ChannelInfo(
                    channel.id, channel.topic, channel.message_encoding, schema.name if schema else "",
                    schema.encoding if schema else "", metadata=dict(channel.metadata))
            t = message.log_time
            info.count += 1
            info.bytes += len(message.data)
            info.first_ns = t if info.first_ns is None else min(info.first_ns, t)
            info.last_ns = t if info.last_ns is None else max(info.last_ns, t)
            first = t if first is None else min(first, t)
            last = t if last is None else max(last, t)
            total += 1
        if summary is not None:  # channels that have no messages still exist
            for cid, ch in summary.channels.items():
                if cid not in channels:
                    sc = summary.schemas.get(ch.schema_id)
                    channels[cid] = ChannelInfo(cid, ch.topic, ch.message_encoding, sc.name if sc else "",
                                                sc.encoding if sc else "", metadata=dict(ch.metadata))
    rep = recovery.report
    if not rep.complete and total == 0 and rep.read_bytes == 0:  # not even a header: not MCAP
        raise ValueError(f"no MCAP records in it ({rep.damage})")
    metadata.update(rep.metadata)
    return RecordingInfo(str(path), path.stat().st_size, sorted(channels.values(), key=lambda c: c.topic),
                         metadata, first, last, total, summary is not None, rep.complete, rep.read_bytes,
                         rep.damage, rep.lost_line())


def _iso(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc).isoformat(timespec="milliseconds")


def format_info(info: RecordingInfo) -> str:
    lines = [f"file:      {info.path} ({info.size_bytes / 1e6:.2f} MB{'' if info.finalised else ', NO SUMMARY: not finalised'})",
             f"messages:  {info.messages} on {len(info.channels)} channels",
             f"start:     {_iso(info.first_ns)}",
             f"end:       {_iso(info.last_ns)}",
             f"duration:  {info.duration_s:.3f} s", ""]
    if not info.complete:
        lines[1:1] = [f"DAMAGED:   {info.recovery}"]
    w = max([len(c.topic) for c in info.channels] + [7])
    lines.append(f"{'channel':<{w}}  {'encoding':<8}  {'schema':<30}  {'msgs':>7}  {'Hz':>7}  {'KiB':>8}  first -> last (s)")
    t0 = info.first_ns or 0
    for c in info.channels:
        span = (f"{(c.first_ns - t0) / 1e9:7.3f} -> {(c.last_ns - t0) / 1e9:7.3f}" if c.first_ns is not None else "-")
        lines.append(f"{c.topic:<{w}}  {c.message_encoding:<8}  {c.schema:<30}  {c.count:>7}  {c.rate_hz:>7.2f}  "
                     f"{c.bytes / 1024:>8.1f}  {span}")
    for name, meta in sorted(info.metadata.items()):
        lines.append("")
        lines.append(f"metadata {name}:")
        for k, v in sorted(meta.items()):
            if "\n" in v:
                lines.append(f"  {k}: ({len(v.splitlines())} lines; --json shows them)")
            else:
                lines.append(f"  {k}: {v}")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="anchorbot mcap-info",
                                description="Channels, message counts, rates (Hz), first and last times, "
                                            "duration and metadata of an MCAP recording.")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    return p


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), mcap_info, argv)


def mcap_info(args: argparse.Namespace) -> int:
    if not Path(args.file).is_file():
        raise ToolError(f"{args.file!r}: no such file")
    try:
        info = read_info(args.file)
    except Exception as exc:  # the user's file, not our bug: one line, exit 2
        raise ToolError(f"{args.file}: not a readable MCAP file ({type(exc).__name__}: {exc})") from exc
    print(json.dumps(info.to_json(), indent=2) if args.json else format_info(info))
    if not info.complete:
        print(f"anchorbot mcap-info: {args.file}: {info.recovery}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
