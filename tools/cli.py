"""The `anchorbot` command: one subcommand per service and tool, imported lazily."""
from __future__ import annotations

import importlib
import sys

# subcommand -> ("module" or "module:function" taking argv -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "up": ("anchorbot.tools.ops.up", "run the main job (the simulated robot with all services, on this machine)"),
    "base": ("anchorbot.services.base.__main__", "pc1 service: laser -> leg percepts, wheel drives, pan-tilt, following"),
    "vision": ("anchorbot.services.vision.__main__", "pc2 service: camera -> face percepts"),
    "anchoring": ("anchorbot.services.anchoring.__main__", "person anchors, fusion list and the supervisor"),
    "sim": ("anchorbot.services.sim.__main__", "the simulated office, people, sensors and drives"),
    "system": ("anchorbot.tools.ops.system", "the system graph: README's service table, the access control, launch profiles"),
    "router": ("anchorbot.tools.ops.router", "this machine's Zenoh router (the services and dashboards connect to it)"),
    "experiment": ("anchorbot.tools.eval.experiment", "the paper's experiment (Tables 1 and 2) in the simulator, with tracking metrics"),
    "record": ("anchorbot.tools.ops.record", "record anchorbot/<robot>/** to MCAP (raw + Foxglove channels)"),
    "replay": ("anchorbot.tools.ops.replay", "publish an MCAP recording back (timing, speed, latency, reordering)"),
    "mcap-info": ("anchorbot.tools.ops.mcap_info", "channels, counts and rates of an MCAP recording"),
    "dashboard": ("anchorbot.tools.ops.dashboard", "read-only web dashboard (top-down view, camera, timeline)"),
    "foxglove": ("anchorbot.tools.ops.foxglove_bridge", "Foxglove live bridge (WebSocket) fed from Zenoh"),
    "follow": ("anchorbot.tools.ops.operator:follow_main", "operator: follow <name> | nearest | tallest | none"),
    "enrol": ("anchorbot.tools.ops.operator:enrol_main", "operator: enrol the face of the person of interest as <name>"),
    "eval": ("anchorbot.tools.eval", "evaluations on real data (eval legs|faces|track ...)"),
    "bench": ("anchorbot.tools.bench", "benchmarks (bench legs|faces|supervisor|can|sim ...)"),
    "train-faces": ("anchorbot.tools.train.faces", "build the eigenface model from face images"),
    "train-identity": ("anchorbot.tools.train.identity_model", "build the lighting-normalised identification space"),
    "train-legs": ("anchorbot.tools.train.legs", "train the leg classifier from labelled scans"),
    "export-sequence": ("anchorbot.tools.ops.export_sequence", "export a simulated run as a labelled laser sequence (for eval track)"),
    "dev-suite": ("anchorbot.tools.eval.dev_suite", "build the real-data multi-person laser sequences (for eval track --suite dev)"),
    "sim-preview": ("anchorbot.tools.ops.sim_preview", "draw the simulated office, people and a scan to a PNG"),
    "build-kernels": ("anchorbot.common.kernel_library", "compile the numba kernels ahead of time (services then load them without numba)"),
    "soak": ("anchorbot.tools.ops.soak", "up with recording, dashboard and a fuzz load for M minutes: memory, anchors, verdict"),
}


def version() -> str:
    """The installed distribution's version, else pyproject.toml's (a checkout without an install)."""
    from importlib import metadata

    try:
        return metadata.version("anchorbot")
    except metadata.PackageNotFoundError:
        import tomllib
        from pathlib import Path

        with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as f:
            return tomllib.load(f)["project"]["version"]


def usage() -> str:
    lines = ["usage: anchorbot <command> [options]   (anchorbot <command> --help)",
             "       anchorbot --version", "", "commands:"]
    width = max(len(name) for name in COMMANDS)
    for name, (_, text) in COMMANDS.items():
        lines.append(f"  {name:<{width}}  {text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"anchorbot {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"anchorbot: unknown command {name!r} (`anchorbot --help` lists the commands)", file=sys.stderr)
        return 2
    module_name, _, function = COMMANDS[name][0].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            print(f"anchorbot {name}: not available in this build ({exc})", file=sys.stderr)
            return 2
        raise
    try:
        return int(getattr(module, function or "main")(rest) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        line = input_error(exc)
        if line is None:
            raise  # a bug: its traceback is what a report needs
        print(f"anchorbot {name}: {line}", file=sys.stderr)
        return 2


# errors that mean "the input given is wrong" wherever a subcommand raises them (by name: the
# modules defining them are imported lazily, if at all)
INPUT_ERRORS = {"SettingsError", "ScanFileError", "LegModelError", "DevSuiteError", "TrackDataError",
                "CodecError", "ValidationError"}


def input_error(exc: BaseException) -> str | None:
    """One line for an exception caused by the user's input (a missing or unreadable file, a value
    that does not validate), None for anything else."""
    if isinstance(exc, (FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError)):
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return f"{where}{exc.strerror or exc}"
    if type(exc).__name__ not in INPUT_ERRORS:
        return None
    errors = getattr(exc, "errors", None)
    if callable(errors) and type(exc).__name__ == "ValidationError":  # pydantic: the first error in one line
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "value"
        more = exc.error_count() - 1
        return f"invalid {where}: {first.get('msg')}" + (f" (and {more} more)" if more else "")
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
