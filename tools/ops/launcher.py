"""The launcher: starts anchorbot's service processes, logs each to its own file, makes them die with
their parent, reaps them and restarts them with back-off (issue 15, supervision).

The one spawn and reap of the project (issue 13): `spawn` and `reap` for a single process,
`service_argv` for a service of the system graph (common/system.toml), `Child` and `Supervisor`
for `up`'s supervised set; `up`, `experiment`, `bench latency` and the test harnesses use them.

Death signal: every child is started through this module's own entry point
(`python -m anchorbot.tools.ops.launcher --die-with PID -- ARGV...`), which asks Linux for
`prctl(PR_SET_PDEATHSIG, SIGTERM)` and then execs the service in the same process. So a child gets
SIGTERM (and stops cleanly) when its parent dies in any way, SIGKILL included, with nothing polling.
Why a wrapper and not `Popen(preexec_fn=...)`: the parent (`anchorbot up`) runs Zenoh threads, and
code between fork and exec in a threaded parent may deadlock (Python's documentation warns about
preexec_fn); the wrapper is a fresh single-threaded process. It checks after the prctl that its
parent is still the one it was given (the parent may have died before the prctl took effect). The
death signal follows the parent *thread* that forked: spawn from a thread that lives as long as
the parent (the main loop of `up` does). Elsewhere than Linux the wrapper just execs.

Restart policy: exit code 2 is a configuration error (bad settings or arguments, see
common/settings.py and common/service_main.py): never restarted, the child's own paragraph is
handed up. Any other death is restarted after 0.5 s, doubling to 10 s, and the count of failures
is forgiven once a run lasted a stable minute.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

CONFIG_EXIT_CODE = 2  # the services' exit code for settings/argument errors: do not restart
PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class RestartPolicy:
    """Back-off between restarts of a service that died."""

    first_delay_s: float = 0.5
    max_delay_s: float = 10.0
    stable_s: float = 60.0  # a run this long resets the count of consecutive failures

    def delay_s(self, failures: int) -> float:
        """Wait before restart after `failures` consecutive failures (1 = the first)."""
        return min(self.max_delay_s, self.first_delay_s * 2.0 ** max(failures - 1, 0))

    def failures_after(self, failures: int, ran_s: float) -> int:
        """Consecutive failures once a run of ran_s seconds ended (a stable run starts over at 1)."""
        return 1 if ran_s >= self.stable_s else failures + 1


def exit_reason(returncode: int) -> str:
    """'exit 1' or 'killed by SIGKILL' for a Popen return code."""
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit {returncode}"


def death_signal_argv(argv: list[str], parent_pid: int) -> list[str]:
    """argv run through the death-signal wrapper (see the module docstring)."""
    return [sys.executable, "-m", "anchorbot.tools.ops.launcher", "--die-with", str(parent_pid), "--", *argv]


def spawn(argv: list[str], stdout, env: dict[str, str], cwd: Path | str, new_session: bool = True,
          stdin=subprocess.DEVNULL, stderr=subprocess.STDOUT, prefix: Sequence[str] = (),
          text: bool = False) -> subprocess.Popen:
    """Start argv through the death-signal wrapper (it ends when this process dies), output to
    `stdout` (an open file, or subprocess.PIPE), stderr beside it unless given: the one way
    anchorbot's launchers and the test harnesses start a process. `prefix` runs the wrapper under
    a command that execs it (`ip netns exec NS`: the parent stays this process)."""
    return subprocess.Popen([*prefix, *death_signal_argv(argv, os.getpid())], env=env, stdout=stdout,
                            stderr=stderr, stdin=stdin, cwd=cwd, start_new_session=new_session, text=text)


def reap(proc: subprocess.Popen, timeout_s: float) -> int:
    """SIGTERM `proc` if it runs, wait up to timeout_s, then SIGKILL; its return code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(max(timeout_s, 0.0))
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    return proc.returncode


def service_argv(name: str, *args: str) -> list[str]:
    """`python -m services.<name> ARGS...` for a service of the system graph (common/system.toml);
    SystemGraphError for any other name."""
    from anchorbot.common import system_graph  # not at import: the death-signal wrapper stays light

    graph = system_graph.load()
    if graph.node(name).kind != "service":
        raise system_graph.SystemGraphError(f"{name!r} is not a service of the system graph")
    return [sys.executable, "-m", f"anchorbot.services.{name}", *args]


