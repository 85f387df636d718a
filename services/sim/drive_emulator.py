"""The simulator's CiA 402 wheel drive: a canopen LocalNode in profile velocity mode.

`DriveModel` is the pure drive (power state machine, acceleration-limited velocity, encoder
integration, heartbeat consumer of the master); it advances only by `step(dt_s)`. `DriveEmulator`
is the thin CAN shell: SDO server and NMT slave from `canopen`, RPDO in, TPDOs on every SYNC,
heartbeat producer. The object dictionary and PDO layout come from common/cia402.py.

Run standalone (one process hosting one or more drives):
    python -m anchorbot.services.sim.drive_emulator --interface udp_multicast --channel 239.74.163.2 --node-id 1 --node-id 2

CAN between processes on one machine: python-can's `udp_multicast` (IPv4 group, TTL 1, joined on
INADDR_ANY, multicast loop on). It needs a route for the group: in this sandbox the default route
via eth0 serves (frames are looped back locally and also leave on eth0's segment with TTL 1); on a
host with only loopback, `ip route add 239.74.163.0/24 dev lo` is enough (checked in a network
namespace; lo needs no MULTICAST flag). Each bus also receives its own frames (unlike socketcan);
master and drive never subscribe to COB-IDs they send, so the echo is harmless. Parallel buses must
differ in UDP port, not only in group: a socket bound to a port receives every group joined on it.
The robot uses `socketcan` on `can0` with the same code.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import struct
import sys
import threading
import time

import can
import canopen

from anchorbot.common import cia402
from anchorbot.common.cia402 import DriveState

logger = logging.getLogger(__name__)

_INT32 = 1 << 32


def _wrap_int32(value: int) -> int:
    return (value + (1 << 31)) % _INT32 - (1 << 31)


class DriveModel:
    """One wheel drive: CiA 402 state machine, velocity ramp, encoder and master heartbeat watch.

    Velocities in counts/s, accelerations in counts/s^2. Outside OPERATION ENABLED the drive brakes
    to zero on the profile deceleration; a quick stop or fault reaction brakes on the quick stop
    deceleration. A lost master heartbeat (no beat for longer than the consumer time, once the first
    beat has arrived) is a fault: fault reaction (quick stop ramp), then FAULT, until a fault reset.
    """

    def __init__(self, profile_acceleration_cps2: float = 100_000.0, profile_deceleration_cps2: float = 100_000.0,
                 quick_stop_deceleration_cps2: float = 400_000.0, max_velocity_cps: float = 200_000.0):
        self.state = DriveState.SWITCH_ON_DISABLED  # NOT READY TO SWITCH ON passes at power-up
        self.profile_acceleration_cps2 = float(profile_acceleration_cps2)
        self.profile_deceleration_cps2 = float(profile_deceleration_cps2)
        self.quick_stop_deceleration_cps2 = float(quick_stop_deceleration_cps2)
        self.max_velocity_cps = float(max_velocity_cps)
        self.quick_stop_option = cia402.QUICK_STOP_OPTION_STAY
        self.mode_of_operation = 0
        self.controlword = 0
        self.target_velocity_cps = 0
        self.velocity_cps = 0.0
        self.position_counts = 0.0
        self.heartbeat_consumer_s = 0.0  # 0: not watching
        self._since_master_beat_s: float | None = None  # None until the first beat (CiA 301)
        self.fault_reason: str | None = None
        self.time_s = 0.0

    # --- inputs -----------------------------------------------------------------------------
    def write_controlword(self, controlword: int) -> DriveState:
        """Apply a controlword (CiA 402 device control commands) and return the new state."""
        previous, self.controlword = self.controlword, controlword & 0xFFFF
        cw = self.controlword
        state = self.state
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            if state is DriveState.FAULT and cw & cia402.CW_FAULT_RESET and not previous & cia402.CW_FAULT_RESET:
                self.state = DriveState.SWITCH_ON_DISABLED  # transition 15
                self.fault_reason = None
            return self.state
        disable_voltage = not cw & 0x0002
        quick_stop = (cw & 0x0006) == 0x0002
        shutdown = (cw & 0x0087) == 0x0006
        switch_on = (cw & 0x008F) == 0x0007
        enable = (cw & 0x008F) == 0x000F
        if state is DriveState.SWITCH_ON_DISABLED:
            if shutdown:
                self.state = DriveState.READY_TO_SWITCH_ON  # 2
        elif state is DriveState.READY_TO_SWITCH_ON:
            if switch_on or enable:
                self.state = DriveState.SWITCHED_ON  # 3 (enable goes on to 4 below)
                if enable:
                    self.state = DriveState.OPERATION_ENABLED
            elif disable_voltage or quick_stop:
                self.state = DriveState.SWITCH_ON_DISABLED  # 7
        elif state is DriveState.SWITCHED_ON:
            if enable:
                self.state = DriveState.OPERATION_ENABLED  # 4
            elif shutdown:
                self.state = DriveState.READY_TO_SWITCH_ON  # 6
            elif disable_voltage or quick_stop:
                self.state = DriveState.SWITCH_ON_DISABLED  # 10
        elif state is DriveState.OPERATION_ENABLED:
            if disable_voltage:
                self.state = DriveState.SWITCH_ON_DISABLED  # 9
            elif quick_stop:
                self.state = DriveState.QUICK_STOP_ACTIVE  # 11
            elif shutdown:
                self.state = DriveState.READY_TO_SWITCH_ON  # 8
            elif switch_on:
                self.state = DriveState.SWITCHED_ON  # 5
        elif state is DriveState.QUICK_STOP_ACTIVE:
            if disable_voltage:
                self.state = DriveState.SWITCH_ON_DISABLED  # 12
            elif enable and self.quick_stop_option in (5, 6, 7, 8) and self.velocity_cps == 0.0:
                self.state = DriveState.OPERATION_ENABLED  # 16
        return self.state

    def write_target_velocity(self, velocity_cps: int) -> None:
        self.target_velocity_cps = int(velocity_cps)

    def master_heartbeat(self) -> None:
        """A heartbeat of the watched master arrived."""
        self._since_master_beat_s = 0.0

    def fault(self, reason: str) -> None:
        """Enter the fault reaction (quick stop ramp, then FAULT)."""
        if self.state not in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            self.state = DriveState.FAULT_REACTION_ACTIVE
            self.fault_reason = reason

    # --- time ---------------------------------------------------------------------------------
    def step(self, dt_s: float, watch_dt_s: float | None = None) -> None:
        """Advance the drive by dt_s seconds: heartbeat watch, velocity ramp, encoder.

        watch_dt_s (default dt_s) advances the master heartbeat watch alone: the lockstep simulator
        passes wall time there, so a simulated second that takes longer or shorter than a real one
        neither faults a live master nor hides a dead one."""
        watch = dt_s if watch_dt_s is None else watch_dt_s
        if self._since_master_beat_s is not None and watch > 0.0:
            self._since_master_beat_s += watch
            if self.heartbeat_consumer_s > 0.0 and self._since_master_beat_s > self.heartbeat_consumer_s:
                if self.state not in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                    self.fault("master heartbeat lost")
                self._since_master_beat_s = None  # re-armed by the next beat
        if dt_s <= 0.0:
            return
        self.time_s += dt_s
        if self.state is DriveState.OPERATION_ENABLED and self.mode_of_operation == cia402.PROFILE_VELOCITY_MODE \
                and not self.controlword & cia402.CW_HALT:
            target = max(-self.max_velocity_cps, min(self.max_velocity_cps, float(self.target_velocity_cps)))
            speeding_up = abs(target) > abs(self.velocity_cps) and target * self.velocity_cps >= 0.0
            rate = self.profile_acceleration_cps2 if speeding_up else self.profile_deceleration_cps2
        elif self.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
            target, rate = 0.0, self.quick_stop_deceleration_cps2
        else:
            target, rate = 0.0, self.profile_deceleration_cps2
        v0 = self.velocity_cps
        dv = target - v0
        max_dv = rate * dt_s
        if abs(dv) <= max_dv:
            # reach the target within the step: integrate the ramp part and the constant part
            t_ramp = abs(dv) / rate if rate > 0 else 0.0
            self.position_counts += 0.5 * (v0 + target) * t_ramp + target * (dt_s - t_ramp)
            self.velocity_cps = target
        else:
            v1 = v0 + math.copysign(max_dv, dv)
            self.position_counts += 0.5 * (v0 + v1) * dt_s
            self.velocity_cps = v1
        if self.state is DriveState.FAULT_REACTION_ACTIVE and self.velocity_cps == 0.0:
            self.state = DriveState.FAULT  # transition 14

    # --- outputs --------------------------------------------------------------------------------
    @property
    def statusword(self) -> int:
        word = cia402.STATE_BITS[self.state] | cia402.SW_REMOTE
        if self.state not in (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON,
                              DriveState.FAULT):
            word |= cia402.SW_VOLTAGE_ENABLED
        if self.state is DriveState.SWITCH_ON_DISABLED:
            word |= cia402.SW_QUICK_STOP  # not quick stopping (bit is "don't care" there, set it)
        if self.velocity_cps == 0.0:
            word |= cia402.SW_SPEED_ZERO
        if self.state is DriveState.OPERATION_ENABLED and self.velocity_cps == float(self.target_velocity_cps):
            word |= cia402.SW_TARGET_REACHED
        return word

    @property
    def position_actual(self) -> int:
        """Encoder position as the drive reports it in 0x6064 (int32, wraps)."""
        return _wrap_int32(int(math.floor(self.position_counts)))

    @property
    def velocity_actual(self) -> int:
        return int(round(self.velocity_cps))


class DriveEmulator:
    """The CAN shell around a DriveModel: one canopen LocalNode on a shared canopen Network.

    `start_thread=True` runs a loop that steps the model on the monotonic clock (real-time sim);
    with False the simulator calls `step(dt_s)` itself (lockstep). TPDOs go out on SYNC reception
    while NMT is OPERATIONAL; the heartbeat (0x1017 period, written by the master) is produced
    from `step`, so a stalled emulator also stops beating.
    """

    def __init__(self, network: canopen.Network, node_id: int, model: DriveModel | None = None,
                 start_thread: bool = True, loop_period_s: float = 0.002):
        self.node_id = node_id
        self.model = model or DriveModel()
        self.network = network
        self.node = canopen.LocalNode(node_id, cia402.object_dictionary(node_id))
        # heartbeats come from step(), not from canopen's own periodic task
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_sdo_write)
        self.node.add_read_callback(self._on_sdo_read)
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)
        network.subscribe(0x80, self._on_sync)
        self._lock = threading.RLock()
        self._heartbeat_period_s = 0.0
        self._since_heartbeat_s = 0.0
        self._master_id: int | None = None
        self._rpdo_cobs: dict[int, tuple] = {}
        self._heartbeat_enabled = True
        self._stop = threading.Event()
        self.node.nmt.state = "RESET"  # boot-up message, INITIALISING
        self.node.nmt.state = "PRE-OPERATIONAL"
        self._thread = None
        if start_thread:
            self._loop_period_s = loop_period_s
            self._thread = threading.Thread(target=self._run, name=f"drive{node_id}", daemon=True)
            self._thread.start()

    # --- time -------------------------------------------------------------------------------
    def step(self, dt_s: float, wall_dt_s: float | None = None) -> None:
        """Advance the drive by dt_s; heartbeat production and the master watch by wall_dt_s
        (default dt_s; the lockstep simulator passes the wall time elapsed, and may pass dt_s=0
        while it waits, to keep the heartbeats going without moving)."""
        wall = dt_s if wall_dt_s is None else wall_dt_s
        with self._lock:
            self.model.step(dt_s, wall)
            if self._heartbeat_period_s > 0.0 and self._heartbeat_enabled:
                self._since_heartbeat_s += wall
                if self._since_heartbeat_s >= self._heartbeat_period_s:
                    self._since_heartbeat_s = 0.0
                    self._send(0x700 + self.node_id, bytes([self.node.nmt._state & 0x7F]))

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._loop_period_s):
            now = time.monotonic()
            self.step(now - last)
            last = now

    def suspend_heartbeat(self, suspended: bool = True) -> None:
        """Test hook: stop (or resume) producing the heartbeat while otherwise running."""
        self._heartbeat_enabled = not suspended

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        for cob in list(self._rpdo_cobs):
            self.network.unsubscribe(cob, self._on_rpdo)
        self.network.unsubscribe(0, self._on_nmt)
        self.network.unsubscribe(0x80, self._on_sync)
        if self._master_id is not None:
            self.network.unsubscribe(0x700 + self._master_id, self._on_master_heartbeat)

    # --- CAN callbacks (notifier thread) ----------------------------------------------------------
    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self.network.send_message(cob_id, data)
        except (can.CanError, RuntimeError) as exc:  # bus gone while shutting down
            logger.debug("drive %d send failed: %s", self.node_id, exc)

    def _on_nmt(self, can_id, data, timestamp) -> None:
        if len(data) >= 2 and data[1] in (0, self.node_id) and data[0] == 0x01:
            self._load_pdo_maps()

    def _load_pdo_maps(self) -> None:
        """Read the (possibly master-written) PDO communication and mapping objects on NMT start."""
        with self._lock:
            for cob in list(self._rpdo_cobs):
                self.network.unsubscribe(cob, self._on_rpdo)
            self._rpdo_cobs = {}
            self._tpdos = []
            for is_rx, base_com, base_map in ((True, 0x1400, 0x1600), (False, 0x1800, 0x1A00)):
                for n in range(4):
                    if base_com + n not in self.node.object_dictionary:
                        continue
                    cob = self._raw(base_com + n, 1)
                    if cob & (1 << 31):
                        continue
                    entries = [self._raw(base_map + n, s) for s in range(1, self._raw(base_map + n, 0) + 1)]
                    layout = [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries if e & 0xFF]
                    if is_rx:
                        self._rpdo_cobs[cob & 0x7FF] = tuple(layout)
                        self.network.subscribe(cob & 0x7FF, self._on_rpdo)
                    else:
                        self._tpdos.append((cob & 0x7FF, self._raw(base_com + n, 2), tuple(layout)))

    def _raw(self, index: int, subindex: int) -> int:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[subindex]
        return obj.decode_raw(self.node.get_data(index, subindex))

    def _on_rpdo(self, can_id, data, timestamp) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        layout = self._rpdo_cobs.get(can_id)
        if layout is None:
            return
        offset = 0
        with self._lock:
            for index, subindex, bits in layout:
                nbytes = bits // 8
                chunk = bytes(data[offset:offset + nbytes])
                offset += nbytes
                if len(chunk) < nbytes:
                    return
                self._apply(index, subindex, chunk)

    def _apply(self, index: int, subindex: int, data: bytes) -> None:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[subindex]
        value = obj.decode_raw(data)
        m = self.model
        if index == cia402.CONTROLWORD:
            m.write_controlword(value)
        elif index == cia402.TARGET_VELOCITY:
            m.write_target_velocity(value)
        elif index == cia402.MODES_OF_OPERATION:
            m.mode_of_operation = value
        elif index == cia402.PROFILE_ACCELERATION:
            m.profile_acceleration_cps2 = float(value)
        elif index == cia402.PROFILE_DECELERATION:
            m.profile_deceleration_cps2 = float(value)
        elif index == cia402.QUICK_STOP_DECELERATION:
            m.quick_stop_deceleration_cps2 = float(value)
        elif index == cia402.MAX_PROFILE_VELOCITY:
            m.max_velocity_cps = float(value)
        elif index == cia402.QUICK_STOP_OPTION_CODE:
            m.quick_stop_option = value
        elif index == cia402.PRODUCER_HEARTBEAT_TIME:
            self._heartbeat_period_s = value / 1000.0
        elif index == cia402.CONSUMER_HEARTBEAT_TIME and subindex == 1:
            master_id, time_ms = (value >> 16) & 0x7F, value & 0xFFFF
            if self._master_id is not None:
                self.network.unsubscribe(0x700 + self._master_id, self._on_master_heartbeat)
            self._master_id = master_id if time_ms else None
            m.heartbeat_consumer_s = time_ms / 1000.0
            if self._master_id is not None:
                self.network.subscribe(0x700 + self._master_id, self._on_master_heartbeat)

    def _on_sdo_write(self, index, subindex, od, data) -> None:
        with self._lock:
            self._apply(index, subindex, bytes(data))

    def _on_sdo_read(self, index, subindex, od):
        m = self.model
        with self._lock:
            if index == cia402.STATUSWORD:
                return m.statusword
            if index == cia402.POSITION_ACTUAL:
                return m.position_actual
            if index == cia402.VELOCITY_ACTUAL:
                return m.velocity_actual
            if index == cia402.MODES_OF_OPERATION_DISPLAY:
                return m.mode_of_operation
            if index == cia402.CONTROLWORD:
                return m.controlword
        return None

    def _on_master_heartbeat(self, can_id, data, timestamp) -> None:
        with self._lock:
            self.model.master_heartbeat()

    def _on_sync(self, can_id, data, timestamp) -> None:
        if self.node.nmt.state != "OPERATIONAL":
            return
        frames = []
        with self._lock:
            was_faulting = self.model.state is DriveState.FAULT_REACTION_ACTIVE
            for cob, _trans_type, layout in getattr(self, "_tpdos", ()):
                payload = b""
                for index, subindex, _bits in layout:
                    value = self._on_sdo_read(index, subindex, None)
                    obj = self.node.object_dictionary[index]
                    if not isinstance(obj, canopen.objectdictionary.ODVariable):
                        obj = obj[subindex]
                    payload += obj.encode_raw(value if value is not None else self._raw(index, subindex))
                frames.append((cob, payload))
            emcy = was_faulting and not getattr(self, "_emcy_sent", False)
            if emcy:
                self._emcy_sent = True
            if self.model.state is not DriveState.FAULT_REACTION_ACTIVE and self.model.state is not DriveState.FAULT:
                self._emcy_sent = False
        for cob, payload in frames:
            self._send(cob, payload)
        if emcy:
            self._send(0x80 + self.node_id, struct.pack("<HB5s", cia402.EMCY_HEARTBEAT, 0x11, b""))

    # --- observation for the simulator -------------------------------------------------------------
    @property
    def velocity_cps(self) -> float:
        with self._lock:
            return self.model.velocity_cps

    @property
    def state(self) -> DriveState:
        with self._lock:
            return self.model.state


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="drive_emulator",
        description="Emulated CiA 402 wheel drives (profile velocity mode) on a CAN bus; prints a "
                    "status line per drive on stdout every --print-period seconds.")
    parser.add_argument("--interface", default="udp_multicast", help="python-can interface (default udp_multicast)")
    parser.add_argument("--channel", default="239.74.163.2", help="python-can channel / multicast group")
    parser.add_argument("--port", type=int, default=43113, help="UDP port for udp_multicast")
    parser.add_argument("--node-id", type=int, action="append", help="CANopen node id (repeat for several)")
    parser.add_argument("--print-period", type=float, default=0.05, help="status print period in s (0: off)")
    args = parser.parse_args(argv)
    kwargs = {"port": args.port} if args.interface == "udp_multicast" else {}
    bus = can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.1
    network.connect()
    drives = [DriveEmulator(network, n) for n in (args.node_id or [1, 2])]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("ready", flush=True)
    try:
        while not stop.wait(args.print_period if args.print_period > 0 else 1.0):
            if args.print_period > 0:
                for d in drives:
                    m = d.model
                    print(f"node={d.node_id} t={time.monotonic():.4f} state={m.state.name} "
                          f"v={m.velocity_cps:.1f} p={m.position_counts:.1f}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        for d in drives:
            d.close()
        network.notifier.stop(2.0)
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
