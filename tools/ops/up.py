"""`anchorbot up`: the main job. Starts the simulated robot and its services on this machine as
child processes (sim, base, vision, anchoring; optionally the MCAP recorder and the web
dashboard), watches the bus and prints a live summary; Ctrl-C (or --duration) stops everything.

Supervision (tools/ops/launcher.py): a service that dies is shown DOWN and restarted with back-off
while the others keep running (without vision the robot follows on legs alone); a child's settings
error is printed as its own paragraph and ends the run with exit code 2 (never restarted). The
children die with `up` (SIGINT, SIGTERM, SIGHUP stop them cleanly; on SIGKILL the kernel's death
signal does). One `up` per robot name and Zenoh network: a second one refuses to start (a lock in
the runtime dir), as does a run whose ports are taken.

In the simulator `up` enrols P1 the way an operator would (issue 12, item 4; not with --lockstep,
whose runs must not depend on when a command came, nor --no-enrol): once P1 faces the camera within
2.5 m and a person anchor with a face stands where P1 is, it sends `enrol <P1's name> --anchor-id N`
to vision as a query (common/operator_query.py) and shows the replies in the summary; the name then
appears on the anchors (summary, dashboard) and `anchorbot follow Anna` finds P1.

`--scans PATH` instead replays a recorded laser scan folder or CARMEN log through the base and
anchoring services (legs only, no simulator).
"""
from __future__ import annotations

import argparse
import collections
import errno
import fcntl
import json
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from anchorbot.common import keys, system_graph
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode
from anchorbot.common.settings import DEFAULT_CONFIG, RobotSettings, SettingsError, load_settings
from anchorbot.common.transport import TransportError, ZenohTransport
from anchorbot.tools.ops.dashboard_state import age_s, anchor_ages, freshness_text, interest_why
from anchorbot.tools.ops.launcher import Child, Supervisor, service_argv

UNSUPERVISED_TOKENS = ("record", "dashboard")  # tools without a liveliness token

@dataclass
class Watch:
    """What the summary shows, filled from the bus by transport threads."""

    robot: str
    counts: collections.Counter = field(default_factory=collections.Counter)
    persons: m.PersonAnchors | None = None
    interest: m.AnchorOfInterest | None = None
    truth: m.GroundTruth | None = None
    health: dict[str, m.Health] = field(default_factory=dict)
    alive: dict[str, bool] = field(default_factory=dict)
    latency_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))
    rejected: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, key: str, payload: bytes) -> None:
        now = time.time_ns()
        prefix = keys.robot_prefix(self.robot) + "/"
        suffix = key[len(prefix):] if key.startswith(prefix) else key
        with self.lock:
            self.counts[suffix] += 1
        try:
            if suffix == keys.PERSON_ANCHORS.suffix:
                msg = decode(payload, m.PersonAnchors, key)
                with self.lock:
                    self.persons = msg
                    if abs(now - msg.stamp_ns) < 60e9:  # stamps on the wall clock (not lockstep sim time)
                        self.latency_ms.append((now - msg.stamp_ns) / 1e6)
            elif suffix == keys.ANCHOR_OF_INTEREST.suffix:
                self.interest = decode(payload, m.AnchorOfInterest, key)
            elif suffix == keys.GROUND_TRUTH.suffix:
                self.truth = decode(payload, m.GroundTruth, key)
            elif suffix.startswith("health/status/"):
                h = decode(payload, m.Health, key)
                with self.lock:
                    self.health[h.service] = h
        except CodecError:
            with self.lock:
                self.rejected += 1

    def on_alive(self, key: str, alive: bool) -> None:
        with self.lock:
            self.alive[key.rsplit("/", 1)[-1]] = alive

    def snapshot_rates(self, previous: collections.Counter, dt_s: float) -> dict[str, float]:
        with self.lock:
            now = collections.Counter(self.counts)
        return {k: (now[k] - previous.get(k, 0)) / dt_s for k in sorted(now)}, now

    def lines(self, rates: dict[str, float], children: list[Child], now_s: float | None = None) -> list[str]:
        with self.lock:
            persons, interest, alive = self.persons, self.interest, dict(self.alive)
            lat = sorted(self.latency_ms)
        out = []
        now_s = time.monotonic() if now_s is None else now_s
        procs = " ".join(child_state(c, now_s) + ("" if alive.get(c.name) or c.name in UNSUPERVISED_TOKENS
                                                  else "(no token)") for c in children)
        out.append(f"services  {procs}")
        shown = {k: v for k, v in rates.items() if not k.startswith("health/") and v > 0}
        out.append("rates Hz  " + ("  ".join(f"{k}={v:.1f}" for k, v in shown.items()) or "(nothing yet)"))
        if lat:
            out.append(f"latency   acquisition -> person anchors p50 {lat[len(lat) // 2]:.1f} ms, "
                       f"p99 {lat[min(len(lat) - 1, int(len(lat) * 0.99))]:.1f} ms")
        aoi = interest.anchor_id if interest is not None else None
        if persons is None or not persons.anchors:
            out.append("persons   none")
        else:
            for p in persons.anchors:
                name = max(p.name, key=lambda s: s.probability).name if p.name else "-"
                mark = "*" if p.anchor_id == aoi else " "
                out.append(f"person {mark}{p.anchor_id:<3} at {p.distance_m:4.2f} m {math.degrees(p.bearing_rad):+6.1f} deg"
                           f"  legs {'G' if p.legs_grounded else '-'} ({p.legs_state:<9})"
                           f" face {'G' if p.face_grounded else '-'} ({p.face_state:<9})"
                           f" height {p.height_m if p.height_m is None else round(p.height_m, 2)}  name {name}"
                           f"  {freshness_text(*anchor_ages(p, persons.stamp_ns))}")
        if interest is not None:
            legs_age = age_s(interest.legs_last_stamp_ns, interest.stamp_ns) if aoi is not None else None
            why = interest_why(interest)
            out.append(f"interest  {aoi if aoi is not None else 'nobody'} ({interest.reason or '-'})"
                       + ("" if legs_age is None else f", legs {legs_age:.1f} s ago") + (f"; {why}" if why else ""))
        return out


