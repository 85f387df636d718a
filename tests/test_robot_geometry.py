"""One robot model (issue 13 item 3): [robot.geometry] (common/robot_geometry.py) is the only definition
of the robot's wheels, encoders, drive node ids, laser pose and camera height; every service and the
sim read it, the config files set it only there, and the old per-service keys are one clear error."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from anchorbot.common.laser_mount import LaserMount
from anchorbot.common.robot_geometry import PAPER_ROBOT, RobotGeometry
from anchorbot.common.settings import PROJECT_ROOT, SettingsError, load_settings

GEOMETRY_KEYS = set(RobotGeometry.model_fields) | set(LaserMount.model_fields)
# a value given in code: `name: type = 0.33`, `name = Field(0.33, ...)` (not a name, an attribute or a parameter)
_LITERAL_DEFINITION = re.compile(
    r"^\s*(?P<name>wheel_radius_m|wheel_base_m|counts_per_rev|node_ids|max_wheel_speed_mps|max_wheel_mps|"
    r"camera_height_m|camera_z_m|laser_x_m|laser_z_m|laser_height_m)\s*(:[^=,]+)?=\s*"
    r"(Field\(\s*[-(\d.]|[-(\d.][^,]*$)")
ALLOWED = {Path("common/robot_geometry.py")}


def literal_geometry_definitions(root: Path) -> list[str]:
    """Lines under services/, common/ and tools/ that define a geometry figure with a number of their own."""
    found = []
    for folder in ("services", "common", "tools"):
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root)
            if rel in ALLOWED:
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if _LITERAL_DEFINITION.match(line.split("#", 1)[0].rstrip()):
                    found.append(f"{rel}:{n}: {line.strip()}")
    return found


def test_the_robot_geometry_is_defined_once_in_code():
    assert literal_geometry_definitions(PROJECT_ROOT) == []


def test_the_scan_finds_a_second_definition(tmp_path):
    """The check above can fail: a sim section with its own wheel base, a vision field with its own camera height."""
    (tmp_path / "services" / "x").mkdir(parents=True)
    (tmp_path / "services" / "x" / "service.py").write_text(
        "class S:\n    wheel_base_m: float = Field(0.33, gt=0.0)\n    camera_height_m: float = 1.40\n"
        "    wheel_radius_m: float = PAPER_ROBOT.wheel_radius_m\n")
    assert [line.split(": ", 1)[1] for line in literal_geometry_definitions(tmp_path)] == [
        "wheel_base_m: float = Field(0.33, gt=0.0)", "camera_height_m: float = 1.40"]


def _sections(data: dict, prefix: tuple[str, ...] = ()):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _sections(value, prefix + (key,))
        else:
            yield prefix, key


@pytest.mark.parametrize("name", ["sim.toml", "robot-pc1.toml", "robot-pc2.toml"])
def test_config_files_set_the_geometry_only_in_robot_geometry(name):
    data = tomllib.loads((PROJECT_ROOT / "config" / name).read_text())
    misplaced = [".".join(p + (k,)) for p, k in _sections(data)
                 if k in GEOMETRY_KEYS - {"x_m", "y_m", "yaw_rad"} and p[:2] != ("robot", "geometry")]
    assert misplaced == []
    assert "laser" not in data.get("base", {}), "the laser's pose belongs in [robot.geometry.laser]"


def test_config_files_and_code_agree():
    """The simulator's file is the paper's robot; the real robot's two computers describe the same body."""
    sim = load_settings(path=PROJECT_ROOT / "config" / "sim.toml", env={}).robot.geometry
    pc1 = load_settings(path=PROJECT_ROOT / "config" / "robot-pc1.toml", env={}).robot.geometry
    pc2 = load_settings(path=PROJECT_ROOT / "config" / "robot-pc2.toml", env={}).robot.geometry
    assert sim == PAPER_ROBOT
    assert pc1 == pc2


def test_every_model_defaults_to_the_one_geometry():
    from anchorbot.services.anchoring.parameters import AnchoringParameters
    from anchorbot.services.sim.robot_model import RobotParams
    from anchorbot.services.vision.face_attributes import CameraModel
    from anchorbot.tools.ops.foxglove_schema import CAMERA_XYZ_M, LASER_XYZ_M

    g, r = PAPER_ROBOT, RobotParams()
    assert (r.wheel_radius_m, r.wheel_base_m, r.max_wheel_mps) == (g.wheel_radius_m, g.wheel_base_m,
                                                                   g.max_wheel_speed_mps)
    assert (r.laser_x_m, r.laser_y_m, r.laser_yaw_rad, r.laser_z_m) == (g.laser.x_m, g.laser.y_m, g.laser.yaw_rad,
                                                                        g.laser_height_m)
    assert (r.camera_x_m, r.camera_z_m) == (g.camera_x_m, g.camera_height_m)
    assert CameraModel().camera_height_m == AnchoringParameters().camera_height_m == g.camera_height_m
    assert LASER_XYZ_M == (g.laser.x_m, g.laser.y_m, g.laser_height_m) and CAMERA_XYZ_M[2] == g.camera_height_m
    # today's values: the paper's robot as simulated
    assert (g.wheel_radius_m, g.wheel_base_m, g.counts_per_rev, g.node_ids, g.max_wheel_speed_mps) == (
        0.0825, 0.33, 4096, (1, 2), 0.9)
    assert (g.laser, g.camera_height_m) == (LaserMount(x_m=0.10, y_m=0.0, yaw_rad=0.0), 1.40)


