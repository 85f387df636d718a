"""The system graph (common/system.toml) as frozen models: nodes, the topics each publishes and
subscribes with their message types, side channels, machines and launch profiles (issue 13).

One declaration the rest is checked against or generated from: `check_spec` refuses a ServiceSpec
that publishes or subscribes outside its node (common/service_main.py calls it at start),
`puts` is what deploy/access_matrix.py allows each user, `service_table` is README's table
(`anchorbot system --table`), `profile` is what `up`, `experiment` and `bench latency` start.
"""
from __future__ import annotations

import functools
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from anchorbot.common import keys

GRAPH_FILE = Path(__file__).with_name("system.toml")
#: Health, liveliness, clock pongs and command outcomes are put per service; the ACL allows this.
OWN_HEALTH = "health/**/{service}"


class SystemGraphError(ValueError):
    """The graph file is wrong, or a service does not keep to it (one line, for the user)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class TopicUse(_Frozen):
    """One topic a node publishes or subscribes: key suffix, message type, on which settings."""

    topic: str
    type: str
    when: str = ""  # empty: always


class Node(_Frozen):
    """A process that talks on the bus: a runtime service, a client tool, or a machine's router."""

    kind: Literal["service", "client", "router"]
    machine: str  # its home machine (a key of [machines], or "any")
    machine_note: str = ""  # what README's table says instead of the machine's name
    connects_at: tuple[str, ...] = ()  # whose routers it logs in at (default: its machine's)
    unit: str | None = None  # its systemd unit in deploy/
    summary: str
    hardware: str = ""  # what it serves off the bus (README's table)
    publishes: tuple[TopicUse, ...] = ()
    subscribes: tuple[TopicUse, ...] = ()
    puts: tuple[str, ...] = ()  # side channels it puts beyond every service's own
    answers: tuple[str, ...] = ()  # command topics it answers as queries (common/operator_query.py)
    queries: tuple[str, ...] = ()  # command topics it sends as queries
    watches: tuple[str, ...] = ()  # side channels it subscribes ("alive:<service>" for one token)

    def routers(self) -> tuple[str, ...]:
        return self.connects_at or (self.machine,)


class Channel(_Frozen):
    """A side channel: a key outside anchorbot.common.keys.TOPICS (health, liveliness, clock pings)."""

    key: str
    type: str
    summary: str
    every_service: bool = False  # every service puts its own ({service} in the key)


class Machine(_Frozen):
    summary: str
    config: str  # its settings file in the checkout
    target: str | None = None  # its systemd target in deploy/
    router: str | None = None  # its router's user (and certificate name)


class Profile(_Frozen):
    """Which nodes a launch starts, per machine, in start order."""

    summary: str
    machines: dict[str, tuple[str, ...]]


