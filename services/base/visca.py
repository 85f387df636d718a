"""VISCA pan-tilt client (the shell): VISCA over IP on UDP or VISCA on a serial line, and
`ViscaCamera`, which speaks the EVI-D31 command list through either.

The codec (packets, replies, angle units, VISCA over IP framing) is common/visca.py, shared with
the simulator's camera; its names are re-exported here for the base's code and tests.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from typing import BinaryIO, Callable, Protocol

from anchorbot.common.visca import *  # noqa: F403  (the codec's names, re-exported)
from anchorbot.common.visca import (
    EVI_D31,
    IP_COMMAND,
    IP_CONTROL,
    IP_CONTROL_REPLY,
    IP_INQUIRY,
    IP_REPLY,
    TERMINATOR,
    VISCA_IP_PORT,
    Ack,
    AddressReply,
    Completion,
    ErrorReply,
    PanTiltUnits,
    Reply,
    ViscaError,
    absolute_position,
    address_set,
    decode_ip,
    encode_ip,
    home,
    if_clear,
    pan_tilt_inquiry,
    parse_pan_tilt_position,
    parse_reply,
    stop,
)


# --- transports (shell) ---------------------------------------------------------------------------
class Transport(Protocol):
    def send(self, packet: bytes, inquiry: bool) -> None: ...

    def receive(self, timeout_s: float) -> bytes | None: ...

    def close(self) -> None: ...


class UdpTransport:
    """VISCA over IP on UDP: wraps packets in the 8-byte header, numbers them, drops stale replies."""

    def __init__(self, host: str, port: int = VISCA_IP_PORT):
        self.address = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.connect(self.address)
        self.sequence = 0

    def reset_sequence(self, timeout_s: float = 0.5) -> None:
        """Control command RESET (0x0200, payload 0x01): the camera restarts its sequence count."""
        self.sequence = 0
        self._sock.send(encode_ip(IP_CONTROL, 0, b"\x01"))
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            self._sock.settimeout(remaining)
            try:
                kind, _, _ = decode_ip(self._sock.recv(1024))
            except (socket.timeout, ViscaError):
                continue
            if kind == IP_CONTROL_REPLY:
                return
        raise ViscaError("no reply to VISCA over IP sequence reset")

    def send(self, packet: bytes, inquiry: bool) -> None:
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        self._sock.send(encode_ip(IP_INQUIRY if inquiry else IP_COMMAND, self.sequence, packet))

    def receive(self, timeout_s: float) -> bytes | None:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            self._sock.settimeout(remaining)
            try:
                datagram = self._sock.recv(1024)
            except socket.timeout:
                return None
            except ConnectionRefusedError as exc:
                raise ViscaError(f"camera at {self.address} refused (nothing listening)") from exc
            kind, sequence, payload = decode_ip(datagram)
            if kind == IP_REPLY and sequence == self.sequence:
                return payload
        return None

    def close(self) -> None:
        self._sock.close()


class SerialTransport:
    """Raw VISCA over a serial line (RS-232C, 9600 8N1 on the EVI-D31).

    `port` is any binary file-like object with read/write (an opened tty, a pty for tests, a
    pyserial Serial); `SerialTransport.open(path)` opens a device path with pyserial, which the
    project does not install: it raises a ViscaError saying so.
    """

    def __init__(self, port: BinaryIO):
        self._port = port
        self._buffer = bytearray()
        self._lock = threading.Lock()

    @classmethod
    def open(cls, path: str, baudrate: int = 9600) -> "SerialTransport":
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError as exc:
            raise ViscaError(
                f"serial VISCA on {path} needs pyserial, which is not installed in this environment; "
                "use SerialTransport(file_like_port) with an already configured tty, or the UDP "
                "transport") from exc
        return cls(serial.Serial(path, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=0.05))

    def send(self, packet: bytes, inquiry: bool) -> None:
        with self._lock:
            self._port.write(packet)
            flush = getattr(self._port, "flush", None)
            if flush:
                flush()

    def receive(self, timeout_s: float) -> bytes | None:
        deadline = time.monotonic() + timeout_s
        while True:
            end = self._buffer.find(TERMINATOR)
            if end >= 0:
                packet = bytes(self._buffer[:end + 1])
                del self._buffer[:end + 1]
                return packet
            if time.monotonic() >= deadline:
                return None
            chunk = self._read_some(deadline - time.monotonic())
            if chunk:
                self._buffer.extend(chunk)

    def _read_some(self, timeout_s: float) -> bytes:
        fileno = getattr(self._port, "fileno", None)
        if fileno is not None and not hasattr(self._port, "in_waiting"):
            import select
            ready, _, _ = select.select([fileno()], [], [], max(0.0, timeout_s))
            return os.read(fileno(), 64) if ready else b""
        return self._port.read(1) or b""  # pyserial: read honours its own timeout

    def close(self) -> None:
        self._port.close()


# --- client ---------------------------------------------------------------------------------------
class ViscaCamera:
    """VISCA client for one pan-tilt camera on a transport; angles in the robot's convention."""

    def __init__(self, transport: Transport, address: int = 1, units: PanTiltUnits = EVI_D31,
                 reply_timeout_s: float = 0.5, clock_ns: Callable[[], int] = time.time_ns):
        self.transport = transport
        self.address = address
        self.units = units
        self.reply_timeout_s = reply_timeout_s
        self._clock_ns = clock_ns

    def _command(self, packet: bytes, wait_completion: bool, timeout_s: float | None = None) -> Reply:
        self.transport.send(packet, inquiry=False)
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else self.reply_timeout_s)
        acked = False
        while (remaining := deadline - time.monotonic()) > 0:
            raw = self.transport.receive(remaining)
            if raw is None:
                break
            reply = parse_reply(raw)
            if isinstance(reply, ErrorReply):
                raise ViscaError(f"camera error 0x{reply.code:02X} for {packet.hex(' ')}")
            if isinstance(reply, Ack):
                acked = True
                if not wait_completion:
                    return reply
            elif isinstance(reply, (Completion, AddressReply)):
                return reply
        raise ViscaError(f"no {'completion' if acked else 'reply'} for {packet.hex(' ')}")

    def set_address(self) -> int:
        """AddressSet broadcast (serial daisy chain); returns the next free address."""
        reply = self._command(address_set(), wait_completion=True)
        return reply.next_address if isinstance(reply, AddressReply) else self.address + 1

    def clear(self) -> None:
        self._command(if_clear(), wait_completion=True)

    def home(self, wait_completion: bool = False, timeout_s: float = 10.0) -> None:
        self._command(home(self.address), wait_completion, timeout_s if wait_completion else None)

    def stop(self) -> None:
        self._command(stop(self.address), wait_completion=False)

    def move_to(self, pan_rad: float, tilt_rad: float, pan_speed: int | None = None, tilt_speed: int | None = None,
                wait_completion: bool = False, timeout_s: float = 10.0) -> tuple[int, int]:
        """AbsolutePosition to (pan_rad, tilt_rad), clamped to the camera's range; returns the units sent."""
        pan_units, tilt_units = self.units.pan_to_units(pan_rad), self.units.tilt_to_units(tilt_rad)
        packet = absolute_position(self.address, pan_units, tilt_units,
                                   pan_speed or self.units.pan_speed_max, tilt_speed or self.units.tilt_speed_max)
        self._command(packet, wait_completion, timeout_s if wait_completion else None)
        return pan_units, tilt_units

    def position(self) -> tuple[float, float, int]:
        """(pan_rad, tilt_rad, stamp_ns): Pan-tiltPosInq; the stamp is the midpoint of the exchange."""
        sent_ns = self._clock_ns()
        self.transport.send(pan_tilt_inquiry(self.address), inquiry=True)
        deadline = time.monotonic() + self.reply_timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            raw = self.transport.receive(remaining)
            if raw is None:
                break
            reply = parse_reply(raw)
            if isinstance(reply, ErrorReply):
                raise ViscaError(f"camera error 0x{reply.code:02X} for position inquiry")
            if isinstance(reply, Completion) and len(reply.data) == 8:
                pan_units, tilt_units = parse_pan_tilt_position(reply)
                stamp_ns = (sent_ns + self._clock_ns()) // 2
                return self.units.units_to_pan(pan_units), self.units.units_to_tilt(tilt_units), stamp_ns
            # a late completion of an earlier motion command: skip it
        raise ViscaError("no reply to pan-tilt position inquiry")

    def close(self) -> None:
        self.transport.close()
