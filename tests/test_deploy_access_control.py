"""Zenoh access control and user/password authentication of deploy/, enforced by real zenoh 1.x sessions.

pc1's router (tools/ops/router.py on config/zenoh-router-pc1.json5 composed as install.sh does: the ACL
of deploy/access_matrix.py, user dictionary, its user and certificate) listens on loopback; the base service is a client
of it (config/zenoh-pc1.json5 + user base) with a subscriber on anchorbot/**. Dashboards' and
unauthenticated clients' puts never reach it; the operator's `anchorbot follow` / `enrol` (queries,
common/operator_query.py) reach the answering service and nobody else's queries on op/** do; base and
anchoring exchange commands both ways; vision publishes percepts but no commands; with pc2's router
connected to pc1's, a dashboard on pc2's side still cannot command and an operator there can.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.zenoh
zenoh = pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[1]

from anchorbot.common import keys  # noqa: E402
from anchorbot.common import messages as m  # noqa: E402
from anchorbot.common.codec import decode, encode  # noqa: E402
from tests.security_robot import OPENSSL, SecureRobot, secure_config_text  # noqa: E402

if OPENSSL is None:
    pytest.skip("needs openssl for the routers' certificates", allow_module_level=True)

ROBOT = "acl"
CMD = keys.VELOCITY_COMMAND.key(ROBOT)
INTEREST = keys.INTEREST_COMMAND.key(ROBOT)


@pytest.fixture()
def robot(tmp_path):
    """Passwords, the dictionary, pc1's and pc2's routers (tests/security_robot.py) and the base
    service (a client of pc1's) recording what reaches it."""
    secure = SecureRobot(tmp_path)
    port = secure.port["pc1"]

    def service(user: str, at_port: int = port):
        """A service as deployed: a client of the router with its own user (install.sh's file)."""
        text = secure_config_text(ROOT / "config" / "zenoh-pc1.json5", None, user, secure.passwords[user], None,
                                  {"connect/endpoints": [f"tcp/127.0.0.1:{at_port}"]})
        return zenoh.open(zenoh.Config.from_json5(text))

    base = service("base")
    received: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            received.append((str(sample.key_expr), sample.payload.to_bytes()))

    sub = base.declare_subscriber(f"anchorbot/{ROBOT}/**", on_sample)
    state = {"port": port, "passwords": secure.passwords, "service": base, "received": received,
             "peer": service, "secure": secure, "tmp": tmp_path}
    try:
        yield state
    finally:
        sub.undeclare()
        base.close()
        secure.close()


def client(state, user: str | None, password: str | None = None, port: int | None = None):
    """A remote dashboard / operator console (config/zenoh-dashboard.json5) at a router."""
    config = zenoh.Config.from_file(str(ROOT / "config" / "zenoh-dashboard.json5"))
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port or state['port']}"]))
    config.insert_json5("connect/timeout_ms", "1500")
    if user:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(config)


def velocity() -> bytes:
    return encode(m.VelocityCommand(stamp_ns=1, linear_mps=0.5, angular_radps=0.0, source="intruder"))


def interest(text: str) -> bytes:
    return encode(m.InterestCommand(stamp_ns=1, description=text, operator="intruder"))


