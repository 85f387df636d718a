"""The operator workflow end to end (issue 12, item 4): `anchorbot up` on the simulator enrols P1 as
an operator would; `anchorbot enrol anna` says when it is done and how many samples it kept;
`anchorbot follow anna` makes the robot follow P1 within seconds (checked against the ground truth); an unknown name or anchor is
refused with the reason. Commands are Zenoh queries with replies (common/operator_query.py) that
reach the local `up` without flags (tools/ops/local_bus.py). Plus the pieces, in process."""
from __future__ import annotations

import math
import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.common.operator_query import CommandReply, Ticket, answer_commands, send_command
from anchorbot.common.transport import MemoryBus, MemoryTransport
from anchorbot.services.anchoring.anchoring_core import AnchoringCore
from anchorbot.services.anchoring.percept import FacePercept, LegPercept, PanTilt, Pose2D
from anchorbot.tools.ops.up import SimEnrolment
from tests.test_vision_service import ORL

ROOT = Path(__file__).resolve().parents[1]
MS = 1_000_000


# ------------------------------------------------------------------ the pieces

def test_follow_anna_finds_the_person_enrolled_as_Anna():
    """parse_description lowercases, the faces say 'Anna': before, 'follow anna' never resolved and
    the robot searched until it gave up (seen in `up`: 'nobody matching anna found within 15 s')."""
    core = AnchoringCore()
    core.on_odometry(0, Pose2D(0.0, 0.0, 0.0))
    core.on_pan_tilt(0, PanTilt(0.0, fov_h_rad=math.radians(100)))
    core.on_legs(0, [LegPercept(1.5, 0.4), LegPercept(1.8, -0.5)])
    for t in range(1, 8):
        core.on_legs(t * 50 * MS, [LegPercept(1.5, 0.4), LegPercept(1.8, -0.5)])
        core.on_faces(t * 50 * MS + MS, [FacePercept(math.atan2(0.4, 1.5), math.hypot(1.5, 0.4), 1.7,
                                                     identity=(("Anna", 0.95), ("unknown", 0.05)))])
    views = core.step(400 * MS).persons
    anna = min(views, key=lambda v: abs(v.y_m - 0.4)).anchor_id
    core.on_interest_command(410 * MS, "follow anna", names=["Anna", "Ben"])
    out = core.step(420 * MS)
    assert out.interest.anchor_id == anna, out.interest


def _reply_service(bus: MemoryBus, handler):
    """A runtime Service answering INTEREST_COMMAND queries with `handler`, run in a thread."""
    from anchorbot.common.runtime import Service, ServiceSpec
    service = Service(ServiceSpec("anchoring"), MemoryTransport(bus), "opw")
    answer_commands(service, keys.INTEREST_COMMAND, handler)
    thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    return service, thread


def test_a_command_query_is_handled_in_the_loop_and_answered_accepted_then_done():
    bus = MemoryBus()
    seen = []

    def handler(service, msg, ticket: Ticket):
        seen.append((threading.current_thread().name, msg.description))
        ticket.accept("looking")
        ticket.done("following anchor 3", anchor_id=3)
        ticket.done("twice")  # a final answer is final
    service, thread = _reply_service(bus, handler)
    try:
        replies: list[CommandReply] = []
        answered, final = send_command(MemoryTransport(bus), keys.INTEREST_COMMAND.key("opw"),
                                       encode(m.InterestCommand(stamp_ns=1, description="nearest")),
                                       replies.append, timeout_s=5.0)
        assert (answered, final) == (True, True)
        assert [(r.status, r.text, r.detail) for r in replies] == [
            ("accepted", "looking", {}), ("done", "following anchor 3", {"anchor_id": 3})]
        assert seen == [(thread.name, "nearest")]  # the service's loop thread, not the caller's
        assert service.handled[keys.INTEREST_COMMAND.key("opw")] == 1
        # garbage is refused on the spot and counted
        bad: list[CommandReply] = []
        send_command(MemoryTransport(bus), keys.INTEREST_COMMAND.key("opw"), b"\xc1junk", bad.append, 5.0)
        assert [r.status for r in bad] == ["refused"] and "not a InterestCommand" in bad[0].text
        assert service.rejected[keys.INTEREST_COMMAND.key("opw")] == 1
    finally:
        service.stop()
        thread.join(5)