class SimEnrolment:
    """P1 enrolled as an operator would do it (module docstring): `enrol <name> --anchor-id N` as a
    query to vision when P1 faces the camera where an anchor with a fresh face is; the replies go to
    the summary. A refusal or failure (P1 turned away) is tried again, at most `attempts` times."""

    FACING_WITHIN_M = 2.5
    SAME_PLACE_M = 0.7
    FRESH_FACE_S = 0.5
    RETRY_S = 3.0

    def __init__(self, transport, robot: str, attempts: int = 3):
        self.transport = transport
        self.robot = robot
        self.attempts = attempts
        self.sent = 0
        self.status = "waiting"  # waiting, sending, done, failed
        self.text = "waiting for P1 to face the camera"
        self.name = ""
        self.busy = False
        self.next_try_s = 0.0
        self.lock = threading.Lock()

    def target(self, truth: m.GroundTruth | None, persons: m.PersonAnchors | None) -> tuple[str, int] | None:
        """(P1's name, the anchor where P1 stands) when P1 faces the camera close by, else None."""
        if truth is None or persons is None:
            return None
        p1 = next((p for p in truth.people if p.person_id == "P1"), None)
        if p1 is None or not p1.looking_at_robot or \
                math.hypot(p1.x_m - truth.robot_x_m, p1.y_m - truth.robot_y_m) > self.FACING_WITHIN_M:
            return None
        fresh = [a for a in persons.anchors if a.face_grounded and a.face_last_stamp_ns is not None
                 and persons.stamp_ns - a.face_last_stamp_ns <= self.FRESH_FACE_S * 1e9]
        near = [(math.hypot(a.x_m - p1.x_m, a.y_m - p1.y_m), a.anchor_id) for a in fresh]
        near = [n for n in near if n[0] <= self.SAME_PLACE_M]
        return (p1.name or "P1", min(near)[1]) if near else None

    def consider(self, watch: "Watch", now_s: float) -> None:
        """Called with every summary: send the enrol command when its moment has come."""
        with self.lock:
            if self.busy or self.status == "done" or self.sent >= self.attempts or now_s < self.next_try_s:
                return
        with watch.lock:
            truth, persons = watch.truth, watch.persons
        who = self.target(truth, persons)
        if who is None:
            return
        with self.lock:
            self.busy, self.sent, self.status = True, self.sent + 1, "sending"
            self.name, self.text = who[0], f"enrol {who[0]} --anchor-id {who[1]} sent to vision"
        threading.Thread(target=self._send, args=(who, now_s), name="sim-enrolment", daemon=True).start()

    def _send(self, who: tuple[str, int], now_s: float) -> None:
        from anchorbot.common.codec import encode
        from anchorbot.common.operator_query import CommandReply, send_command

        name, anchor_id = who
        msg = m.EnrolCommand(stamp_ns=time.time_ns(), name=name, anchor_id=anchor_id, operator="anchorbot up")
        last: list[CommandReply] = []

        def on_reply(reply: CommandReply) -> None:
            last.append(reply)
            with self.lock:
                self.text = f"anchor {anchor_id}: {reply.service} {reply.status}: {reply.text}"
        try:
            send_command(self.transport, keys.ENROL_COMMAND.key(self.robot), encode(msg), on_reply, timeout_s=30.0)
        except Exception as exc:  # the hub closing while up stops
            last.clear()
            with self.lock:
                self.text = f"enrol not sent: {exc}"
        with self.lock:
            self.busy = False
            if last and last[-1].status == "done":
                self.status = "done"
            else:
                self.status = "failed" if self.sent >= self.attempts else "waiting"
                self.next_try_s = time.monotonic() + self.RETRY_S
                if not last:
                    self.text = "vision does not answer enrol commands (yet)"

    def line(self) -> str:
        with self.lock:
            tries = f" (try {self.sent} of {self.attempts})" if self.sent > 1 and self.status != "done" else ""
            return f"enrol     {self.name or 'P1'}: {self.text}{tries}"


