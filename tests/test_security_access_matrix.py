"""Issue 14: no identity other than pc2's router can act as a router, and the routers enforce exactly
the declared matrix (deploy/access_matrix.py).

Every client login (each user, and each router's user with its password but no certificate) with
every Zenoh id (the routers' old fixed ids ab00a1, ab00a2, and an ordinary one), at either router,
puts on every key; receivers at both routers record what arrives. The observed matrix must equal
the declared one: a put arrives at the login's own router iff the user may put the key, and at the
other router iff, in addition, the forwarding router may. Before the fix a dashboard login with id
ab00a2 put cmd/velocity, anchor/interest and op/interest (the routers' policy matched the id).
"""
from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

pytestmark = pytest.mark.zenoh
zenoh = pytest.importorskip("zenoh")

from anchorbot.common import keys  # noqa: E402
from tests.security_robot import OPENSSL, SecureRobot, access_matrix  # noqa: E402

if OPENSSL is None:
    pytest.skip("needs openssl for the routers' certificates", allow_module_level=True)

ROBOT = "acl"
MACHINES = ("pc1", "pc2")
LOGINS = (*access_matrix.CLIENT_USERS, *access_matrix.ROUTER_USERS.values())
ZIDS = ("ab00a1", "ab00a2", None)
KEYS = tuple(t.key(ROBOT) for t in keys.TOPICS) + tuple(
    k for s in access_matrix.SERVICES
    for k in (keys.health_status(ROBOT, s), keys.clock_pong(ROBOT, s))) + (keys.clock_ping(ROBOT),)
# a service of each machine: it may declare a queryable on its own health keys (the sentinel of each
# session) and its router may forward that declaration to the other machine
RECEIVER = {"pc1": "base", "pc2": "vision"}


def probe_key(machine: str) -> str:
    return f"anchorbot/{ROBOT}/health/probe-{machine}/{RECEIVER[machine]}"


def expected_reach(login: str, at: str, key: str, receiver_at: str) -> bool:
    """The declared matrix: a client put reaches a receiver at its own router iff the user may put
    the key, at the other one iff the forwarding router may too. A router's password without its
    certificate is no router: it may put nothing."""
    if login not in access_matrix.CLIENT_USERS:
        return False
    if not access_matrix.may_put(login, key):
        return False
    return at == receiver_at or access_matrix.may_put(access_matrix.ROUTER_USERS[at], key)


class Receivers:
    """A service's client at each router, subscribed to everything, answering the sentinel queries."""

    def __init__(self, robot: SecureRobot):
        self.lock = threading.Lock()
        self.got: set[tuple[str, str, str, str, str]] = set()  # (receiver_at, at, login, zid, key)
        self.sessions, self.handles = [], []
        for machine in MACHINES:
            s = robot.client(RECEIVER[machine], machine)
            self.sessions.append(s)
            self.handles.append(s.declare_subscriber(f"anchorbot/{ROBOT}/**", self._on(machine)))
            self.handles.append(s.declare_queryable(probe_key(machine),
                                                    lambda q, m=machine: q.reply(probe_key(m), m.encode())))

    def _on(self, machine: str):
        def on_sample(sample) -> None:
            payload = sample.payload.to_bytes().decode(errors="replace")
            parts = payload.split("|")
            if len(parts) == 3:
                with self.lock:
                    self.got.add((machine, *parts, str(sample.key_expr)))
        return on_sample

    def hello(self) -> None:
        """Each receiver puts on its own health key: what every subscriber should be sent."""
        for machine, s in zip(MACHINES, self.sessions):
            s.put(keys.health_status(ROBOT, RECEIVER[machine]), f"hello-{machine}".encode())

    def close(self) -> None:
        for h in self.handles:
            h.undeclare()
        for s in self.sessions:
            s.close()


