"""The base service's CANopen master for the two CiA 402 wheel drives (profile velocity mode).

Configures each drive by SDO (PDO layout of common/cia402.py, heartbeat producer and consumer,
ramps, mode 3), starts it by NMT, walks the CiA 402 state machine over RPDO1/TPDO1 and then sends
wheel velocities in encoder counts/s (0x60FF). A loop thread sends SYNC (the drives answer with
statusword, position and velocity), produces the master heartbeat and watches the drives'
heartbeats: a drive silent for longer than `drive_heartbeat_timeout_s`, or reporting FAULT, makes the
master quick-stop every drive and report it through `faults` and `on_fault`. The same loop produces
the heartbeat, so a master that hangs stops beating and the drives stop on their own.

Differential drive: left wheel node_ids[0], right wheel node_ids[1]; positive counts move the
robot forward on both wheels (a mirrored motor is fixed in the drive's polarity, 0x607E).
"""

from __future__ import annotations

import argparse
import logging
import math
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import can
import canopen

from anchorbot.common import cia402, differential_drive
from anchorbot.common.cia402 import DriveState

logger = logging.getLogger(__name__)


class DriveError(RuntimeError):
    """A drive did not reach the commanded state, or the drives are stopped after a fault."""


@dataclass
class _DriveView:
    """What the master last heard from one drive (updated on the notifier thread)."""

    node_id: int
    statusword: int | None = None
    position_counts: int | None = None
    velocity_cps: int | None = None
    sample_stamp_ns: int | None = None  # stamp of the SYNC the TPDO answered
    sync_seq: int = 0  # number of that SYNC (the master's count)
    position_updates: int = 0  # TPDOs with the position received (sample() waits for the next one)
    heartbeat_monotonic_s: float | None = None
    nmt_state: int | None = None
    emcy_codes: list[int] = field(default_factory=list)

    @property
    def state(self) -> DriveState | None:
        return None if self.statusword is None else cia402.decode_state(self.statusword)


