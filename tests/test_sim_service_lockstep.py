"""Lockstep: two runs of the same short scenario and seed give the same world and the same anchors.

Each run is four processes over real Zenoh and a real udp_multicast CAN bus: the sim (lockstep,
holding time 0 until base, anchoring and the test's observer are alive and the drives enabled), the base stand-in of
tests/sim_harness.py (leg percepts and a velocity pattern sent to the drives over CAN) and the real
anchoring service, both with [runtime].clock = "sim". The robot moves only through the drives, so
identical trajectories show the sim waited for every command to reach the drives before stepping:
the step barrier (common/step_barrier.py) knows nothing of the stand-in's protocol (it answers
anchors of interest only, samples nothing); its runtime acknowledges each tick and the sim drains
the CAN bus after each barrier at which something was published.
"""
from __future__ import annotations

import math
import time
import uuid

import can
import pytest

from anchorbot.common import keys
from anchorbot.common.codec import encode
from anchorbot.common.messages import InterestCommand
from anchorbot.common.transport import ZenohTransport
from tests.sim_harness import can_channel, free_tcp_port, spawn, stop, subscribe, wait_listening, write_config

pytestmark = [pytest.mark.timeout(60), pytest.mark.zenoh]

DURATION_S = 4.0


def _run(tmp_path, name: str, seed: int):
    robot = f"l{uuid.uuid4().hex[:8]}"
    bus = can_channel()
    p_sim, p_base, p_anch = (free_tcp_port() for _ in range(3))
    ep = lambda p: f"tcp/127.0.0.1:{p}"  # noqa: E731
    sim = {"mode": "lockstep", "seed": seed, "duration_s": DURATION_S, "visca_port": 0, "camera_rate_hz": 5.0,
           "lockstep_start_services": ["base", "anchoring", "observer"], "lockstep_timeout_s": 3.0,
           "lockstep_start_timeout_s": 12.0}
    d = tmp_path / name
    d.mkdir()
    cfg_sim = write_config(d / "sim.toml", robot, [ep(p_sim)], [], bus, sim)
    cfg_base = write_config(d / "base.toml", robot, [ep(p_base)], [ep(p_sim)], bus, sim, clock="sim")
    cfg_anch = write_config(d / "anch.toml", robot, [ep(p_anch)], [ep(p_sim), ep(p_base)], bus, sim,
                            extra="[anchoring]\nidle_step_s = 600.0\n", clock="sim")
    procs = [spawn(["-m", "anchorbot.services.sim", "--config", str(cfg_sim)], d / "sim.log")]
    wait_listening(p_sim)
    procs.append(spawn(["-m", "tests.sim_harness", "base", str(cfg_base)], d / "base.log"))
    wait_listening(p_base)
    procs.append(spawn(["-m", "anchorbot.services.anchoring", "--config", str(cfg_anch)], d / "anch.log"))
    wait_listening(p_anch)
    transport = ZenohTransport(connect=[ep(p_sim), ep(p_base), ep(p_anch)])
    truth = subscribe(transport, keys.GROUND_TRUTH, robot)
    anchors = subscribe(transport, keys.PERSON_ANCHORS, robot)
    velocity = subscribe(transport, keys.VELOCITY_COMMAND, robot)
    interest = subscribe(transport, keys.ANCHOR_OF_INTEREST, robot)
    # follow the nearest person: handled by anchoring (it answers with an anchor of interest) before
    # time 0, so the choice is the same in every run; stamp 0, before any simulated time
    deadline = time.monotonic() + 15.0
    while not interest.snapshot() and time.monotonic() < deadline:
        transport.publish(keys.INTEREST_COMMAND.key(robot),
                          encode(InterestCommand(stamp_ns=0, description="nearest", operator="test")))
        interest.wait(lambda xs: xs, 0.5)
    assert interest.snapshot(), "anchoring never answered the interest command"
    transport.declare_liveliness(keys.liveliness(robot, "observer"))  # the sim holds time 0 for it
    t0 = time.monotonic()
    try:
        procs[0].wait(45)
        wall_s = time.monotonic() - t0
        time.sleep(0.3)  # the last samples in flight
    finally:
        rcs = [stop(p) for p in procs]
        transport.close()
    logs = {n: (d / f"{n}.log").read_text() for n in ("sim", "base", "anch")}
    assert rcs[0] == 0, logs["sim"][-3000:]
    assert "Traceback" not in "".join(logs.values()), {k: v[-2000:] for k, v in logs.items()}
    finished = [line for line in logs["sim"].splitlines() if "sim finished" in line]
    assert finished and "lockstep timeouts 0" in finished[0], (finished, logs["base"][-2000:])
    return truth.snapshot(), anchors.snapshot(), velocity.snapshot(), wall_s


def _trajectory(truth):
    return [(t.stamp_ns, t.robot_x_m, t.robot_y_m, t.robot_yaw_rad,
             tuple((p.person_id, p.x_m, p.y_m, p.yaw_rad) for p in t.people)) for t in truth]


def test_two_lockstep_runs_with_the_same_seed_give_identical_truth_and_person_anchors(tmp_path):
    try:
        can.Bus(**can_channel()).shutdown()
    except can.CanError as exc:
        pytest.skip(f"udp_multicast not usable here ({exc})")
    truth_a, anchors_a, vel_a, wall_a = _run(tmp_path, "a", seed=3)
    truth_b, anchors_b, vel_b, wall_b = _run(tmp_path, "b", seed=3)
    n_truth = int(DURATION_S * 10) + 1
    assert len(truth_a) == len(truth_b) == n_truth
    assert _trajectory(truth_a) == _trajectory(truth_b)
    # the robot really moved under the velocity pattern (not a trivially still world)
    moved = math.hypot(truth_a[-1].robot_x_m - truth_a[0].robot_x_m, truth_a[-1].robot_y_m - truth_a[0].robot_y_m)
    assert moved > 0.2, moved
    assert [(v.stamp_ns, v.linear_mps, v.angular_radps) for v in vel_a] == \
        [(v.stamp_ns, v.linear_mps, v.angular_radps) for v in vel_b]
    n_scans = int(DURATION_S * 4.6) + 1
    # one PersonAnchors for the interest command before time 0, then one per leg percepts message
    assert len(anchors_a) == len(anchors_b) == n_scans + 1
    assert anchors_a == anchors_b
    assert any(a.anchors for a in anchors_a)  # someone was anchored
