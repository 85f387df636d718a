"""`anchorbot record`: everything under anchorbot/<robot>/** into an MCAP file.

Two kinds of channels: the raw ones (one per key, message encoding "msgpack", the payload exactly as
received, for bit-exact replay) and foxglove.* ones (foxglove-sdk's typed messages as protobuf with
the SDK's descriptors, converted by tools/ops/foxglove_schema.py) that Foxglove shows. log_time is the receive time, publish_time the
message's stamp_ns (the receive time if the payload does not decode; such payloads are still
recorded, and counted). Metadata: the settings TOML, the anchorbot version, robot and start time.
Zenoh callbacks only queue; one writer thread converts and writes, and the file is finalised
(summary and indexes) on --duration, SIGINT or SIGTERM. Crashes (SIGKILL, power cut) lose at most
the last --flush-s of data: chunks are bounded (chunk_size) and the open chunk is closed, written
and fsync'ed every flush_s; the file is unbuffered, so every closed chunk is in the kernel at once.
Such a file has no summary; `anchorbot mcap-info` and `replay` read it up to the damage
(tools/ops/mcap_recovery.py).
"""
from __future__ import annotations

import argparse
import collections
import datetime
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from anchorbot.common import keys
from anchorbot.common.messages import SCHEMA_VERSION
from anchorbot.common.settings import PROJECT_ROOT
from anchorbot.common.transport import TransportError
from anchorbot.tools.ops import bus_message, bus_session
from anchorbot.tools.ops.foxglove_schema import FoxgloveConverter, schema_of
from anchorbot.tools.tool_shell import ToolError, run_tool, stop_on_signals

RAW_ENCODING = "msgpack"
WIRE_SCHEMA_ENCODING = "jsonschema"  # the schema describes the decoded msgpack map
FOXGLOVE_ENCODING = "protobuf"  # as Foxglove records its own schemas


def anchorbot_version() -> str:
    """The installed distribution's version, plus the git commit when run from a checkout."""
    try:
        from importlib.metadata import version
        v = version("anchorbot")
    except Exception:
        import tomllib
        try:
            v = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["project"]["version"]
        except Exception:
            v = "unknown"
    try:
        commit = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=2).stdout.strip()
    except Exception:
        commit = ""
    return f"{v}+g{commit}" if commit else v


