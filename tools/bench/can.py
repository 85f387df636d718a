"""`anchorbot bench can`: CANopen wheel-drive safety timings over udp_multicast, master and drives in one process.

Measures, per trial: a hung master (its loop, hence its heartbeat, stops) -> both emulated drives at
zero velocity; a silent drive -> the master's fault report. The
baseline is the configured heartbeat timeout, so the ratio shows the overhead beyond the contract.
"""

from __future__ import annotations

import argparse
import json
import random
import socket
import statistics
import sys
import time

import can
import canopen

from anchorbot.services.base.wheel_drives import WheelDrives
from anchorbot.services.sim.drive_emulator import DriveEmulator


def _channel() -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    return {"interface": "udp_multicast", "channel": f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}",
            "port": port}


def _trial(timeout_s: float) -> dict[str, float]:
    channel = _channel()
    dbus = can.Bus(**channel)
    network = canopen.Network(dbus)
    network.NOTIFIER_CYCLE = 0.1
    network.connect()
    emulators = [DriveEmulator(network, n) for n in (1, 2)]
    mbus = can.Bus(**channel)
    faults: list[float] = []
    drives = WheelDrives(mbus, wheel_radius_m=0.1, wheel_base_m=0.4, counts_per_rev=4096,
                         drive_heartbeat_timeout_s=timeout_s, master_heartbeat_timeout_s=timeout_s,
                         on_fault=lambda n, r: faults.append(time.monotonic()))
    out: dict[str, float] = {}
    try:
        drives.enable()
        drives.set_velocity(0.3, 0.0)
        time.sleep(0.4)
        emulators[1].suspend_heartbeat()
        t0 = time.monotonic()
        while not faults and time.monotonic() - t0 < 3:
            time.sleep(0.0005)
        out["drive_silent_to_master_fault_ms"] = 1000 * (faults[0] - t0) if faults else float("nan")
        emulators[1].suspend_heartbeat(False)
        drives.enable()
        drives.set_velocity(0.3, 0.0)
        time.sleep(0.4)
        drives._stop.set()  # the master hangs: no SYNC, no heartbeat, no commands
        t0 = time.monotonic()
        while any(e.velocity_cps for e in emulators) and time.monotonic() - t0 < 3:
            time.sleep(0.0005)
        out["master_hung_to_wheels_stopped_ms"] = 1000 * (time.monotonic() - t0)
    finally:
        drives._enabled = False
        drives.close()
        mbus.shutdown()
        for e in emulators:
            e.close()
        network.notifier.stop(2.0)
        dbus.shutdown()
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="anchorbot bench can", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--timeout-ms", type=float, default=200.0, help="heartbeat consumer time both ways")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows: dict[str, list[float]] = {}
    for i in range(args.trials):
        print(f"trial {i + 1}/{args.trials}", file=sys.stderr)
        for key, value in _trial(args.timeout_ms / 1000).items():
            rows.setdefault(key, []).append(value)
    result = {k: {"median_ms": statistics.median(v), "max_ms": max(v), "ratio_to_timeout": statistics.median(v) / args.timeout_ms}
              for k, v in rows.items()}
    if args.json:
        print(json.dumps({"timeout_ms": args.timeout_ms, "trials": args.trials, "results": result}, indent=2))
    else:
        print(f"heartbeat timeout {args.timeout_ms:.0f} ms, heartbeat period 50 ms, {args.trials} trials")
        print(f"{'measure':<36}{'median ms':>10}{'max ms':>10}{'/timeout':>10}")
        for k, r in result.items():
            print(f"{k:<36}{r['median_ms']:>10.1f}{r['max_ms']:>10.1f}{r['ratio_to_timeout']:>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
