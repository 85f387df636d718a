"""The `anchorbot` command: one subcommand per service and tool, imported lazily."""
from __future__ import annotations
import importlib
import sys

# subcommand -> (module with main(argv) -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("tools.up", "run the main job (all services on one machine)"),
    "base": ("services.base.__main__", "motor/laser/pan-tilt service: leg percepts"),
    "vision": ("services.vision.__main__", "image-processing service: face percepts"),
    "anchoring": ("services.anchoring.__main__", "composite anchors and the supervisor"),
    "sim": ("services.sim.__main__", "the simulated world"),
    "eval": ("tools.evaluate", "evaluations on real data (eval legs|faces ...)"),
    "bench": ("tools.bench", "benchmarks (bench legs|faces|supervisor ...)"),
    "train-faces": ("tools.train_faces", "build the eigenface model from face images"),
    "train-legs": ("tools.train_legs", "train the leg classifier from labelled scans"),
}


def usage() -> str:
    lines = ["usage: anchorbot <command> [options]   (anchorbot <command> --help)", "", "commands:"]
    for name, (_, text) in COMMANDS.items():
        lines.append(f"  {name:<12} {text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"anchorbot: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
