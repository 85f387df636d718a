"""Write a zenoh configuration for a secured robot: a machine's json5 + (for a router) access control + its user.

    # the machine's router: access control (deploy/access_matrix.py), the user dictionary, its own
    # user and its TLS certificate for the link between the routers (deploy/router_certificates.py)
    python deploy/zenoh_secure_config.py --machine-config config/zenoh-router-pc1.json5 --acl \
        --user router-pc1 --tls-dir /run/credentials/anchorbot-router.service --tls-stem router --router-of pc1 \
        --password-file PW --dictionary /run/credentials/anchorbot-router.service/zenoh-users.txt \
        --out /etc/anchorbot/credentials/router/zenoh.json5
    # a service (a client of the router): its user only
    python deploy/zenoh_secure_config.py --machine-config config/zenoh-pc1.json5 --user base \
        --password-file PW --out /etc/anchorbot/credentials/base/zenoh.json5

Zenoh json5 has no include, so install.sh composes one file per service with zenoh itself (the
result is what zenoh parsed, written back as JSON, so a file that is written also loads). The
password is read from a file, never from the command line (it would show in `ps`).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import access_matrix  # noqa: E402  (deploy/access_matrix.py, beside this file)


def router_tls(tls_dir: str | Path, machine: str, stem: str | None = None) -> dict[str, object]:
    """transport/link/tls of a router: mutual TLS with its own certificate and the robot's CA. A
    Zenoh id proves nothing (any client may set any id); usrpwd only authenticates the side that
    opens a link; the certificate proves either side to the other (deploy/router_certificates.py)."""
    d = Path(tls_dir)
    stem = stem or f"router-{machine}"  # "router": the credential names of anchorbot-router.service
    key, pem = str(d / f"{stem}.key"), str(d / f"{stem}.pem")
    return {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True, "verify_name_on_connect": True,
            "listen_private_key": key, "listen_certificate": pem,
            "connect_private_key": key, "connect_certificate": pem}


def secure_config_text(machine_config: str | Path, access_control: str | Path | dict | None, user: str | None,
                       password: str | None, dictionary: str | Path | None,
                       overrides: dict[str, object] | None = None, zid: str | None = None,
                       tls: dict[str, object] | None = None) -> str:
    """The composed configuration as JSON text (loads with zenoh.Config.from_json5). access_control:
    a json5 file or the section itself (deploy/access_matrix.access_control())."""
    import zenoh

    config = zenoh.Config.from_file(str(machine_config))
    if isinstance(access_control, dict):
        config.insert_json5("access_control", json.dumps(access_control))
    elif access_control is not None:
        config.insert_json5("access_control", Path(access_control).read_text())
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(tls))
    if zid is not None:
        config.insert_json5("id", json.dumps(zid))
    if user is not None:
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    if dictionary is not None:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary)))
    for key, value in (overrides or {}).items():
        config.insert_json5(key, json.dumps(value))
    text = str(config)
    zenoh.Config.from_json5(text)  # what we write must load
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zenoh_secure_config.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--machine-config", required=True, help="config/zenoh-pcN.json5")
    p.add_argument("--access-control", help="an access_control json5 file (omit, and no --acl: no ACL)")
    p.add_argument("--acl", action="store_true", help="the access control of deploy/access_matrix.py")
    p.add_argument("--user", help="the zenoh user this process authenticates as")
    p.add_argument("--zid", help="a fixed zenoh id (hex); identifies nothing, only for logs")
    p.add_argument("--tls-dir", help="ca.pem and router-<machine>.key/.pem (deploy/router_certificates.py)")
    p.add_argument("--router-of", choices=["pc1", "pc2"], help="with --tls-dir: whose router this is")
    p.add_argument("--tls-stem", help="with --tls-dir: key and certificate are STEM.key/.pem (default router-<machine>)")
    p.add_argument("--password-file", help="file whose first line is the user's password")
    p.add_argument("--dictionary", help="user:password file a router checks its clients against")
    p.add_argument("--out", required=True, help="where to write the composed json5 (mode 0600: it holds a password)")
    args = p.parse_args(argv)
    password = None
    if args.password_file:
        password = Path(args.password_file).read_text().splitlines()[0].strip()
    if bool(args.tls_dir) != bool(args.router_of):
        p.error("--tls-dir and --router-of go together")
    try:
        acl = access_matrix.access_control() if args.acl else args.access_control
        tls = router_tls(args.tls_dir, args.router_of, args.tls_stem) if args.tls_dir else None
        text = secure_config_text(args.machine_config, acl, args.user, password, args.dictionary,
                                  zid=args.zid, tls=tls)
    except Exception as exc:  # zenoh.ZError, OSError: one line, not a traceback (zenoh's own spans lines)
        print(f"zenoh_secure_config.py: {args.machine_config}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    out = Path(args.out)
    fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("// generated by deploy/zenoh_secure_config.py; edit the sources and re-run install.sh\n")
        f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
