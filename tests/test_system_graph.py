"""The system graph (common/system.toml, issue 13) against what it declares: the services' specs,
README's service table, the access control, deploy/machine_users.py, the systemd units and targets,
the processes `up`, `experiment` and `bench latency` start, the sim's lockstep gate, anchoring's
liveliness watches."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from anchorbot.common import keys, service_main, system_graph
from anchorbot.common.runtime import Service, ServiceSpec
from anchorbot.common.settings import load_settings
from anchorbot.common.transport import MemoryTransport

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "deploy"))
import access_matrix  # noqa: E402
import machine_users  # noqa: E402

G = system_graph.load()


def test_the_graph_names_only_topics_of_common_keys_with_their_message_types(tmp_path):
    bad = (ROOT / "common" / "system.toml").read_text().replace(
        '{ topic = "percept/legs", type = "LegPercepts" },', '{ topic = "percept/legs", type = "FacePercepts" },', 1)
    path = tmp_path / "system.toml"
    path.write_text(bad)
    with pytest.raises(system_graph.SystemGraphError) as exc:
        system_graph.load(path)
    assert "percept/legs carries LegPercepts, not FacePercepts" in str(exc.value)
    assert "\n" not in str(exc.value)
    path.write_text("[nodes\n")
    with pytest.raises(system_graph.SystemGraphError, match="system graph"):
        system_graph.load(path)


def test_check_spec_refuses_what_the_graph_does_not_declare():
    G.check_spec("anchoring", [keys.LEG_PERCEPTS], [keys.PERSON_ANCHORS])  # a declared subset is fine
    with pytest.raises(system_graph.SystemGraphError) as exc:
        G.check_spec("vision", [keys.LEG_PERCEPTS], [keys.VELOCITY_COMMAND])
    text = str(exc.value)
    assert "service 'vision' subscribes percept/legs and publishes cmd/velocity" in text
    assert "[nodes.vision]" in text
    with pytest.raises(system_graph.SystemGraphError, match="not a node"):
        G.check_spec("nobody", [], [])
    with pytest.raises(system_graph.SystemGraphError, match="not a service"):
        G.check_spec("operator", [], [])


def test_a_service_outside_the_graph_does_not_start(monkeypatch, capsys):
    """run_service: exit 2 (a configuration error, never restarted) with the one-line reason."""
    monkeypatch.setattr(service_main.ZenohTransport, "from_settings", staticmethod(lambda z: MemoryTransport()))
    from anchorbot.services.anchoring.__main__ import AnchoringSettings

    def build(settings, transport, args):
        return Service(ServiceSpec("anchoring", outputs=[keys.VELOCITY_COMMAND]), transport, "t")

    code = service_main.run_service(service_main.service_parser("anchorbot anchoring", "test"), AnchoringSettings,
                                    build, [])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("anchorbot anchoring: service 'anchoring' publishes cmd/velocity, which the system graph")


def test_the_services_built_as_configured_keep_to_the_graph(tmp_path):
    from anchorbot.services.anchoring.__main__ import AnchoringSettings
    from anchorbot.services.anchoring.service import build as build_anchoring
    from anchorbot.services.base.service import BaseSettings, build_service
    from anchorbot.services.vision.service import VisionSettings
    from anchorbot.services.vision.service import build_service as build_vision

    anchoring = build_anchoring(load_settings(AnchoringSettings, env={}), MemoryTransport())
    base_cfg = tmp_path / "base.toml"
    base_cfg.write_text("[base.can]\nenabled = false\n[base.ptz]\nenabled = false\n")
    base_settings = load_settings(BaseSettings, base_cfg, env={})

    class Replay:  # what build_service needs of a ScanReplay (--scans): it then publishes scans too
        def start(self, service):
            pass

    base = build_service(base_settings, MemoryTransport(), replay=Replay())
    vision_cfg = tmp_path / "vision.toml"
    vision_cfg.write_text(f'[vision]\nsource = "bus"\ndebug_image = true\nidentities_file = "{tmp_path / "p.npz"}"\n')
    vision = build_vision(load_settings(VisionSettings, vision_cfg, env={}), MemoryTransport())
    for service in (anchoring, base, vision):
        G.check_spec(service.spec.name, service.spec.inputs, service.spec.outputs)
    # anchoring watches the tokens of the percept sources the graph names
    watched = {k.rsplit("/", 1)[-1] for k, _ in anchoring._liveliness_watches}
    assert watched == {w.split(":")[1] for w in G.node("anchoring").watches if w.startswith("alive:")}


def test_the_sims_step_barrier_listens_to_exactly_the_declared_topics():
    from anchorbot.common.transport import MemoryBus
    from anchorbot.services.sim.service import step_barrier

    bus = MemoryBus()
    sim = Service(ServiceSpec("sim", lockstep_ack=False), MemoryTransport(bus), "t")
    barrier = step_barrier(sim)
    try:
        heard = {sub.key_expr.removeprefix("anchorbot/t/") for sub in bus.subscribers}
    finally:
        barrier.close()
    assert heard == set(G.subscribes("sim"))
    assert all(u.when == "lockstep" for u in G.node("sim").subscribes)
    # the barrier waits for every service that declares the acknowledgement, and only those
    assert set(barrier.services) == {n for n in G.services() if keys.STEP_DONE.suffix in G.publishes(n)} \
        == {"base", "anchoring", "vision"}


def test_readme_service_table_is_the_generated_one():
    readme = (ROOT / "README.md").read_text()
    table = G.service_table()
    assert table in readme, ("README's service table differs from the system graph's; paste the output of "
                             "`anchorbot system --table`")
    out = subprocess.run([sys.executable, "-m", "anchorbot.tools.cli", "system", "--table"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == table


def test_the_access_control_puts_are_the_graphs_and_only_base_and_anchoring_move_hardware():
    assert access_matrix.PUTS == {u: G.puts(u) for u in access_matrix.USERS}
    for user, puts in access_matrix.PUTS.items():
        moving = [s for s in puts if s.startswith("cmd/") or s == keys.ANCHOR_OF_INTEREST.suffix]
        allowed = {"base": {"cmd/velocity"}, "anchoring": {"cmd/ptz", "anchor/interest"},
                   "router-pc1": {"cmd/velocity", "cmd/ptz", "anchor/interest"}}.get(user, set())
        assert set(moving) <= allowed, f"{user} may put {moving}"
    assert not any(s.startswith(("cmd/", "anchor/")) for s in access_matrix.PUTS["router-pc2"])


def test_only_the_operator_queries_the_command_keys_and_their_services_answer_them():
    """Operator commands are queries (common/operator_query.py): the ACL's query and answer keys
    are the graph's, nobody else may query op/**, and each command has exactly one answering service."""
    assert access_matrix.QUERIES == {u: G.queries(u) for u in access_matrix.USERS}
    assert access_matrix.ANSWERS == {u: G.answers(u) for u in access_matrix.USERS}
    commands = {keys.INTEREST_COMMAND.suffix, keys.ENROL_COMMAND.suffix}
    assert not commands & set(access_matrix.OPEN_QUERIES)
    for user in access_matrix.USERS:
        for suffix in commands:
            allowed = user == "operator" or user.startswith("router-")
            assert access_matrix.may_query(user, f"anchorbot/r/{suffix}") == allowed, (user, suffix)
        assert access_matrix.may_query(user, keys.enrolled_people("r"))  # anchoring asks vision
    answering = {s: [n for n in G.services() if s in G.answers(n)] for s in commands}
    assert answering == {"op/interest": ["anchoring"], "op/enrol": ["vision"]}


