"""Per-machine configuration: every zenoh json5 loads in zenoh 1.x with the settings the deployment
relies on, and the robot TOMLs validate with each service's settings class."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from anchorbot.common.settings import RobotSettings, load_settings
from anchorbot.common.transport import zenoh_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
zenoh = pytest.importorskip("zenoh")


def get(config, key):
    return json.loads(config.get_json(key))


def _lease_ok(c) -> None:
    lease, keep_alive = get(c, "transport/link/tx/lease"), get(c, "transport/link/tx/keep_alive")
    assert 1000 <= lease <= 2000 and lease / keep_alive <= 500  # loss seen within 1-2 s


def _common(c) -> None:
    assert get(c, "scouting/multicast/enabled") is False
    assert get(c, "timestamping/enabled") == {"router": True, "peer": True, "client": True}
    _lease_ok(c)


@pytest.mark.parametrize("machine", ["pc1", "pc2"])
def test_router_files(machine):
    c = zenoh.Config.from_file(str(CONFIG / f"zenoh-router-{machine}.json5"))
    assert get(c, "mode") == "router"
    assert get(c, "scouting/gossip/enabled") is False  # no learned back-links: one link between the machines
    # 7447 for clients (usrpwd); pc1 also 7448, mutual TLS, for pc2's router only
    assert get(c, "listen/endpoints") == ["tcp/0.0.0.0:7447"] + (["tls/0.0.0.0:7448"] if machine == "pc1" else [])
    assert get(c, "transport/unicast/open_timeout") <= 1000  # a lost SYN is retried after 1 s, not 3-7
    _common(c)


def test_only_pc2s_router_connects_to_pc1s():
    pc1 = zenoh.Config.from_file(str(CONFIG / "zenoh-router-pc1.json5"))
    pc2 = zenoh.Config.from_file(str(CONFIG / "zenoh-router-pc2.json5"))
    assert get(pc1, "connect/endpoints") == []
    assert get(pc2, "connect/endpoints") == ["tls/10.77.0.1:7448"]
    assert get(pc2, "connect/timeout_ms") == -1 and get(pc2, "connect/retry")["period_max_ms"] <= 1000


@pytest.mark.parametrize("machine", ["pc1", "pc2"])
def test_services_are_clients_of_the_local_router(machine):
    c = zenoh.Config.from_file(str(CONFIG / f"zenoh-{machine}.json5"))
    assert get(c, "mode") == "client"
    assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"] and get(c, "listen/endpoints") == []
    _common(c)


def test_sim_file():
    c = zenoh.Config.from_file(str(CONFIG / "zenoh-sim.json5"))
    assert get(c, "mode") == "peer"
    _common(c)


def test_dashboard_is_a_client_of_pc1():
    c = zenoh.Config.from_file(str(CONFIG / "zenoh-dashboard.json5"))
    assert get(c, "mode") == "client"
    assert get(c, "connect/endpoints") == ["tcp/10.77.0.1:7447"]
    assert get(c, "scouting/multicast/enabled") is False


@pytest.mark.parametrize("machine", ["pc1", "pc2"])
def test_robot_settings_load_and_build_a_zenoh_config(machine, monkeypatch):
    monkeypatch.chdir(ROOT)  # [zenoh].config_file is relative to the working directory
    s = load_settings(RobotSettings, CONFIG / f"robot-{machine}.toml", env={})
    assert s.robot.name == "peoplebot" and s.zenoh.mode == "client"
    c = zenoh_config(s.zenoh.mode, s.zenoh.listen, s.zenoh.connect, s.zenoh.multicast_scouting,
                     s.zenoh.config_file, s.zenoh.listen_exit_on_failure)
    assert get(c, "transport/link/tx/lease") == 1000
    assert get(c, "mode") == "client" and get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_pc1_settings_for_base_and_anchoring():
    from anchorbot.services.anchoring.__main__ import AnchoringSettings
    from anchorbot.services.base.service import BaseSettings
    base = load_settings(BaseSettings, CONFIG / "robot-pc1.toml", env={}).base
    if not hasattr(base, "can"):
        pytest.skip("the base service's [base.can] section has not landed")
    assert (base.can.interface, base.can.channel) == ("socketcan", "can0")
    assert base.ptz.serial_device == "/dev/ttyS0"
    assert load_settings(AnchoringSettings, CONFIG / "robot-pc1.toml", env={}).anchoring.idle_step_s == 0.5


def test_pc2_settings_for_vision():
    try:
        from anchorbot.services.vision.service import VisionSection
    except ImportError as exc:
        pytest.skip(f"the vision service has not landed: {exc}")
    from anchorbot.common.settings import service_settings
    vision = load_settings(service_settings("vision", VisionSection), CONFIG / "robot-pc2.toml", env={}).vision
    assert (vision.source, vision.device) == ("v4l2", "/dev/video0")
