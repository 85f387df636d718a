"""Issue 14: operator commands are validated for meaning, not only type, refused with a reason that
is counted, logged, replied to the operator's query (common/operator_query.py) and printed by the operator CLI; the
enrolled faces are stored 0600 in a state directory.

Before: an EnrolCommand with anchor id -1 started an enrolment; any text was a description (its
words a name); the simulator's identities file landed in ~/.local/share with mode 0644."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.common.operator_query import CommandReply
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryBus, MemoryTransport, ZenohTransport
from anchorbot.services.anchoring.description import description_refusal
from anchorbot.services.vision.enrolment import enrol_refusal
from tests.net_support import Inbox, free_port

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "vt"  # tests/test_vision_service.py's robot


# ------------------------------------------------------------------ the rules (pure)

@pytest.mark.parametrize("name,anchor_id,anchor_ids,refused", [
    ("Alice", None, None, None),
    ("Alice", 3, {3, 5}, None),
    ("Alice", -1, {3, 5}, "ids are whole numbers >= 0"),
    ("Alice", 7, {3, 5}, "anchor 7 does not exist (anchors now: 3, 5)"),
    ("Alice", 3, None, "no person anchors received yet"),
    ("unknown", None, None, "reserved"),
    (" Alice", None, None, "no leading or trailing space"),
    ("-x", None, None, "starting with a letter or digit"),
])
def test_enrol_commands_are_refused_with_a_reason(name, anchor_id, anchor_ids, refused):
    why = enrol_refusal(name, anchor_id, anchor_ids, reserved=("unknown",))
    assert (why is None) if refused is None else (refused in why), why


@pytest.mark.parametrize("text,refused", [
    ("follow alice", None), ("nearest", None), ("follow the tallest person", None), ("anchor:3", None),
    ("none", None), ("follow the small person", None),
    ("", "empty"), ("   ", "empty"),
    ("anchor:-1", "anchor:<id>"), ("anchor:x", "anchor:<id>"), ("anchor:9", "anchor 9 does not exist"),
    ("follow the person", "names nobody"), ("tallest nearest", "more than one"),
    ("follow bob", "nobody called 'bob' is enrolled (enrolled: Alice)"),
    ("follow <b>", "unexpected character '<'"),
    ("the small person with the red shirt and hat", "not a name"),
])
def test_descriptions_are_parsed_and_refused_with_a_reason(text, refused):
    why = description_refusal(text, names={"Alice"}, anchor_ids={1, 3})
    assert (why is None) if refused is None else (refused in why), why


# ------------------------------------------------------------------ where they are received

def ask(transport, key: str, msg: m.Message, outcomes: Inbox) -> None:
    """Send `msg` as the operator's query; its replies go to `outcomes`."""
    transport.get(key, encode(msg), lambda p: outcomes.add(CommandReply.decode(p)), 5.0)


def test_vision_refuses_an_enrolment_of_anchor_minus_one_counts_and_answers_it(tmp_path):
    from tests.test_vision_service import Running
    r = Running(tmp_path)
    outcomes = Inbox()
    key = keys.ENROL_COMMAND.key(ROBOT)
    try:
        ask(r.peer, key, m.EnrolCommand(stamp_ns=11, name="Mallory", anchor_id=-1, operator="fuzz"), outcomes)
        assert outcomes.wait(lambda xs: len(xs) >= 1)
        [o] = outcomes.items
        assert (o.service, o.status) == ("vision", "refused")
        assert "anchor id -1" in o.text
        assert r.service.shell.enrolment is None, "an enrolment started for anchor -1"
        assert r.health.wait(lambda xs: xs[-1].rejected.get(key) == 1)
        # an anchor that does not exist among the person anchors
        cov = m.Covariance2(xx_m2=0.01, yy_m2=0.01)
        r.send(keys.PERSON_ANCHORS, m.PersonAnchors(stamp_ns=2, anchors=(
            m.PersonAnchor(anchor_id=3, x_m=1.5, y_m=0.3, covariance=cov, bearing_rad=0.2, distance_m=1.5,
                           grounded=True, legs_grounded=True, face_grounded=True),)))
        assert r.health.wait(lambda xs: xs[-1].handled.get(keys.PERSON_ANCHORS.key(ROBOT)) == 1)
        ask(r.peer, key, m.EnrolCommand(stamp_ns=12, name="Mallory", anchor_id=7), outcomes)
        assert outcomes.wait(lambda xs: len(xs) >= 2)
        ask(r.peer, key, m.EnrolCommand(stamp_ns=13, name="Ann", anchor_id=3), outcomes)
        assert outcomes.wait(lambda xs: len(xs) >= 3)
        assert [o.status for o in outcomes.items[1:]] == ["refused", "accepted"]
        assert "anchor 7 does not exist (anchors now: 3)" in outcomes.items[1].text
        assert r.service.shell.enrolment is not None and r.service.shell.enrolment.name == "Ann"
    finally:
        r.close()