def test_machine_users_agree_with_the_graph():
    assert machine_users.SERVICES == G.services()
    assert machine_users.CLIENT_USERS == G.clients()
    for machine, users in machine_users.MACHINE_USERS.items():
        assert users == G.clients_at(machine), machine
    assert machine_users.ROUTER_USERS == {m: mach.router for m, mach in G.machines.items() if mach.router}


def _unit(path: Path) -> dict[str, list[str]]:
    """key -> values of a systemd unit file (keys may repeat)."""
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            out.setdefault(k.strip(), []).append(v.strip())
    return out


def test_the_systemd_units_and_targets_are_the_graphs():
    deploy = ROOT / "deploy"
    declared = {node.unit for node in G.nodes.values() if node.unit}
    assert declared == {p.name for p in deploy.glob("*.service")}
    for name in G.services():
        node = G.node(name)
        unit = _unit(deploy / node.unit)
        machine = G.machines[node.machine]
        assert unit["ExecStart"] == [f"/opt/anchorbot/venv/bin/anchorbot {name}"], name
        assert unit["User"] == [f"anchorbot-{name}"], name
        assert f"ANCHORBOT_CONFIG=/etc/anchorbot/{Path(machine.config).name}" in unit["Environment"], name
        assert unit["WantedBy"] == [machine.target or "multi-user.target"], name
        if machine.target:
            assert unit["PartOf"] == [machine.target] and unit["Requires"] == ["anchorbot-router.service"], name
    for machine_name, machine in G.machines.items():
        if machine.target is None:
            continue
        target = _unit(deploy / machine.target)
        members = G.profile("two-computers", machine_name)
        services = [f"anchorbot-{n}.service" for n in members if G.node(n).kind == "service"]
        assert target["Wants"] == [" ".join(services)], machine_name
        assert target["Requires"] == ["anchorbot-router.service"] and machine.router in members


def test_up_starts_the_profiles_services(tmp_path):
    from anchorbot.tools.ops.up import parser, plan_children

    def names(*argv: str) -> list[str]:
        args = parser().parse_args(list(argv))
        return [c.name for c in plan_children(args, Path(args.scans) if args.scans else None, tmp_path, "hub", {})]

    assert names() == list(G.profile("sim"))
    assert names("--lockstep") == list(G.profile("lockstep"))
    assert names("--no-vision") == [n for n in G.profile("sim") if n != "vision"]
    assert names("--scans", str(tmp_path)) == list(G.profile("replay"))
    assert names("--record", str(tmp_path / "r.mcap"), "--dashboard")[-2:] == ["record", "dashboard"]


def test_experiment_and_bench_latency_start_the_profiles_services():
    from anchorbot.tools.bench import latency
    from anchorbot.tools.eval.experiment import RunConfig, service_children

    kids = service_children(RunConfig(setup=1, seed=0), Path("/nonexistent"))
    assert [c.name for c in kids] == list(G.profile("lockstep"))
    assert latency.SERVICES == G.profile("bench")
    assert {n: latency.MACHINE[n] for n in latency.SERVICES} == {
        n: m for m, members in G.profiles["bench"].machines.items() for n in members}


def test_install_sh_installs_the_graphs_services_and_users_per_machine():
    script = (ROOT / "deploy" / "install.sh").read_text()
    cases = dict(re.findall(r'^\s+(pc1|pc2|sim)\) (SERVICES="[^;]*"; TOML=[^;]*);', script, re.M))
    assert set(cases) == set(G.machines)
    for machine_name, machine in G.machines.items():
        services = " ".join(n for n in G.services() if G.node(n).machine == machine_name)
        assert cases[machine_name] == f'SERVICES="{services}"; TOML={Path(machine.config).name}', machine_name
    users = re.search(r'^ALL_USERS="([^"]*)"', script, re.M).group(1).split()
    assert sorted(users) == sorted(G.nodes)
