"""The sim service as a real `python -m anchorbot.services.sim` process over a real Zenoh session (realtime mode):
sensor rates and formats, wheels driven over CAN by the base's CANopen master, camera over VISCA."""
from __future__ import annotations

import math
import time
import uuid

import can
import cv2
import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common.transport import ZenohTransport
from anchorbot.services.base import visca
from anchorbot.services.base.odometry import DiffDriveOdometry
from anchorbot.services.base.wheel_drives import WheelDrives
from tests.sim_harness import (
    SAFETY,
    WHEEL,
    can_channel,
    free_tcp_port,
    free_udp_port,
    spawn,
    stop,
    subscribe,
    write_config,
)

pytestmark = [pytest.mark.timeout(30), pytest.mark.zenoh]


@pytest.fixture
def sim(tmp_path):
    """A realtime sim process with its own robot name, Zenoh port, CAN bus and VISCA port."""
    robot = f"t{uuid.uuid4().hex[:8]}"
    port = free_tcp_port()
    bus = can_channel()
    try:
        can.Bus(**bus).shutdown()
    except can.CanError as exc:
        pytest.skip(f"udp_multicast not usable here ({exc})")
    visca_port = free_udp_port()
    cfg = write_config(tmp_path / "sim.toml", robot, [f"tcp/127.0.0.1:{port}"], [], bus,
                       {"mode": "realtime", "visca_port": visca_port, "camera_rate_hz": 10.0})
    proc = spawn(["-m", "anchorbot.services.sim", "--config", str(cfg)], tmp_path / "sim.log")
    transport = ZenohTransport(connect=[f"tcp/127.0.0.1:{port}"])
    try:
        yield dict(robot=robot, transport=transport, can=bus, visca_port=visca_port, proc=proc,
                   log=tmp_path / "sim.log")
    finally:
        transport.close()
        rc = stop(proc)
        text = (tmp_path / "sim.log").read_text()
        assert rc == 0, text[-3000:]
        assert "Traceback" not in text, text[-3000:]


