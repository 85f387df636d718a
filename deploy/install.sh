#!/bin/sh
# Install anchorbot on one of the robot's computers (Debian/Ubuntu with systemd), as root:
#
#   deploy/install.sh --machine pc1            # router + base + anchoring, enables anchorbot-pc1.target
#   deploy/install.sh --machine pc2 --secrets /root/anchorbot-pc2   # router + vision, pc1's bundle for pc2
#   deploy/install.sh --machine pc1 --dry-run  # print every step, change nothing
#   deploy/install.sh --machine pc1 --destdir /tmp/stage --skip-venv   # stage the files only
#
# Steps: one system user per unit (anchorbot-router, anchorbot-base, ...); /opt/anchorbot/venv from
# requirements.lock (pip --require-hashes) plus the project itself; /etc/anchorbot with the
# machine's settings and zenoh json5; the secrets, root only (0700/0600): /etc/anchorbot/secrets
# holds the zenoh passwords (generated once on pc1), the robot's CA and the routers' TLS
# certificates (deploy/router_certificates.py) and, on pc1, pc2-bundle/ (exactly what pc2 needs:
# no password of base, anchoring, sim or router-pc1, no CA key); /etc/anchorbot/credentials/<unit>/
# holds what each unit may read, handed to it by systemd's LoadCredential=: its composed zenoh
# file (deploy/zenoh_secure_config.py: endpoints + its user and password; the router's also the
# access control of deploy/access_matrix.py, its certificate and its user dictionary, the users of
# access_matrix.dictionary_users); the systemd units and the machine's target; daemon-reload; enable.
# Rotate the passwords: delete /etc/anchorbot/secrets/*.pw on pc1, re-run install.sh on pc1, copy
# the new pc2-bundle, re-run on pc2, restart both targets (and give operators their new password).
# With --destdir everything is written below that directory, and the user, ownership and
# systemctl steps are skipped (printed only).
set -eu

usage() {
    sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'
    exit "${1:-2}"
}

MACHINE=""
DRY_RUN=0
DESTDIR=""
SKIP_VENV=0
SECRETS_FROM=""
SRC=$(cd "$(dirname "$0")/.." && pwd)
PYTHON=${PYTHON:-python3}

while [ $# -gt 0 ]; do
    case "$1" in
        --machine) MACHINE=${2:-}; shift 2 ;;
        --machine=*) MACHINE=${1#*=}; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        --destdir) DESTDIR=${2:-}; shift 2 ;;
        --destdir=*) DESTDIR=${1#*=}; shift ;;
        --skip-venv) SKIP_VENV=1; shift ;;
        --secrets) SECRETS_FROM=${2:-}; shift 2 ;;
        -h|--help) usage 0 ;;
        *) echo "install.sh: unknown argument $1" >&2; usage 2 ;;
    esac
done

case "$MACHINE" in
    pc1) SERVICES="base anchoring"; TOML=robot-pc1.toml; ZENOH=zenoh-pc1.json5; ROUTER=zenoh-router-pc1.json5 ;;
    pc2) SERVICES="vision"; TOML=robot-pc2.toml; ZENOH=zenoh-pc2.json5; ROUTER=zenoh-router-pc2.json5 ;;
    sim) SERVICES="sim"; TOML=sim.toml; ZENOH=zenoh-sim.json5; ROUTER="" ;;
    *) echo "install.sh: --machine must be pc1, pc2 or sim" >&2; usage 2 ;;
esac
if [ -n "$DESTDIR" ]; then
    DESTDIR=$(mkdir -p "$DESTDIR" && cd "$DESTDIR" && pwd)
