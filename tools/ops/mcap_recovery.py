"""Reading a recording message by message, also when it was cut short (issue 15).

A recorder killed with SIGKILL or a power cut leaves an MCAP file without its summary and indexes,
often ending inside a chunk. The indexed reader refuses such a file (it looks for the footer at the
end and reports a misleading record length); `mcap.stream_reader.StreamReader` reads records from
the start up to the damage. `MessageRecovery` uses the index when the file is finalised and the
streaming reader otherwise (or from where the index failed), and reports how far it got: messages
per channel, bytes read, and that the rest of the file was lost.
"""
from __future__ import annotations

import collections
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


@dataclass
class RecoveryReport:
    """What reading a recording found: complete, or recovered up to the damage."""

    path: str
    size_bytes: int
    finalised: bool = False      # the summary section was there
    complete: bool = False       # every message was read (no damage found)
    messages: int = 0
    per_channel: dict[str, int] = field(default_factory=lambda: collections.Counter())
    read_bytes: int = 0          # where the streaming reader stopped (damaged files)
    damage: str = ""             # what stopped it
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def lost_line(self) -> str:
        """One line for a damaged file: how much was recovered and that the rest was lost."""
        if self.complete:
            return ""
        lost = max(self.size_bytes - self.read_bytes, 0)
        return (f"damaged recording ({self.damage}): recovered {self.messages} messages on "
                f"{len(self.per_channel)} channels from the first {self.read_bytes:,} of {self.size_bytes:,} "
                f"bytes; whatever the remaining {lost:,} bytes held is lost"
                + ("" if self.finalised else " (no summary: how many messages that was is unknown)"))


class _CountingReader:
    """A file wrapper that knows how many bytes the streaming reader has consumed."""

    def __init__(self, f: Any):
        self.f = f
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self.f.read(n)
        self.pos += len(data)
        return data

    def readable(self) -> bool:
        return True


class MessageRecovery:
    """Iterate (schema, channel, message) of a recording, recovering a damaged one up to the damage."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.report = RecoveryReport(str(self.path), self.path.stat().st_size)

    def messages(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """In file order; the report is filled in as the iteration goes."""
        rep = self.report
        skip = 0
        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except Exception:
                summary = None
            if summary is not None:
                rep.finalised = True
                f.seek(0)
                try:
                    for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                        self._count(channel)
                        yield schema, channel, message
                    rep.complete = True
                    rep.read_bytes = rep.size_bytes
                    f.seek(0)
                    try:
                        for rec in make_reader(f).iter_metadata():
                            rep.metadata[rec.name] = dict(rec.metadata)
                    except Exception:
                        pass
                    return
                except Exception:  # a damaged chunk in a finalised file: stream past what was read
                    skip = rep.messages
            f.seek(0)
            yield from self._stream(f, skip)

    def _count(self, channel: Channel) -> None:
        self.report.messages += 1
        self.report.per_channel[channel.topic] += 1

    def _stream(self, f: Any, skip: int) -> Iterator[tuple[Schema | None, Channel, Message]]:
        rep = self.report
        counting = _CountingReader(f)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        seen = 0
        try:
            for rec in StreamReader(counting, record_size_limit=max(rep.size_bytes, 1)).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    rep.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message):
                    channel = channels.get(rec.channel_id)
                    if channel is None:
                        continue  # its channel record was lost: nothing to say what it is
                    seen += 1
                    if seen <= skip:
                        continue
                    self._count(channel)
                    yield schemas.get(channel.schema_id), channel, rec
                rep.read_bytes = counting.pos
            rep.complete = True
            rep.read_bytes = rep.size_bytes
        except (struct.error, EndOfFile):
            rep.damage = "the file ends in the middle of a record"
        except Exception as exc:
            rep.damage = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
