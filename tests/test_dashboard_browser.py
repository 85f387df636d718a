"""The dashboard page in headless Chromium (Debian's `chromium`): a screenshot shows the persons.

The page is served by the real server, fed with the test scene through the same decode path as
Zenoh samples; the screenshot's pixels are checked where the page must draw the robot and the two
persons (odom x to the right, y up, centred on the robot at data-px-per-m pixels per metre).
Skips when chromium is not installed (`apt-get install -y chromium`).
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.tools.ops.dashboard import PAGE, BusFeed, DashboardServer, RunningDashboard
from tests.dashboard_scene import PERSON_A, PERSON_B, ROBOT_POSE, T0, key_of, scene

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="headless browser test needs Debian's chromium "
                                "(apt-get install -y chromium); not installed")

# colours of tools/ops/dashboard_static/index.html, BGR
ROBOT_BGR = (0xFF, 0xC8, 0x00)   # #00c8ff
PERSON_BGR = (0xD6, 0x2B, 0xFF)  # #ff2bd6
AOI_BGR = (0x00, 0xB3, 0xFF)     # #ffb300


def screenshot(url: str, out: Path, tmp: Path) -> np.ndarray:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={tmp / 'profile'}",
           f"--screenshot={out}", "--window-size=1280,800", "--virtual-time-budget=5000", url]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.exists(), f"chromium wrote no screenshot (exit {proc.returncode}): {proc.stderr[-2000:]}"
    img = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == (800, 1280), None if img is None else img.shape
    return img


def mask(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 12) -> np.ndarray:
    return np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=2)


def blob_near(m: np.ndarray, x: float, y: float, r: int = 9) -> int:
    h, w = m.shape
    x0, y0 = int(round(x)), int(round(y))
    return int(m[max(0, y0 - r):min(h, y0 + r + 1), max(0, x0 - r):min(w, x0 + r + 1)].sum())


def test_screenshot_shows_the_robot_and_both_persons(tmp_path):
    robot = "sim"
    now = [T0]
    feed = BusFeed(robot, clock_ns=lambda: now[0])
    # 20 s of history at 2 Hz for the timeline: both persons on legs, #2's face grounded in the last 10 s
    for i in range(40):
        stamp = T0 - (40 - i) * 500_000_000
        persons = dict(scene(stamp))[keys.PERSON_ANCHORS]
        if i < 20:
            persons = persons.model_copy(update={"anchors": tuple(
                a.model_copy(update={"face_grounded": False}) for a in persons.anchors)})
        now[0] = stamp + 20_000_000
        feed.on_sample(keys.PERSON_ANCHORS.key(robot), encode(persons))
    now[0] = T0 + 20_000_000
    for topic, msg in scene(T0):
        feed.on_sample(key_of(robot, topic), encode(msg))
    now[0] = T0 + 50_000_000
    running = RunningDashboard(DashboardServer(feed, port=0))
    port = running.start()
    out = Path(__file__).resolve().parents[1] / "build" / "dashboard-screenshot.png"
    out.parent.mkdir(exist_ok=True)
    out.unlink(missing_ok=True)
    try:
        img = screenshot(f"http://127.0.0.1:{port}/", out, tmp_path)
    finally:
        running.stop()
    px_per_m = float(re.search(r'data-px-per-m="([0-9.]+)"', PAGE.read_text()).group(1))

    robot_m = mask(img, ROBOT_BGR)
    robot_m[:, 860:] = False  # the top-down view is the left column
    # the robot disc (radius 0.22 m) is the largest cyan blob (the legend has a small dot)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(robot_m.astype(np.uint8))
    assert n > 1, "no robot disc in the screenshot"
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    assert stats[biggest, cv2.CC_STAT_AREA] > 0.5 * np.pi * (0.22 * px_per_m) ** 2, "robot disc too small"
    rx, ry = (float(c) for c in cents[biggest])

    person = mask(img, PERSON_BGR)
    aoi = mask(img, AOI_BGR)
    ax = rx + (PERSON_A[0] - ROBOT_POSE[0]) * px_per_m
    ay = ry - (PERSON_A[1] - ROBOT_POSE[1]) * px_per_m
    bx = rx + (PERSON_B[0] - ROBOT_POSE[0]) * px_per_m
    by = ry - (PERSON_B[1] - ROBOT_POSE[1]) * px_per_m
    # a filled 7 px disc has ~150 pixels; allow for the heading stroke moving the robot centroid a little
    assert blob_near(person, ax, ay) > 80, f"person #1 marker not at ({ax:.0f}, {ay:.0f})"
    assert blob_near(aoi, bx, by) > 80, f"anchor of interest #2 marker not at ({bx:.0f}, {by:.0f})"
    assert blob_near(person, bx, by) < 10 and blob_near(aoi, ax, ay) < 10  # each in its own colour
    # the camera panel (right column) shows the JPEG: its skin-ish patch and the face box in #4f8cff
    face_box = mask(img, (0xFF, 0x8C, 0x4F), tol=20)
    assert face_box[:, 860:].sum() > 100, "no face box on the camera image"
    # the timeline (bottom left) has legs stripes over the last 20 s of its 60 s: a third of its width
    timeline = img[650:780, :848]
    legs_cols = mask(timeline, (0x84, 0xDC, 0x3D)).any(axis=0).sum()
    face_cols = mask(timeline, (0xFF, 0x8C, 0x4F)).any(axis=0).sum()
    axis_px = 848 - 10 - 110 - 6  # page: left margin 110, right margin 10, panel border
    assert 0.25 * axis_px < legs_cols < 0.42 * axis_px, legs_cols
    assert 0.1 * axis_px < face_cols < 0.25 * axis_px, face_cols
