#!/bin/sh
# Install anchorbot on one of the robot's computers (Debian/Ubuntu with systemd), as root:
#
#   deploy/install.sh --machine pc1            # router + base + anchoring, enables anchorbot-pc1.target
#   deploy/install.sh --machine pc2 --secrets /root/anchorbot-secrets   # router + vision, pc1's passwords
#   deploy/install.sh --machine pc1 --dry-run  # print every step, change nothing
#   deploy/install.sh --machine pc1 --destdir /tmp/stage --skip-venv   # stage the files only
#
# Steps: the system user `anchorbot`; /opt/anchorbot/venv from requirements.lock (pip
# --require-hashes) plus the project itself; /etc/anchorbot with the machine's settings, zenoh
# json5, the zenoh passwords (generated once, in /etc/anchorbot/secrets, mode 0640 root:anchorbot),
# the routers' TLS certificates (the robot's own CA, made on pc1: deploy/router_certificates.py), the
# machine's router file zenoh-router.json5 (endpoints + access control of deploy/access_matrix.py +
# user dictionary + the router's user and certificate) and one client file per service (its user); the systemd units
# (anchorbot-router.service + the services) and the machine's target; daemon-reload; enable.
# With --destdir everything is written below that directory, and the user, ownership and
# systemctl steps are skipped (printed only).
set -eu

usage() {
    sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'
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
USERS="router-pc1 router-pc2 base anchoring vision sim operator dashboard recorder"
TLS=$ETC/secrets/tls

say() { printf '+ %s\n' "$*"; }
# run CMD...: print it; execute it unless --dry-run
run() { say "$@"; [ "$DRY_RUN" = 1 ] || "$@"; }
# system CMD...: a step on the real system (user, ownership, systemctl): skipped with --destdir
system() { if [ -n "$DESTDIR" ] || [ "$DRY_RUN" = 1 ]; then say "$@"; else say "$@"; "$@"; fi; }

echo "installing anchorbot for $MACHINE from $SRC${DESTDIR:+ into $DESTDIR}$( [ "$DRY_RUN" = 1 ] && echo ' (dry run)')"

# 1. the service user
if ! getent passwd anchorbot >/dev/null 2>&1 || [ "$DRY_RUN" = 1 ] || [ -n "$DESTDIR" ]; then
    system useradd --system --user-group --home-dir /var/lib/anchorbot --no-create-home \
        --shell /usr/sbin/nologin --comment "anchorbot services" anchorbot
fi
[ "$MACHINE" = pc1 ] && system usermod -a -G dialout anchorbot
[ "$MACHINE" = pc2 ] && system usermod -a -G video anchorbot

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
run install -d -m 0750 "$ETC/secrets"
if [ -n "$SECRETS_FROM" ]; then
    for u in $USERS; do run install -m 0640 "$SECRETS_FROM/$u.pw" "$ETC/secrets/$u.pw"; done
    if [ "$MACHINE" = pc2 ]; then  # pc2's router: its own key and certificate and the CA's certificate, never the CA's key
        run install -d -m 0750 "$TLS"
        for f in ca.pem router-pc2.pem router-pc2.key; do run install -m 0640 "$SECRETS_FROM/tls/$f" "$TLS/$f"; done
    fi
else
    for u in $USERS; do
        if [ ! -s "$ETC/secrets/$u.pw" ]; then
            say "generate a password into $ETC/secrets/$u.pw"
            if [ "$DRY_RUN" = 0 ]; then
                (umask 027; "$PYTHON" -c 'import secrets; print(secrets.token_urlsafe(24))' >"$ETC/secrets/$u.pw")
            fi
        fi
    done
fi
say "write the zenoh user dictionary $ETC/zenoh-users.txt (user:password per line, mode 0640)"
if [ "$DRY_RUN" = 0 ]; then
    (umask 027; : >"$ETC/zenoh-users.txt"; for u in $USERS; do
        printf '%s:%s\n' "$u" "$(head -n 1 "$ETC/secrets/$u.pw")" >>"$ETC/zenoh-users.txt"; done)
fi
if [ -n "$ROUTER" ] && [ ! -s "$TLS/router-$MACHINE.pem" ]; then
    # the routers know each other by certificate (mutual TLS), not by a zenoh id any client may claim.
    # On pc1 this makes the robot's CA and both routers' certificates; pc2 gets its files by --secrets
    # (without it, a CA of its own: pc2 then cannot join pc1 until pc1's files are installed).
    [ "$MACHINE" = pc1 ] && IPS="--ip 10.77.0.1 --ip 127.0.0.1" || IPS="--ip 10.77.0.2 --ip 127.0.0.1"
    run "$PYTHON" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine "$MACHINE" $IPS
    [ "$MACHINE" = pc1 ] && run "$PYTHON" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine pc2 \
        --ip 10.77.0.2 --ip 127.0.0.1
fi
if [ -n "$ROUTER" ]; then
    # the machine's router enforces access control and checks every client's password
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ROUTER" --acl \
        --user "router-$MACHINE" --tls-dir /etc/anchorbot/secrets/tls --router-of "$MACHINE" \
        --password-file "$ETC/secrets/router-$MACHINE.pw" --dictionary /etc/anchorbot/zenoh-users.txt \
        --out "$ETC/zenoh-router.json5"
    for s in $SERVICES; do
        # a client of the local router with its own user; the unit points ANCHORBOT_ZENOH__CONFIG_FILE here
        run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ZENOH" --user "$s" \
            --password-file "$ETC/secrets/$s.pw" --out "$ETC/zenoh-$s.json5"
    done
else
    # the simulated robot: one peer, which applies the access control itself
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$ETC/$ZENOH" --acl --user sim \
        --password-file "$ETC/secrets/sim.pw" --dictionary /etc/anchorbot/zenoh-users.txt \
        --out "$ETC/zenoh-sim.json5.composed"
    run mv "$ETC/zenoh-sim.json5.composed" "$ETC/zenoh-sim.json5"
fi
system chown -R root:anchorbot /etc/anchorbot/secrets /etc/anchorbot/zenoh-users.txt
# the router reads its own key; the CA's key (pc1) stays root's
[ -n "$ROUTER" ] && system chmod 0640 "/etc/anchorbot/secrets/tls/router-$MACHINE.key"
for s in $SERVICES ${ROUTER:+router}; do system chown root:anchorbot "/etc/anchorbot/zenoh-$s.json5"; done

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
[ "$MACHINE" = pc1 ] && echo "copy $ETC/secrets (without tls/ca.key, tls/router-pc1.*) to pc2 and run install.sh --machine pc2 --secrets DIR there"
exit 0