def wait_for(pred, timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_a_dashboard_can_subscribe_but_its_puts_never_reach_the_service(robot):
    dash = client(robot, "dashboard", robot["passwords"]["dashboard"])
    try:
        seen: list[str] = []
        dash.declare_subscriber(f"anchorbot/{ROBOT}/**", lambda s: seen.append(str(s.key_expr)))
        persons = keys.ODOMETRY.key(ROBOT)  # the base publishes odometry
        # connected and authenticated: it receives what the service publishes
        assert wait_for(lambda: (robot["service"].put(persons, b"x"), persons in seen)[1])
        for _ in range(5):
            dash.put(CMD, velocity())
            dash.put(INTEREST, interest("follow the dashboard"))
            dash.put(keys.LEG_PERCEPTS.key(ROBOT), b"forged")
            time.sleep(0.05)
        time.sleep(0.5)
        forged = [k for k, _ in robot["received"] if k != persons]  # the service's own put is local
        assert forged == [], "a dashboard's put got through the ACL"
    finally:
        dash.close()


@pytest.mark.parametrize("user,password", [(None, None), ("operator", "wrong"), ("mallory", "x")])
def test_unauthenticated_clients_are_refused_and_nothing_reaches_the_service(robot, user, password):
    with pytest.raises(zenoh.ZError):
        session = client(robot, user, password)
        try:  # should not get here; if it does, its puts must still not arrive
            session.put(CMD, velocity())
            session.put(INTEREST, interest("follow me"))
            time.sleep(0.5)
        finally:
            session.close()
    assert robot["received"] == []


class Answerer:
    """A service's queryable on an operator command key (as anchoring / vision declare it): records
    each query's payload and replies accepted, then done (common/operator_query.py)."""

    def __init__(self, session, key: str, service: str):
        from anchorbot.common.operator_query import CommandReply
        self.got: list[bytes] = []

        def on_query(q) -> None:
            with q:
                self.got.append(q.payload.to_bytes() if q.payload is not None else b"")
                for status in ("accepted", "done"):
                    q.reply(str(q.key_expr), CommandReply(service, status, f"{status} by the test").encode())
        self.queryable = session.declare_queryable(key, on_query)


def operator_cli(robot, *argv: str, port: int | None = None) -> subprocess.CompletedProcess:
    pw = robot["tmp"] / "operator.pw"
    pw.write_text(robot["passwords"]["operator"] + "\n")
    return subprocess.run(
        [sys.executable, "-m", "anchorbot.tools.ops.operator", *argv, "--robot", ROBOT, "--connect",
         f"tcp/127.0.0.1:{port or robot['port']}", "--user", "operator", "--password-file", str(pw), "--timeout", "5"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=30)


def test_the_operator_command_reaches_the_service_but_not_its_velocity_put(robot):
    anchoring = robot["peer"]("anchoring")
    try:
        answer = Answerer(anchoring, INTEREST, "anchoring")
        out = operator_cli(robot, "follow", "the", "tallest", "person", "--operator", "alice")
        assert out.returncode == 0, out.stderr
        assert "anchoring accepted: accepted by the test" in out.stderr and "anchoring done" in out.stderr
        [payload] = answer.got
        msg = decode(payload, m.InterestCommand, key=INTEREST)
        assert (msg.description, msg.operator) == ("the tallest person", "alice")

        op = client(robot, "operator", robot["passwords"]["operator"])
        try:
            op.put(CMD, velocity())
            op.put(INTEREST, interest("a put, not a query"))  # commands are queries: nobody may put op/**
            time.sleep(0.5)
        finally:
            op.close()
        assert robot["received"] == [], "an operator moved the robot directly"
    finally:
        anchoring.close()


def test_enrol_reaches_the_service(robot):
    key = keys.ENROL_COMMAND.key(ROBOT)
    vision = robot["peer"]("vision")
    try:
        answer = Answerer(vision, key, "vision")
        out = operator_cli(robot, "enrol", "Alice", "--anchor-id", "3")
        assert out.returncode == 0, out.stderr
        msg = decode(answer.got[0], m.EnrolCommand, key=key)
        assert (msg.name, msg.anchor_id) == ("Alice", 3)
    finally:
        vision.close()


@pytest.mark.parametrize("user", ["dashboard", "recorder", "vision"])
def test_only_the_operator_may_query_the_command_keys_and_only_the_graphs_services_answer(robot, user):
    """A query carries a command: a dashboard's (or vision's) query on op/interest must not reach
    anchoring; and a queryable on op/interest by a service that does not answer it hears nothing."""
    anchoring = robot["peer"]("anchoring")
    impostor = robot["peer"]("base")  # base does not answer op/interest: its queryable is not declared
    try:
        answer = Answerer(anchoring, INTEREST, "anchoring")
        fake = Answerer(impostor, keys.ENROL_COMMAND.key(ROBOT), "base")
        other = robot["peer"](user) if user == "vision" else client(robot, user, robot["passwords"][user])
        try:
            replies = list(other.get(INTEREST, payload=interest(f"follow {user}"), timeout=1.5))
        finally:
            other.close()
        assert answer.got == [] and replies == [], f"{user}'s command query reached anchoring"
        out = operator_cli(robot, "enrol", "Alice", "--wait", "0")
        assert fake.got == [], "base answered the operator's enrol"
        assert out.returncode == 1 and "no service answers" in out.stderr, out.stderr
        out = operator_cli(robot, "follow", "nearest")
        assert out.returncode == 0 and len(answer.got) == 1, out.stderr
    finally:
        anchoring.close()
        impostor.close()


def test_base_and_anchoring_exchange_commands_both_ways(robot):
    """Both are clients of the router: it knows each by the user it authenticated as."""
    anchoring = robot["peer"]("anchoring")
    try:
        got: list[str] = []
        anchoring.declare_subscriber(f"anchorbot/{ROBOT}/**", lambda s: got.append(str(s.key_expr)))
        ptz = keys.PAN_TILT_COMMAND.key(ROBOT)
        assert wait_for(lambda: (anchoring.put(ptz, b"p"), any(k == ptz for k, _ in robot["received"]))[1])
        assert wait_for(lambda: (robot["service"].put(CMD, b"v"), CMD in got)[1])
    finally:
        anchoring.close()


def test_without_a_password_the_operator_tool_fails_clearly(robot):
    out = subprocess.run(
        [sys.executable, "-m", "anchorbot.tools.ops.operator", "follow", "nearest", "--robot", ROBOT,
         "--connect", f"tcp/127.0.0.1:{robot['port']}", "--timeout", "1.5"],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=30,
        stdin=subprocess.DEVNULL)
    assert out.returncode == 1
    assert "cannot reach the robot" in out.stderr
    assert robot["received"] == []


def test_vision_publishes_percepts_but_no_commands(robot):
    vision = robot["peer"]("vision")
    try:
        faces = keys.FACE_PERCEPTS.key(ROBOT)
        assert wait_for(lambda: (vision.put(faces, b"f"), any(k == faces for k, _ in robot["received"]))[1])
        for _ in range(5):
            vision.put(CMD, velocity())
            vision.put(keys.PAN_TILT_COMMAND.key(ROBOT), b"p")
            vision.put(INTEREST, interest("follow whoever vision likes"))
            time.sleep(0.05)
        time.sleep(0.5)
        assert {k for k, _ in robot["received"]} == {faces}, "vision got a command through"
    finally:
        vision.close()


def test_across_the_two_routers_the_rules_hold(robot):
    """pc2's router connects to pc1's (mutual TLS, user router-pc2): an operator's query at pc2's
    router reaches anchoring on pc1 and its replies come back, a dashboard's puts and queries there
    do not, and base's commands reach a subscriber on pc2's side."""
    assert robot["secure"].linked()
    port2 = robot["secure"].port["pc2"]
    dash = client(robot, "dashboard", robot["passwords"]["dashboard"], port=port2)
    anchoring = robot["peer"]("anchoring")
    try:
        answer = Answerer(anchoring, INTEREST, "anchoring")
        seen: list[str] = []
        dash.declare_subscriber(f"anchorbot/{ROBOT}/**", lambda s: seen.append(str(s.key_expr)))
        assert wait_for(lambda: (robot["service"].put(CMD, b"v"), CMD in seen)[1], 5.0), \
            "pc2's side does not get pc1's data"
        for _ in range(5):
            dash.put(CMD, velocity())
            dash.put(INTEREST, interest("follow the dashboard"))
            time.sleep(0.05)
        assert list(dash.get(INTEREST, payload=interest("follow the dashboard"), timeout=1.0)) == []
        out = operator_cli(robot, "follow", "me", port=port2)
        assert out.returncode == 0 and "anchoring done" in out.stderr, out.stderr
        time.sleep(0.5)
        msgs = [decode(p, m.InterestCommand, key=INTEREST).description for p in answer.got]
        assert msgs == ["me"], "a dashboard's interest crossed the routers"
        assert not [k for k, _ in robot["received"] if k != CMD]
        assert all(p == b"v" for k, p in robot["received"] if k == CMD), "a dashboard's velocity crossed the routers"
    finally:
        dash.close()
        anchoring.close()
