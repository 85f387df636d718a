"""Load: 20 people in the simulated office at 10x the paper's sensor rates (laser 46 Hz, camera 31 Hz)
through every service as a real process over a real Zenoh session (sim in realtime, base, vision,
anchoring), with operator commands flowing. Sampled from each service's Health: command queues
(cmd/*, op/*) never drop and never fill, sensor queues stay within their depth (drop-oldest is the
designed behaviour when a consumer is slower than its sensor: the drop rates are printed and
recorded, not asserted), every command sent is handled, and nothing crashes.

Asserted are counts and bounds only, never timings. The figures: `pytest tests/test_load.py -s`.
Also the crowded scene itself ([sim].extra_people): seeded, separated, setups 1 and 2 unchanged.
"""
from __future__ import annotations

import collections
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import CodecError, decode, encode
from anchorbot.common.transport import ZenohTransport
from anchorbot.services.sim.world import World, WorldConfig
from anchorbot.tools.ops import launcher
from tests.net_support import free_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
LOAD_S = 25.0          # seconds of load once every service is alive
SENSOR_DEPTH = 4       # config/sim.toml [runtime]
COMMAND_DEPTH = 64
EXTRA_PEOPLE = 18      # setup 1 has P1 and P2: 20 people in the room
LASER_HZ, CAMERA_HZ = 46.0, 31.0  # 10x the paper's 4.6 Hz laser and ~3.1 Hz camera
SERVICES = ("sim", "base", "vision", "anchoring")


# ---------------------------------------------------------------- the crowded scene (pure, fast)


def test_extra_people_are_seeded_separated_and_leave_the_setups_unchanged():
    for setup in ("setup1", "setup2"):
        plain = World(WorldConfig(setup=setup), seed=4)
        crowd = World(WorldConfig(setup=setup, extra_people=EXTRA_PEOPLE), seed=4)
        n0 = len(plain.people)
        assert len(crowd.people) == n0 + EXTRA_PEOPLE
        for _ in range(50):
            plain.step(0.02)
            crowd.step(0.02)
        # the setup's own people walk exactly as without the crowd
        assert [(p.x_m, p.y_m, p.gaze_rad) for p in plain.people] == \
               [(p.x_m, p.y_m, p.gaze_rad) for p in crowd.people[:n0]]
        homes = np.array([w.home_xy_m for w in crowd.crowd.extras])
        room = crowd.room
        assert np.all((homes[:, 0] > room.x_min_m) & (homes[:, 0] < room.x_max_m))
        assert np.all((homes[:, 1] > room.y_min_m) & (homes[:, 1] < room.y_max_m))
        assert np.all(np.hypot(homes[:, 0], homes[:, 1]) >= 1.0)  # clear of the robot's start
        d = np.hypot(*(homes[:, None, :] - homes[None, :, :]).transpose(2, 0, 1))
        assert d[np.triu_indices(len(homes), 1)].min() >= 0.4
        assert any(w.radius_m > 0 for w in crowd.crowd.extras) and any(w.radius_m == 0 for w in crowd.crowd.extras)
    a = World(WorldConfig(extra_people=EXTRA_PEOPLE), seed=9)
    b = World(WorldConfig(extra_people=EXTRA_PEOPLE), seed=9)
    for _ in range(30):
        a.step(0.02)
        b.step(0.02)
    assert np.array_equal(a.scan().ranges_m, b.scan().ranges_m)
    assert len(a.truth().people) == 2 + EXTRA_PEOPLE


# ---------------------------------------------------------------- the load run




class Monitor:
    """Health samples per service, message counts per key, the largest person count seen."""

    def __init__(self, robot: str):
        self.robot = robot
        self.lock = threading.Lock()
        self.health: dict[str, list[m.Health]] = collections.defaultdict(list)
        self.counts: collections.Counter = collections.Counter()
        self.max_persons = 0
        self.alive: set[str] = set()
        self.bad = 0

    def on_sample(self, key: str, payload: bytes) -> None:
        suffix = key.split(f"{self.robot}/", 1)[-1]
        try:
            if suffix.startswith("health/status/"):
                h = decode(payload, m.Health, key)
                with self.lock:
                    self.health[h.service].append(h)
                return
            with self.lock:
                self.counts[suffix] += 1
            if suffix == keys.PERSON_ANCHORS.suffix:
                n = len(decode(payload, m.PersonAnchors, key).anchors)
                with self.lock:
                    self.max_persons = max(self.max_persons, n)
        except CodecError:
            with self.lock:
                self.bad += 1

    def on_alive(self, key: str, up: bool) -> None:
        with self.lock:
            (self.alive.add if up else self.alive.discard)(key.rsplit("/", 1)[-1])


