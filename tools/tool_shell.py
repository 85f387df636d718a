"""The start-up every tool shares, the tools' counterpart of common/service_main.run_service: parse
the arguments, cap memory and BLAS threads, run, and turn an input error into one line and an exit
code instead of a traceback. Stopping on SIGINT/SIGTERM is `stop_on_signals`."""
from __future__ import annotations

import argparse
import contextlib
import resource
import signal
import sys
import threading
from typing import Callable, Iterator

from anchorbot.common.settings import SettingsError


class ToolError(Exception):
    """The tool's input is wrong (a file, a value, a setting): printed as one line, exit code 2
    unless exit_code says otherwise (1: the network or another outside cause)."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


def cap_memory(limit_bytes: int) -> None:
    """Lower this process's address-space cap to limit_bytes, never raise it: a runaway tool is
    stopped with a MemoryError, not the shared machine."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = limit_bytes if hard == resource.RLIM_INFINITY else min(limit_bytes, hard)
    if soft == resource.RLIM_INFINITY or soft > want:
        resource.setrlimit(resource.RLIMIT_AS, (want, hard))


@contextlib.contextmanager
def stop_on_signals(signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs (a long-running tool ends its loop and
    closes cleanly); the previous handlers are back afterwards."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_tool(parser: argparse.ArgumentParser, body: Callable[[argparse.Namespace], int | None],
             argv: list[str] | None = None, *, name: str | None = None,
             memory_gb: float | Callable[[argparse.Namespace], float] | None = None,
             blas_threads: int | None = None) -> int:
    """Parse argv (default sys.argv[1:]), cap the address space at memory_gb (a number or read from
    the arguments), limit BLAS to blas_threads (small products on a shared, loaded machine are
    slower with a thread pool), run body(args); a ToolError or SettingsError becomes
    "<name>: <message>" on stderr (name defaults to the parser's prog) and its exit code."""
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    prefix = name or parser.prog
    if memory_gb is not None:
        cap_memory(int((memory_gb(args) if callable(memory_gb) else memory_gb) * (1 << 30)))
    limits: contextlib.AbstractContextManager = contextlib.nullcontext()
    if blas_threads is not None:
        from threadpoolctl import threadpool_limits
        limits = threadpool_limits(blas_threads)
    try:
        with limits:
            return int(body(args) or 0)
    except ToolError as exc:
        print(f"{prefix}: {exc}", file=sys.stderr)
        return exc.exit_code
    except SettingsError as exc:
        print(f"{prefix}: {exc}", file=sys.stderr)
        return 2
