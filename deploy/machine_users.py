"""Which users exist and where they connect: the part of deploy/access_matrix.py that install.sh
needs before the project's venv exists (standard library only).

    python3 deploy/machine_users.py pc2     # the users whose passwords pc2's router checks
"""
from __future__ import annotations

import sys

# The routers' users (usrpwd: pc2's router presents router-pc2 when it opens the link to pc1) and the
# common names of their certificates (deploy/router_certificates.py): the same word for both.
ROUTER_USERS = {"pc1": "router-pc1", "pc2": "router-pc2"}
# Which clients connect at each machine's router (and whose data that router forwards to the other).
MACHINE_USERS = {"pc1": ("base", "anchoring", "sim", "operator", "dashboard", "recorder"),
                 "pc2": ("vision", "operator", "dashboard", "recorder")}
SERVICES = ("base", "anchoring", "vision", "sim")  # runtime services: health, liveliness, clock pongs
CLIENT_USERS = (*SERVICES, "operator", "dashboard", "recorder")
USERS = (*CLIENT_USERS, *ROUTER_USERS.values())


def dictionary_users(machine: str) -> tuple[str, ...]:
    """Whose passwords `machine`'s router checks (its user dictionary): the clients that connect at
    it, and on pc1 pc2's router (it opens the link). pc2 never holds base's, anchoring's, sim's or
    router-pc1's password; the simulated robot ("sim", one peer) checks every client user."""
    if machine == "sim":
        return CLIENT_USERS
    return (*MACHINE_USERS[machine], *((ROUTER_USERS["pc2"],) if machine == "pc1" else ()))


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in ("pc1", "pc2", "sim"):
        print("usage: machine_users.py pc1|pc2|sim", file=sys.stderr)
        sys.exit(2)
    print(" ".join(dictionary_users(sys.argv[1])))
