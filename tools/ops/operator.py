"""Operator commands from any machine: `anchorbot follow <description>` and `anchorbot enrol <name>`.

Each opens a Zenoh *client* session to the robot (the local `anchorbot up` of this user if one
runs, tools/ops/local_bus.py; else pc1, config/zenoh-dashboard.json5), authenticated with the
operator's user and password (deploy/: only authenticated operators may query anchorbot/<robot>/op/**),
and sends one InterestCommand or EnrolCommand as a Zenoh query (common/operator_query.py). The
command is validated here first (exit 2 with the reason); the service's replies are printed as
they come: accepted (what it will do), refused and why (exit 2), then done (enrol: the samples
kept; follow: the anchor followed) or failed (exit 1), waited for --wait seconds. No service
answering within --timeout is exit 1. Entry points for tools/cli.py: follow_main(argv),
enrol_main(argv); main(argv) dispatches on argv[0].
"""
from __future__ import annotations

import argparse
import getpass
import json
import os
import sys
import time
from pathlib import Path

from anchorbot.common import keys
from anchorbot.common import messages as m
from anchorbot.common.codec import encode
from anchorbot.common.operator_query import CommandReply, send_command
from anchorbot.common.settings import PROJECT_ROOT, RobotSettings, SettingsError, load_settings

DEFAULT_ZENOH_CONFIG = PROJECT_ROOT / "config" / "zenoh-dashboard.json5"
USER_ENV = "ANCHORBOT_OPERATOR_USER"
PASSWORD_ENV = "ANCHORBOT_OPERATOR_PASSWORD"
PASSWORD_FILE_ENV = "ANCHORBOT_OPERATOR_PASSWORD_FILE"


class OperatorError(RuntimeError):
    """A command that could not be sent (bad arguments, no robot, no service listening)."""


def _common_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", help="robot name (default: [robot].name of --config)")
    p.add_argument("--config", metavar="PATH", help="settings TOML that names the robot (default: $ANCHORBOT_CONFIG "
                                                   "or config/sim.toml)")
    p.add_argument("--zenoh-config", metavar="PATH", type=Path,
                   help=f"client json5 (default {DEFAULT_ZENOH_CONFIG.relative_to(PROJECT_ROOT)})")
    p.add_argument("--connect", metavar="ENDPOINT", action="append",
                   help="robot endpoint, e.g. tcp/10.77.0.1:7447 (repeatable; overrides the json5)")
    p.add_argument("--user", help=f"zenoh user (default ${USER_ENV}; none: unauthenticated)")
    p.add_argument("--password-file", metavar="PATH", type=Path,
                   help=f"file with the password on its first line (default ${PASSWORD_FILE_ENV}, "
                        f"else ${PASSWORD_ENV}, else asked on the terminal)")
    p.add_argument("--operator", default=None, help="who sends it, logged by the services (default: login name)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="give up if no service answers the command within S seconds (default 5)")
    p.add_argument("--wait", type=float, default=20.0, metavar="S",
                   help="after the service accepted, wait up to S seconds for the outcome (enrol: done with "
                        "the samples kept; follow: the anchor followed), default 20; 0: return once accepted")


def follow_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot follow",
        description="Tell the robot whom to follow: an enrolled name ('follow alice'), 'nearest', "
                    "'tallest', 'anchor:3', or 'none' to stop. Sends an InterestCommand as a query on "
                    "anchorbot/<robot>/op/interest and prints the answers: accepted, refused and why, "
                    "then the anchor followed.")
    p.add_argument("description", nargs="+", help="the person, in words")
    _common_arguments(p)
    return p


def enrol_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="anchorbot enrol",
        description="Enrol the face of the person of interest (or of --anchor-id) under NAME, so "
                    "'anchorbot follow NAME' finds them later; the person faces the camera meanwhile. Sends an "
                    "EnrolCommand as a query on anchorbot/<robot>/op/enrol and prints the answers: accepted, "
                    "refused and why, then done with the samples kept (or failed).")
    p.add_argument("name", help="the person's name (letters, digits, space, _ . -)")
    p.add_argument("--anchor-id", type=int, help="enrol this person anchor instead of the anchor of interest")
    p.add_argument("--frames", type=int, default=10, help="face images to collect (1-50, default 10)")
    _common_arguments(p)
    return p


def _password(args: argparse.Namespace) -> str:
    path = args.password_file or (Path(os.environ[PASSWORD_FILE_ENV]) if os.environ.get(PASSWORD_FILE_ENV) else None)
    if path is not None:
        try:
            lines = path.read_text().splitlines()
        except OSError as exc:
            raise OperatorError(f"cannot read the password file {path}: {exc.strerror}") from None
        return lines[0].strip() if lines else ""
    if os.environ.get(PASSWORD_ENV):
        return os.environ[PASSWORD_ENV]
    if sys.stdin.isatty():
        return getpass.getpass(f"zenoh password for {args.user}: ")
    raise OperatorError(f"user {args.user!r} needs a password: --password-file, ${PASSWORD_FILE_ENV} or ${PASSWORD_ENV}")


