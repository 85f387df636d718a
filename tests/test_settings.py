"""Settings: TOML + ANCHORBOT_* environment overrides, validated with one readable message."""
from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field, ValidationError

from anchorbot.common.settings import (
    DEFAULT_CONFIG,
    RobotSettings,
    Section,
    SettingsError,
    config_path,
    load_settings,
    service_settings,
)


class DemoSection(Section):
    rate_hz: float = Field(10.0, gt=0.0)
    name: str = "demo"


DemoSettings = service_settings("base", DemoSection)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_defaults_and_file_values(tmp_path):
    p = write(tmp_path, '[robot]\nname = "r2"\n[zenoh]\nconnect = ["tcp/127.0.0.1:9"]\n[base]\nrate_hz = 5\n')
    s = load_settings(DemoSettings, p, env={})
    assert s.robot.name == "r2"
    assert s.zenoh.connect == ["tcp/127.0.0.1:9"] and s.zenoh.mode == "peer"
    assert s.zenoh.multicast_scouting is False
    assert s.base.rate_hz == 5.0 and s.base.name == "demo"
    assert s.runtime.health_period_s == 1.0


def test_env_overrides_file(tmp_path):
    p = write(tmp_path, '[robot]\nname = "r2"\n[base]\nrate_hz = 5\n')
    env = {"ANCHORBOT_ROBOT__NAME": "r3", "ANCHORBOT_BASE__RATE_HZ": "7.5",
           "ANCHORBOT_ZENOH__LISTEN": '["tcp/127.0.0.1:7000"]', "UNRELATED": "x"}
    s = load_settings(DemoSettings, p, env=env)
    assert (s.robot.name, s.base.rate_hz, s.zenoh.listen) == ("r3", 7.5, ["tcp/127.0.0.1:7000"])
    assert s.base.name == "demo"  # untouched keys keep the file's or default value


def test_wrong_value_names_field_value_and_file(tmp_path):
    p = write(tmp_path, '[base]\nrate_hz = -3\n')
    with pytest.raises(SettingsError) as e:
        load_settings(DemoSettings, p, env={})
    msg = str(e.value)
    assert "base.rate_hz" in msg and "-3" in msg and str(p) in msg and "greater than 0" in msg
    assert "\n" not in msg and "pydantic" not in msg.lower()


def test_wrong_value_from_environment_names_the_variable(tmp_path):
    p = write(tmp_path, '')
    with pytest.raises(SettingsError) as e:
        load_settings(DemoSettings, p, env={"ANCHORBOT_ZENOH__MODE": "router"})
    msg = str(e.value)
    assert "zenoh.mode" in msg and "'router'" in msg and "ANCHORBOT_ZENOH__MODE" in msg


def test_bad_robot_name(tmp_path):
    p = write(tmp_path, '[robot]\nname = "my robot"\n')
    with pytest.raises(SettingsError, match=r"robot\.name.*'my robot'"):
        load_settings(RobotSettings, p, env={})


def test_unknown_key_is_an_error(tmp_path):
    p = write(tmp_path, '[base]\nrate_hx = 5\n')
    with pytest.raises(SettingsError) as e:
        load_settings(DemoSettings, p, env={})
    msg = str(e.value)
    assert "Unknown setting 'base.rate_hx'" in msg and "rate_hz" in msg and str(p) in msg


def test_unknown_section_is_an_error_but_other_services_sections_are_ignored(tmp_path):
    p = write(tmp_path, '[vision]\nanything = 1\n[anchoring]\nx = 2\n')
    assert load_settings(DemoSettings, p, env={}).base.rate_hz == 10.0
    p = write(tmp_path, '[bsae]\nrate_hz = 5\n')
    with pytest.raises(SettingsError, match="Unknown setting 'bsae'"):
        load_settings(DemoSettings, p, env={})


def test_missing_file(tmp_path):
    with pytest.raises(SettingsError, match=r"nothere\.toml not found"):
        load_settings(DemoSettings, tmp_path / "nothere.toml", env={})


def test_invalid_toml(tmp_path):
    p = write(tmp_path, '[robot\nname = "x"\n')
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(DemoSettings, p, env={})


def test_config_path_precedence(tmp_path):
    assert config_path(None, env={}) == DEFAULT_CONFIG
    assert config_path(None, env={"ANCHORBOT_CONFIG": "/x.toml"}) == Path("/x.toml")
    assert config_path("a.toml", env={"ANCHORBOT_CONFIG": "/x.toml"}) == Path("a.toml")


def test_settings_are_frozen(tmp_path):
    s = load_settings(DemoSettings, write(tmp_path, ""), env={})
    with pytest.raises(ValidationError):
        s.base.rate_hz = 3.0  # type: ignore[misc]


def test_section_name_cannot_shadow_a_common_section():
    with pytest.raises(ValueError):
        service_settings("zenoh", DemoSection)


def test_shipped_sim_config_loads_for_every_common_section():
    s = load_settings(RobotSettings, DEFAULT_CONFIG, env={})
    assert s.robot.name == "sim"
    assert "tcp/127.0.0.1:7447" in s.zenoh.listen and s.zenoh.multicast_scouting is False
