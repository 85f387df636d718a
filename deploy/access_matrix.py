"""Who may put what on the robot's bus: the routers' access control, built from the system graph's
puts (common/system.toml), and what the access tests check against (tests/test_security_access_matrix.py).

Every process is a client of its machine's router and authenticates with its own user (usrpwd);
the two routers know each other by their TLS certificates (the robot's own CA, mutual TLS on the
link pc2's router opens to pc1's), never by a Zenoh id, which any client may choose. Everyone
authenticated may subscribe (and query) anything below anchorbot/**; puts, deletes, replies,
liveliness tokens and queryables are allowed only on the keys listed here, per user.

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

from common import keys, system_graph  # noqa: E402

# What each user may put (key suffixes below anchorbot/<robot>/), from the system graph
# (common/system.toml): a node's published topics and side channels, a service's own health keys
# (health/**/<service>), a router what its machine's clients may put. Only keys under cmd/ and
# anchor/interest move hardware: only base and anchoring publish those, and anchor/interest only
# anchoring. op/ is the operator's.
PUTS: dict[str, tuple[str, ...]] = {u: system_graph.load().puts(u) for u in USERS}
SUBSCRIBES: dict[str, tuple[str, ...]] = {u: ("**",) for u in USERS}


def key_exprs(suffixes: tuple[str, ...]) -> list[str]:
    return [f"{keys.PREFIX}/*/{s}" for s in suffixes]


def may_put(user: str, key: str) -> bool:
    """Whether the declared matrix lets `user` put on the concrete key `key` (anchorbot/<robot>/...)."""
    import zenoh

    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(e).includes(k) for e in key_exprs(PUTS.get(user, ())))


def access_control() -> dict:
    """The `access_control` section of both routers (eclipse-zenoh 1.x), default deny."""
    rules = [
        {"id": "observe", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
         "key_exprs": key_exprs(("**",))},
        {"id": "receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
         "key_exprs": key_exprs(("**",))},
    ]
    subjects, policies = [], []
    for user in USERS:
        if PUTS[user]:
            rules.append({"id": f"put-{user}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
                          "key_exprs": key_exprs(PUTS[user])})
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
        policies.append({"id": user, "subjects": [user],
                         "rules": ["observe", "receive"] + ([f"put-{user}"] if PUTS[user] else [])})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def table() -> str:
    width = max(map(len, USERS))
    return "\n".join(f"{u:<{width}}  puts: {', '.join(PUTS[u]) or '-'}" for u in USERS) + \
        f"\n{'everyone':<{width}}  subscribes: {keys.PREFIX}/**"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="access_matrix.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--table", action="store_true", help="print the matrix instead of the ACL")
    args = p.parse_args(argv)
    print(table() if args.table else json.dumps(access_control(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
