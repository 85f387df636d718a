"""The robot's body, described once: [robot.geometry] in the settings, read by base, vision, anchoring and the sim.

Wheels and encoders (the base's CANopen master and odometry, the sim's drives and kinematics), the
drives' CAN node ids, the laser's pose on the base (the base's percepts, the sim's laser) and the
pan-tilt camera's place (vision's face heights, anchoring's tilt, the sim's renderer). The defaults
are the paper's robot as simulated (Fritsch et al. 2003, section 7: a PeopleBot-like base, the
camera 1.40 m above the floor, section 6), so a deployment that sets nothing gets today's values.
Plain frozen pydantic (common/settings.py imports it for RobotSection).
"""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

from anchorbot.common.laser_mount import LaserMount


class RobotGeometry(BaseModel):
    """[robot.geometry]: wheel and encoder geometry, drive node ids, laser pose, camera place (SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    wheel_radius_m: float = Field(0.0825, gt=0.0, le=1.0, allow_inf_nan=False, description="wheel radius")
    wheel_base_m: float = Field(0.33, gt=0.0, le=5.0, allow_inf_nan=False,
                                description="distance between the two wheels' contact points")
    counts_per_rev: int = Field(4096, gt=0, description="encoder counts per wheel revolution (motor encoder "
                                                        "counts times the gear ratio)")
    node_ids: tuple[int, int] = Field((1, 2), description="CANopen node ids of the (left, right) wheel drives")
    max_wheel_speed_mps: float = Field(0.9, gt=0.0, le=10.0, allow_inf_nan=False,
                                       description="rim speed limit of either wheel (the master scales both)")
    laser: LaserMount = Field(default_factory=LaserMount, description="the laser's 2D pose on the base")
    laser_height_m: float = Field(0.30, ge=0.0, le=5.0, allow_inf_nan=False, description="scan plane above the floor")
    camera_height_m: float = Field(1.40, ge=0.0, le=5.0, allow_inf_nan=False,
                                   description="pan-tilt camera above the floor (paper 6)")
    camera_x_m: float = Field(0.0, ge=-5.0, le=5.0, allow_inf_nan=False,
                              description="pan-tilt axis ahead of the axle centre")

    @field_validator("node_ids")
    @classmethod
    def _ids(cls, v: tuple[int, int]) -> tuple[int, int]:
        if not all(1 <= n <= 127 for n in v) or v[0] == v[1]:
            raise ValueError("node_ids must be two different ids in 1..127")
        return v


#: the paper's robot as simulated: the defaults of every model that takes geometry as plain values
PAPER_ROBOT = RobotGeometry()
