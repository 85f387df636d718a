"""`anchorbot experiment`: a run whose simulator or another service dies is recorded as failed with
its log (path and last lines) and the other runs go on (before, the first dead process aborted them)."""
from __future__ import annotations

import json

import pytest

import anchorbot.tools.eval.experiment as ex

pytestmark = pytest.mark.timeout(240)


BROKEN = {0: ("sim", "ANCHORBOT_SIM__STEP_S", "1.0", "step_s"),  # > 0.05: the sim exits at start
          1: ("vision", "ANCHORBOT_VISION__PRESET", "nonsense", "preset")}  # vision exits, the sim waits


def test_dead_processes_fail_their_runs_and_the_others_go_on(tmp_path, monkeypatch, capsys):
    real_env = ex.run_env

    def env_with_a_settings_error(cfg, hub, slot):
        env = real_env(cfg, hub, slot)
        if cfg.seed in BROKEN:
            _, key, value, _ = BROKEN[cfg.seed]
            env[key] = value
        return env

    monkeypatch.setattr(ex, "run_env", env_with_a_settings_error)
    rc = ex.main(["--setup", "1", "--runs", "3", "--seed", "0", "--jobs", "1", "--max-duration", "4",
                  "--out", str(tmp_path), "--no-plots", "--json", "--quiet"])
    assert rc == 0
    runs = json.loads(capsys.readouterr().out)["variants"][0]["runs"]
    assert [r["seed"] for r in runs] == [0, 1, 2]
    csv_text = (tmp_path / "results.csv").read_text()
    for dead in runs[:2]:
        name, _, _, word = BROKEN[dead["seed"]]
        assert not dead["ok"] and dead["failure"].startswith(f"{name} exited with "), dead
        assert dead["log"] == str(tmp_path / "logs" / f"setup1-as-random_walk-seed{dead['seed']}" / f"{name}.log")
        assert dead["log"] in dead["failure"] and dead["log"] in csv_text
        assert any(word in line for line in dead["log_tail"]), dead["log_tail"]
    other = runs[2]
    assert other["sim_s"] >= 3.5 and "exited" not in (other["failure"] or ""), other