class McapRecorder:
    """Queue samples from transport threads; write them to `path` from one writer thread."""

    def __init__(self, path: str | Path, robot: str, *, foxglove: bool = True, compression: str = "zstd",
                 config_text: str = "", config_file: str = "", chunk_size: int = 1 << 20,
                 flush_s: float = 1.0, fsync: bool = True):
        self.path = Path(path)
        self.robot = robot
        self.foxglove = foxglove
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                            "none": CompressionType.NONE}[compression]
        self.config_text = config_text
        self.config_file = config_file
        self.chunk_size = chunk_size
        self.flush_s = flush_s  # close the open chunk at least this often (what a crash may lose)
        self.fsync = fsync
        self.on_disk = 0  # messages in closed chunks flushed to the file (and fsync'ed)
        self.flushes = 0
        self._queue: queue.SimpleQueue[tuple[int, str, bytes] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._file: Any = None
        self._writer: Writer | None = None
        self._converter = FoxgloveConverter()
        self._channels: dict[str, int] = {}   # raw key or foxglove topic -> channel id
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = collections.defaultdict(int)
        self._lock = threading.Lock()
        self.counts: dict[str, int] = collections.Counter()  # per channel topic
        self.undecodable: dict[str, int] = collections.Counter()  # raw key -> count
        self.convert_errors = 0
        self.received = 0
        self.written = 0
        self.raw_bytes = 0
        self.start_ns = 0
        self.start_mono = 0.0
        self.accepting = False

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb", buffering=0)  # a closed chunk goes to the kernel at once
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=self.compression)
        self._writer.start(profile="", library=f"anchorbot {anchorbot_version()} (mcap python)")
        self.start_ns = time.time_ns()
        self.start_mono = time.monotonic()
        self._writer.add_metadata("anchorbot", {
            "version": anchorbot_version(), "robot": self.robot,
            "recording_start_ns": str(self.start_ns),
            "recording_start": datetime.datetime.fromtimestamp(self.start_ns / 1e9, datetime.timezone.utc)
            .isoformat(timespec="milliseconds"),
            "schema_version": str(SCHEMA_VERSION), "host": socket.gethostname(),
            "subscription": keys.everything(self.robot), "foxglove_channels": str(self.foxglove).lower(),
        })
        self._writer.add_metadata("config", {"path": self.config_file, "toml": self.config_text})
        self.accepting = True
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def on_sample(self, key: str, payload: bytes) -> None:
        """Transport thread: stamp with the receive time and queue (never blocks, never drops)."""
        if not self.accepting:
            return
        t = time.time_ns()
        with self._lock:
            self.received += 1
        self._queue.put((t, key, bytes(payload)))

    def pending(self) -> int:
        return self.received - self.written

    def stop(self) -> None:
        """Write what is queued, then the summary and indexes; idempotent."""
        self.accepting = False
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
            self._file.close()

    # ---------------------------------------------------------------- writing

    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            wait = max(last_flush + self.flush_s - time.monotonic(), 0.0) if self.flush_s > 0 else None
            try:
                item = self._queue.get(timeout=wait)
            except queue.Empty:
                item = ()
            if item is None:
                return
            if item:
                try:
                    self._write(*item)
                except Exception as exc:  # one bad sample must not end the recording
                    print(f"anchorbot record: could not write a sample on {item[1]}: {exc}", file=sys.stderr)
                finally:
                    with self._lock:
                        self.written += 1
            if self.flush_s > 0 and time.monotonic() - last_flush >= self.flush_s:
                self._flush()
                last_flush = time.monotonic()

    def _flush(self) -> None:
        """Close the open chunk and write it out: what a crash can lose ends here."""
        if self.on_disk == self.written:
            return
        written = self.written
        try:
            self._writer.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        except Exception as exc:
            print(f"anchorbot record: flush failed: {exc}", file=sys.stderr)
            return
        self.flushes += 1
        self.on_disk = written

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._schemas[name] = self._writer.register_schema(name, encoding, data)
        return sid

    def _raw_channel(self, key: str, cls: type | None) -> int:
        cid = self._channels.get(key)
        if cid is None:
            if cls is not None:
                sid = self._schema_id(bus_message.schema_name(cls), WIRE_SCHEMA_ENCODING,
                                      bus_message.wire_schema_bytes(cls))
                meta = {"key": key, "anchorbot_kind": cls.kind, "schema_version": str(SCHEMA_VERSION)}
            else:
                sid, meta = 0, {"key": key, "anchorbot_kind": "unknown"}
            cid = self._channels[key] = self._writer.register_channel(key, RAW_ENCODING, sid, meta)
        return cid

    def _foxglove_channel(self, topic: str, message_class: type) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            schema = schema_of(message_class)
            sid = self._schema_id(schema.name, schema.encoding, bytes(schema.data))
            cid = self._channels[topic] = self._writer.register_channel(topic, FOXGLOVE_ENCODING, sid, {})
        return cid

    def _add(self, cid: int, topic: str, log_ns: int, data: bytes, publish_ns: int) -> None:
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._writer.add_message(cid, log_time=log_ns, data=data, publish_time=publish_ns, sequence=seq)
        self.counts[topic] += 1

    def _write(self, log_ns: int, key: str, payload: bytes) -> None:
        cls, msg, error = bus_message.decode_sample(self.robot, key, payload)
        stamp = bus_message.stamp_of(msg)
        if msg is None:
            self.undecodable[key] += 1
        self._add(self._raw_channel(key, cls), key, log_ns, payload, stamp if stamp is not None else log_ns)
        self.raw_bytes += len(payload)
        if not self.foxglove or msg is None:
            return
        try:
            converted = self._converter.convert(msg)
        except Exception as exc:
            self.convert_errors += 1
            if self.convert_errors <= 3:
                print(f"anchorbot record: foxglove conversion of {key} failed: {exc}", file=sys.stderr)
            return
        for fm in converted:
            self._add(self._foxglove_channel(fm.topic, type(fm.message)), fm.topic, log_ns, fm.message.encode(),
                      stamp if stamp is not None else log_ns)

    # ---------------------------------------------------------------- reporting

    def progress_line(self) -> str:
        dt = max(time.monotonic() - self.start_mono, 1e-9)
        size = self._file.tell() if self._file and not self._file.closed else self.path.stat().st_size
        bad = sum(self.undecodable.values())
        return (f"recording {self.path.name}: {dt:6.1f} s, {self.received} msgs ({self.received / dt:.0f}/s), "
                f"{size / 1e6:.2f} MB, {len(self._channels)} channels, queued {self.pending()}, "
                f"on disk {self.on_disk}"
                + (f", undecodable {bad}" if bad else ""))

    def summary(self) -> str:
        dt = max(time.monotonic() - self.start_mono, 1e-9)
        rows = [f"{'channel':<44} {'msgs':>8} {'Hz':>8}"]
        for topic in sorted(self.counts):
            bad = self.undecodable.get(topic, 0)
            rows.append(f"{topic:<44} {self.counts[topic]:>8} {self.counts[topic] / dt:>8.1f}"
                        + (f"  ({bad} undecodable)" if bad else ""))
        size = self.path.stat().st_size if self.path.exists() else 0
        rows.append(f"{self.received} messages received in {dt:.1f} s, file {self.path} {size / 1e6:.2f} MB"
                    + (f", {self.convert_errors} foxglove conversion errors" if self.convert_errors else ""))
        return "\n".join(rows)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot record",
        description="Record everything under anchorbot/<robot>/** into MCAP: one raw channel per key "
                    "(msgpack payloads exactly as received, for `anchorbot replay`) plus foxglove.* protobuf "
                    "channels (laser scan, camera image and face boxes, persons with covariance, "
                    "percepts, transforms, anchor of interest) that Foxglove opens directly. Stops on "
                    "Ctrl-C, SIGTERM or --duration and always finalises the file.")
    p.add_argument("-o", "--output", metavar="FILE.mcap",
                   help="output file (default: anchorbot-<robot>-<UTC time>.mcap in the working directory)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--no-foxglove", action="store_true", help="raw channels only")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.add_argument("--flush-s", type=float, default=1.0, metavar="S",
                   help="close and fsync the open chunk every S seconds: at most this much is lost if the "
                        "recorder is killed or the power fails (0: only when a chunk is full)")
    p.add_argument("--progress-s", type=float, default=2.0, metavar="S",
                   help="progress line period on stderr (0: none)")
    bus_session.add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), record, argv)


