"""VISCA codec round trips, angle/unit conversion properties, and client/simulated camera exchanges."""

from __future__ import annotations

import math
import os
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anchorbot.services.base import visca
from anchorbot.services.base.visca import EVI_D31
from anchorbot.services.sim.visca_camera import PanTiltDevice, ViscaCameraServer


def test_absolute_position_bytes_match_the_evi_d31_command_list():
    # pan -880 = 0xFC90 (full left), tilt +300 = 0x012C (full up), speeds 0x18 / 0x14
    packet = visca.absolute_position(1, -880, 300, 0x18, 0x14)
    assert packet.hex(" ") == "81 01 06 02 18 14 0f 0c 09 00 00 01 02 0c ff"
    assert visca.home(1).hex(" ") == "81 01 06 04 ff"
    assert visca.pan_tilt_inquiry(2).hex(" ") == "82 09 06 12 ff"
    assert visca.address_set().hex(" ") == "88 30 01 ff"


@given(address=st.integers(1, 7), pan=st.integers(-0x8000, 0x7FFF), tilt=st.integers(-0x8000, 0x7FFF),
       vv=st.integers(1, 0x18), ww=st.integers(1, 0x14))
def test_absolute_position_round_trip(address, pan, tilt, vv, ww):
    command = visca.parse_command(visca.absolute_position(address, pan, tilt, vv, ww))
    assert command == visca.AbsolutePositionCommand(address, vv, ww, pan, tilt)


@given(address=st.integers(1, 7), pan=st.integers(-0x8000, 0x7FFF), tilt=st.integers(-0x8000, 0x7FFF))
def test_position_reply_round_trip(address, pan, tilt):
    packet = visca.pan_tilt_position_reply(address, pan, tilt)
    assert packet[0] == 0x80 | (address << 4) and packet[1] == 0x50 and len(packet) == 11
    assert visca.parse_pan_tilt_position(visca.parse_reply(packet)) == (pan, tilt)


def test_reply_kinds_decode():
    assert visca.parse_reply(visca.ack(1, 2)) == visca.Ack(1, 2)
    assert visca.parse_reply(bytes.fromhex("9051ff")) == visca.Completion(1, 1, b"")
    assert visca.parse_reply(bytes.fromhex("906102ff")) == visca.ErrorReply(1, 1, visca.ERR_SYNTAX)
    assert visca.parse_reply(bytes.fromhex("883002ff")) == visca.AddressReply(2)
    for bad in (b"", b"\x90\x41", bytes.fromhex("90ff41ff"), bytes.fromhex("1041ff")):
        with pytest.raises(visca.ViscaError):
            visca.parse_reply(bad)


@given(payload_type=st.sampled_from([visca.IP_COMMAND, visca.IP_INQUIRY, visca.IP_REPLY]),
       sequence=st.integers(0, 0xFFFFFFFF), payload=st.binary(min_size=0, max_size=16))
def test_visca_over_ip_header_round_trip(payload_type, sequence, payload):
    datagram = visca.encode_ip(payload_type, sequence, payload)
    assert len(datagram) == 8 + len(payload)
    assert visca.decode_ip(datagram) == (payload_type, sequence, payload)
    with pytest.raises(visca.ViscaError):
        visca.decode_ip(datagram + b"\x00")


@settings(max_examples=300)
@given(pan_deg=st.floats(-100, 100), tilt_deg=st.floats(-25, 25))
def test_angle_to_units_round_trip_within_half_a_unit(pan_deg, tilt_deg):
    pan_units = EVI_D31.pan_to_units(math.radians(pan_deg))
    tilt_units = EVI_D31.tilt_to_units(math.radians(tilt_deg))
    assert -880 <= pan_units <= 880 and -300 <= tilt_units <= 300
    assert math.degrees(EVI_D31.units_to_pan(pan_units)) == pytest.approx(pan_deg, abs=0.5 / 8.8 + 1e-9)
    assert math.degrees(EVI_D31.units_to_tilt(tilt_units)) == pytest.approx(tilt_deg, abs=0.5 / 12 + 1e-9)


@given(pan_units=st.integers(-880, 880), tilt_units=st.integers(-300, 300))
def test_units_to_angle_to_units_is_identity(pan_units, tilt_units):
    assert EVI_D31.pan_to_units(EVI_D31.units_to_pan(pan_units)) == pan_units
    assert EVI_D31.tilt_to_units(EVI_D31.units_to_tilt(tilt_units)) == tilt_units


