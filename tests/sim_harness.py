"""Helpers for the sim service tests: free ports, per-test CAN bus, config files, subprocesses, and a
stand-in for the base service (`python -m tests.sim_harness base CONFIG`) that plays its lockstep
role with the real base's follow contract (services/base/motion_control.py) but a motion that does
not depend on wall time: leg percepts of each scan (the real detector); on each anchor of interest
with an anchor_id, a fixed velocity pattern of the last scan's seq sent to the drives over CAN by
services/base/wheel_drives.py's WheelDrives, then published; without one, zero to the drives and
published; each command answers its anchor of interest (responds_to_ns). It does not answer scans
and publishes no odometry; the lockstep sim needs no setting for that (its step barrier waits for
what the stand-in's runtime acknowledges, common/step_barrier.py).
"""
from __future__ import annotations

import json
import math
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

from anchorbot.common.robot_geometry import PAPER_ROBOT
from anchorbot.tools.ops import launcher
from tests.net_support import Inbox, free_udp_port
from tests.net_support import free_port as free_tcp_port  # noqa: F401  (re-exported for the sim tests)

ROOT = Path(__file__).resolve().parents[1]


def can_channel() -> dict:
    """A unique udp_multicast bus (the port keeps parallel tests apart)."""
    return {"interface": "udp_multicast", "channel": f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}",
            "port": free_udp_port()}


def write_config(path: Path, robot: str, listen: list[str], connect: list[str], can: dict, sim: dict | None = None,
                 extra: str = "", clock: str = "system") -> Path:
    sim = dict(sim or {})
    lines = [f'[robot]\nname = "{robot}"', f'[zenoh]\nmode = "peer"\nlisten = {json.dumps(listen)}\n'
             f'connect = {json.dumps(connect)}\nmulticast_scouting = false',
             f'[runtime]\nhealth_period_s = 0.5\nsensor_queue_depth = 16\nclock = "{clock}"',
             '[log]\nlevel = "INFO"']
    sim.setdefault("can_interface", can["interface"])
    sim.setdefault("can_channel", can["channel"])
    sim.setdefault("can_port", can["port"])
    lines.append("[sim]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in sim.items()))
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def wait_listening(port: int, timeout_s: float = 15.0) -> None:
    """Until something accepts TCP connections on 127.0.0.1:port (a Zenoh peer's listen endpoint)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


def spawn(args: list[str], log_path: Path, env: dict | None = None) -> subprocess.Popen:
    """`python ARGS...` through tools/ops/launcher.py (it dies with the test run), output to log_path."""
    with open(log_path, "wb") as out:
        return launcher.spawn([sys.executable, *args], out, {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
                              ROOT, new_session=False)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> int:
    return launcher.reap(proc, timeout_s)


def subscribe(transport, topic, robot: str) -> Inbox:
    from anchorbot.common.codec import decode
    inbox = Inbox()
    transport.subscribe(topic.key(robot), lambda k, p: inbox.add(decode(p, topic.message, key=k)))
    return inbox


# ---------------------------------------------------------------- the base stand-in

WHEEL = PAPER_ROBOT.model_dump(include={"wheel_radius_m", "wheel_base_m", "counts_per_rev"})  # [robot.geometry]
# heartbeat timeouts for tests on a loaded 2-core machine (the defaults, 0.2 s, are the robot's):
# a process stalled for longer than that is a real heartbeat loss and would fault the drives
SAFETY = dict(drive_heartbeat_timeout_s=1.0, master_heartbeat_timeout_s=1.0)


def velocity_pattern(seq: int) -> tuple[float, float]:
    """The stand-in's deterministic command for scan `seq` (still for two scans, then a slow S)."""
    if seq < 2:
        return 0.0, 0.0
    return 0.15, 0.4 * math.sin(0.5 * seq)


def _standin_main(config: str) -> int:
    import can

    from anchorbot.common import keys
    from anchorbot.common.messages import AnchorOfInterest, LaserScan, LegPercepts, VelocityCommand
    from anchorbot.common.runtime import RuntimeOptions, Service, ServiceSpec, configure_logging
    from anchorbot.common.settings import load_settings
    from anchorbot.common.transport import ZenohTransport
    from anchorbot.services.base.leg_detection import LegDetector
    from anchorbot.services.base.wheel_drives import WheelDrives
    from anchorbot.services.sim.service import SimSettings

    settings = load_settings(SimSettings, config)
    configure_logging("INFO")
    s = settings.sim
    bus = can.Bus(interface=s.can_interface, channel=s.can_channel, port=s.can_port)
    drives = WheelDrives(bus, tuple(settings.robot.geometry.node_ids), **WHEEL, **SAFETY)
    drives.enable(timeout_s=10.0)
    detector = LegDetector()
    last_seq = [0]

    def on_scan(service: Service, scan: LaserScan) -> None:
        last_seq[0] = scan.seq
        service.publish(keys.LEG_PERCEPTS, LegPercepts(stamp_ns=scan.stamp_ns, scan_seq=scan.seq,
                                                       percepts=detector.detect(scan)))

    def on_interest(service: Service, aoi: AnchorOfInterest) -> None:
        v, w = velocity_pattern(last_seq[0]) if aoi.anchor_id is not None else (0.0, 0.0)
        drives.set_velocity(v, w)  # the CAN frames go out before the command is announced
        service.publish(keys.VELOCITY_COMMAND, VelocityCommand(stamp_ns=service.now_ns(), linear_mps=v,
                                                               angular_radps=w, source="standin",
                                                               responds_to_ns=aoi.stamp_ns))

    spec = ServiceSpec("base", inputs={keys.LASER_SCAN: on_scan, keys.ANCHOR_OF_INTEREST: on_interest},
                       outputs=[keys.LEG_PERCEPTS, keys.VELOCITY_COMMAND])
    with ZenohTransport.from_settings(settings.zenoh) as transport:
        service = Service(spec, transport, settings.robot.name, options=RuntimeOptions.from_settings(settings))
        try:
            return service.run()
        finally:
            drives.close()
            bus.shutdown()


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "base":
        sys.exit(_standin_main(sys.argv[2]))
    print("usage: python -m tests.sim_harness base CONFIG", file=sys.stderr)
    sys.exit(2)