class SystemGraph(_Frozen):
    machines: dict[str, Machine]
    nodes: dict[str, Node]
    channels: dict[str, Channel]
    profiles: dict[str, Profile]

    @model_validator(mode="after")
    def _consistent(self) -> "SystemGraph":
        by_suffix = {t.suffix: t for t in keys.TOPICS}
        for name, node in self.nodes.items():
            for place in (node.machine, *node.connects_at):
                if place != "any" and place not in self.machines:
                    raise ValueError(f"node {name}: unknown machine {place!r}")
            for use in (*node.publishes, *node.subscribes):
                topic = by_suffix.get(use.topic)
                if topic is None:
                    raise ValueError(f"node {name}: {use.topic!r} is not a topic of common/keys.py")
                if topic.message.__name__ != use.type:
                    raise ValueError(f"node {name}: {use.topic} carries {topic.message.__name__}, not {use.type}")
            for suffix in (*node.answers, *node.queries):
                if suffix not in by_suffix:
                    raise ValueError(f"node {name}: {suffix!r} (answers/queries) is not a topic of common/keys.py")
            for ch in (*node.puts, *node.watches):
                base = ch.split(":", 1)[0]
                if base not in self.channels:
                    raise ValueError(f"node {name}: unknown side channel {ch!r}")
                if base == "alive" and ch != "alive" and ch[6:] != "*" and ch[6:] not in self.nodes:
                    raise ValueError(f"node {name}: {ch!r} names no node")
        for name, profile in self.profiles.items():
            for machine, members in profile.machines.items():
                if machine not in self.machines:
                    raise ValueError(f"profile {name}: unknown machine {machine!r}")
                for member in members:
                    if member not in self.nodes:
                        raise ValueError(f"profile {name}: unknown node {member!r}")
        for name, mach in self.machines.items():
            if mach.router is not None and mach.router not in self.nodes:
                raise ValueError(f"machine {name}: router {mach.router!r} is not a node")
        return self

    # ------------------------------------------------------------------ queries

    def node(self, name: str) -> Node:
        try:
            return self.nodes[name]
        except KeyError:
            raise SystemGraphError(f"{name!r} is not a node of the system graph ({GRAPH_FILE.name}: "
                                   f"{', '.join(self.nodes)})") from None

    def services(self) -> tuple[str, ...]:
        return tuple(n for n, node in self.nodes.items() if node.kind == "service")

    def clients(self) -> tuple[str, ...]:
        return tuple(n for n, node in self.nodes.items() if node.kind != "router")

    def publishes(self, name: str) -> tuple[str, ...]:
        return tuple(u.topic for u in self.node(name).publishes)

    def subscribes(self, name: str) -> tuple[str, ...]:
        return tuple(u.topic for u in self.node(name).subscribes)

    def puts(self, name: str) -> tuple[str, ...]:
        """Key suffixes `name` may put (the access control's view): its topics, its side channels,
        its own health keys; a router forwards what its machine's clients may put."""
        node = self.node(name)
        if node.kind == "router":
            machine = next(m for m, mach in self.machines.items() if mach.router == name)
            return tuple(dict.fromkeys(s for c in self.clients_at(machine) for s in self.puts(c)))
        own = (OWN_HEALTH.format(service=name),) if node.kind == "service" else ()
        return (*self.publishes(name), *(self.channels[c].key for c in node.puts
                                         if not self.channels[c].every_service
                                         and "{service}" not in self.channels[c].key), *own)

    def answers(self, name: str) -> tuple[str, ...]:
        """Command topics `name` declares a queryable on and replies to (a router: its clients')."""
        return self._per_router(name, "answers")

    def queries(self, name: str) -> tuple[str, ...]:
        """Command topics `name` may send queries on (a router: what its clients may)."""
        return self._per_router(name, "queries")

    def _per_router(self, name: str, what: str) -> tuple[str, ...]:
        node = self.node(name)
        if node.kind == "router":
            machine = next(m for m, mach in self.machines.items() if mach.router == name)
            return tuple(dict.fromkeys(s for c in self.clients_at(machine) for s in getattr(self.nodes[c], what)))
        return tuple(getattr(node, what))

    def clients_at(self, machine: str) -> tuple[str, ...]:
        """The non-router nodes that log in at `machine`'s router, in graph order."""
        return tuple(n for n in self.clients() if machine in self.nodes[n].routers())

    def profile(self, name: str, machine: str | None = None) -> tuple[str, ...]:
        """The nodes a launch profile starts (on one machine, or all), in start order."""
        try:
            p = self.profiles[name]
        except KeyError:
            raise SystemGraphError(f"no launch profile {name!r} in {GRAPH_FILE.name} "
                                   f"({', '.join(self.profiles)})") from None
        if machine is not None:
            return p.machines.get(machine, ())
        return tuple(n for members in p.machines.values() for n in members)

    def check_spec(self, name: str, inputs: Any, outputs: Any) -> None:
        """SystemGraphError unless every input and output Topic of service `name` is declared."""
        node = self.node(name)
        if node.kind != "service":
            raise SystemGraphError(f"{name!r} is a {node.kind} in the system graph, not a service")
        extra_in = [t.suffix for t in inputs if t.suffix not in self.subscribes(name)]
        extra_out = [t.suffix for t in outputs if t.suffix not in self.publishes(name)]
        problems = ([f"subscribes {', '.join(extra_in)}"] if extra_in else []) + \
                   ([f"publishes {', '.join(extra_out)}"] if extra_out else [])
        if problems:
            raise SystemGraphError(
                f"service {name!r} {' and '.join(problems)}, which the system graph does not declare "
                f"(common/{GRAPH_FILE.name}, [nodes.{name}]): declare it there, or do not use it")

    # ------------------------------------------------------------------ generated text

    def service_table(self) -> str:
        """README's table of the services: machine, what each subscribes and publishes."""
        def cell(uses: tuple[TopicUse, ...]) -> str:
            plain = [f"`{u.topic}`" for u in uses if not u.when]
            cond: dict[str, list[str]] = {}
            for u in uses:
                if u.when:
                    cond.setdefault(u.when, []).append(f"`{u.topic}`")
            parts = plain + [f"{', '.join(ts)} ({when})" for when, ts in cond.items()]
            return ", ".join(parts)

        rows = ["| service | machine | subscribes | publishes |", "|---|---|---|---|"]
        for name in self.services():
            node = self.nodes[name]
            sub = cell(node.subscribes)
            if node.hardware:
                sub = f"{node.hardware}; {sub}" if sub else node.hardware
            if node.answers:
                sub += f"; answers {', '.join(f'`{a}`' for a in node.answers)} (operator queries)"
            rows.append(f"| {name} | {node.machine_note or node.machine} | {sub} | {cell(node.publishes)} |")
        own = [c for c in self.channels.values() if c.every_service]
        extra: dict[str, list[str]] = {}
        for name in self.services():
            for ch in self.nodes[name].puts:
                extra.setdefault(ch, []).append(name)
        side = "; ".join(f"`{c.key.replace('{service}', '<service>')}` ({c.summary})" for c in own)
        side += "".join(f"; {' and '.join(who)}: `{self.channels[ch].key.replace('{service}', '<service>')}` "
                        f"({self.channels[ch].summary})" for ch, who in extra.items())
        rows.append(f"| every service | | `health/clock/ping` (answered) | {side} |")
        return "\n".join(rows)


@functools.lru_cache(maxsize=4)
def load(path: str | Path = GRAPH_FILE) -> SystemGraph:
    """The graph in `path` (default common/system.toml), validated; SystemGraphError in one line."""
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemGraphError(f"system graph {path}: {exc}") from None
    try:
        return SystemGraph.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        raise SystemGraphError(f"system graph {path}: {where + ': ' if where else ''}{first.get('msg')}") from None