fi
if [ -z "$DESTDIR" ] && [ "$DRY_RUN" = 0 ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (or use --dry-run / --destdir)" >&2
    exit 1
fi

OPT=$DESTDIR/opt/anchorbot
ETC=$DESTDIR/etc/anchorbot
UNITS=$DESTDIR/etc/systemd/system
ALL_USERS="router-pc1 router-pc2 base anchoring vision sim operator dashboard recorder"
SECRETS=$ETC/secrets
CREDS=$ETC/credentials
TLS=$SECRETS/tls
UNITS_HERE="${ROUTER:+router} $SERVICES"
RUN_CREDS=/run/credentials  # where systemd puts a unit's LoadCredential= files (%d)

say() { printf '+ %s\n' "$*"; }
# run CMD...: print it; execute it unless --dry-run
run() { say "$@"; [ "$DRY_RUN" = 1 ] || "$@"; }
# system CMD...: a step on the real system (user, ownership, systemctl): skipped with --destdir
system() { if [ -n "$DESTDIR" ] || [ "$DRY_RUN" = 1 ]; then say "$@"; else say "$@"; "$@"; fi; }

echo "installing anchorbot for $MACHINE from $SRC${DESTDIR:+ into $DESTDIR}$( [ "$DRY_RUN" = 1 ] && echo ' (dry run)')"

# 1. one system user per unit: a unit reads only its own credentials
for s in $UNITS_HERE; do
    if ! getent passwd "anchorbot-$s" >/dev/null 2>&1 || [ "$DRY_RUN" = 1 ] || [ -n "$DESTDIR" ]; then
        system useradd --system --user-group --home-dir "/var/lib/anchorbot/$s" --no-create-home \
            --shell /usr/sbin/nologin --comment "anchorbot $s" "anchorbot-$s"
    fi
done
[ "$MACHINE" = pc1 ] && system usermod -a -G dialout anchorbot-base
[ "$MACHINE" = pc2 ] && system usermod -a -G video anchorbot-vision

# 2. the virtual environment, hash-checked
run mkdir -p "$OPT"
if [ "$SKIP_VENV" = 0 ]; then
    run "$PYTHON" -m venv "$OPT/venv"
    run "$OPT/venv/bin/pip" install --no-input --require-hashes -r "$SRC/requirements.lock"
    run "$OPT/venv/bin/pip" install --no-input --no-deps "$SRC"
    VENV_PY=$OPT/venv/bin/python
else
    say "skipping the virtual environment (--skip-venv); composing with $PYTHON"
    VENV_PY=$PYTHON
fi

# 3. configuration
run install -d -m 0755 "$ETC"
run install -m 0644 "$SRC/config/$TOML" "$ETC/$TOML"
run install -m 0644 "$SRC/config/$ZENOH" "$ETC/$ZENOH"
[ -n "$ROUTER" ] && run install -m 0644 "$SRC/config/$ROUTER" "$ETC/$ROUTER"
run install -d -m 0700 "$SECRETS" "$CREDS"
DICT_USERS=$("$PYTHON" "$SRC/deploy/machine_users.py" "$MACHINE")
if [ -n "$SECRETS_FROM" ]; then
    # pc1's bundle for this machine: only the passwords this machine's router checks or its units use
    for u in $DICT_USERS ${ROUTER:+router-$MACHINE}; do run install -m 0600 "$SECRETS_FROM/$u.pw" "$SECRETS/$u.pw"; done
    if [ -n "$ROUTER" ]; then  # its own key and certificate and the CA's certificate, never the CA's key
        run install -d -m 0700 "$TLS"
        for f in ca.pem "router-$MACHINE.pem" "router-$MACHINE.key"; do
            run install -m 0600 "$SECRETS_FROM/tls/$f" "$TLS/$f"
        done
    fi
else
    for u in $ALL_USERS; do
        if [ ! -s "$SECRETS/$u.pw" ]; then
            say "generate a password into $SECRETS/$u.pw"
            if [ "$DRY_RUN" = 0 ]; then
                (umask 077; "$PYTHON" -c 'import secrets; print(secrets.token_urlsafe(24))' >"$SECRETS/$u.pw")
            fi
        fi
    done
fi
if [ -n "$ROUTER" ] && [ ! -s "$TLS/router-$MACHINE.pem" ]; then
    # the routers know each other by certificate (mutual TLS), not by a zenoh id any client may claim.
    # On pc1 this makes the robot's CA and both routers' certificates; pc2 gets its files by --secrets
    # (without it, a CA of its own: pc2 then cannot join pc1 until pc1's bundle is installed).
    [ "$MACHINE" = pc1 ] && IPS="--ip 10.77.0.1 --ip 127.0.0.1" || IPS="--ip 10.77.0.2 --ip 127.0.0.1"
    run "$PYTHON" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine "$MACHINE" $IPS
    [ "$MACHINE" = pc1 ] && run "$PYTHON" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine pc2 \
        --ip 10.77.0.2 --ip 127.0.0.1
fi
# the user dictionary of this machine's router (or of the simulated robot's peer): user:password
DICT_UNIT=router; [ -z "$ROUTER" ] && DICT_UNIT=sim
run install -d -m 0700 "$CREDS/$DICT_UNIT"
say "write $CREDS/$DICT_UNIT/zenoh-users.txt: $DICT_USERS (mode 0600)"
if [ "$DRY_RUN" = 0 ]; then
    (umask 077; : >"$CREDS/$DICT_UNIT/zenoh-users.txt"; for u in $DICT_USERS; do
        printf '%s:%s\n' "$u" "$(head -n 1 "$SECRETS/$u.pw")" >>"$CREDS/$DICT_UNIT/zenoh-users.txt"; done)
fi
if [ -n "$ROUTER" ]; then
    # the machine's router enforces access control and checks every client's password; its files
    # are named by their paths under /run/credentials/anchorbot-router.service (LoadCredential=)
    R=$RUN_CREDS/anchorbot-router.service
    for f in ca.pem:ca.pem "router-$MACHINE.key:router.key" "router-$MACHINE.pem:router.pem"; do
        run install -m 0600 "$TLS/${f%%:*}" "$CREDS/router/${f#*:}"
    done
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ROUTER" --acl \
        --user "router-$MACHINE" --tls-dir "$R" --tls-stem router --router-of "$MACHINE" \
        --password-file "$SECRETS/router-$MACHINE.pw" --dictionary "$R/zenoh-users.txt" \
        --out "$CREDS/router/zenoh.json5"
    for s in $SERVICES; do
        # a client of the local router with its own user and password: the unit's only credential
        run install -d -m 0700 "$CREDS/$s"
        run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ZENOH" --user "$s" \
            --password-file "$SECRETS/$s.pw" --out "$CREDS/$s/zenoh.json5"
    done
else
    # the simulated robot: one peer, which applies the access control itself
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ZENOH" --acl --user sim \
        --password-file "$SECRETS/sim.pw" --dictionary "$RUN_CREDS/anchorbot-sim.service/zenoh-users.txt" \
        --out "$CREDS/sim/zenoh.json5"
fi
if [ "$MACHINE" = pc1 ] && [ -z "$SECRETS_FROM" ]; then
    # exactly what pc2 needs (install.sh --machine pc2 --secrets DIR): no CA key, nothing of pc1's units
    B=$SECRETS/pc2-bundle
    run install -d -m 0700 "$B" "$B/tls"
    for u in $("$PYTHON" "$SRC/deploy/machine_users.py" pc2) router-pc2; do
        run install -m 0600 "$SECRETS/$u.pw" "$B/$u.pw"
    done
    for f in ca.pem router-pc2.pem router-pc2.key; do run install -m 0600 "$TLS/$f" "$B/tls/$f"; done
fi
system chown -R root:root /etc/anchorbot/secrets /etc/anchorbot/credentials

# 4. systemd
run install -d -m 0755 "$UNITS"
for s in ${ROUTER:+router} $SERVICES; do
    run install -m 0644 "$SRC/deploy/anchorbot-$s.service" "$UNITS/anchorbot-$s.service"
done
if [ "$MACHINE" = sim ]; then
    system systemctl daemon-reload
    system systemctl enable anchorbot-sim.service
else
    run install -m 0644 "$SRC/deploy/anchorbot-$MACHINE.target" "$UNITS/anchorbot-$MACHINE.target"
    system systemctl daemon-reload
    system systemctl enable "anchorbot-$MACHINE.target"
    for s in router $SERVICES; do system systemctl enable "anchorbot-$s.service"; done
fi
echo "done: systemctl start anchorbot-$MACHINE.target; journalctl -u 'anchorbot-*' -f (the router logs links up/down)"
[ "$MACHINE" = pc1 ] && [ -z "$SECRETS_FROM" ] && echo "copy $SECRETS/pc2-bundle to pc2 (e.g. scp -r it to /root/anchorbot-pc2) and run install.sh --machine pc2 --secrets /root/anchorbot-pc2 there"
exit 0