def test_publishes_scans_at_4_6_hz_jpeg_frames_of_the_configured_size_and_ground_truth(sim):
    t, robot = sim["transport"], sim["robot"]
    scans = subscribe(t, keys.LASER_SCAN, robot)
    images = subscribe(t, keys.CAMERA_IMAGE, robot)
    truth = subscribe(t, keys.GROUND_TRUTH, robot)
    ticks = subscribe(t, keys.SIM_CLOCK, robot)
    assert scans.wait(lambda xs: len(xs) >= 1, 15.0), sim["log"].read_text()[-2000:]
    t0 = time.monotonic()
    n0 = len(scans.snapshot())
    time.sleep(2.2)
    got = scans.snapshot()
    wall_rate = (len(got) - n0) / (time.monotonic() - t0)
    assert 3.5 <= wall_rate <= 5.8, wall_rate
    stamps = np.array([s.stamp_ns for s in got], dtype=np.int64)
    dt = np.diff(stamps) / 1e9
    assert np.allclose(dt, 1 / 4.6, atol=0.011), dt  # one world step of 10 ms
    assert abs(stamps[-1] - time.time_ns()) < 0.5e9  # realtime: stamps are wall time
    assert len(got[-1].ranges_m) == 361 and [s.seq for s in got] == list(range(got[0].seq, got[0].seq + len(got)))
    frames = images.snapshot()
    assert 12 <= len(frames) <= 35
    img = cv2.imdecode(np.frombuffer(frames[-1].jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (139, 189, 3) and (frames[-1].width_px, frames[-1].height_px) == (189, 139)
    tr = truth.snapshot()
    assert len(tr) >= 12 and {p.person_id for p in tr[-1].people} == {"P1", "P2"}
    assert len(ticks.snapshot()) > 100  # a tick every 10 ms step


def _wait_truth(truth, after_ns: int, timeout_s: float = 3.0):
    assert truth.wait(lambda xs: xs and xs[-1].stamp_ns > after_ns, timeout_s)
    return truth.snapshot()[-1]


def test_wheel_drives_over_can_move_the_robot_and_encoder_odometry_matches_the_ground_truth(sim):
    """0.2 m/s for 1 s through the base's CANopen master: the ground-truth robot moves 0.2 m (+-2.5 cm
    for the start/stop command timing through the loaded machine), and the master's encoder odometry
    agrees with the ground truth within 5 mm (both integrate the same drive positions)."""
    t, robot = sim["transport"], sim["robot"]
    truth = subscribe(t, keys.GROUND_TRUTH, robot)
    assert truth.wait(lambda xs: len(xs) >= 1, 15.0), sim["log"].read_text()[-2000:]
    bus = can.Bus(**sim["can"])
    drives = WheelDrives(bus, (1, 2), **WHEEL, **SAFETY)
    try:
        drives.enable(timeout_s=5.0)
        odo = DiffDriveOdometry(WHEEL["wheel_radius_m"], WHEEL["wheel_base_m"], WHEEL["counts_per_rev"])
        time.sleep(0.1)
        odo.update(*drives.read_encoders())
        start = _wait_truth(truth, time.time_ns())
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < 1.0:
            drives.set_velocity(0.2, 0.0)
            odo.update(*drives.read_encoders())
            time.sleep(0.02)
        drives.set_velocity(0.0, 0.0)
        end_by = time.monotonic() + 0.8
        while time.monotonic() < end_by:
            odo.update(*drives.read_encoders())
            time.sleep(0.02)
        pose = odo.update(*drives.read_encoders())
        end = _wait_truth(truth, time.time_ns())
    finally:
        drives.close()
        bus.shutdown()
    moved = math.hypot(end.robot_x_m - start.robot_x_m, end.robot_y_m - start.robot_y_m)
    assert moved == pytest.approx(0.2 * elapsed, abs=0.025)
    assert moved == pytest.approx(0.2, abs=0.03)
    c, s = math.cos(start.robot_yaw_rad), math.sin(start.robot_yaw_rad)
    dx, dy = end.robot_x_m - start.robot_x_m, end.robot_y_m - start.robot_y_m
    assert pose.x_m == pytest.approx(c * dx + s * dy, abs=0.005)
    assert pose.y_m == pytest.approx(-s * dx + c * dy, abs=0.005)
    assert pose.yaw_rad == pytest.approx(end.robot_yaw_rad - start.robot_yaw_rad, abs=math.radians(0.5))


def _frame(images, after_ns: int) -> np.ndarray:
    assert images.wait(lambda xs: xs and xs[-1].stamp_ns > after_ns, 3.0)
    msg = images.snapshot()[-1]
    return cv2.GaussianBlur(cv2.imdecode(np.frombuffer(msg.jpeg, np.uint8), cv2.IMREAD_COLOR), (5, 5), 0)


def test_visca_client_moves_the_simulated_camera_and_the_frames_change(sim):
    t, robot = sim["transport"], sim["robot"]
    images = subscribe(t, keys.CAMERA_IMAGE, robot)
    assert images.wait(lambda xs: len(xs) >= 2, 15.0), sim["log"].read_text()[-2000:]
    before = _frame(images, time.time_ns())
    same = _frame(images, time.time_ns())
    cam = visca.ViscaCamera(visca.UdpTransport("127.0.0.1", sim["visca_port"]), reply_timeout_s=1.0)
    try:
        cam.move_to(math.radians(40.0), math.radians(10.0), wait_completion=True, timeout_s=5.0)
        pan, tilt, _ = cam.position()
    finally:
        cam.close()
    after = _frame(images, time.time_ns())
    assert pan == pytest.approx(math.radians(40.0), abs=math.radians(0.5))
    assert tilt == pytest.approx(math.radians(10.0), abs=math.radians(0.5))
    noise = float(np.abs(same.astype(int) - before.astype(int)).mean())
    moved = float(np.abs(after.astype(int) - before.astype(int)).mean())
    assert moved > 5 * max(noise, 1.0), (noise, moved)


def test_the_masters_wheel_target_conversion_is_the_shared_one_and_settings_validate():
    """The base's master converts twists with common/differential_drive.py; config/sim.toml's [sim] loads
    (the lockstep sim itself no longer predicts the wheel targets: common/step_barrier.py)."""
    from pydantic import ValidationError

    from anchorbot.common.differential_drive import wheel_targets_cps
    from anchorbot.common.settings import load_settings
    from anchorbot.services.sim.service import SimSection, SimSettings

    s = load_settings(SimSettings).robot.geometry
    bus = can.Bus(interface="virtual", channel=f"conv-{uuid.uuid4().hex}")
    drives = WheelDrives(bus, tuple(s.node_ids), wheel_radius_m=s.wheel_radius_m, wheel_base_m=s.wheel_base_m,
                         counts_per_rev=s.counts_per_rev, max_wheel_speed_mps=s.max_wheel_speed_mps)
    try:
        for v, w in ((0.2, 0.0), (-0.3, 1.1), (1.4, 3.5), (0.0, -2.0)):
            left, right = drives.wheel_speeds_mps(v, w)
            want = (int(round(drives.mps_to_cps(left))), int(round(drives.mps_to_cps(right))))
            assert wheel_targets_cps(v, w, wheel_radius_m=s.wheel_radius_m, wheel_base_m=s.wheel_base_m,
                                     counts_per_rev=s.counts_per_rev, max_wheel_speed_mps=s.max_wheel_speed_mps) == want
    finally:
        drives.close()
        bus.shutdown()
    with pytest.raises(ValidationError, match="not one of"):
        SimSection(camera_width_px=200, camera_height_px=100)
    assert SimSection(camera_width_px=640, camera_height_px=480).camera_rate_hz == 10.0
    with pytest.raises(ValidationError):
        SimSection(camera_rate_hz=60.0)


def test_stamps_stay_wall_time_after_the_sim_process_stalls(sim):
    """A stalled realtime sim does not burst to catch up; its stamps must still be wall time (they
    fell behind for good before, and anchoring's stamp window then rejected every percept)."""
    import os
    import signal

    t, robot = sim["transport"], sim["robot"]
    scans = subscribe(t, keys.LASER_SCAN, robot)
    assert scans.wait(lambda xs: len(xs) >= 2, 15.0), sim["log"].read_text()[-2000:]
    os.kill(sim["proc"].pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)  # the stall itself (not a synchronisation)
    finally:
        os.kill(sim["proc"].pid, signal.SIGCONT)
    n = len(scans.snapshot())
    assert scans.wait(lambda xs: len(xs) >= n + 3, 15.0), sim["log"].read_text()[-2000:]
    last = scans.snapshot()[-1]
    assert abs(last.stamp_ns - time.time_ns()) < 1.0e9, (last.stamp_ns - time.time_ns()) / 1e9
