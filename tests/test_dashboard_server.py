"""The dashboard server over a real Zenoh session: a test publisher, the page, /state.json and the
WebSocket push (snapshots with the persons, the camera JPEG, throttled)."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
import uuid

import pytest

from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.common.settings import PROJECT_ROOT
from anchorbot.common.transport import ZenohTransport
from anchorbot.tools.ops import dashboard
from anchorbot.tools.ops.dashboard import BusFeed, DashboardServer, RunningDashboard, attach
from tests.dashboard_scene import key_of, scene
from tests.net_support import free_port


class Publisher:
    """Publishes the test scene at `rate_hz` on a thread (fresh stamps), until stopped."""

    def __init__(self, transport: ZenohTransport, robot: str, rate_hz: float = 20.0):
        self.transport, self.robot, self.period = transport, robot, 1.0 / rate_hz
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.is_set():
            for topic, msg in scene(time.time_ns()):
                self.transport.publish(key_of(self.robot, topic), encode(msg))
            self.transport.publish(f"{keys.robot_prefix(self.robot)}/sensor/odom", b"garbage")
            self.sent += 1
            self.stop.wait(self.period)

    def __enter__(self) -> "Publisher":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(2.0)


@pytest.fixture()
def bus():
    """A peer (the robot side, holding a liveliness token) and the dashboard as a Zenoh client of it."""
    robot = f"dash{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot_side = ZenohTransport(mode="peer", listen=[endpoint])
    client = ZenohTransport(mode="client", connect=[endpoint])
    token = robot_side.declare_liveliness(keys.liveliness(robot, "anchoring"))
    feed = BusFeed(robot)
    attach(client, feed)
    yield robot, robot_side, client, feed
    token.close()
    client.close()
    robot_side.close()


@pytest.mark.zenoh
def test_websocket_pushes_snapshots_with_the_persons_and_the_image(bus):
    from websockets.sync.client import connect

    robot, robot_side, _client, feed = bus
    running = RunningDashboard(DashboardServer(feed, port=0, rate_hz=10.0, image_rate_hz=5.0))
    port = running.start()
    try:
        with Publisher(robot_side, robot, rate_hz=30.0):
            page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5)
            assert page.headers["Content-Type"].startswith("text/html")
            assert b"<canvas id=\"top\"" in page.read()
            with pytest.raises(urllib.error.HTTPError) as missing:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/nope", timeout=5)
            assert missing.value.code == 404
            snaps, images = [], []
            with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=5) as ws:
                t_first = None
                deadline = time.monotonic() + 8.0
                while time.monotonic() < deadline:
                    frame = ws.recv(timeout=3.0)
                    if isinstance(frame, bytes):
                        images.append(frame)
                        continue
                    snap = json.loads(frame)
                    if len(snap["persons"]) == 2:
                        t_first = t_first or time.monotonic()
                        snaps.append(snap)
                    if t_first is not None and time.monotonic() - t_first >= 2.0:
                        break
                elapsed = time.monotonic() - t_first
            state = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/state.json", timeout=5).read())
    finally:
        running.stop()
    assert snaps, "no snapshot with the two persons arrived"
    last = snaps[-1]
    assert last["robot"] == robot
    assert {p["id"] for p in last["persons"]} == {1, 2}
    assert [p["name"] for p in last["persons"] if p["interest"]] == ["Alice"]
    assert last["laser"] and len(last["laser"]["points"]) == 351
    assert last["face_boxes"]["boxes"][0]["name"] == "Alice"
    assert {s["name"]: s["alive"] for s in last["services"]}["anchoring"] is True
    assert last["rejected"].get("sensor/odom", 0) > 0  # the garbage payloads are counted, not shown
    assert last["rates_hz"]["anchor/persons"] > 5
    # throttled: ~10 snapshots/s and images at <= 5/s although the bus runs at 30 Hz
    rate = len(snaps) / elapsed
    assert 2 <= rate <= 13, rate  # the cap is the point; the floor only says pushing goes on
    assert images and images[0][:2] == b"\xff\xd8"
    assert len(images) <= 5 * elapsed + 3
    assert state["persons"] and len(state["persons"]) == 2


@pytest.mark.zenoh
def test_a_stalled_browser_does_not_back_up_the_feed(bus):
    """A client that never reads: Zenoh callbacks keep flowing and the server keeps building snapshots."""
    robot, robot_side, _client, feed = bus
    running = RunningDashboard(DashboardServer(feed, port=0, rate_hz=20.0, image_rate_hz=30.0))
    port = running.start()
    try:
        stalled = socket.create_connection(("127.0.0.1", port))
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
        with Publisher(robot_side, robot, rate_hz=50.0) as pub:
            time.sleep(2.5)
            built = running.server.stats["snapshots_built"]
            with feed.lock:
                odom_count = feed.view.counts["sensor/odom"]
        stalled.close()
    finally:
        running.stop()
    assert built >= 30  # ~50 in 2.5 s at 20 Hz: the builder never waited for the stalled client
    assert odom_count >= 0.6 * pub.sent  # the feed kept up with the publisher


def test_help_explains(capsys):
    with pytest.raises(SystemExit) as exc:
        dashboard.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--connect" in out and "read-only" in out.lower().replace("\n", " ")


def test_bad_rate_is_refused(capsys):
    assert dashboard.main(["--rate-hz", "0"]) == 2
    assert "--rate-hz" in capsys.readouterr().err


def test_an_idle_http_connection_does_not_hold_the_shutdown():
    running = RunningDashboard(DashboardServer(BusFeed("x"), port=0))
    port = running.start()
    idle = socket.create_connection(("127.0.0.1", port))
    try:
        idle.sendall(b"GET /nope HTTP/1.1\r\nHost: x\r\n\r\n")  # answered, then left open by the client
        assert idle.recv(100).startswith(b"HTTP/1.1 404")
        t0 = time.monotonic()
        running.stop()
        assert not running._thread.is_alive() and time.monotonic() - t0 < 4.0
    finally:
        idle.close()


def _state(port: int) -> dict:
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/state.json", timeout=5).read())


@pytest.mark.zenoh
def test_cli_waits_for_the_robot_and_follows_its_restart():
    """`python -m anchorbot.tools.ops.dashboard` as a Zenoh client started before the robot; the robot's peer then
    restarts on the same endpoint: the dashboard shows the persons both times."""
    robot = f"dash{uuid.uuid4().hex[:8]}"
    endpoint, http_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    proc = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.ops.dashboard", "--robot", robot, "--connect", endpoint,
                             "--port", str(http_port), "--wait-s", "20", "--duration", "30"],
                            cwd=PROJECT_ROOT, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "ANCHORBOT_CONFIG": str(PROJECT_ROOT / "config" / "sim.toml")})
    lines: list[str] = []
    retrying = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "retrying" in line:
                retrying.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        # the robot starts only once the dashboard has found nobody there (a fixed sleep was too short at load 25)
        assert retrying.wait(60), "".join(lines)
        assert proc.poll() is None, "".join(lines)
        for attempt in range(2):
            stamp_seen = None
            robot_side = ZenohTransport(mode="peer", listen=[endpoint])
            try:
                with Publisher(robot_side, robot, rate_hz=20.0):
                    deadline = time.monotonic() + 10.0
                    while time.monotonic() < deadline:
                        try:
                            state = _state(http_port)
                        except OSError:
                            state = None  # not serving yet
                        if state and len(state["persons"]) == 2 and state["pose"] and \
                                state["pose"]["stamp_ns"] > time.time_ns() - 1_000_000_000:
                            stamp_seen = state["pose"]["stamp_ns"]
                            break
                        time.sleep(0.2)
            finally:
                robot_side.close()
            assert stamp_seen, f"attempt {attempt}: no fresh persons on the dashboard"
            time.sleep(0.5)
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    reader.join(10)
    err = "".join(lines)
    assert "retrying" in err and "open http://127.0.0.1" in err, err