@given(a=st.floats(-math.pi, math.pi), b=st.floats(-math.pi, math.pi))
def test_pan_conversion_is_monotonic_clamped_and_left_is_negative_units(a, b):
    lo, hi = min(a, b), max(a, b)
    assert EVI_D31.pan_to_units(lo) >= EVI_D31.pan_to_units(hi)  # pan left (rad up) = VISCA negative
    assert EVI_D31.pan_to_units(math.radians(100)) == -880
    assert EVI_D31.tilt_to_units(math.radians(-40)) == -300


def test_device_moves_at_finite_speed_and_completes_on_arrival():
    device = PanTiltDevice()
    replies = device.handle(visca.absolute_position(1, 880, 0, 0x18, 0x14), token="t1")
    assert replies == [visca.ack(1, 1)]
    done = []
    for _ in range(100):  # 1.0 s at 10 ms: 80 deg/s -> 80 deg
        done += device.step(0.01)
    assert not done and device.moving
    assert math.degrees(-device.pan_rad) == pytest.approx(80.0, abs=0.1)
    for _ in range(30):
        done += device.step(0.01)
    assert done == [("t1", visca.completion(1, 1))]
    assert device.pan_units == 880.0


def test_udp_client_moves_the_simulated_camera_and_reads_back_its_position():
    server = ViscaCameraServer(port=0)
    camera = visca.ViscaCamera(visca.UdpTransport("127.0.0.1", server.port))
    try:
        camera.transport.reset_sequence()
        target_pan, target_tilt = math.radians(30.0), math.radians(-10.0)
        started = time.monotonic()
        camera.move_to(target_pan, target_tilt, wait_completion=True, timeout_s=3.0)
        elapsed = time.monotonic() - started
        pan, tilt, stamp_ns = camera.position()
        assert pan == pytest.approx(target_pan, abs=math.radians(0.12))
        assert tilt == pytest.approx(target_tilt, abs=math.radians(0.09))
        assert stamp_ns > 0
        # finite speed: 30 deg at 80 deg/s, 10 deg at 50 deg/s -> at least 0.375 s
        assert elapsed >= 0.35
        camera.move_to(0.0, 0.0)  # ACK only: the head moves back at finite speed from here
        pan_moving, _, _ = camera.position()
        # not yet home and not past the start (equal to either is a loaded machine's timing: the
        # read may come before the head moved or, after 0.4 s of starvation, when it is back)
        assert 0.0 <= pan_moving <= target_pan + 1e-9
        camera.home(wait_completion=True, timeout_s=3.0)
        assert camera.position()[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
        with pytest.raises(visca.ViscaError):  # camera rejects a raw position outside its range
            camera._command(visca.absolute_position(1, 2000, 0), wait_completion=False)
    finally:
        camera.close()
        server.close()


def test_serial_transport_over_a_pty_with_the_simulated_device():
    controller_fd, device_fd = os.openpty()
    device = PanTiltDevice()
    stop = threading.Event()

    def serve():  # the camera end of the serial line
        buffer = bytearray()
        last = time.monotonic()
        while not stop.is_set():
            import select
            ready, _, _ = select.select([device_fd], [], [], 0.005)
            if ready:
                buffer.extend(os.read(device_fd, 64))
            while (end := buffer.find(0xFF)) >= 0:
                packet, buffer[:] = bytes(buffer[:end + 1]), buffer[end + 1:]
                for reply in device.handle(packet):
                    os.write(device_fd, reply)
            now = time.monotonic()
            for _, packet in device.step(now - last):
                os.write(device_fd, packet)
            last = now

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    import tty
    tty.setraw(controller_fd)
    tty.setraw(device_fd)
    port = os.fdopen(controller_fd, "r+b", buffering=0)
    camera = visca.ViscaCamera(visca.SerialTransport(port))
    try:
        assert camera.set_address() == 2
        camera.move_to(math.radians(-5.0), math.radians(5.0), wait_completion=True, timeout_s=2.0)
        pan, tilt, _ = camera.position()
        assert math.degrees(pan) == pytest.approx(-5.0, abs=0.1)
        assert math.degrees(tilt) == pytest.approx(5.0, abs=0.1)
    finally:
        stop.set()
        thread.join(1.0)
        port.close()
        os.close(device_fd)


def test_serial_open_without_pyserial_says_so():
    try:
        import serial  # noqa: F401
        pytest.skip("pyserial is installed here")
    except ImportError:
        pass
    with pytest.raises(visca.ViscaError, match="pyserial"):
        visca.SerialTransport.open("/dev/ttyUSB0")