def record(args: argparse.Namespace) -> int:
    settings, cfg_path, cfg_text = bus_session.load(args)
    robot = bus_session.robot_name(args, settings)
    out = Path(args.output or f"anchorbot-{robot}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}.mcap")
    with stop_on_signals() as stop:
        try:
            transport = bus_session.open_transport(args, settings)
        except TransportError as exc:
            raise ToolError(str(exc), exit_code=1) from exc
        recorder = McapRecorder(out, robot, foxglove=not args.no_foxglove, compression=args.compression,
                                config_text=cfg_text, config_file=str(cfg_path), flush_s=max(args.flush_s, 0.0))
        try:
            recorder.start()
            transport.subscribe(keys.everything(robot), recorder.on_sample)
            print(f"anchorbot record: {keys.everything(robot)} -> {out}", file=sys.stderr)
            t_end = time.monotonic() + args.duration if args.duration else None
            next_progress = time.monotonic() + args.progress_s if args.progress_s > 0 else None
            while not stop.is_set():
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                if next_progress is not None and now >= next_progress:
                    print(recorder.progress_line(), file=sys.stderr, flush=True)
                    next_progress += args.progress_s
                stop.wait(0.1)
        finally:
            transport.close()  # no callback after this returns
            recorder.stop()
    print(recorder.summary(), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
