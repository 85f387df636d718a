#!/bin/sh
# Install anchorbot on one of the robot's computers (Debian/Ubuntu with systemd), as root:
#
#   deploy/install.sh --machine pc1            # router + base + anchoring, enables anchorbot-pc1.target
#   deploy/install.sh --machine pc2 --secrets /root/anchorbot-pc2   # router + vision, pc1's bundle for pc2
#   deploy/install.sh --machine pc1 --dry-run  # print every step, change nothing
#   deploy/install.sh --machine pc1 --destdir /tmp/stage --skip-venv   # stage the files only
#
# Steps: /opt/anchorbot/venv from requirements.lock (pip --require-hashes) plus the project itself
# and its kernels compiled ahead of time (anchorbot build-kernels);
# then every file is composed in a temporary directory and, only if all of it worked, moved into
# place (a failure leaves the installed files as they were and says what was written): /etc/anchorbot
# with the machine's settings and zenoh json5; the secrets, root only (0700/0600): /etc/anchorbot/secrets
# holds the zenoh passwords (generated once on pc1), the robot's CA and the routers' TLS
# certificates (deploy/router_certificates.py) and, on pc1, pc2-bundle/ (exactly what pc2 needs:
# no password of base, anchoring, sim or router-pc1, no CA key); /etc/anchorbot/credentials/<unit>/
# holds what each unit may read, handed to it by systemd's LoadCredential=: its composed zenoh
# file (deploy/zenoh_secure_config.py: endpoints + its user and password; the router's also the
# access control of deploy/access_matrix.py, its certificate and its user dictionary, the users of
# access_matrix.dictionary_users); the systemd units and the machine's target; the README as
# /usr/share/doc/anchorbot/README.md (the units' Documentation=); one system user per unit
# (anchorbot-router, anchorbot-base, ...); daemon-reload; enable.
# Settings you edited (/etc/anchorbot/robot-pcN.toml, zenoh-*.json5) are kept on a re-install: the
# shipped version is written beside it as NAME.new (and said so); merge it by hand. A file is yours
# once it differs from what the last install wrote (its checksum in /etc/anchorbot/shipped.sha256).
# With --skip-venv the zenoh files are composed with $PYTHON if set, else the first of the checkout's
# .venv/bin/python, /opt/anchorbot/venv/bin/python and python3 that has zenoh.
# Rotate the passwords: delete /etc/anchorbot/secrets/*.pw on pc1, re-run install.sh on pc1, copy
# the new pc2-bundle, re-run on pc2, restart both targets (and give operators their new password).
# With --destdir everything is written below that directory, and the user, ownership and
# systemctl steps are skipped (printed only).
set -eu

usage() {
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
    exit "${1:-2}"
}