OTHER_ROBOT = """
[robot.geometry]
wheel_radius_m = 0.1
wheel_base_m = 0.42
counts_per_rev = 2000
node_ids = [5, 6]
max_wheel_speed_mps = 1.2
camera_height_m = 1.10
[robot.geometry.laser]
x_m = 0.2
yaw_rad = 0.5
"""


def test_one_geometry_section_reaches_base_vision_anchoring_and_the_sim(tmp_path):
    from anchorbot.services.anchoring.__main__ import AnchoringSettings
    from anchorbot.services.anchoring.service import parameters_from_section
    from anchorbot.services.base.service import BaseSettings
    from anchorbot.services.sim.service import SimSettings, world_config
    from anchorbot.services.vision.service import VisionSettings

    path = tmp_path / "robot.toml"
    path.write_text(OTHER_ROBOT)
    g = load_settings(SimSettings, path, env={}).robot.geometry
    assert g.node_ids == (5, 6) and g.laser == LaserMount(x_m=0.2, yaw_rad=0.5)
    sim = load_settings(SimSettings, path, env={})
    robot = world_config(sim.sim, sim.robot.geometry).robot
    assert (robot.wheel_radius_m, robot.wheel_base_m, robot.max_wheel_mps) == (0.1, 0.42, 1.2)
    assert (robot.laser_x_m, robot.laser_yaw_rad, robot.camera_z_m) == (0.2, 0.5, 1.10)
    assert g.counts_per_rev == 2000  # the sim's encoders count with it (Simulator.metres_per_count)
    base = load_settings(BaseSettings, path, env={})
    assert base.base.laser_mount_on(base.robot.geometry.laser) == g.laser  # no deprecated [base.laser]
    anchoring = load_settings(AnchoringSettings, path, env={})
    assert parameters_from_section(anchoring.anchoring, anchoring.robot.geometry).camera_height_m == 1.10
    assert load_settings(VisionSettings, path, env={}).robot.geometry.camera_height_m == 1.10
    env = load_settings(SimSettings, path, env={"ANCHORBOT_ROBOT__GEOMETRY__WHEEL_BASE_M": "0.5"})
    assert env.robot.geometry.wheel_base_m == 0.5


def test_the_deprecated_base_laser_overrides_the_geometry_key_by_key(tmp_path):
    from anchorbot.services.base.service import BaseSettings

    path = tmp_path / "robot.toml"
    path.write_text(OTHER_ROBOT + "[base.laser]\ny_m = -0.1\n")
    s = load_settings(BaseSettings, path, env={})
    assert s.base.laser_mount_on(s.robot.geometry.laser) == LaserMount(x_m=0.2, y_m=-0.1, yaw_rad=0.5)


@pytest.mark.parametrize("text, env, where", [
    ("[base.can]\nwheel_radius_m = 0.1\n", {}, "base.can.wheel_radius_m"),
    ("[base.can]\nnode_ids = [1, 2]\n", {}, "base.can.node_ids"),
    ("", {"ANCHORBOT_BASE__CAN__WHEEL_BASE_M": "0.4"}, "ANCHORBOT_BASE__CAN__WHEEL_BASE_M"),
])
def test_a_geometry_key_left_in_the_base_section_is_one_clear_error(tmp_path, text, env, where):
    from anchorbot.services.base.service import BaseSettings

    path = tmp_path / "base.toml"
    path.write_text(text)
    with pytest.raises(SettingsError) as err:
        load_settings(BaseSettings, path, env=env)
    message = str(err.value)
    assert where in message and "[robot.geometry]" in message and "\n" not in message


def test_moved_keys_of_other_services_sections_are_ignored_as_those_sections_are(tmp_path):
    from anchorbot.services.base.service import BaseSettings
    from anchorbot.services.sim.service import SimSettings
    from anchorbot.services.vision.service import VisionSettings

    path = tmp_path / "all.toml"
    path.write_text("[sim]\nwheel_base_m = 0.4\n[vision]\ncamera_height_m = 1.2\n")
    assert load_settings(BaseSettings, path, env={}).robot.geometry == PAPER_ROBOT
    with pytest.raises(SettingsError, match=r"sim\.wheel_base_m.*\[robot\.geometry\] wheel_base_m"):
        load_settings(SimSettings, path, env={})
    with pytest.raises(SettingsError, match=r"vision\.camera_height_m"):
        load_settings(VisionSettings, path, env={})
