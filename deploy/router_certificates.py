"""The robot's own certificate authority and the routers' TLS certificates, made with openssl.

The link between the two routers is mutual TLS (pc2's router connects to pc1's tls endpoint): each
router proves who it is with a key only it holds, signed by a CA that exists only on the robot, and
the access control (deploy/access_matrix.py) matches the certificate's common name (router-pc1,
router-pc2), not a Zenoh id that any client could claim.

    python deploy/router_certificates.py --dir /etc/anchorbot/secrets/tls --machine pc1 --ip 10.77.0.1
    python deploy/router_certificates.py --dir /etc/anchorbot/secrets/tls --machine pc2 --ip 10.77.0.2

The CA (ca.key, ca.pem) is made on the first call and reused; its key never leaves pc1: pc2 gets
ca.pem and its own router-pc2.key/.pem only (install.sh --secrets). Keys are written mode 0600.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

DAYS = 3650  # the robot's routers: rotate by deleting the files and re-running install.sh


class CertificateError(RuntimeError):
    """openssl missing or failing."""


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertificateError("openssl not found (apt-get install openssl)")
    out = subprocess.run([exe, *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise CertificateError(f"openssl {args[0]} failed: {out.stderr.strip().splitlines()[-1:]}")


def _new_key(path: Path) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.close(fd)
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path))
    os.chmod(path, 0o600)


def ensure_ca(directory: Path, common_name: str = "anchorbot-robot-ca") -> tuple[Path, Path]:
    """(ca.key, ca.pem) in `directory`, made if absent."""
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    key, pem = directory / "ca.key", directory / "ca.pem"
    if not (key.exists() and pem.exists()):
        _new_key(key)
        _openssl("req", "-x509", "-new", "-key", str(key), "-out", str(pem), "-days", str(DAYS),
                 "-subj", f"/CN={common_name}", "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    return key, pem


def make_certificate(directory: Path, common_name: str, ips: list[str], ca_key: Path, ca_pem: Path) -> tuple[Path, Path]:
    """(NAME.key, NAME.pem): a key and a certificate for `common_name` (client and server use),
    valid for the given IP addresses, signed by the CA."""
    key, pem = directory / f"{common_name}.key", directory / f"{common_name}.pem"
    _new_key(key)
    san = ",".join([f"DNS:{common_name}", *(f"IP:{ip}" for ip in ips)])
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        ext.write_text(f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
                       "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
        _openssl("req", "-new", "-key", str(key), "-out", str(csr), "-subj", f"/CN={common_name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_pem), "-CAkey", str(ca_key),
                 "-CAcreateserial", "-CAserial", str(Path(tmp) / "ca.srl"), "-out", str(pem),
                 "-days", str(DAYS), "-extfile", str(ext))
    os.chmod(pem, 0o644)
    return key, pem


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="router_certificates.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--dir", type=Path, required=True, help="where ca.* and router-pcN.* live")
    p.add_argument("--machine", required=True, choices=["pc1", "pc2"])
    p.add_argument("--ip", action="append", default=[], help="an address the router is reached at (repeatable)")
    args = p.parse_args(argv)
    try:
        ca_key, ca_pem = ensure_ca(args.dir)
        make_certificate(args.dir, f"router-{args.machine}", args.ip or ["127.0.0.1"], ca_key, ca_pem)
    except (CertificateError, OSError) as exc:
        print(f"router_certificates.py: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