def child_state(c: Child, now_s: float) -> str:
    """'vision:up', 'vision:up[1 restart, last killed by SIGKILL]', 'vision:DOWN[restart 2 in 0.8 s,
    last exit 1]' or 'base:DOWN[exit 2]' (given up) for the summary."""
    if c.alive():
        more = f"[{c.restarts} restart{'s' if c.restarts != 1 else ''}, last {c.last_reason}]" if c.restarts else ""
        return f"{c.name}:up{more}"
    if c.restart_at_s is not None:
        return (f"{c.name}:DOWN[restart {c.restarts + 1} in {max(c.restart_at_s - now_s, 0.0):.1f} s, "
                f"last {c.last_reason}]")
    return f"{c.name}:DOWN" + (f"[{c.last_reason}]" if c.last_reason else "")


def plan_children(args: argparse.Namespace, scans: Path | None, log_dir: Path, hub: str,
                  env: dict[str, str]) -> list[Child]:
    """The processes of this run, in start order (the world first, so the drives answer the base)."""
    py = sys.executable
    kids: list[Child] = []
    graph = system_graph.load()
    if scans is not None:
        replay = {"base": ["--scans", str(scans), "--rate", str(args.rate), "--no-drives", "--no-ptz"]}
        for name in graph.profile("replay"):
            kids.append(Child(name, service_argv(name, *replay.get(name, [])), log_dir / f"{name}.log"))
    else:
        sim: list[str] = []
        if args.setup is not None:
            sim += ["--setup", str(args.setup)]
        if args.seed is not None:
            sim += ["--seed", str(args.seed)]
        profile = graph.profile("lockstep" if args.lockstep else "sim")
        services = [n for n in profile if n != "sim" and not (args.no_vision and n == "vision")]
        if args.lockstep:  # exactly reproducible: sim clock, a star around this hub, 5 s CAN heartbeats
            from anchorbot.tools.eval.experiment import LOCKSTEP_HEARTBEAT_ENV
            sim += ["--mode", "lockstep"]
            env["ANCHORBOT_RUNTIME__CLOCK"] = "sim"
            env["ANCHORBOT_ZENOH__MODE"] = "client"
            env["ANCHORBOT_ZENOH__LISTEN"] = "[]"
            env["ANCHORBOT_ZENOH__CONNECT"] = json.dumps([hub])
            env.update(LOCKSTEP_HEARTBEAT_ENV)
            env["ANCHORBOT_SIM__LOCKSTEP_START_SERVICES"] = json.dumps(services)
        for name in (n for n in profile if n == "sim" or n in services):  # in the profile's order
            if name == "sim":
                kids.append(Child("sim", service_argv("sim", *sim), log_dir / "sim.log", done_on_success=True))
            else:
                kids.append(Child(name, service_argv(name), log_dir / f"{name}.log"))
    if args.record is not None:
        kids.append(Child("record", [py, "-m", "anchorbot.tools.ops.record", "-o", str(args.record.resolve()),
                                            "--connect", hub, "--progress-s", "0"], log_dir / "record.log"))
    if args.dashboard:
        kids.append(Child("dashboard", [py, "-m", "anchorbot.tools.ops.dashboard", "--mode", "client", "--connect", hub,
                                               "--port", str(args.dashboard_port)], log_dir / "dashboard.log"))
    return kids


