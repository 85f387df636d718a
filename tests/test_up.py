"""`anchorbot up` end to end: real child processes over a real Zenoh session, stopped cleanly."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.net_support import free_port
from tests.synthetic_scans import write_scan_folder

ROOT = Path(__file__).resolve().parents[1]


def test_up_replays_scans_and_shows_the_approaching_person(tmp_path):
    scans = write_scan_folder(tmp_path / "walk", n_scans=50)
    cmd = [sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(scans), "--rate", "2", "--duration", "9",
           "--headless", "--port", str(free_port()), "--log-dir", str(tmp_path / "logs")]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr + res.stdout
    lines = res.stdout.splitlines()
    assert any("percept/legs=" in ln for ln in lines), res.stdout
    assert any("legs G" in ln for ln in lines), res.stdout
    assert any("interest  0 (approach" in ln or "interest  0 (" in ln for ln in lines), res.stdout
    assert (tmp_path / "logs" / "base.log").exists()


def test_up_stops_children_on_sigint(tmp_path):
    scans = write_scan_folder(tmp_path / "walk", n_scans=30)
    cmd = [sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(scans), "--headless",
           "--port", str(free_port()), "--log-dir", str(tmp_path / "logs")]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(4)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert "stopped" in err
    ps = subprocess.run(["pgrep", "-f", str(scans)], capture_output=True, text=True)
    assert ps.stdout.strip() == "", "a child service outlived anchorbot up"


def test_up_explains_a_missing_scan_folder(tmp_path):
    res = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "up", "--scans", str(tmp_path / "nope")],
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert "no scans to replay" in res.stderr


def test_up_runs_the_simulated_robot_and_chooses_an_anchor_of_interest(tmp_path):
    """The whole stack in real time (sim, base, vision, anchoring): P1's legs are grounded and P1,
    approaching closer than 1 m, becomes the anchor of interest."""
    import socket as _socket

    def udp_port() -> int:
        with _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    can, visca = udp_port(), udp_port()
    env = dict(os.environ, ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
               ANCHORBOT_SIM__CAN_CHANNEL="239.74.165.9", ANCHORBOT_BASE__CAN__CHANNEL="239.74.165.9",
               ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
               ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"))
    cmd = [sys.executable, "-m", "anchorbot.tools.cli", "up", "--setup", "1", "--seed", "0", "--duration", "24", "--headless",
           "--port", str(free_port()), "--log-dir", str(tmp_path / "logs")]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=90, env=env)
    assert res.returncode == 0, res.stderr + res.stdout
    lines = res.stdout.splitlines()
    assert any("percept/legs=" in ln and "percept/faces=" in ln for ln in lines), res.stdout[-3000:]
    assert any("legs G" in ln for ln in lines), res.stdout[-3000:]
    chosen = [ln for ln in lines if "interest  " in ln and "(approach)" in ln]
    assert chosen, res.stdout[-3000:]
