"""The clock is given at build time (issue 13 item 2): with [runtime].clock = "sim" every part of a
service stamps with the same BusClock from the start, and a service built on another clock does not
start; run_service used to swap service.clock after build, which vision's camera reader missed
(frames from a camera or a file got wall-clock stamps among sim-time percepts)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from anchorbot.common import keys, service_main
from anchorbot.common.clock import BusClock, SystemClock
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryTransport


def _video(path: Path) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    assert vw.isOpened()
    for k in range(3):
        vw.write(np.full((48, 64, 3), 40 * k, np.uint8))
    vw.release()
    return path


def test_vision_reads_its_camera_on_the_service_clock(tmp_path):
    from anchorbot.services.vision.service import VisionSettings, build_service

    cfg = tmp_path / "vision.toml"
    cfg.write_text(f'[runtime]\nclock = "sim"\n[vision]\nidentities_file = "{tmp_path / "people.npz"}"\n')
    settings = load_settings(VisionSettings, cfg, env={})
    service = build_service(settings, MemoryTransport(), source="file", path=str(_video(tmp_path / "v.avi")))
    assert isinstance(service.clock, BusClock)
    assert service.capture.clock is service.clock  # the frames' stamps: sim time, as every other stamp


def test_a_service_built_on_another_clock_than_the_settings_say_does_not_start(monkeypatch, capsys):
    monkeypatch.setattr(service_main.ZenohTransport, "from_settings", staticmethod(lambda z: MemoryTransport()))
    monkeypatch.setenv("ANCHORBOT_RUNTIME__CLOCK", "sim")
    from anchorbot.services.anchoring.__main__ import AnchoringSettings

    def build(settings, transport, args):
        service = Service(ServiceSpec("anchoring", outputs=[keys.PERSON_ANCHORS]), transport, "t",
                          clock=SystemClock())
        service.stop()  # were it run, it would return at once
        return service

    code = service_main.run_service(service_main.service_parser("anchorbot anchoring", "test"), AnchoringSettings,
                                    build, [])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("anchorbot anchoring: [runtime].clock = \"sim\" but service 'anchoring' was built on "
                          "SystemClock") and "\n" not in err