class Refused(RuntimeError):
    """This run cannot start next to what already runs (printed, exit code 2)."""


def runtime_dir() -> Path:
    """$XDG_RUNTIME_DIR/anchorbot (per user, cleared at logout), else <tmp>/anchorbot-<uid>."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    return Path(base) / "anchorbot" if base else Path(tempfile.gettempdir()) / f"anchorbot-{os.getuid()}"


def lock_robot(robot: str, port: int | None):
    """Hold an flock named after the robot (and --port: a private Zenoh network of its own) for the
    life of this process; Refused, naming the holder's pid, when another `up` holds it."""
    folder = runtime_dir()
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / (f"up-{robot}" + (f"-port{port}" if port is not None else "") + ".lock")
    f = open(path, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise Refused(f"robot '{robot}' is already running under anchorbot up (pid {holder}, lock {path}). "
                      "Stop that one first (Ctrl-C in its terminal, or kill " + holder + "), or give this "
                      "run another robot name (ANCHORBOT_ROBOT__NAME) or its own --port.") from None
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _endpoint(ep: str) -> tuple[str, int] | None:
    """('127.0.0.1', 7447) for tcp/127.0.0.1:7447; None for other protocols or port 0."""
    proto, _, addr = ep.partition("/")
    host, _, port = addr.split("?")[0].rpartition(":")
    if proto not in ("tcp", "udp") or not port.isdigit() or int(port) == 0:
        return None
    return host.strip("[]"), int(port)


def taken_ports(needed: list[tuple[str, str, int, str]]) -> list[str]:
    """Which of (protocol, host, port, what) cannot be bound now, as readable phrases."""
    taken = []
    for proto, host, port, what in needed:
        kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, kind) as s:
            if proto == "tcp":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is not "in use"
            try:
                s.bind((host, port))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    taken.append(f"{proto} {host}:{port} is in use ({what})")
    return taken


def needed_ports(args: argparse.Namespace, scans: Path | None, listen: list[str]) -> list[tuple[str, str, int, str]]:
    """The fixed ports this run binds: the hub's Zenoh listen endpoints, the simulator's VISCA
    camera, the dashboard."""
    out = [("tcp", *hp, "Zenoh") for hp in map(_endpoint, listen) if hp is not None]
    if scans is None:
        out.append(("udp", *sim_visca(args.config), "the simulator's VISCA camera"))
    if args.dashboard:
        out.append(("tcp", "127.0.0.1", args.dashboard_port, "dashboard"))
    return out


