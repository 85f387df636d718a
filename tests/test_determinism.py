"""Lockstep results depend on neither the hash seed nor the wall clock: the same sim seed under
PYTHONHASHSEED 1, 2 and 'random' (every process of a run on its own hash seed), one of them with its
simulator paused for a while mid-run (as a loaded machine does), gives the same bus, message by message."""
from __future__ import annotations

import os
import signal
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from anchorbot.common.messages import PanTiltCommand, PanTiltState
from anchorbot.services.base.drive_link import CanSection
from anchorbot.tools.eval.experiment import (
    LOCKSTEP_HEARTBEAT_ENV,
    Recording,
    RunConfig,
    enrol_people,
    lockstep_timeouts,
    run_env,
    run_once,
)

pytestmark = pytest.mark.timeout(300)

HASH_SEEDS = ("1", "2", "random")
PAUSED = "2"  # this run's simulator is stopped (SIGSTOP) for PAUSE_S of wall time at sim PAUSE_AT_S
PAUSE_AT_S, PAUSE_S = 8.0, 0.8
EPOCH_NS = 1_000_000_000_000_000_000  # [sim].lockstep_epoch_ns


@pytest.fixture(scope="module")
def identities(tmp_path_factory):
    return enrol_people(tmp_path_factory.mktemp("ids") / "identities.npz", ["Anna", "Ben", "Clara", "David", "Eva"])


def streams(rec: Recording) -> dict[str, list]:
    """Every simulated-time message of a run per topic, by stamp (arrival order within a stamp: one
    publisher per topic, one link to the hub). Left out: the base's wall-clock watchdog stops
    (responds_to_ns None), which do not move the robot (tests/test_experiment.py), and the percepts'
    processing_ns (wall-clock time of the detector, a measurement)."""
    def by_stamp(xs):
        return sorted((x.model_copy(update={"processing_ns": 0}) if hasattr(x, "processing_ns") else x for x in xs),
                      key=lambda x: x.stamp_ns)
    return {
        "truth": by_stamp(rec.truth), "anchors": by_stamp(rec.anchors), "interest": by_stamp(rec.interest),
        "legs": by_stamp(rec.legs), "faces": by_stamp(rec.faces), "odometry": by_stamp(rec.odometry),
        "velocity": by_stamp(v for v in rec.velocity if v.responds_to_ns is not None),
        "pan_tilt_state": by_stamp(p for p in rec.pan_tilt if isinstance(p, PanTiltState)),
        "pan_tilt_command": by_stamp(p for p in rec.pan_tilt if isinstance(p, PanTiltCommand)),
    }


def first_difference(a: list, b: list) -> str | None:
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"message {i} of {len(a)}:\n  {x!r}\n  {y!r}"
    return None if len(a) == len(b) else f"{len(a)} vs {len(b)} messages"


def child_sim_pid(hash_seed: str) -> int:
    """The pid of this process's child `python -m anchorbot.services.sim` running under PYTHONHASHSEED=hash_seed."""
    for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
            with open(f"/proc/{pid}/environ", "rb") as f:
                env = f.read().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == os.getpid() and b"anchorbot.services.sim" in argv and f"PYTHONHASHSEED={hash_seed}".encode() in env:
            return pid
    raise LookupError(f"no simulator with PYTHONHASHSEED={hash_seed}")


class Pause:
    """Stops the run's simulator once its ground truth passes PAUSE_AT_S, resumes it PAUSE_S later."""

    def __init__(self):
        self.done = threading.Event()
        self.started = False

    def __call__(self, cfg: RunConfig, stamp_ns: int) -> None:
        if cfg.hash_seed != PAUSED or self.started or stamp_ns - EPOCH_NS < PAUSE_AT_S * 1e9:
            return
        self.started = True
        pid = child_sim_pid(PAUSED)
        os.kill(pid, signal.SIGSTOP)

        def resume():
            os.kill(pid, signal.SIGCONT)
            self.done.set()
        threading.Timer(PAUSE_S, resume).start()


def test_hash_seed_and_a_pause_do_not_change_a_lockstep_run(identities, tmp_path):
    cfgs = [RunConfig(setup=2, seed=3, max_duration_s=20.0, identities=identities, hash_seed=h,
                      log_dir=tmp_path / f"hash{h}") for h in HASH_SEEDS]
    pause = Pause()
    with ThreadPoolExecutor(len(cfgs)) as pool:
        recs = list(pool.map(lambda c: run_once(c, pause), cfgs))
    assert pause.done.is_set(), "the simulator was not paused"
    ref = streams(recs[0])
    assert lockstep_timeouts(recs[0].sim_detail) == 0, recs[0].sim_detail
    assert len(ref["truth"]) >= 190 and len(ref["anchors"]) > 100 and len(ref["velocity"]) > 100, \
        {k: len(v) for k, v in ref.items()}
    assert any(v.linear_mps != 0.0 for v in ref["velocity"]), "the robot never drove"
    assert max(len(a.anchors) for a in ref["anchors"]) >= 2, "several persons anchored"
    assert ref["interest"] and any(x.anchor_id is not None for x in ref["interest"])
    assert ref["pan_tilt_command"] and ref["faces"]
    for r, c in zip(recs[1:], cfgs[1:]):
        other = streams(r)
        diffs = {k: d for k in ref if (d := first_difference(ref[k], other[k])) is not None}
        assert not diffs, f"PYTHONHASHSEED {HASH_SEEDS[0]} vs {c.hash_seed}: " + "\n".join(
            f"{k}: {d}" for k, d in diffs.items())
    for r, c in zip(recs, cfgs):  # no wait of the sim gave up (a wall-clock limit): all ran in lockstep
        assert lockstep_timeouts(r.sim_detail) == 0, (c.hash_seed, r.sim_detail)


def test_run_env_sets_the_lockstep_heartbeat_limits_and_no_hash_seed(monkeypatch):
    """The spot of the fix: the wall-clock CAN heartbeat limits at their 5 s maximum (a process
    stalled 0.2 s quick-stopped the drives at a wall-clock moment), and no PYTHONHASHSEED pin."""
    monkeypatch.delenv("PYTHONHASHSEED", raising=False)
    env = run_env(RunConfig(setup=2, seed=3), "tcp/127.0.0.1:1", 0)
    assert env["ANCHORBOT_BASE__CAN__DRIVE_HEARTBEAT_TIMEOUT_S"] == "5"
    assert env["ANCHORBOT_BASE__CAN__MASTER_HEARTBEAT_TIMEOUT_S"] == "5"
    assert "PYTHONHASHSEED" not in env
    assert run_env(RunConfig(setup=2, seed=3, hash_seed="7"), "tcp/127.0.0.1:1", 0)["PYTHONHASHSEED"] == "7"
    CanSection(drive_heartbeat_timeout_s=5.0, master_heartbeat_timeout_s=5.0)  # within the settings' limits


def test_up_lockstep_uses_the_same_limits_and_no_hash_seed(tmp_path):
    from anchorbot.tools.ops.up import parser, plan_children

    env: dict[str, str] = {}
    plan_children(parser().parse_args(["--lockstep"]), None, tmp_path, "tcp/127.0.0.1:1", env)
    assert env["ANCHORBOT_RUNTIME__CLOCK"] == "sim" and "PYTHONHASHSEED" not in env
    assert {k: env[k] for k in LOCKSTEP_HEARTBEAT_ENV} == LOCKSTEP_HEARTBEAT_ENV
