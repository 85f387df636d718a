"""config/robot-pc1.toml runs the pipeline the real-data figures are measured with."""
from __future__ import annotations

from pathlib import Path

from anchorbot.common.settings import load_settings
from anchorbot.services.base.leg_model_file import load_model
from anchorbot.services.base.service import BaseSettings, make_leg_detector
from anchorbot.tools.eval.track import ROBOT_CONFIG, RobotPipeline

ROOT = Path(__file__).resolve().parents[1]


def test_robot_pc1_segments_scans_as_the_learned_model_was_trained():
    # [base.legs] jump_m = 0.075 (the paper's) once overrode the learned preset's Euclidean
    # segmentation: real-data moving MOTA 0.054 instead of 0.389 on the dev suite
    base = load_settings(BaseSettings, ROOT / "config" / "robot-pc1.toml").base
    det = make_leg_detector(base)
    _, trained = load_model()
    for key in ("jump_m", "euclid_m", "max_gap_beams", "min_points", "pair_max_distance_m"):
        assert getattr(det.params, key) == getattr(trained, key), key
    assert det.params.max_mean_range_m >= 8.0


def test_eval_track_defaults_to_what_robot_pc1_runs():
    assert ROBOT_CONFIG == ROOT / "config" / "robot-pc1.toml"
    robot = RobotPipeline.from_config(ROBOT_CONFIG)
    assert robot.preset == "learned" and robot.tracker_params is not None
    assert robot.core_params.find_max_range_m >= 8.0
    sim = RobotPipeline.from_config(ROOT / "config" / "sim.toml")
    assert sim.preset == "paper" and sim.tracker_params is None and sim.core_params.find_max_range_m == 3.0