def sim_visca(config: str | None) -> tuple[str, int]:
    """[sim].visca_host/visca_port as the simulator will read them (without importing the simulator)."""
    from pydantic import BaseModel, ConfigDict

    from anchorbot.common.settings import service_settings
    from anchorbot.common.visca import VISCA_IP_PORT

    class SimPorts(BaseModel):
        model_config = ConfigDict(frozen=True, extra="ignore")
        visca_host: str = "127.0.0.1"
        visca_port: int = VISCA_IP_PORT

    try:
        sim = load_settings(service_settings("sim", SimPorts), config).sim
    except SettingsError:
        return "127.0.0.1", 0  # the simulator reports its own settings error
    return sim.visca_host, sim.visca_port


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot up",
        description="Run anchorbot on this machine: start the services as child processes, print a live "
                    "summary of the persons, the anchor of interest, message rates and latency, and stop "
                    "everything on Ctrl-C (or SIGTERM, SIGHUP). A service that dies is restarted with back-off "
                    "(0.5 s doubling to 10 s), one with a settings error (exit 2) ends the run with its message; "
                    "the services die with up. One up per robot name (and --port). Service logs go to --log-dir.")
    p.add_argument("--config", metavar="PATH", default=None, help=f"settings TOML (default {DEFAULT_CONFIG})")
    p.add_argument("--setup", type=int, choices=(1, 2), default=None,
                   help="the paper's experiment setup: 1 = P1 and P2, 2 = P1..P5 (default: [sim].setup)")
    p.add_argument("--seed", type=int, default=None, help="world seed (default: [sim].seed)")
    p.add_argument("--lockstep", action="store_true",
                   help="run the simulation in lockstep (as fast as the services keep up, the same result "
                        "on every run) instead of real time")
    p.add_argument("--no-vision", action="store_true", help="do not start the vision service (legs only)")
    p.add_argument("--no-enrol", action="store_true",
                   help="do not enrol P1 (by default up enrols P1 as an operator would, once P1 faces the camera; "
                        "never with --lockstep)")
    p.add_argument("--record", metavar="FILE.mcap", type=Path, default=None,
                   help="also record everything to this MCAP file (anchorbot mcap-info / replay read it)")
    p.add_argument("--dashboard", action="store_true", help="also serve the web dashboard")
    p.add_argument("--dashboard-port", type=int, default=8080, help="dashboard HTTP port (default 8080)")
    p.add_argument("--scans", metavar="PATH", default=None,
                   help="no simulator: replay a recorded laser scan folder (scans.csv + meta.json) or CARMEN "
                        ".log through the base and anchoring services (legs only)")
    p.add_argument("--rate", type=float, default=1.0, help="replay speed factor for --scans (default 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop by itself after S seconds")
    p.add_argument("--headless", action="store_true", help="print the summary as plain lines (for logs)")
    p.add_argument("--period", type=float, default=1.0, metavar="S", help="summary period (default 1 s)")
    p.add_argument("--port", type=int, default=None,
                   help="Zenoh TCP port on 127.0.0.1 for this run: open to every local user (default: a Unix "
                        "socket in this user's 0700 runtime directory, tools/ops/local_bus.py)")
    p.add_argument("--open-bus", action="store_true",
                   help="use the config's TCP endpoints: any local process may then command the robot")
    p.add_argument("--log-dir", type=Path, default=None, help="where service logs go (default: a temp dir)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        settings = load_settings(RobotSettings, args.config)
    except SettingsError as exc:
        print(f"anchorbot up: {exc}", file=sys.stderr)
        return 2
    scans = Path(args.scans) if args.scans else None
    if scans is not None and not scans.exists():
        print(f"anchorbot up: no scans to replay at {scans}; pass --scans PATH (a folder with scans.csv "
              "and meta.json, or a CARMEN .log)", file=sys.stderr)
        return 2
    if not 0 < args.rate <= 1000:
        print("anchorbot up: --rate must be in (0, 1000]", file=sys.stderr)
        return 2
    if not 0.01 <= args.period <= 3600 or (args.duration is not None and not 0 < args.duration < 1e9):
        print("anchorbot up: --period must be in [0.01, 3600] s and --duration > 0 s", file=sys.stderr)
        return 2
    if scans is not None:  # a bad file is the user's to fix: say so here, not as "base exited"
        from anchorbot.services.base.scan_file import ScanFileError, read_scans
        try:
            read_scans(scans)
        except ScanFileError as exc:
            print(f"anchorbot up: --scans: {exc}", file=sys.stderr)
            return 2
    try:
        lock = lock_robot(settings.robot.name, args.port)  # held until this process ends
    except (Refused, OSError) as exc:
        print(f"anchorbot up: {exc}", file=sys.stderr)
        return 2
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="anchorbot-up-"))
    log_dir.mkdir(parents=True, exist_ok=True)

    env = dict(os.environ)
    if args.config:
        env["ANCHORBOT_CONFIG"] = str(Path(args.config).resolve())
    listen, connect = list(settings.zenoh.listen), list(settings.zenoh.connect)
    if args.port is not None:
        hub = f"tcp/127.0.0.1:{args.port}"
        listen, connect = [hub], [hub]
        env["ANCHORBOT_ZENOH__LISTEN"] = '["tcp/127.0.0.1:0"]'
        env["ANCHORBOT_ZENOH__CONNECT"] = f'["{hub}"]'
    elif not args.open_bus:  # closed by default (issue 14): a Unix socket only this user reaches
        from anchorbot.tools.ops import local_bus
        try:
            hub = local_bus.endpoint(settings.robot.name)
        except (local_bus.LocalBusError, OSError) as exc:
            print(f"anchorbot up: {exc}", file=sys.stderr)
            return 2
        listen, connect = [hub], [hub]
        env.update(ANCHORBOT_ZENOH__MODE="client", ANCHORBOT_ZENOH__LISTEN="[]",
                   ANCHORBOT_ZENOH__CONNECT=json.dumps([hub]))
    taken = taken_ports(needed_ports(args, scans, listen))
    if taken:
        print(f"anchorbot up: cannot start robot '{settings.robot.name}': {'; '.join(taken)}. Another anchorbot "
              "(or another program) holds it: stop it, or choose other ports (--port, --dashboard-port, "
              "ANCHORBOT_SIM__VISCA_PORT).", file=sys.stderr)
        return 2
    if scans is None and not args.no_vision:  # vision without numba: ~110 MB less (issue 15)
        from anchorbot.common.kernel_library import ensure_built
        say(f"anchorbot up: {ensure_built()}")
    children = plan_children(args, scans, log_dir, connect[0] if connect else "tcp/127.0.0.1:7447", env)
    try:
        hub_transport = ZenohTransport(mode="peer", listen=listen, connect=[],
                                       multicast_scouting=settings.zenoh.multicast_scouting,
                                       listen_exit_on_failure=False)
    except TransportError as exc:
        print(f"anchorbot up: {exc}", file=sys.stderr)
        return 1
    robot = settings.robot.name
    watch = Watch(robot)
    enrolment = SimEnrolment(hub_transport, robot) if scans is None and not (
        args.no_vision or args.no_enrol or args.lockstep) else None
    stop = threading.Event()
    stop_signals = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: the terminal was closed
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in stop_signals}
    # the services run in the caller's directory: with `python -m`, a child's working directory is its
    # sys.path[0], and the installed package's folder there would put common/, tools/, config/ at the top level
    supervisor = Supervisor(children, env, Path.cwd())
    code = 0
    with hub_transport:
        hub_transport.subscribe(keys.everything(robot), watch.on_sample)
        hub_transport.subscribe_liveliness(keys.liveliness_all(robot), watch.on_alive)
        what = (f"replaying {scans} at {args.rate}x" if scans is not None else
                f"simulated office{' in lockstep' if args.lockstep else ''}")
        say(f"anchorbot up: robot {robot!r}, {what}; logs in {log_dir}; Ctrl-C stops")
        if args.dashboard:
            say(f"anchorbot up: dashboard on http://127.0.0.1:{args.dashboard_port}/")
        t_start = time.monotonic()
        for event in supervisor.start_all(t_start):
            say(f"anchorbot up: {event.text}")
        next_summary, last, counts = t_start + args.period, t_start, collections.Counter()
        try:
            while not stop.wait(min(max(next_summary - time.monotonic(), 0.0), 0.1)):  # reap and restart at 10 Hz
                now = time.monotonic()
                over = False
                for event in supervisor.tick(now):
                    if event.kind == "config_error":
                        say(f"anchorbot up: {event.child.name} cannot start: its configuration is wrong (exit 2, "
                            f"not restarted); stopping. It said:\n{event.text}")
                        code, over = 2, True
                    elif event.kind == "ended":
                        say("anchorbot up: the simulated run is over; stopping")
                        over = True
                    else:
                        say(f"anchorbot up: {event.text}")
                if over:
                    break
                if now < next_summary:
                    continue
                next_summary = max(next_summary + args.period, now)
                rates, counts = watch.snapshot_rates(counts, now - last)
                last = now
                lines = watch.lines(rates, children, now)
                if enrolment is not None:
                    enrolment.consider(watch, now)
                    lines.append(enrolment.line())
                if args.headless or not sys.stdout.isatty():
                    say(f"[{now - t_start:7.1f} s] " + " | ".join(lines), sys.stdout)
                else:
                    say("\x1b[2J\x1b[H" + f"anchorbot up  {now - t_start:6.1f} s   (Ctrl-C stops)\n"
                        + "\n".join(lines), sys.stdout)
                if args.duration is not None and now - t_start >= args.duration:
                    break
        finally:
            for s in stop_signals:  # a second Ctrl-C while stopping must not orphan anything
                signal.signal(s, signal.SIG_IGN)
            running = {c.name for c in children if c.alive()}
            codes = supervisor.stop_all(last=("sim",))  # the world last: the base never sees its drives vanish
            for child in children:
                rc = codes.get(child.name)
                if child.name not in running or rc in (0, None, -signal.SIGTERM):
                    continue
                say(f"anchorbot up: {child.name} exited with {rc} while stopping (log {child.log_path})")
                code = code or 1
            for s, h in previous.items():
                signal.signal(s, h)
    say(f"anchorbot up: stopped; {sum(watch.counts.values())} messages seen")
    lock.close()
    return code


def say(text: str, stream=None) -> None:
    """Print, ignoring a terminal that is gone (after SIGHUP the run must still stop cleanly)."""
    try:
        print(text, file=stream or sys.stderr, flush=True)
    except OSError:
        pass