def _sentinel(session, machine: str, timeout_s: float = 3.0) -> bool:
    """True once the receiver at `machine` answered a query sent after this session's puts (one
    link, one order: the puts before it have been routed)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if any(r.ok is not None for r in session.get(probe_key(machine), timeout=1.0)):
            return True
    return False


def run_login(robot: SecureRobot, receivers: Receivers, login: str, at: str, zid: str | None) -> dict:
    """One client session: subscribe, put every key, then the sentinels; what it saw."""
    session = robot.client(login, at, zid=zid)
    seen: set[str] = set()
    tag = zid or "ordinary"
    try:
        sub = session.declare_subscriber(f"anchorbot/{ROBOT}/**",
                                         lambda s: seen.add(s.payload.to_bytes().decode(errors="replace")))
        pub = session.declare_publisher(KEYS[0])
        end = time.monotonic() + 3.0  # the router's declarations reached the client: it will send
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.01)
        for key in KEYS:
            session.put(key, f"{at}|{login}|{tag}".encode())
        sentinels = {m: _sentinel(session, m, 3.0 if login in access_matrix.CLIENT_USERS else 0.5)
                     for m in MACHINES}
        end = time.monotonic() + (3.0 if login in access_matrix.CLIENT_USERS else 0.3)
        while time.monotonic() < end and not {"hello-pc1", "hello-pc2"} <= seen:
            receivers.hello()
            time.sleep(0.02)
        pub.undeclare()
        sub.undeclare()
    finally:
        session.close()
    return {"sentinels": sentinels, "seen": {h for h in seen if h.startswith("hello-")}}


@pytest.fixture(scope="module")
def secure_robot(tmp_path_factory):
    robot = SecureRobot(tmp_path_factory.mktemp("secure-robot"))
    try:
        assert robot.linked(), "pc2's router did not link to pc1's over mutual TLS"
        yield robot
    finally:
        robot.close()


def observe(robot: SecureRobot) -> tuple[set, dict]:
    """Run every login x id x router; sessions with the same id one after the other (an id is one
    node to zenoh), the three ids in parallel."""
    receivers = Receivers(robot)
    results: dict = {}
    try:
        def lane(zid):
            for at in MACHINES:
                for login in LOGINS:
                    results[(at, login, zid or "ordinary")] = run_login(robot, receivers, login, at, zid)
        with ThreadPoolExecutor(len(ZIDS)) as pool:
            list(pool.map(lane, ZIDS))
        # no-policy logins have no sentinel of their own: a last round of every policy login's
        # sentinels at both routers bounds what could still be in flight
        for machine in MACHINES:
            s = robot.client("dashboard", machine)
            try:
                assert all(_sentinel(s, m) for m in MACHINES)
            finally:
                s.close()
        with receivers.lock:
            return set(receivers.got), results
    finally:
        receivers.close()


def test_every_login_with_every_id_gets_exactly_the_declared_matrix(secure_robot):
    got, results = observe(secure_robot)
    expected = {(rx, at, login, zid or "ordinary", key)
                for rx in MACHINES for at in MACHINES for login in LOGINS for zid in ZIDS for key in KEYS
                if expected_reach(login, at, key, rx)}
    unexpected = sorted(got - expected)
    missing = sorted(expected - got)
    assert not unexpected, f"{len(unexpected)} puts the matrix forbids arrived, e.g. {unexpected[:8]}"
    assert not missing, f"{len(missing)} puts the matrix allows did not arrive, e.g. {missing[:8]}"
    # who may subscribe: every authenticated client is sent everything; a router's password alone nothing
    for (at, login, zid), r in results.items():
        want = {"hello-pc1", "hello-pc2"} if login in access_matrix.CLIENT_USERS else set()
        assert r["seen"] == want, (at, login, zid, r["seen"])
        if login in access_matrix.CLIENT_USERS:
            assert all(r["sentinels"].values()), (at, login, zid, r["sentinels"])
    # the claims, independent of the table: motion and operator keys
    def putters(suffix: str) -> set[str]:
        return {login for (_, _, login, _, key) in got if key == f"anchorbot/{ROBOT}/{suffix}"}
    assert putters("anchor/interest") == {"anchoring"}
    assert putters("cmd/velocity") == {"base"} and putters("cmd/ptz") == {"anchoring"}
    assert putters("op/interest") == putters("op/enrol") == set()  # operator commands are queries (issue 12)
    assert not {login for (_, _, login, _, _) in got} & {"dashboard", "recorder", *access_matrix.ROUTER_USERS.values()}
    # and the id changes nothing
    by_id = {}
    for rx, at, login, zid, key in got:
        by_id.setdefault(zid, set()).add((rx, at, login, key))
    assert by_id.get("ab00a1") == by_id.get("ab00a2") == by_id.get("ordinary")


def test_a_certificate_of_another_ca_is_refused_at_the_routers_tls_endpoint(secure_robot, tmp_path):
    """Someone who made their own 'router-pc2' certificate cannot open the routers' link."""
    import router_certificates  # deploy/ is on sys.path (tests/security_robot.py)
    from zenoh_secure_config import router_tls

    ca_key, ca_pem = router_certificates.ensure_ca(tmp_path / "evil", "evil-ca")
    router_certificates.make_certificate(tmp_path / "evil", "router-pc2", ["127.0.0.1"], ca_key, ca_pem)
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", f'["tls/127.0.0.1:{secure_robot.tls_port}"]')
    config.insert_json5("connect/timeout_ms", "1500")
    config.insert_json5("transport/link/tls", json.dumps(router_tls(tmp_path / "evil", "pc2")))
    config.insert_json5("transport/auth/usrpwd/user", '"router-pc2"')
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(secure_robot.passwords["router-pc2"]))
    with pytest.raises(zenoh.ZError):
        zenoh.open(config).close()