def _anchoring(transport, clock=None):
    from anchorbot.services.anchoring.__main__ import AnchoringSettings
    from anchorbot.services.anchoring.service import build
    service = build(load_settings(AnchoringSettings, env={"ANCHORBOT_ROBOT__NAME": ROBOT}), transport, clock=clock)
    thread = threading.Thread(target=service.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while service.state != "running" and time.monotonic() < deadline:
        time.sleep(0.01)
    return service, thread


def test_anchoring_refuses_an_anchor_that_does_not_exist_and_a_name_nobody_has(tmp_path):
    bus = MemoryBus()
    side, peer = MemoryTransport(bus), MemoryTransport(bus)
    service, thread = _anchoring(side)
    key = keys.INTEREST_COMMAND.key(ROBOT)
    try:
        now = time.time_ns()
        face = m.FacePercept(bearing_rad=0.0, distance_m=2.0, height_m=1.7, box_px=(10, 10, 40, 40),
                             identity=(m.IdentityScore(name="Alice", probability=0.9),
                                       m.IdentityScore(name="unknown", probability=0.1)))
        peer.publish(keys.FACE_PERCEPTS.key(ROBOT), encode(m.FacePercepts(stamp_ns=now, percepts=(face,))))
        got = []
        for i, text in enumerate(("anchor:9", "follow bob", "follow alice")):
            outcomes = Inbox()
            ask(peer, key, m.InterestCommand(stamp_ns=now + i, description=text, operator="op"), outcomes)
            assert outcomes.wait(lambda xs: len(xs) >= 1)
            got.append((outcomes.items[0].status, outcomes.items[0].text))
        assert got[0][0] == "refused" and "anchor 9 does not exist" in got[0][1]
        assert got[1][0] == "refused" and "nobody called 'bob' is enrolled (enrolled: Alice)" in got[1][1]
        assert got[2] == ("accepted", "looking for 'follow alice'")
        assert service.rejected[key] == 2 and service.handled[key] == 1
    finally:
        service.stop()
        thread.join(5)
        side.close()
        peer.close()


@pytest.mark.zenoh
def test_the_operator_cli_prints_the_services_reason_and_validates_locally(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    side = ZenohTransport(mode="peer", listen=[endpoint], multicast_scouting=False)
    service, thread = _anchoring(side)
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def cli(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "anchorbot.tools.ops.operator", *argv, "--robot", ROBOT, "--connect", endpoint,
                               "--timeout", "5"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    try:
        out = cli("follow", "anchor:9")
        assert out.returncode == 2, out.stderr
        assert "anchoring refused: anchor 9 does not exist" in out.stderr
        out = cli("follow", "nearest", "--wait", "0")
        assert out.returncode == 0 and "anchoring accepted" in out.stderr, out.stderr
        out = cli("enrol", "Alice", "--anchor-id", "-1")  # refused before anything is sent
        assert out.returncode == 2 and "invalid command: anchor id -1" in out.stderr, out.stderr
        assert service.rejected[keys.INTEREST_COMMAND.key(ROBOT)] == 1
    finally:
        service.stop()
        thread.join(5)
        side.close()


# ------------------------------------------------------------------ the enrolled faces on disk

def test_the_identities_file_is_0600_in_a_0700_state_directory(tmp_path, monkeypatch):
    from anchorbot.services.vision.identity_store import save_identities
    from anchorbot.services.vision.service import VisionSettings, identities_path
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("XDG_STATE_HOME", raising=False)
    os.umask(0o022)
    settings = load_settings(VisionSettings, ROOT / "config" / "sim.toml", env={})
    path = identities_path(settings.vision)
    assert path.is_relative_to(tmp_path / ".local" / "state"), path
    ident = type("Ident", (), {"eigenvalues": [1.0], "names": [], "models": {}, "samples": {}})()
    save_identities(path, ident)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
