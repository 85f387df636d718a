"""VISCA pan-tilt protocol: the pure codec and VISCA over IP framing, shared by the base's client
(services/base/visca.py) and the simulator's camera (services/sim/visca_camera.py), as
common/cia402.py is for the wheel drives.

Packets are Sony VISCA (EVI-D30/D31 command list, the paper's camera): header 0x80 | address
(1..7; 0x88 broadcast), message, terminator 0xFF. Replies start with 0x80 | (address << 4)
(0x90 for camera 1). VISCA over IP wraps one packet in Sony's 8-byte header (payload type u16,
payload length u16, sequence number u32, big-endian) on UDP port 52381.

Angle conversion (EVI-D31 defaults, `PanTiltUnits`): pan 0xFC90..0x0370 (-880..+880) spans
-100..+100 deg, 8.8 units/deg; tilt 0xFED4..0x012C (-300..+300) spans -25..+25 deg, 12 units/deg.
VISCA pan is positive to the right, the robot's pan_rad (REP 103) is positive to the left, so
pan_units = -round(deg(pan_rad) * 8.8); tilt is positive up in both. Values outside the range are
clamped. Speeds: pan VV 0x01..0x18 is VV * 80/24 deg/s, tilt WW 0x01..0x14 is WW * 2.5 deg/s.

Pure: no sockets, no clock; `UdpTransport`, `SerialTransport` and `ViscaCamera` (the shell) live
in services/base/visca.py.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Union

TERMINATOR = 0xFF
BROADCAST = 0x88
VISCA_IP_PORT = 52381

# VISCA over IP payload types
IP_COMMAND = 0x0100
IP_INQUIRY = 0x0110
IP_REPLY = 0x0111
IP_DEVICE_SETTING = 0x0120
IP_CONTROL = 0x0200
IP_CONTROL_REPLY = 0x0201

# error codes (z0 6y EE FF)
ERR_MESSAGE_LENGTH = 0x01
ERR_SYNTAX = 0x02
ERR_BUFFER_FULL = 0x03
ERR_CANCELED = 0x04
ERR_NO_SOCKET = 0x05
ERR_NOT_EXECUTABLE = 0x41

PAN_SPEED_MAX = 0x18
TILT_SPEED_MAX = 0x14


class ViscaError(Exception):
    """A malformed VISCA packet, an error reply from the camera, or a transport failure."""


# --- angle conversion -----------------------------------------------------------------------------
@dataclass(frozen=True)
class PanTiltUnits:
    """The camera's position units and limits (defaults: Sony EVI-D30/D31)."""

    pan_units_per_deg: float = 8.8
    tilt_units_per_deg: float = 12.0
    pan_min_units: int = -880
    pan_max_units: int = 880
    tilt_min_units: int = -300
    tilt_max_units: int = 300
    pan_deg_per_s_per_step: float = 80.0 / 24.0
    tilt_deg_per_s_per_step: float = 2.5
    pan_speed_max: int = PAN_SPEED_MAX
    tilt_speed_max: int = TILT_SPEED_MAX

    def pan_to_units(self, pan_rad: float) -> int:
        """Robot pan (positive left) to VISCA pan units (positive right), clamped."""
        units = -round(math.degrees(pan_rad) * self.pan_units_per_deg)
        return max(self.pan_min_units, min(self.pan_max_units, units))

    def tilt_to_units(self, tilt_rad: float) -> int:
        units = round(math.degrees(tilt_rad) * self.tilt_units_per_deg)
        return max(self.tilt_min_units, min(self.tilt_max_units, units))

    def units_to_pan(self, pan_units: int) -> float:
        return math.radians(-pan_units / self.pan_units_per_deg)

    def units_to_tilt(self, tilt_units: int) -> float:
        return math.radians(tilt_units / self.tilt_units_per_deg)

    def pan_speed_radps(self, step: int) -> float:
        return math.radians(max(1, min(self.pan_speed_max, step)) * self.pan_deg_per_s_per_step)

    def tilt_speed_radps(self, step: int) -> float:
        return math.radians(max(1, min(self.tilt_speed_max, step)) * self.tilt_deg_per_s_per_step)


EVI_D31 = PanTiltUnits()


# --- nibbles --------------------------------------------------------------------------------------
def encode_nibbles(value: int, count: int = 4) -> bytes:
    """A signed value as `count` nibbles 0p 0p 0p 0p, most significant first (two's complement)."""
    bits = 4 * count
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ViscaError(f"value {value} does not fit {count} nibbles")
    raw = value & ((1 << bits) - 1)
    return bytes((raw >> (4 * (count - 1 - i))) & 0x0F for i in range(count))


