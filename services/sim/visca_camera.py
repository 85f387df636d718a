"""The simulated pan-tilt camera: a VISCA device with finite pan and tilt speed, over VISCA over IP.

`PanTiltDevice` is pure: `handle(packet)` answers one VISCA packet, `step(dt_s)` moves the head
toward its target at the commanded speed and returns the completions that became due (a motion
command is ACKed at once and completed when the head arrives, as on the EVI-D31). A new motion
command replaces the running one (its completion is not sent). `ViscaCameraServer` is the UDP shell.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time

from anchorbot.common import visca
from anchorbot.common.visca import PanTiltUnits


class PanTiltDevice:
    """Pan-tilt head state in camera units (VISCA convention: pan positive right, tilt up)."""

    def __init__(self, address: int = 1, units: PanTiltUnits = visca.EVI_D31):
        self.address = address
        self.units = units
        self.pan_units = 0.0
        self.tilt_units = 0.0
        self._target: tuple[float, float] | None = None
        self._speeds_ups = (0.0, 0.0)  # units per second
        self._pending: object | None = None  # token for the completion of the running motion

    # --- robot-convention view for the renderer ----------------------------------------------
    @property
    def pan_rad(self) -> float:
        return math.radians(-self.pan_units / self.units.pan_units_per_deg)

    @property
    def tilt_rad(self) -> float:
        return math.radians(self.tilt_units / self.units.tilt_units_per_deg)

    @property
    def moving(self) -> bool:
        return self._target is not None

    def handle(self, packet: bytes, token: object = None) -> list[bytes]:
        """Replies to one packet; `token` comes back from step() with the motion's completion."""
        try:
            command = visca.parse_command(packet)
        except visca.ViscaError:
            return [visca.error(self.address, visca.ERR_SYNTAX)]
        if isinstance(command, visca.AddressSetCommand):
            self.address = command.address
            return [bytes((visca.BROADCAST, 0x30, command.address + 1, visca.TERMINATOR))]
        if isinstance(command, visca.IfClearCommand):
            return [bytes((visca.BROADCAST, 0x01, 0x00, 0x01, visca.TERMINATOR))]
        if getattr(command, "address", None) != self.address:
            return []
        if isinstance(command, visca.PanTiltInquiry):
            return [visca.pan_tilt_position_reply(self.address, round(self.pan_units), round(self.tilt_units))]
        if isinstance(command, visca.AbsolutePositionCommand):
            u = self.units
            if not (u.pan_min_units <= command.pan_units <= u.pan_max_units
                    and u.tilt_min_units <= command.tilt_units <= u.tilt_max_units):
                return [visca.error(self.address, visca.ERR_NOT_EXECUTABLE, 1)]
            self._start_motion((float(command.pan_units), float(command.tilt_units)),
                               command.pan_speed, command.tilt_speed, token)
            return [visca.ack(self.address, 1)]
        if isinstance(command, visca.HomeCommand):
            self._start_motion((0.0, 0.0), self.units.pan_speed_max, self.units.tilt_speed_max, token)
            return [visca.ack(self.address, 1)]
        if isinstance(command, visca.StopCommand):
            self._target = None
            self._pending = None
            return [visca.ack(self.address, 1), visca.completion(self.address, 1)]
        return [visca.error(self.address, visca.ERR_SYNTAX)]

    def _start_motion(self, target: tuple[float, float], pan_speed: int, tilt_speed: int, token: object) -> None:
        u = self.units
        pan_ups = math.degrees(u.pan_speed_radps(pan_speed)) * u.pan_units_per_deg
        tilt_ups = math.degrees(u.tilt_speed_radps(tilt_speed)) * u.tilt_units_per_deg
        self._target = target
        self._speeds_ups = (pan_ups, tilt_ups)
        self._pending = token if token is not None else object()

    def step(self, dt_s: float) -> list[tuple[object, bytes]]:
        """Move for dt_s seconds; returns [(token, completion packet)] of motions that finished."""
        if self._target is None or dt_s <= 0.0:
            return []
        pan_t, tilt_t = self._target
        pan_v, tilt_v = self._speeds_ups
        self.pan_units = _approach(self.pan_units, pan_t, pan_v * dt_s)
        self.tilt_units = _approach(self.tilt_units, tilt_t, tilt_v * dt_s)
        if self.pan_units == pan_t and self.tilt_units == tilt_t:
            token, self._pending, self._target = self._pending, None, None
            return [(token, visca.completion(self.address, 1))]
        return []


def _approach(value: float, target: float, max_step: float) -> float:
    if abs(target - value) <= max_step:
        return target
    return value + math.copysign(max_step, target - value)


class ViscaCameraServer:
    """VISCA over IP server on UDP for one PanTiltDevice; steps the device on the monotonic clock.

    `port=0` picks a free port (see `.port`). With `start_thread=False` the simulator calls
    `poll(dt_s)` itself (lockstep): it serves pending datagrams and steps the device by dt_s; with
    `serve_thread=True` besides, a thread answers datagrams as they arrive (the device's state
    of the moment; it moves only in poll), so a lockstep inquiry is not delayed to the next poll.
    """

    def __init__(self, device: PanTiltDevice | None = None, host: str = "127.0.0.1", port: int = visca.VISCA_IP_PORT,
                 start_thread: bool = True, loop_period_s: float = 0.005, serve_thread: bool = False):
        self.device = device or PanTiltDevice()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.host, self.port = self._sock.getsockname()
        self.datagrams = 0  # VISCA over IP datagrams served (the lockstep sim waits on a camera only once used)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if start_thread:
            self._loop_period_s = loop_period_s
            self._thread = threading.Thread(target=self._run, name="visca-camera", daemon=True)
            self._thread.start()
        elif serve_thread:
            self._thread = threading.Thread(target=self._serve_loop, name="visca-serve", daemon=True)
            self._thread.start()

    def serve(self) -> None:
        """Answer the datagrams waiting on the socket without moving the device."""
        with self._lock:
            while True:
                try:
                    datagram, peer = self._sock.recvfrom(1024)
                except (BlockingIOError, InterruptedError):
                    break
                self._serve(datagram, peer)

    def _serve_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], 0.1)
            except (OSError, ValueError):  # closed
                return
            if ready:
                try:
                    self.serve()
                except OSError:
                    return

    def poll(self, dt_s: float) -> None:
        with self._lock:
            while True:
                try:
                    datagram, peer = self._sock.recvfrom(1024)
                except (BlockingIOError, InterruptedError):
                    break
                self._serve(datagram, peer)
            for (peer, sequence), packet in self.device.step(dt_s):
                self._reply(peer, sequence, packet)

    def _serve(self, datagram: bytes, peer) -> None:
        try:
            kind, sequence, payload = visca.decode_ip(datagram)
        except visca.ViscaError:
            return
        self.datagrams += 1
        if kind == visca.IP_CONTROL:
            self._sock.sendto(visca.encode_ip(visca.IP_CONTROL_REPLY, sequence, b"\x01"), peer)
            return
        if kind not in (visca.IP_COMMAND, visca.IP_INQUIRY):
            return
        for packet in self.device.handle(payload, token=(peer, sequence)):
            self._reply(peer, sequence, packet)

    def _reply(self, peer, sequence: int, packet: bytes) -> None:
        try:
            self._sock.sendto(visca.encode_ip(visca.IP_REPLY, sequence, packet), peer)
        except OSError:
            pass

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._loop_period_s):
            now = time.monotonic()
            self.poll(now - last)
            last = now

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        self._sock.close()