def test_no_service_answering_is_known_at_once():
    replies: list[CommandReply] = []
    t0 = time.monotonic()
    answered, final = send_command(MemoryTransport(MemoryBus()), keys.ENROL_COMMAND.key("opw"), b"x",
                                   replies.append, timeout_s=30.0, answered_within_s=0.5)
    assert (answered, final, replies) == (False, False, [])
    assert time.monotonic() - t0 < 5.0  # retried for answered_within_s, not the whole timeout


def _truth(p1_xy, looking=True) -> m.GroundTruth:
    return m.GroundTruth(stamp_ns=10, robot_x_m=0.0, robot_y_m=0.0, robot_yaw_rad=0.0, people=(
        m.TruePerson(person_id="P1", name="Anna", x_m=p1_xy[0], y_m=p1_xy[1], yaw_rad=math.pi, height_m=1.8,
                     looking_at_robot=looking),
        m.TruePerson(person_id="P2", name="Ben", x_m=1.0, y_m=-1.0, yaw_rad=0.0, height_m=1.7,
                     looking_at_robot=True)))


def _anchor(i, x, y, face_ns):
    return m.PersonAnchor(anchor_id=i, x_m=x, y_m=y, covariance=m.Covariance2(xx_m2=0.01, yy_m2=0.01),
                          bearing_rad=math.atan2(y, x), distance_m=math.hypot(x, y), grounded=True,
                          legs_grounded=True, face_grounded=face_ns is not None, face_last_stamp_ns=face_ns)


def test_up_enrols_the_anchor_where_P1_faces_the_camera():
    e = SimEnrolment(None, "opw")
    persons = m.PersonAnchors(stamp_ns=10**9, anchors=(_anchor(4, 1.0, -1.0, 10**9), _anchor(7, 1.6, 0.3, 10**9)))
    assert e.target(_truth((1.5, 0.2)), persons) == ("Anna", 7)
    assert e.target(_truth((1.5, 0.2), looking=False), persons) is None  # P1 turned away
    assert e.target(_truth((4.0, 0.2)), persons) is None  # too far to enrol
    stale = m.PersonAnchors(stamp_ns=3 * 10**9, anchors=(_anchor(7, 1.6, 0.3, 10**9),))
    assert e.target(_truth((1.5, 0.2)), stale) is None  # its face was seen 2 s ago: not in view now


# ------------------------------------------------------------------ the real CLI against a running up