class WheelDrives:
    """CANopen master of a differential drive's two wheel drives.

    bus: an open python-can bus (udp_multicast in simulation, socketcan can0 on the robot); the
    caller owns it. Velocities on the wire are encoder counts/s: v_wheel_mps / (2 pi r) * counts_per_rev.
    """

    def __init__(self, bus: can.BusABC, node_ids: tuple[int, int] = (1, 2), *, wheel_radius_m: float,
                 wheel_base_m: float, counts_per_rev: int, master_node_id: int = 0x7F,
                 sync_period_s: float = 0.02, heartbeat_period_s: float = 0.05,
                 drive_heartbeat_period_s: float = 0.05, drive_heartbeat_timeout_s: float = 0.2,
                 master_heartbeat_timeout_s: float = 0.2, acceleration_mps2: float = 1.0,
                 quick_stop_deceleration_mps2: float = 4.0, max_wheel_speed_mps: float = 1.5,
                 object_dictionary: Callable[[int], object] = cia402.object_dictionary,
                 on_fault: Callable[[int, str], None] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns, sync_on_request: bool = False):
        if len(node_ids) != 2:
            raise ValueError("node_ids must be (left, right)")
        if wheel_radius_m <= 0 or wheel_base_m <= 0 or counts_per_rev <= 0:
            raise ValueError("wheel_radius_m, wheel_base_m, counts_per_rev must be positive")
        self.node_ids = tuple(node_ids)
        self.wheel_radius_m = wheel_radius_m
        self.wheel_base_m = wheel_base_m
        self.counts_per_rev = counts_per_rev
        self.master_node_id = master_node_id
        self.sync_period_s = sync_period_s
        self.heartbeat_period_s = heartbeat_period_s
        self.drive_heartbeat_period_s = drive_heartbeat_period_s
        self.drive_heartbeat_timeout_s = drive_heartbeat_timeout_s
        self.master_heartbeat_timeout_s = master_heartbeat_timeout_s
        self.acceleration_mps2 = acceleration_mps2
        self.quick_stop_deceleration_mps2 = quick_stop_deceleration_mps2
        self.max_wheel_speed_mps = max_wheel_speed_mps
        self.on_fault = on_fault
        self._clock_ns = clock_ns
        #: lockstep: while enabled, SYNC only goes out from sample() (at the simulator's sample
        #: times), not on the loop's wall-clock period (which still runs while enabling)
        self.sync_on_request = sync_on_request
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._views = {n: _DriveView(n) for n in self.node_ids}
        #: (node_id, reason) of every fault seen since the last enable(); non-empty means stopped
        self.faults: list[tuple[int, str]] = []
        self._enabled = False
        self._last_sync_stamp_ns: int | None = None
        self._sync_count = 0
        self._network = canopen.Network(bus)
        self._network.NOTIFIER_CYCLE = 0.1  # recv timeout of the notifier thread: quick close()
        self._network.connect()
        self._nodes = {}
        for n in self.node_ids:
            node = self._network.add_node(n, object_dictionary(n))
            node.sdo.RESPONSE_TIMEOUT = 0.5
            node.nmt.add_heartbeat_callback(lambda state, n=n: self._on_heartbeat(n, state))
            self._network.subscribe(0x80 + n, self._on_emcy)
            self._nodes[n] = node
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wheel-drives", daemon=True)
        self._thread.start()

    # --- units --------------------------------------------------------------------------------
    def mps_to_cps(self, speed_mps: float) -> float:
        return differential_drive.speed_to_cps(speed_mps, self.wheel_radius_m, self.counts_per_rev)

    def wheel_speeds_mps(self, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """Left and right wheel speeds of a differential drive, scaled down together to the limit."""
        return differential_drive.wheel_speeds_mps(linear_mps, angular_radps, self.wheel_base_m,
                                                   self.max_wheel_speed_mps)

    # --- commands -------------------------------------------------------------------------------
    def enable(self, timeout_s: float = 2.0) -> None:
        """Configure, NMT-start and enable both drives (state machine to OPERATION ENABLED)."""
        self._enabled = False
        self.faults = []
        for n, node in self._nodes.items():
            node.nmt.state = "PRE-OPERATIONAL"
            try:
                self._configure(node)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
                raise DriveError(f"node {n}: SDO configuration failed ({exc}); is the drive on the bus?") from exc
        for node in self._nodes.values():
            node.nmt.state = "OPERATIONAL"
        deadline = time.monotonic() + timeout_s
        for n in self.node_ids:
            self._wait(lambda v: v.heartbeat_monotonic_s is not None and v.statusword is not None,
                       n, deadline, "heartbeat and statusword")
        # disable voltage leads every state but the fault ones to SWITCH ON DISABLED (9, 7, 10, 12)
        self._command_all(cia402.CW_DISABLE_VOLTAGE, deadline, "switch on disabled or fault",
                          lambda s: s in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT))
        if any(self._views[n].state is DriveState.FAULT for n in self.node_ids):
            self._command_all(cia402.CW_FAULT_RESET, deadline, "fault reset",
                              lambda s: s is DriveState.SWITCH_ON_DISABLED)
        for command, target in ((cia402.CW_SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
                                (cia402.CW_SWITCH_ON, DriveState.SWITCHED_ON),
                                (cia402.CW_ENABLE_OPERATION, DriveState.OPERATION_ENABLED)):
            self._command_all(command, deadline, target.value, lambda s, t=target: s is t)
        self.faults = []
        self._enabled = True

    def set_velocity(self, linear_mps: float, angular_radps: float) -> tuple[int, int]:
        """Command the robot twist; returns the (left, right) target velocities in counts/s sent."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
            raise ValueError("velocity must be finite")
        if not self._enabled:
            raise DriveError(f"drives not enabled (faults: {self.faults})")
        targets = differential_drive.wheel_targets_cps(
            linear_mps, angular_radps, wheel_radius_m=self.wheel_radius_m, wheel_base_m=self.wheel_base_m,
            counts_per_rev=self.counts_per_rev, max_wheel_speed_mps=self.max_wheel_speed_mps)
        for n, target in zip(self.node_ids, targets):
            self._rpdo(n, cia402.CW_ENABLE_OPERATION, target)
        return targets

    def quick_stop(self, reason: str = "commanded") -> None:
        """Quick stop both drives (controlword quick stop, quick stop ramp); enable() re-arms."""
        self._enabled = False
        for n in self.node_ids:
            try:
                self._rpdo(n, cia402.CW_QUICK_STOP, 0)
            except (can.CanError, RuntimeError) as exc:
                logger.error("quick stop to node %d failed: %s", n, exc)
        logger.warning("quick stop: %s", reason)

    def read_encoders(self) -> tuple[int, int, int]:
        """(left_counts, right_counts, stamp_ns) of the newest SYNC both drives answered.

        stamp_ns is the master's clock when that SYNC went out (both drives sampled then)."""
        with self._lock:
            left, right = (self._views[n] for n in self.node_ids)
            if left.position_counts is None or right.position_counts is None:
                raise DriveError("no encoder reading yet")
            stamp = min(left.sample_stamp_ns or 0, right.sample_stamp_ns or 0)
            return left.position_counts, right.position_counts, stamp

    def sample(self, stamp_ns: int, timeout_s: float = 1.0) -> tuple[int, int, int]:
        """Send one SYNC stamped `stamp_ns` now and wait until both drives answered it: (left_counts,
        right_counts, stamp_ns). For sampling at given times (lockstep: the sim holds its time while
        the drives answer); DriveError if a drive does not answer within timeout_s."""
        with self._lock:
            self._last_sync_stamp_ns = int(stamp_ns)
            self._sync_count += 1
            seq = self._sync_count
            before = {n: v.position_updates for n, v in self._views.items()}
        self._network.send_message(0x80, b"")
        deadline = time.monotonic() + timeout_s
        # the next position TPDO is this SYNC's answer: the one of the previous sample was waited for
        # (a TPDO's sync_seq is the count at its arrival, so a late frame of an earlier SYNC would pass)
        for n in self.node_ids:
            self._wait(lambda v, b=before[n]: v.position_updates > b, n, deadline, f"the answer to SYNC {seq}")
        with self._lock:
            left, right = (self._views[n] for n in self.node_ids)
            return left.position_counts, right.position_counts, int(stamp_ns)

    def read_velocities_cps(self) -> tuple[int | None, int | None]:
        with self._lock:
            return tuple(self._views[n].velocity_cps for n in self.node_ids)

    def states(self) -> dict[int, DriveState | None]:
        with self._lock:
            return {n: v.state for n, v in self._views.items()}

    @property
    def enabled(self) -> bool:
        return self._enabled

    def close(self) -> None:
        """Stop the drives (quick stop), the master loop and the notifier; the bus stays open."""
        if self._enabled:
            self.quick_stop("master closing")
        self._stop.set()
        self._thread.join(1.0)
        if self._network.notifier is not None:
            self._network.notifier.stop(2.0)

    # --- internals --------------------------------------------------------------------------------
    def _configure(self, node) -> None:
        n = node.id
        sdo = node.sdo
        cps2 = self.mps_to_cps(1.0)
        sdo[cia402.PRODUCER_HEARTBEAT_TIME].raw = int(round(self.drive_heartbeat_period_s * 1000))
        sdo[cia402.CONSUMER_HEARTBEAT_TIME][1].raw = cia402.consumer_heartbeat_entry(
            self.master_node_id, int(round(self.master_heartbeat_timeout_s * 1000)))
        sdo[cia402.MODES_OF_OPERATION].raw = cia402.PROFILE_VELOCITY_MODE
        sdo[cia402.PROFILE_ACCELERATION].raw = int(round(self.acceleration_mps2 * cps2))
        sdo[cia402.PROFILE_DECELERATION].raw = int(round(self.acceleration_mps2 * cps2))
        sdo[cia402.QUICK_STOP_DECELERATION].raw = int(round(self.quick_stop_deceleration_mps2 * cps2))
        sdo[cia402.MAX_PROFILE_VELOCITY].raw = int(round(self.mps_to_cps(self.max_wheel_speed_mps)))
        sdo[cia402.QUICK_STOP_OPTION_CODE].raw = cia402.QUICK_STOP_OPTION_STAY
        # PDO layout (common/cia402.py): written by SDO so that master and drive agree
        node.tpdo.read(from_od=True)
        node.rpdo.read(from_od=True)
        for maps, layout in ((node.rpdo, cia402.RPDO_MAPPING), (node.tpdo, cia402.TPDO_MAPPING)):
            for number, cob_base, trans_type, entries in layout:
                pdo = maps[number]
                pdo.clear()
                for index, subindex, bits in entries:
                    pdo.add_variable(index, subindex, bits)
                pdo.cob_id = cob_base + n
                pdo.trans_type = trans_type
                pdo.enabled = True
                pdo.save()
        # our own RPDO frames come back on udp_multicast: do not let them overwrite the map data
        for pdo in node.rpdo.map.values():
            if pdo.cob_id:
                self._network.unsubscribe(pdo.cob_id, pdo.on_message)
        for pdo in node.tpdo.map.values():
            if pdo.enabled and self._on_tpdo not in pdo.callbacks:
                pdo.add_callback(self._on_tpdo)

    def _command_all(self, controlword: int, deadline: float, what: str, accept) -> None:
        """Send a controlword to every drive and wait for a statusword sampled after it."""
        with self._lock:
            sent_after = self._sync_count
        for n in self.node_ids:
            self._rpdo(n, controlword, 0)
        for n in self.node_ids:
            self._wait(lambda v: v.sync_seq > sent_after and accept(v.state), n, deadline, what)

    def _rpdo(self, n: int, controlword: int, target_velocity_cps: int) -> None:
        self._network.send_message(0x200 + n, struct.pack("<Hi", controlword & 0xFFFF, target_velocity_cps))

    def _wait(self, predicate, n: int, deadline: float, what: str) -> None:
        with self._changed:
            while not predicate(self._views[n]):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    view = self._views[n]
                    raise DriveError(f"node {n}: timed out waiting for {what} "
                                     f"(state {view.state}, statusword {view.statusword})")
                self._changed.wait(min(remaining, 0.05))

    def _on_tpdo(self, pdo) -> None:
        n = pdo.cob_id & 0x7F
        if n not in self._views:
            return
        with self._changed:
            view = self._views[n]
            for var in pdo.map:
                if var.index == cia402.STATUSWORD:
                    view.statusword = var.raw
                elif var.index == cia402.POSITION_ACTUAL:
                    view.position_counts = var.raw
                    view.position_updates += 1
                elif var.index == cia402.VELOCITY_ACTUAL:
                    view.velocity_cps = var.raw
            view.sample_stamp_ns = self._last_sync_stamp_ns
            view.sync_seq = self._sync_count
            self._changed.notify_all()

    def _on_heartbeat(self, n: int, state: int) -> None:
        with self._changed:
            self._views[n].heartbeat_monotonic_s = time.monotonic()
            self._views[n].nmt_state = state
            self._changed.notify_all()

    def _on_emcy(self, can_id, data, timestamp) -> None:
        n = can_id - 0x80
        if n in self._views and len(data) >= 2:
            code = struct.unpack_from("<H", data)[0]
            if code:
                self._views[n].emcy_codes.append(code)

    def _fault(self, n: int, reason: str) -> None:
        self.faults.append((n, reason))
        self.quick_stop(f"node {n}: {reason}")
        if self.on_fault is not None:
            try:
                self.on_fault(n, reason)
            except Exception:  # a broken callback must not kill the safety loop
                logger.exception("on_fault callback failed")

    def _run(self) -> None:
        next_sync = next_beat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if now >= next_sync and self.sync_on_request and self._enabled:
                    next_sync = now + self.sync_period_s  # sample() sends the SYNCs
                elif now >= next_sync:
                    with self._lock:
                        self._last_sync_stamp_ns = self._clock_ns()
                        self._sync_count += 1
                    self._network.send_message(0x80, b"")
                    next_sync += self.sync_period_s
                    if next_sync < now:
                        next_sync = now + self.sync_period_s
                if now >= next_beat:
                    self._network.send_message(0x700 + self.master_node_id, b"\x05")
                    next_beat += self.heartbeat_period_s
                    if next_beat < now:
                        next_beat = now + self.heartbeat_period_s
                if self._enabled:
                    for n, view in self._views.items():
                        age = now - (view.heartbeat_monotonic_s or 0.0)
                        if age > self.drive_heartbeat_timeout_s:
                            self._fault(n, f"heartbeat lost ({age * 1000:.0f} ms)")
                            break
                        if view.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                            self._fault(n, f"drive reports {view.state.value}")
                            break
            except (can.CanError, RuntimeError) as exc:
                logger.error("wheel drive loop: %s", exc)
            self._stop.wait(max(0.0, min(next_sync, next_beat) - time.monotonic()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="wheel_drives",
        description="Enable the two CiA 402 wheel drives and drive at a constant twist, printing "
                    "encoder counts; for bench checks against the emulator or the robot.")
    parser.add_argument("--interface", default="udp_multicast")
    parser.add_argument("--channel", default="239.74.163.2")
    parser.add_argument("--port", type=int, default=43113, help="UDP port (udp_multicast only)")
    parser.add_argument("--linear", type=float, default=0.0, help="m/s")
    parser.add_argument("--angular", type=float, default=0.0, help="rad/s")
    parser.add_argument("--duration", type=float, default=5.0, help="s")
    parser.add_argument("--wheel-radius", type=float, default=0.1, help="m")
    parser.add_argument("--wheel-base", type=float, default=0.4, help="m")
    parser.add_argument("--counts-per-rev", type=int, default=4096)
    args = parser.parse_args(argv)
    kwargs = {"port": args.port} if args.interface == "udp_multicast" else {}
    bus = can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    drives = WheelDrives(bus, wheel_radius_m=args.wheel_radius, wheel_base_m=args.wheel_base,
                         counts_per_rev=args.counts_per_rev)
    try:
        drives.enable()
        print("enabled", flush=True)
        end = time.monotonic() + args.duration
        while time.monotonic() < end:
            drives.set_velocity(args.linear, args.angular)
            left, right, stamp = drives.read_encoders()
            print(f"left={left} right={right} stamp_ns={stamp}", flush=True)
            time.sleep(0.05)
        drives.set_velocity(0.0, 0.0)
    finally:
        drives.close()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