@dataclass
class Child:
    """One supervised process: how to start it, its log, its state across restarts."""

    name: str
    argv: list[str]
    log_path: Path
    done_on_success: bool = False  # exit 0 ends the run (the simulator: the scenario is over)
    proc: subprocess.Popen | None = None
    started_at_s: float = 0.0
    restarts: int = 0
    failures: int = 0  # consecutive
    last_reason: str = ""
    restart_at_s: float | None = None  # DOWN, to be restarted then
    given_up: bool = False  # DOWN for good (a configuration error)
    log_offset: int = 0
    _log: object | None = field(default=None, repr=False)

    def start(self, env: dict[str, str], cwd: Path, now_s: float) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab", buffering=0)
        if self.restarts:  # the reader of the log sees where one run ends and the next begins
            self._log.write(f"--- anchorbot: restart {self.restarts} of {self.name} "
                            f"(the last run ended: {self.last_reason}) ---\n".encode())
        self.log_offset = self._log.tell()
        self.proc = spawn(self.argv, self._log, env, cwd)  # own session: up stops it in order, not the terminal
        self.started_at_s, self.restart_at_s = now_s, None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self, max_chars: int = 4000) -> str:
        """What this run of the child wrote to its log (the tail, at most max_chars)."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self.log_offset)
                text = f.read().decode(errors="replace")
        except OSError:
            return ""
        return text.strip()[-max_chars:]

    def last_line(self) -> str:
        lines = self.output(2000).splitlines()
        return lines[-1].strip() if lines else ""

    def terminate(self) -> None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)

    def wait(self, timeout_s: float) -> int | None:
        """Wait for the child to end (SIGKILL after timeout_s); close its log; its return code."""
        if self.proc is None:
            return None
        try:
            self.proc.wait(max(timeout_s, 0.0))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._close_log()
        return self.proc.returncode

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


@dataclass(frozen=True)
class Event:
    """Something the supervisor did or saw, for the user: kind is started, down, config_error or ended."""

    kind: str
    child: Child
    text: str


class Supervisor:
    """Starts children in order, and on every tick reaps the dead and restarts the due ones.

    Call start_all, tick and stop_all from one long-lived thread (the death signal follows the
    thread that forked)."""

    def __init__(self, children: list[Child], env: dict[str, str], cwd: Path,
                 policy: RestartPolicy = RestartPolicy()):
        self.children, self.env, self.cwd, self.policy = children, env, cwd, policy

    def start_all(self, now_s: float) -> list[Event]:
        events = []
        for child in self.children:
            child.start(self.env, self.cwd, now_s)
            events.append(Event("started", child, f"{child.name} started (pid {child.proc.pid}, log {child.log_path})"))
        return events

    def tick(self, now_s: float) -> list[Event]:
        """Reap children that died since the last tick, restart those whose back-off has passed."""
        events = []
        for child in self.children:
            if child.proc is not None and child.restart_at_s is None and not child.given_up \
                    and child.proc.poll() is not None:
                events.append(self._on_death(child, now_s))
            elif child.restart_at_s is not None and now_s >= child.restart_at_s:
                child.restarts += 1
                child.start(self.env, self.cwd, now_s)
                events.append(Event("started", child,
                                    f"{child.name} started (pid {child.proc.pid}, restart {child.restarts})"))
        return events

    def _on_death(self, child: Child, now_s: float) -> Event:
        rc = child.proc.returncode
        child._close_log()
        child.last_reason = exit_reason(rc)
        if rc == CONFIG_EXIT_CODE:
            child.given_up = True
            return Event("config_error", child, child.output() or f"{child.name}: exit 2 (configuration error), "
                                                                   f"log {child.log_path}")
        if rc == 0 and child.done_on_success:
            child.given_up = True
            return Event("ended", child, f"{child.name} ended ({child.last_reason})")
        child.failures = self.policy.failures_after(child.failures, now_s - child.started_at_s)
        delay = self.policy.delay_s(child.failures)
        child.restart_at_s = now_s + delay
        last = child.last_line()
        return Event("down", child, f"{child.name} DOWN ({child.last_reason}); restart {child.restarts + 1} in "
                                    f"{delay:.1f} s" + (f"; its last line: {last}" if last else ""))

    def stop_all(self, timeout_s: float = 8.0, last: tuple[str, ...] = ()) -> dict[str, int | None]:
        """SIGTERM every child at once and wait, then the ones named in `last` (the world, so the
        services never see their hardware vanish); SIGKILL after timeout_s (generous: a service that
        logged its stop has been seen to take over 5 s to leave its Zenoh session on a loaded
        machine). Return codes by name."""
        codes: dict[str, int | None] = {}
        for group in ([c for c in self.children if c.name not in last], [c for c in self.children if c.name in last]):
            for child in group:
                child.restart_at_s = None
                child.terminate()
            deadline = time.monotonic() + timeout_s
            for child in group:
                codes[child.name] = child.wait(deadline - time.monotonic())
        return codes


def _die_with(parent_pid: int, argv: list[str]) -> int:
    """The wrapper: SIGTERM when the parent dies (Linux), then become argv."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            print(f"anchorbot.tools.ops.launcher: prctl(PR_SET_PDEATHSIG) failed: {os.strerror(ctypes.get_errno())}",
                  file=sys.stderr)
        if os.getppid() != parent_pid:  # the parent died before the prctl: nobody to serve
            return 1
    try:
        os.execv(argv[0], argv)
    except OSError as exc:
        print(f"anchorbot.tools.ops.launcher: cannot run {argv[0]}: {exc}", file=sys.stderr)
        return 127


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 4 or args[0] != "--die-with" or args[2] != "--" or not args[1].isdigit():
        print("usage: python -m anchorbot.tools.ops.launcher --die-with PARENT_PID -- PROGRAM [ARGS...]", file=sys.stderr)
        return 2
    return _die_with(int(args[1]), args[3:])


if __name__ == "__main__":
    sys.exit(main())