def client_config(args: argparse.Namespace, robot: str | None = None):
    """The zenoh.Config of the operator's client session. Without --connect and --zenoh-config, the
    bus of an `anchorbot up` of this robot run by this user (tools/ops/local_bus.py) if there is one."""
    import zenoh

    from anchorbot.common.transport import TransportError, zenoh_config
    from anchorbot.tools.ops import local_bus
    path = args.zenoh_config or DEFAULT_ZENOH_CONFIG
    connect = args.connect
    if not connect and args.zenoh_config is None and robot is not None:
        local = local_bus.find(robot)
        connect = [local] if local else None
    try:
        config = zenoh_config("client", connect=connect or (), config_file=path)
        config.insert_json5("connect/timeout_ms", json.dumps(int(args.timeout * 1000)))
        user = args.user or os.environ.get(USER_ENV)
        if user:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(_password(argparse.Namespace(
                **{**vars(args), "user": user}))))
    except (TransportError, zenoh.ZError) as exc:
        raise OperatorError(str(exc)) from None
    return config


def robot_name(args: argparse.Namespace) -> str:
    if args.robot:
        keys.robot_prefix(args.robot)  # validates
        return args.robot
    try:
        return load_settings(RobotSettings, args.config).robot.name
    except SettingsError as exc:
        raise OperatorError(str(exc)) from None


class CommandRefused(RuntimeError):
    """A command refused here, before it is sent (the reason is the message)."""


def send(args: argparse.Namespace, topic: keys.Topic, msg: m.Message, prog: str) -> CommandReply | None:
    """Open the client session, send the command as a query (retried while no service answers, up
    to --timeout), print each reply as it comes, close. The last reply, or None (nobody answered)."""
    from anchorbot.common.transport import TransportError, ZenohTransport

    robot = robot_name(args)
    key = topic.key(robot)
    config = client_config(args, robot)
    from anchorbot.tools.ops import local_bus
    local = not args.connect and args.zenoh_config is None and local_bus.find(robot) is not None
    hint = ("is the user/password right?" if local or args.connect or args.zenoh_config is not None else
            f"no `anchorbot up` of robot {robot!r} runs here for this user, and the robot's router did not "
            f"answer; is the user/password right?")
    try:
        transport = ZenohTransport.from_config(config, f"cannot reach the robot ({hint})")
    except TransportError as exc:
        raise OperatorError(str(exc).split(" at /", 1)[0]) from None  # not the Rust source location
    replies: list[CommandReply] = []

    def on_reply(reply: CommandReply) -> None:
        replies.append(reply)
        print(f"{prog}: {reply.service} {reply.status}: {reply.text}", file=sys.stderr, flush=True)
    with transport:
        send_command(transport, key, encode(msg), on_reply, timeout_s=args.timeout + args.wait,
                     answered_within_s=args.timeout, until_final=args.wait > 0)
    return replies[-1] if replies else None


def _run(parser: argparse.ArgumentParser, argv: list[str] | None, make) -> int:
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.timeout > 0:
        parser.error("--timeout must be > 0")
    args.operator = args.operator or getpass.getuser()
    if args.wait < 0:
        parser.error("--wait must be >= 0")
    try:
        topic, msg = make(args)
        last = send(args, topic, msg, parser.prog)
    except OperatorError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 1
    except CommandRefused as exc:  # validated here: never sent
        print(f"{parser.prog}: invalid command: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # pydantic: a name the message refuses
        from anchorbot.tools.cli import input_error
        print(f"{parser.prog}: invalid command: {input_error(exc) or exc}", file=sys.stderr)
        return 2
    if last is None:
        print(f"{parser.prog}: no service answers {topic.key(robot_name(args))} after {args.timeout:.1f} s: "
              "is the robot up (anchorbot up)?", file=sys.stderr)
        return 1
    if last.status == "refused":
        return 2
    if last.status == "failed":
        return 1
    if last.status == "accepted" and args.wait > 0:
        print(f"{parser.prog}: no outcome within {args.wait:g} s (the command stays accepted)", file=sys.stderr)
    return 0


def follow_main(argv: list[str] | None = None) -> int:
    def make(args):
        from anchorbot.services.anchoring.description import description_refusal
        text = " ".join(args.description).strip()
        refusal = description_refusal(text)
        if refusal is not None:
            raise CommandRefused(refusal)
        return keys.INTEREST_COMMAND, m.InterestCommand(stamp_ns=time.time_ns(), description=text,
                                                        operator=args.operator)
    return _run(follow_parser(), argv, make)


def enrol_main(argv: list[str] | None = None) -> int:
    def make(args):
        from anchorbot.services.vision.enrolment import anchor_id_refusal, enrol_name_refusal
        refusal = enrol_name_refusal(args.name, reserved=("unknown",)) or \
            anchor_id_refusal(args.anchor_id, None, check_exists=False)  # whether it exists: the service says
        if refusal is not None:
            raise CommandRefused(refusal)
        return keys.ENROL_COMMAND, m.EnrolCommand(stamp_ns=time.time_ns(), name=args.name,
                                                  anchor_id=args.anchor_id, n_frames=args.frames,
                                                  operator=args.operator)
    return _run(enrol_parser(), argv, make)


def main(argv: list[str] | None = None) -> int:
    """`python -m anchorbot.tools.ops.operator follow|enrol ...`."""
    argv = sys.argv[1:] if argv is None else argv
    commands = {"follow": follow_main, "enrol": enrol_main}
    if not argv or argv[0] not in commands:
        print("usage: python -m anchorbot.tools.ops.operator follow <description> | enrol <name>  (--help on each)",
              file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