class Lines:
    """A subprocess's output, line by line, waited on."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self.q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line)
            self.q.put(line)

    def wait_for(self, pred, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.q.get(timeout=0.5)
            except queue.Empty:
                continue
            if pred(line):
                return line
        raise AssertionError(f"not seen within {timeout_s} s; last lines:\n" + "".join(self.lines[-3:])[-3000:])


def _udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _watch(robot: str, topics, check, timeout_s: float):
    """On the local up's bus: the latest message of each topic (by suffix) until check(seen) gives
    something other than None (returned), or None at the timeout."""
    from anchorbot.common.codec import decode
    from anchorbot.common.transport import ZenohTransport
    from anchorbot.tools.ops import local_bus
    seen: dict[str, object] = {}
    with ZenohTransport(mode="client", connect=[local_bus.find(robot)]) as bus:
        for topic in topics:
            bus.subscribe(topic.key(robot), lambda k, p, t=topic: seen.__setitem__(t.suffix, decode(p, t.message, k)))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(t.suffix in seen for t in topics):
                got = check(seen)
                if got is not None:
                    return got
            time.sleep(0.1)
    return None


def _anchor_of_p1(robot: str) -> int | None:
    """The person anchor standing where P1 is (ground truth), as an operator picks her on the dashboard."""
    def check(seen):
        p1 = next(p for p in seen[keys.GROUND_TRUTH.suffix].people if p.person_id == "P1")
        near = [(math.hypot(a.x_m - p1.x_m, a.y_m - p1.y_m), a.anchor_id)
                for a in seen[keys.PERSON_ANCHORS.suffix].anchors if a.legs_grounded]
        return min(near)[1] if near and min(near)[0] < 0.5 else None
    return _watch(robot, (keys.PERSON_ANCHORS, keys.GROUND_TRUTH), check, 15)


def _followed_is_p1(robot: str, anchor: int) -> tuple[bool, str]:
    """The anchor of interest is `anchor` and stands where P1 is (truth)."""
    def check(seen):
        aoi, truth = seen[keys.ANCHOR_OF_INTEREST.suffix], seen[keys.GROUND_TRUTH.suffix]
        if aoi.anchor_id != anchor:
            return None
        p1 = next(p for p in truth.people if p.person_id == "P1")
        where = ", ".join(f"{p.person_id} ({p.x_m:.2f}, {p.y_m:.2f})" for p in truth.people)
        return math.hypot(aoi.x_m - p1.x_m, aoi.y_m - p1.y_m) < 0.7, \
            f"anchor {anchor} at ({aoi.x_m:.2f}, {aoi.y_m:.2f}); {where}; robot ({truth.robot_x_m:.2f}, {truth.robot_y_m:.2f})"
    got = _watch(robot, (keys.ANCHOR_OF_INTEREST, keys.GROUND_TRUTH), check, 10)
    return got if got is not None else (False, f"no anchor of interest {anchor} seen within 10 s")


@pytest.mark.zenoh
def test_the_operator_enrols_and_follows_anna_through_the_cli_against_a_running_up(tmp_path):
    robot = f"opw{os.getpid()}"
    can, visca = _udp_port(), _udp_port()
    channel = f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}"
    env = dict(os.environ, ANCHORBOT_ROBOT__NAME=robot, PYTHONPATH=str(ROOT),
               ANCHORBOT_SIM__CAN_PORT=str(can), ANCHORBOT_BASE__CAN__PORT=str(can),
               ANCHORBOT_SIM__CAN_CHANNEL=channel, ANCHORBOT_BASE__CAN__CHANNEL=channel,
               ANCHORBOT_SIM__VISCA_PORT=str(visca), ANCHORBOT_BASE__PTZ__PORT=str(visca),
               ANCHORBOT_VISION__IDENTITIES_FILE=str(tmp_path / "ids.npz"))
    up = subprocess.Popen([sys.executable, "-m", "anchorbot.tools.cli", "up", "--setup", "1", "--seed", "0", "--headless",
                           "--duration", "150", "--log-dir", str(tmp_path / "logs")],
                          cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def cli(*argv: str) -> tuple[subprocess.CompletedProcess, float]:  # no flags: the local up is found
        t0 = time.monotonic()
        out = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", *argv], cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=60)
        return out, time.monotonic() - t0
    try:
        out = Lines(up.stdout)
        out.wait_for(lambda ln: "vision:up" in ln and "anchoring:up" in ln and "percept/faces=" in ln, 40)
        # before anyone is enrolled: a name is refused with the reason, not searched for forever
        refused, _ = cli("follow", "bob")
        assert refused.returncode == 2 and "anchoring refused:" in refused.stderr, refused.stderr
        assert "'bob'" in refused.stderr
        refused, _ = cli("follow", "anchor:99")
        assert refused.returncode == 2 and "anchoring refused: anchor 99 does not exist" in refused.stderr
        # up enrols P1 as an operator would, and the name appears on P1's anchor
        done = out.wait_for(lambda ln: "enrol     Anna: anchor" in ln and "vision done" in ln, 60)
        assert "kept" in done
        # the operator picks P1's anchor (as on the dashboard) and makes her the anchor of interest: the
        # camera follows her, and her name shows in the summary
        p1 = _anchor_of_p1(robot)
        assert p1 is not None, "".join(out.lines[-3:])
        chosen, _ = cli("follow", f"anchor:{p1}")
        assert chosen.returncode == 0 and f"anchoring done: following anchor {p1}" in chosen.stderr, chosen.stderr
        out.wait_for(lambda ln: "following Anna" in ln or "name Anna" in ln, 60)  # 20 s was short at load 25
        # ...and enrols more of her face (case-insensitively the same person) while she faces the camera
        for _attempt in range(2):
            enrolled, _ = cli("enrol", "anna")
            if enrolled.returncode == 0:
                break
            assert enrolled.returncode == 1 and "vision failed: enrolment of 'Anna' timed out" in enrolled.stderr, \
                enrolled.stderr  # P1 turned away from the camera meanwhile: said so, and tried again
        assert "vision accepted: enrolling 'Anna' (the anchor of interest)" in enrolled.stderr, enrolled.stderr
        assert "vision done: enrolled 'Anna' from 10 frames" in enrolled.stderr and " kept;" in enrolled.stderr
        stopped, _ = cli("follow", "none")
        assert stopped.returncode == 0 and "anchoring done: following nobody" in stopped.stderr
        # nobody else has been enrolled: bob is still refused, now by vision's list
        refused, _ = cli("follow", "bob")
        assert refused.returncode == 2 and "nobody called 'bob' is enrolled (enrolled: Anna)" in refused.stderr
        # follow anna: bound to P1's anchor within a few seconds
        followed, took_s = cli("follow", "anna")
        assert followed.returncode == 0, followed.stderr
        assert "anchoring accepted: looking for 'anna'" in followed.stderr
        # bound within a few seconds (2.6 s on an idle machine): reported, not asserted (a loaded machine is slower)
        print(f"follow anna: bound after {took_s:.1f} s")
        assert "anchoring done: following anchor" in followed.stderr, (took_s, followed.stderr)
        anchor = int(followed.stderr.split("following anchor ")[1].split()[0])
        line = out.wait_for(lambda ln: f"interest  {anchor} (" in ln and "following Anna" in ln, 30)
        assert f"person *{anchor:<3}" in line  # the anchor of interest, and why: her face
        assert "cmd/velocity=" in line  # the base follows the anchor of interest
        ok, where = _followed_is_p1(robot, anchor)
        assert ok, f"the robot follows someone else than P1: {where}\n{enrolled.stderr}{followed.stderr}" + \
            "".join(out.lines[-4:])
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait(10)
    assert up.returncode == 0, "".join(out.lines[-20:])


# ------------------------------------------------------------------ vision's answers to an enrol query

def _ask_vision(r, msg: m.EnrolCommand) -> tuple[list[CommandReply], threading.Event]:
    from tests.test_vision_service import ROBOT as VROBOT
    replies: list[CommandReply] = []
    done = threading.Event()

    def on_reply(reply: CommandReply) -> None:
        replies.append(reply)
        if reply.final:
            done.set()
    threading.Thread(target=send_command, args=(r.peer, keys.ENROL_COMMAND.key(VROBOT), encode(msg), on_reply, 10.0),
                     daemon=True).start()
    return replies, done


def test_an_enrolment_without_a_face_is_answered_failed_with_the_reason(tmp_path):
    from tests.test_vision_service import Running, synthetic_frame
    r = Running(tmp_path, enrol_timeout_s=0.3)
    try:
        replies, done = _ask_vision(r, m.EnrolCommand(stamp_ns=1, name="Bob", n_frames=3))
        r.image(synthetic_frame() * 0 + 120, 5, 0)  # a flat grey frame: no face
        assert done.wait(10), replies
        assert [x.status for x in replies] == ["accepted", "failed"]
        assert "enrolment of 'Bob' timed out after 0.3 s: a face in 0 of the 3 frames" in replies[1].text
    finally:
        r.close()


@pytest.mark.skipif(not ORL.is_dir(), reason=f"ORL faces not found at {ORL}")
def test_an_enrolment_is_answered_done_with_the_samples_kept(tmp_path):
    from tests.test_vision_service import Running, two_faces, warm_up
    r = Running(tmp_path)
    try:
        warm_up(r, two_faces(10))
        r.send(keys.ANCHOR_OF_INTEREST, m.AnchorOfInterest(stamp_ns=1, anchor_id=3, bearing_rad=0.2))
        replies, done = _ask_vision(r, m.EnrolCommand(stamp_ns=1, name="Ann", n_frames=5, operator="test"))
        deadline = time.monotonic() + 10
        while not replies and time.monotonic() < deadline:
            time.sleep(0.02)
        for k in range(1, 6):
            r.image(two_faces(k), 1000 + k, k)
        assert done.wait(10), replies
        assert [x.status for x in replies] == ["accepted", "done"], replies
        assert replies[1].detail["frames"] == 5 and replies[1].detail["samples_kept"] == 50
        assert "enrolled 'Ann' from 5 frames: 50 samples, 50 kept" in replies[1].text
    finally:
        r.close()
