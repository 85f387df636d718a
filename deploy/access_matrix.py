"""Who may put what on the robot's bus: the routers' access control, built from the system graph's
puts (common/system.toml), and what the access tests check against (tests/test_security_access_matrix.py).

Every process is a client of its machine's router and authenticates with its own user (usrpwd);
the two routers know each other by their TLS certificates (the robot's own CA, mutual TLS on the
link pc2's router opens to pc1's), never by a Zenoh id, which any client may choose. Everyone
authenticated may subscribe anything below anchorbot/** and query anything but the operator's
command keys (op/**: operator commands are queries with replies, common/operator_query.py), which
only the graph's `queries` users may query and only its `answers` services answer; puts, deletes,
replies, liveliness tokens and queryables are allowed only on the keys listed here, per user.

    python deploy/access_matrix.py            # the access_control section as JSON (what the routers get)
    python deploy/access_matrix.py --table    # the matrix, one row per user
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _path in (str(ROOT), str(Path(__file__).resolve().parent)):  # run as deploy/access_matrix.py
    if _path not in sys.path:
        sys.path.insert(0, _path)

from machine_users import CLIENT_USERS, MACHINE_USERS, ROUTER_USERS, SERVICES, USERS, dictionary_users  # noqa: E402,F401

from anchorbot.common import keys, system_graph  # noqa: E402

# What each user may put (key suffixes below anchorbot/<robot>/), from the system graph
# (common/system.toml): a node's published topics and side channels, a service's own health keys
# (health/**/<service>), a router what its machine's clients may put. Only keys under cmd/ and
# anchor/interest move hardware: only base and anchoring publish those, and anchor/interest only
# anchoring. op/ is the operator's.
PUTS: dict[str, tuple[str, ...]] = {u: system_graph.load().puts(u) for u in USERS}
SUBSCRIBES: dict[str, tuple[str, ...]] = {u: ("**",) for u in USERS}
# Operator commands as queries: who may send them, who may answer them (the graph's queries/answers).
QUERIES: dict[str, tuple[str, ...]] = {u: system_graph.load().queries(u) for u in USERS}
ANSWERS: dict[str, tuple[str, ...]] = {u: system_graph.load().answers(u) for u in USERS}
_COMMANDS = {s for keys_ in (*QUERIES.values(), *ANSWERS.values()) for s in keys_}
#: what everyone may query: every topic that is not a command answered as a query, and health/**
OPEN_QUERIES: tuple[str, ...] = tuple(t.suffix for t in keys.TOPICS if t.suffix not in _COMMANDS) + ("health/**",)


def key_exprs(suffixes: tuple[str, ...]) -> list[str]:
    return [f"{keys.PREFIX}/*/{s}" for s in suffixes]


def may_put(user: str, key: str) -> bool:
    """Whether the declared matrix lets `user` put on the concrete key `key` (anchorbot/<robot>/...)."""
    import zenoh

    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(e).includes(k) for e in key_exprs(PUTS.get(user, ())))


def may_query(user: str, key: str) -> bool:
    """Whether the declared matrix lets `user` send a query on the concrete key `key`."""
    import zenoh

    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(e).includes(k) for e in key_exprs((*OPEN_QUERIES, *QUERIES.get(user, ()))))


def access_control() -> dict:
    """The `access_control` section of both routers (eclipse-zenoh 1.x), default deny."""
    rules = [
        {"id": "observe", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": key_exprs(("**",))},
        {"id": "query", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": key_exprs(OPEN_QUERIES)},
        {"id": "receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable", "query"],
         "key_exprs": key_exprs(("**",))},
    ]
    subjects, policies = [], []
    for user in USERS:
        own = []
        if PUTS[user]:
            rules.append({"id": f"put-{user}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
                          "key_exprs": key_exprs(PUTS[user])})
            own.append(f"put-{user}")
        if ANSWERS[user]:
            rules.append({"id": f"answer-{user}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": key_exprs(ANSWERS[user])})
            own.append(f"answer-{user}")
        if QUERIES[user]:
            rules.append({"id": f"query-{user}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["query"], "key_exprs": key_exprs(QUERIES[user])})
            own.append(f"query-{user}")
        if user in ROUTER_USERS.values():
            # pc2's router opens the link, so pc1 also checks its password; pc1's router is known to
            # pc2's by its certificate alone. A client with a router's password but no certificate
            # matches neither subject and may do nothing.
            subject = {"id": user, "cert_common_names": [user]}
            if user == ROUTER_USERS["pc2"]:
                subject["usernames"] = [user]
        else:
            subject = {"id": user, "usernames": [user]}
        subjects.append(subject)
        policies.append({"id": user, "subjects": [user], "rules": ["observe", "query", "receive", *own]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def table() -> str:
    width = max(map(len, USERS))
    return "\n".join(f"{u:<{width}}  puts: {', '.join(PUTS[u]) or '-'}"
                     + (f"; answers: {', '.join(ANSWERS[u])}" if ANSWERS[u] else "")
                     + (f"; queries: {', '.join(QUERIES[u])}" if QUERIES[u] else "") for u in USERS) + \
        f"\n{'everyone':<{width}}  subscribes: {keys.PREFIX}/**"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="access_matrix.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--table", action="store_true", help="print the matrix instead of the ACL")
    args = p.parse_args(argv)
    print(table() if args.table else json.dumps(access_control(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