def decode_nibbles(data: bytes, signed: bool = True) -> int:
    raw = 0
    for b in data:
        if b & 0xF0:
            raise ViscaError(f"nibble byte 0x{b:02X} has high bits set")
        raw = (raw << 4) | b
    bits = 4 * len(data)
    if signed and raw & (1 << (bits - 1)):
        raw -= 1 << bits
    return raw


def _header(address: int) -> int:
    if not 1 <= address <= 7:
        raise ViscaError(f"camera address {address} outside 1..7")
    return 0x80 | address


# --- commands (controller -> camera) --------------------------------------------------------------
def absolute_position(address: int, pan_units: int, tilt_units: int,
                      pan_speed: int = PAN_SPEED_MAX, tilt_speed: int = TILT_SPEED_MAX) -> bytes:
    """Pan-tiltDrive AbsolutePosition: 8x 01 06 02 VV WW 0Y 0Y 0Y 0Y 0Z 0Z 0Z 0Z FF."""
    if not 1 <= pan_speed <= 0x7F or not 1 <= tilt_speed <= 0x7F:
        raise ViscaError(f"speeds {pan_speed}, {tilt_speed} outside 1..0x7F")
    return (bytes((_header(address), 0x01, 0x06, 0x02, pan_speed, tilt_speed))
            + encode_nibbles(pan_units) + encode_nibbles(tilt_units) + bytes((TERMINATOR,)))


def home(address: int) -> bytes:
    """Pan-tiltDrive Home: 8x 01 06 04 FF."""
    return bytes((_header(address), 0x01, 0x06, 0x04, TERMINATOR))


def stop(address: int, pan_speed: int = PAN_SPEED_MAX, tilt_speed: int = TILT_SPEED_MAX) -> bytes:
    """Pan-tiltDrive Stop: 8x 01 06 01 VV WW 03 03 FF."""
    return bytes((_header(address), 0x01, 0x06, 0x01, pan_speed, tilt_speed, 0x03, 0x03, TERMINATOR))


def pan_tilt_inquiry(address: int) -> bytes:
    """Pan-tiltPosInq: 8x 09 06 12 FF."""
    return bytes((_header(address), 0x09, 0x06, 0x12, TERMINATOR))


def address_set() -> bytes:
    """AddressSet broadcast: 88 30 01 FF (the first camera takes address 1)."""
    return bytes((BROADCAST, 0x30, 0x01, TERMINATOR))


def if_clear() -> bytes:
    """IF_Clear broadcast: 88 01 00 01 FF."""
    return bytes((BROADCAST, 0x01, 0x00, 0x01, TERMINATOR))


# --- replies (camera -> controller) ---------------------------------------------------------------
def _reply_header(address: int) -> int:
    return 0x80 | ((address & 0x07) << 4)


def ack(address: int, socket_no: int = 1) -> bytes:
    return bytes((_reply_header(address), 0x40 | (socket_no & 0x0F), TERMINATOR))


def completion(address: int, socket_no: int = 1, data: bytes = b"") -> bytes:
    return bytes((_reply_header(address), 0x50 | (socket_no & 0x0F))) + data + bytes((TERMINATOR,))


def error(address: int, code: int, socket_no: int = 0) -> bytes:
    return bytes((_reply_header(address), 0x60 | (socket_no & 0x0F), code, TERMINATOR))


def pan_tilt_position_reply(address: int, pan_units: int, tilt_units: int) -> bytes:
    """Reply to Pan-tiltPosInq: y0 50 0p 0p 0p 0p 0t 0t 0t 0t FF."""
    return completion(address, 0, encode_nibbles(pan_units) + encode_nibbles(tilt_units))


@dataclass(frozen=True)
class Ack:
    address: int
    socket_no: int


@dataclass(frozen=True)
class Completion:
    address: int
    socket_no: int
    data: bytes = b""


@dataclass(frozen=True)
class ErrorReply:
    address: int
    socket_no: int
    code: int


@dataclass(frozen=True)
class AddressReply:
    """88 30 0w FF: the address set broadcast as it leaves the last camera (w = next address)."""

    next_address: int


Reply = Union[Ack, Completion, ErrorReply, AddressReply]


def _check_packet(packet: bytes) -> None:
    if len(packet) < 3 or packet[-1] != TERMINATOR or TERMINATOR in packet[:-1]:
        raise ViscaError(f"malformed VISCA packet {packet.hex(' ')}")
    if len(packet) > 16:
        raise ViscaError(f"VISCA packet longer than 16 bytes: {packet.hex(' ')}")