MACHINE=""
DRY_RUN=0
DESTDIR=""
SKIP_VENV=0
SECRETS_FROM=""
SRC=$(cd "$(dirname "$0")/.." && pwd)
BASE_PY=${PYTHON:-python3}  # makes the venv and runs the standard-library helpers of deploy/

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
if [ -n "$DESTDIR" ]; then  # absolute, not created before the files are moved there
    case "$DESTDIR" in /*) ;; *) DESTDIR=$(pwd)/$DESTDIR ;; esac
    DESTDIR=${DESTDIR%/}
fi
if [ -n "$SECRETS_FROM" ] && [ ! -d "$SECRETS_FROM" ]; then
    echo "install.sh: --secrets $SECRETS_FROM is not a directory (copy pc1's /etc/anchorbot/secrets/pc2-bundle there)" >&2
    exit 2
fi
if [ -z "$DESTDIR" ] && [ "$DRY_RUN" = 0 ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (or use --dry-run / --destdir)" >&2
    exit 1
fi

OPT=$DESTDIR/opt/anchorbot
ETC=$DESTDIR/etc/anchorbot      # where the files end up (read: the secrets and settings of the last install)
ALL_USERS="router-pc1 router-pc2 base anchoring vision sim operator dashboard recorder"
UNITS_HERE="${ROUTER:+router} $SERVICES"
RUN_CREDS=/run/credentials  # where systemd puts a unit's LoadCredential= files (%d)

say() { printf '+ %s\n' "$*"; }
# run CMD...: print it; execute it unless --dry-run
run() { say "$@"; [ "$DRY_RUN" = 1 ] || "$@"; }
# system CMD...: a step on the real system (user, ownership, systemctl): skipped with --destdir
system() { if [ -n "$DESTDIR" ] || [ "$DRY_RUN" = 1 ]; then say "$@"; else say "$@"; "$@"; fi; }
# zenoh_python PY...: the first interpreter that imports what the composition needs (zenoh, and
# anchorbot.common.keys by deploy/access_matrix.py: the project or the checkout beside it, numpy, pydantic)
zenoh_python() {
    for py in "$@"; do
        if "$py" -c 'import sys; sys.path.insert(0, sys.argv[1]); import zenoh, access_matrix' "$SRC/deploy" \
            >/dev/null 2>&1; then printf '%s\n' "$py"; return 0; fi
    done
    return 1
}

# The composition's interpreter: the venv's (made in step 1), or with --skip-venv one that has zenoh,
# found before anything is written.
if [ "$SKIP_VENV" = 1 ]; then
    if [ -n "${PYTHON:-}" ]; then set -- "$PYTHON"; else
        set -- "$SRC/.venv/bin/python" "$OPT/venv/bin/python" /opt/anchorbot/venv/bin/python python3; fi
    if ! VENV_PY=$(zenoh_python "$@") && [ "$DRY_RUN" = 1 ]; then
        VENV_PY=$1; echo "install.sh: note: none of $* has zenoh; a real run would stop here" >&2
    elif [ -z "$VENV_PY" ]; then
        echo "install.sh: --skip-venv needs a Python with zenoh and the project's dependencies to compose the zenoh files; none of: $*" \
             "(make the checkout's venv, or set PYTHON=/path/to/python); nothing was written" >&2
        exit 1
    fi
else
    VENV_PY=$OPT/venv/bin/python
fi

# Everything but the venv is composed below $STAGE (root only), then moved into place in step 4.
STAGE=$(mktemp -d "${TMPDIR:-/tmp}/anchorbot-install.XXXXXX")
ROOT=$STAGE/root
S_ETC=$ROOT/etc/anchorbot
SECRETS=$S_ETC/secrets
CREDS=$S_ETC/credentials
TLS=$SECRETS/tls
UNITS=$ROOT/etc/systemd/system
DOC=$ROOT/usr/share/doc/anchorbot
PLACED=$STAGE/placed  # the files moved into place so far (said if a later one fails)
KEPT=""               # settings the operator edited, kept (the shipped one written as NAME.new)
PHASE=start
finish() {
    rc=$?
    if [ "$rc" != 0 ]; then
        case "$PHASE" in
            venv) echo "install.sh: failed building $OPT/venv (re-run to finish it); nothing else was written" >&2 ;;
            compose) echo "install.sh: failed before any file was moved into place; ${DESTDIR:-/} is as it was${VENV_BUILT:+ (except the venv $OPT/venv)}" \
                          "(paths below $ROOT above stand for ${DESTDIR:-/}${KEPT:+; your edited settings, kept:$KEPT})" >&2 ;;
            place) echo "install.sh: failed while moving the files into place; written so far:" \
                        "$(tr '\n' ' ' <"$PLACED" 2>/dev/null || true)" >&2 ;;
            system) echo "install.sh: every file is in place; a system step above failed: fix it and re-run" >&2 ;;
        esac
    fi
    rm -rf "$STAGE"
    exit "$rc"
}
trap finish EXIT
trap 'exit 130' HUP INT TERM PIPE

echo "installing anchorbot for $MACHINE from $SRC${DESTDIR:+ into $DESTDIR}$( [ "$DRY_RUN" = 1 ] && echo ' (dry run)')"
echo "composing in $STAGE; moved into place below ${DESTDIR:-/} once everything is composed"

# 1. the virtual environment, hash-checked (a venv is not relocatable: built in place)
if [ "$SKIP_VENV" = 0 ]; then
    PHASE=venv
    run mkdir -p "$OPT"
    run "$BASE_PY" -m venv "$OPT/venv"
    run "$OPT/venv/bin/pip" install --no-input --require-hashes -r "$SRC/requirements.lock"
    run "$OPT/venv/bin/pip" install --no-input --no-deps --no-build-isolation "$SRC"  # the locked setuptools builds it
    VENV_BUILT=1
    # the numba kernels compiled ahead of time (common/kernel_library.py, into the installed package's
    # __pycache__, where the units find them): the services then never import numba, about 110 MB
    # resident less each. Needs a C compiler; without one the kernels stay numba's, as before.
    run "$OPT/venv/bin/anchorbot" build-kernels \
        || say "kernels not compiled (no C compiler?): numba compiles them in each service"
else
    say "skipping the virtual environment (--skip-venv); composing with $VENV_PY"
fi
PHASE=compose

# settings NAME: config/NAME as /etc/anchorbot/NAME; a file the operator edited since the last
# install is kept (and composed from) and the shipped one goes beside it as NAME.new
settings() {
    name=$1; shipped=$SRC/config/$name; current=$ETC/$name
    sum=$(sha256sum <"$shipped" | cut -d ' ' -f 1)
    [ "$DRY_RUN" = 1 ] || printf '%s  %s\n' "$sum" "$name" >>"$S_ETC/shipped.sha256"
    if [ -f "$current" ] && ! cmp -s "$current" "$shipped"; then
        last=$(awk -v n="$name" '$2 == n { print $1 }' "$ETC/shipped.sha256" 2>/dev/null || true)
        if [ "$(sha256sum <"$current" | cut -d ' ' -f 1)" != "$last" ]; then
            say "keep $current (edited since the last install); the shipped version goes to $current.new"
            run cp -p "$current" "$S_ETC/$name"
            run install -m 0644 "$shipped" "$S_ETC/$name.new"
            KEPT="$KEPT $name"
            return 0
        fi
    fi
    run install -m 0644 "$shipped" "$S_ETC/$name"
}

# 2. configuration
run install -d -m 0755 "$S_ETC"
settings "$TOML"
settings "$ZENOH"
[ -n "$ROUTER" ] && settings "$ROUTER"
run install -d -m 0700 "$SECRETS" "$CREDS"
if [ -d "$ETC/secrets" ]; then  # the passwords and certificates of the last install stay
    say "cp -a $ETC/secrets/. $SECRETS/"
    cp -a "$ETC/secrets/." "$SECRETS/"
fi
DICT_USERS=$("$BASE_PY" "$SRC/deploy/machine_users.py" "$MACHINE")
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
    MISSING=""
    for u in $ALL_USERS; do
        if [ ! -s "$SECRETS/$u.pw" ]; then
            say "generate a password into $SECRETS/$u.pw"
            MISSING="$MISSING $SECRETS/$u.pw"
        fi
    done
    if [ "$DRY_RUN" = 0 ] && [ -n "$MISSING" ]; then  # one interpreter for all of them
        # shellcheck disable=SC2086  # the stage's paths have no spaces (mktemp)
        (umask 077; "$BASE_PY" -c 'import secrets, sys
for path in sys.argv[1:]:
    open(path, "w").write(secrets.token_urlsafe(24) + "\n")' $MISSING)
    fi
fi
if [ -n "$ROUTER" ] && [ ! -s "$TLS/router-$MACHINE.pem" ]; then
    # the routers know each other by certificate (mutual TLS), not by a zenoh id any client may claim.
    # On pc1 this makes the robot's CA and both routers' certificates; pc2 gets its files by --secrets
    # (without it, a CA of its own: pc2 then cannot join pc1 until pc1's bundle is installed).
    [ "$MACHINE" = pc1 ] && IPS="--ip 10.77.0.1 --ip 127.0.0.1" || IPS="--ip 10.77.0.2 --ip 127.0.0.1"
    run "$BASE_PY" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine "$MACHINE" $IPS
    [ "$MACHINE" = pc1 ] && run "$BASE_PY" "$SRC/deploy/router_certificates.py" --dir "$TLS" --machine pc2 \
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
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$S_ETC/$ROUTER" --acl \
        --user "router-$MACHINE" --tls-dir "$R" --tls-stem router --router-of "$MACHINE" \
        --password-file "$SECRETS/router-$MACHINE.pw" --dictionary "$R/zenoh-users.txt" \
        --out "$CREDS/router/zenoh.json5"
    for s in $SERVICES; do
        # a client of the local router with its own user and password: the unit's only credential
        run install -d -m 0700 "$CREDS/$s"
        run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$S_ETC/$ZENOH" --user "$s" \
            --password-file "$SECRETS/$s.pw" --out "$CREDS/$s/zenoh.json5"
    done
else
    # the simulated robot: one peer, which applies the access control itself
    run "$VENV_PY" "$SRC/deploy/zenoh_secure_config.py" --machine-config "$S_ETC/$ZENOH" --acl --user sim \
        --password-file "$SECRETS/sim.pw" --dictionary "$RUN_CREDS/anchorbot-sim.service/zenoh-users.txt" \
        --out "$CREDS/sim/zenoh.json5"
fi
if [ "$MACHINE" = pc1 ] && [ -z "$SECRETS_FROM" ]; then
    # exactly what pc2 needs (install.sh --machine pc2 --secrets DIR): no CA key, nothing of pc1's units
    B=$SECRETS/pc2-bundle
    run install -d -m 0700 "$B" "$B/tls"
    for u in $("$BASE_PY" "$SRC/deploy/machine_users.py" pc2) router-pc2; do
        run install -m 0600 "$SECRETS/$u.pw" "$B/$u.pw"
    done
    for f in ca.pem router-pc2.pem router-pc2.key; do run install -m 0600 "$TLS/$f" "$B/tls/$f"; done
fi

# 3. systemd units and the documentation they name (Documentation=)
run install -d -m 0755 "$UNITS" "$DOC"
for s in ${ROUTER:+router} $SERVICES; do
    run install -m 0644 "$SRC/deploy/anchorbot-$s.service" "$UNITS/anchorbot-$s.service"
done
[ "$MACHINE" = sim ] || run install -m 0644 "$SRC/deploy/anchorbot-$MACHINE.target" "$UNITS/anchorbot-$MACHINE.target"
run install -m 0644 "$SRC/README.md" "$DOC/README.md"

# 4. users, then every composed file into place: directories of anchorbot's own get the staged
# mode (secrets 0700), each file is copied beside its target and renamed over it (never half a file)
PHASE=system
for s in $UNITS_HERE; do  # one system user per unit: a unit reads only its own credentials
    if ! getent passwd "anchorbot-$s" >/dev/null 2>&1 || [ "$DRY_RUN" = 1 ] || [ -n "$DESTDIR" ]; then
        system useradd --system --user-group --home-dir "/var/lib/anchorbot/$s" --no-create-home \
            --shell /usr/sbin/nologin --comment "anchorbot $s" "anchorbot-$s"
    fi
done
[ "$MACHINE" = pc1 ] && system usermod -a -G dialout anchorbot-base
[ "$MACHINE" = pc2 ] && system usermod -a -G video anchorbot-vision
PHASE=place
say "move every file of $ROOT into place below ${DESTDIR:-/}"
if [ "$DRY_RUN" = 0 ]; then
    : >"$PLACED"
    [ -z "$DESTDIR" ] || mkdir -p "$DESTDIR"
    (cd "$ROOT" && find . -type d | sort) | while IFS= read -r d; do
        d=${d#.}; [ -n "$d" ] || continue
        if [ ! -d "$DESTDIR$d" ]; then
            mkdir -m "$(stat -c %a "$ROOT$d")" "$DESTDIR$d"
        else
            case "$d" in /etc/anchorbot*|/usr/share/doc/anchorbot*) chmod "$(stat -c %a "$ROOT$d")" "$DESTDIR$d" ;; esac
        fi
    done
    (cd "$ROOT" && find . ! -type d | sort) | while IFS= read -r f; do
        f=${f#.}
        cp -p "$ROOT$f" "$DESTDIR$f.install-tmp"
        mv -f "$DESTDIR$f.install-tmp" "$DESTDIR$f"
        echo "$DESTDIR$f" >>"$PLACED"
    done
    echo "placed $(wc -l <"$PLACED") files"
fi
PHASE=system
system chown -R root:root /etc/anchorbot/secrets /etc/anchorbot/credentials
if [ "$MACHINE" = sim ]; then
    system systemctl daemon-reload
    system systemctl enable anchorbot-sim.service
else
    system systemctl daemon-reload
    system systemctl enable "anchorbot-$MACHINE.target"
    for s in router $SERVICES; do system systemctl enable "anchorbot-$s.service"; done
fi
PHASE=done
for name in $KEPT; do
    echo "kept your edited $ETC/$name; the shipped version is $ETC/$name.new: merge it (diff -u $ETC/$name $ETC/$name.new)"
done
echo "done: systemctl start anchorbot-$MACHINE.target; journalctl -u 'anchorbot-*' -f (the router logs links up/down)"
[ "$MACHINE" = pc1 ] && [ -z "$SECRETS_FROM" ] && echo "copy $ETC/secrets/pc2-bundle to pc2 (e.g. scp -r it to /root/anchorbot-pc2) and run install.sh --machine pc2 --secrets /root/anchorbot-pc2 there"
exit 0