def _is_command(key: str) -> bool:
    return "/cmd/" in key or "/op/" in key


@pytest.mark.zenoh
@pytest.mark.timeout(150)
def test_twenty_people_at_ten_times_the_sensor_rates(tmp_path, record_property):
    robot = f"load{os.getpid()}"
    hub = f"tcp/127.0.0.1:{free_port()}"
    can, visca = free_udp_port(), free_udp_port()
    group = f"239.74.{os.getpid() % 250}.{(os.getpid() // 250) % 250 + 1}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANCHORBOT_")}
    env.update(PYTHONPATH=str(ROOT), ANCHORBOT_CONFIG=str(ROOT / "config" / "sim.toml"),
               ANCHORBOT_ROBOT__NAME=robot, ANCHORBOT_ZENOH__LISTEN='["tcp/127.0.0.1:0"]',
               ANCHORBOT_ZENOH__CONNECT=f'["{hub}"]', ANCHORBOT_RUNTIME__HEALTH_PERIOD_S="0.25",
               ANCHORBOT_RUNTIME__SENSOR_QUEUE_DEPTH=str(SENSOR_DEPTH),
               ANCHORBOT_RUNTIME__COMMAND_QUEUE_DEPTH=str(COMMAND_DEPTH),
               ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
               ANCHORBOT_SIM__CAN_CHANNEL=group, ANCHORBOT_BASE__CAN__CHANNEL=group,
               ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
               ANCHORBOT_SIM__SETUP="setup1", ANCHORBOT_SIM__SEED="0", ANCHORBOT_SIM__MODE="realtime",
               ANCHORBOT_SIM__EXTRA_PEOPLE=str(EXTRA_PEOPLE), ANCHORBOT_SIM__LASER_RATE_HZ=str(LASER_HZ),
               ANCHORBOT_SIM__CAMERA_RATE_HZ=str(CAMERA_HZ),
               ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"))
    mon = Monitor(robot)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    interest_sent = enrol_sent = 0
    with ZenohTransport(mode="peer", listen=[hub], connect=[]) as t:
        t.subscribe(keys.everything(robot), mon.on_sample)
        t.subscribe_liveliness(keys.liveliness_all(robot), mon.on_alive)
        try:
            for name in SERVICES:
                logs[name] = open(tmp_path / f"{name}.log", "wb")
                procs[name] = launcher.spawn(launcher.service_argv(name), logs[name], env, ROOT, new_session=False)
            deadline = time.monotonic() + 45.0
            while time.monotonic() < deadline and not set(SERVICES) <= mon.alive:
                assert all(p.poll() is None for p in procs.values()), _tails(tmp_path)
                time.sleep(0.1)
            assert set(SERVICES) <= mon.alive, f"not all alive: {mon.alive}\n{_tails(tmp_path)}"
            time.sleep(1.0)  # subscriptions propagate
            with mon.lock:
                start_counts = collections.Counter(mon.counts)
            t0 = time.monotonic()
            interest_key, enrol_key = keys.INTEREST_COMMAND.key(robot), keys.ENROL_COMMAND.key(robot)
            next_enrol = t0 + 2.0
            while time.monotonic() - t0 < LOAD_S:
                t.publish(interest_key, encode(m.InterestCommand(
                    stamp_ns=time.time_ns(), description="nearest" if interest_sent % 2 else "tallest",
                    operator="load-test")))
                interest_sent += 1
                if time.monotonic() >= next_enrol:
                    t.publish(enrol_key, encode(m.EnrolCommand(stamp_ns=time.time_ns(), name=f"Load {enrol_sent}",
                                                               n_frames=3, operator="load-test")))
                    enrol_sent += 1
                    next_enrol += 5.0
                time.sleep(0.05)  # 20 operator commands per second
            wall_s = time.monotonic() - t0
            with mon.lock:
                load_counts = mon.counts - start_counts
            time.sleep(1.5)  # the last commands are handled and reported
            crashed = {n: p.poll() for n, p in procs.items() if p.poll() is not None}
            assert not crashed, f"services exited: {crashed}\n{_tails(tmp_path)}"
        finally:
            for p in reversed(list(procs.values())):
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in procs.values():
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
            for f in logs.values():
                f.close()

    with mon.lock:
        health = {k: list(v) for k, v in mon.health.items()}
    for name in ("base", "vision", "anchoring"):
        assert len(health.get(name, [])) >= 10, f"too few health samples of {name}"
    last = {name: max((h for h in health[name] if h.state != "stopping"), key=lambda h: h.stamp_ns)
            for name in ("base", "vision", "anchoring")}
    figures: dict[str, object] = {"laser_hz": round(load_counts[keys.LASER_SCAN.suffix] / wall_s, 1),
                                  "camera_hz": round(load_counts[keys.CAMERA_IMAGE.suffix] / wall_s, 1),
                                  "persons_max": mon.max_persons}
    rows = []
    for name, samples in sorted(health.items()):
        if name == "sim":
            continue
        peak: dict[str, int] = collections.defaultdict(int)
        for h in samples:
            assert set(h.queued) or not h.handled, f"{name} reports no queue lengths"
            for key, n in h.queued.items():
                peak[key] = max(peak[key], n)
                depth = COMMAND_DEPTH if _is_command(key) else SENSOR_DEPTH
                assert n <= depth, f"{name} {key}: {n} queued > depth {depth}"
            for key, n in h.dropped.items():
                assert not _is_command(key), f"{name} dropped {n} commands on {key}"
        h = last[name]
        for key in sorted(set(h.handled) | set(h.dropped) | set(h.queued)):
            handled, dropped = h.handled.get(key, 0), h.dropped.get(key, 0)
            rejected = h.rejected.get(key, 0)
            total = handled + dropped + rejected
            rate = dropped / total if total else 0.0
            suffix = key.split(f"{robot}/", 1)[-1]
            rows.append(f"{name:<9} {suffix:<20} handled {handled:6d} dropped {dropped:5d} ({100 * rate:5.1f} %) "
                        f"rejected {rejected:3d} peak queue {peak.get(key, 0):2d}")
            figures[f"{name}:{suffix}:drop_rate"] = round(rate, 3)
            figures[f"{name}:{suffix}:peak_queue"] = peak.get(key, 0)
            if _is_command(key):
                assert peak.get(key, 0) < (COMMAND_DEPTH if _is_command(key) else SENSOR_DEPTH)
                assert dropped == 0
    # every operator command reached its service and was handled (none dropped, none refused)
    anch, vis, base = last["anchoring"], last["vision"], last["base"]
    assert anch.handled.get(keys.INTEREST_COMMAND.key(robot), 0) == interest_sent
    assert vis.handled.get(keys.ENROL_COMMAND.key(robot), 0) == enrol_sent
    assert base.handled.get(keys.PAN_TILT_COMMAND.key(robot), 0) >= load_counts[keys.PAN_TILT_COMMAND.suffix] > 0
    # the pipeline works under load: scans became leg percepts, images face percepts, both anchors
    assert load_counts[keys.LASER_SCAN.suffix] > 0 and load_counts[keys.CAMERA_IMAGE.suffix] > 0
    assert load_counts[keys.LEG_PERCEPTS.suffix] > 0 and load_counts[keys.FACE_PERCEPTS.suffix] > 0
    assert load_counts[keys.PERSON_ANCHORS.suffix] > 0 and mon.max_persons >= 3
    assert mon.bad == 0
    print(f"\nload: {2 + EXTRA_PEOPLE} people, {wall_s:.1f} s, laser {figures['laser_hz']} Hz (asked {LASER_HZ}), "
          f"camera {figures['camera_hz']} Hz (asked {CAMERA_HZ}), at most {mon.max_persons} persons anchored, "
          f"{interest_sent} interest + {enrol_sent} enrol commands\n" + "\n".join(rows))
    for k, v in figures.items():
        record_property(k, v)


def _tails(tmp_path: Path) -> str:
    out = []
    for name in SERVICES:
        p = tmp_path / f"{name}.log"
        if p.exists():
            out.append(f"--- {name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-12:]))
    return "\n".join(out)