def parse_reply(packet: bytes) -> Reply:
    """Decode a camera reply (ACK, Completion with optional data, Error, address set)."""
    _check_packet(packet)
    head, kind = packet[0], packet[1]
    if head == BROADCAST and kind == 0x30 and len(packet) == 4:
        return AddressReply(packet[2])
    if head & 0x8F != 0x80:
        raise ViscaError(f"not a reply header: 0x{head:02X}")
    address = (head >> 4) & 0x07
    socket_no = kind & 0x0F
    if kind & 0xF0 == 0x40 and len(packet) == 3:
        return Ack(address, socket_no)
    if kind & 0xF0 == 0x50:
        return Completion(address, socket_no, bytes(packet[2:-1]))
    if kind & 0xF0 == 0x60 and len(packet) == 4:
        return ErrorReply(address, socket_no, packet[2])
    raise ViscaError(f"unknown reply {packet.hex(' ')}")


def parse_pan_tilt_position(reply: Reply) -> tuple[int, int]:
    """(pan_units, tilt_units) from the Completion answering Pan-tiltPosInq."""
    if not isinstance(reply, Completion) or len(reply.data) != 8:
        raise ViscaError(f"not a pan-tilt position reply: {reply}")
    return decode_nibbles(reply.data[:4]), decode_nibbles(reply.data[4:])


# --- command decoding (camera side) ---------------------------------------------------------------
@dataclass(frozen=True)
class AbsolutePositionCommand:
    address: int
    pan_speed: int
    tilt_speed: int
    pan_units: int
    tilt_units: int


@dataclass(frozen=True)
class HomeCommand:
    address: int


@dataclass(frozen=True)
class StopCommand:
    address: int


@dataclass(frozen=True)
class PanTiltInquiry:
    address: int


@dataclass(frozen=True)
class AddressSetCommand:
    address: int  # the address the receiving camera takes


@dataclass(frozen=True)
class IfClearCommand:
    pass


@dataclass(frozen=True)
class UnknownCommand:
    address: int
    packet: bytes


Command = Union[AbsolutePositionCommand, HomeCommand, StopCommand, PanTiltInquiry, AddressSetCommand,
                IfClearCommand, UnknownCommand]


def parse_command(packet: bytes) -> Command:
    """Decode a controller packet into one of the commands the simulated camera implements."""
    _check_packet(packet)
    head = packet[0]
    if head == BROADCAST:
        if packet[1:] == bytes((0x30, 0x01, TERMINATOR)) or (len(packet) == 4 and packet[1] == 0x30):
            return AddressSetCommand(packet[2])
        if packet[1:] == bytes((0x01, 0x00, 0x01, TERMINATOR)):
            return IfClearCommand()
        return UnknownCommand(0, bytes(packet))
    if head & 0xF8 != 0x80 or head == 0x80:
        raise ViscaError(f"not a command header: 0x{head:02X}")
    address = head & 0x07
    body = packet[1:-1]
    if body[:3] == b"\x01\x06\x02" and len(body) == 13:
        return AbsolutePositionCommand(address, body[3], body[4], decode_nibbles(body[5:9]),
                                       decode_nibbles(body[9:13]))
    if body == b"\x01\x06\x04":
        return HomeCommand(address)
    if body[:3] == b"\x01\x06\x01" and len(body) == 7 and body[5:7] == b"\x03\x03":
        return StopCommand(address)
    if body == b"\x09\x06\x12":
        return PanTiltInquiry(address)
    return UnknownCommand(address, bytes(packet))


# --- VISCA over IP --------------------------------------------------------------------------------
_IP_HEADER = struct.Struct(">HHI")


def encode_ip(payload_type: int, sequence: int, payload: bytes) -> bytes:
    """Sony VISCA over IP datagram: type u16, length u16, sequence u32 (big-endian), payload."""
    return _IP_HEADER.pack(payload_type, len(payload), sequence & 0xFFFFFFFF) + payload


def decode_ip(datagram: bytes) -> tuple[int, int, bytes]:
    """(payload_type, sequence, payload) of a VISCA over IP datagram."""
    if len(datagram) < _IP_HEADER.size:
        raise ViscaError(f"VISCA over IP datagram shorter than its header: {len(datagram)} bytes")
    payload_type, length, sequence = _IP_HEADER.unpack_from(datagram)
    payload = datagram[_IP_HEADER.size:]
    if len(payload) != length:
        raise ViscaError(f"VISCA over IP length {length} but {len(payload)} payload bytes")
    return payload_type, sequence, bytes(payload)
