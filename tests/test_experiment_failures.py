"""`anchorbot experiment`: a run whose simulator dies is recorded as failed with its log (path and
last lines) and the other runs go on."""
from __future__ import annotations

import json

import pytest

import tools.experiment as ex

pytestmark = pytest.mark.timeout(240)


def test_a_dead_simulator_fails_its_run_and_the_others_go_on(tmp_path, monkeypatch, capsys):
    real_env = ex.run_env

    def env_with_a_bad_sim_setting_for_seed_0(cfg, hub, slot):
        env = real_env(cfg, hub, slot)
        if cfg.seed == 0:
            env["ANCHORBOT_SIM__STEP_S"] = "1.0"  # > 0.05: a settings error, the sim exits at start
        return env

    monkeypatch.setattr(ex, "run_env", env_with_a_bad_sim_setting_for_seed_0)
    rc = ex.main(["--setup", "1", "--runs", "2", "--seed", "0", "--jobs", "1", "--max-duration", "4",
                  "--out", str(tmp_path), "--no-plots", "--json", "--quiet"])
    assert rc == 0
    runs = json.loads(capsys.readouterr().out)["variants"][0]["runs"]
    dead, other = runs
    assert dead["seed"] == 0 and not dead["ok"] and dead["failure"].startswith("sim exited with "), dead
    assert dead["log"] == str(tmp_path / "logs" / "setup1-as-random_walk-seed0" / "sim.log"), dead
    assert dead["log"] in dead["failure"]
    assert any("step_s" in line for line in dead["log_tail"]), dead["log_tail"]
    assert other["seed"] == 1 and other["sim_s"] >= 3.5 and "exited" not in (other["failure"] or ""), other
    assert dead["log"] in (tmp_path / "results.csv").read_text()
