"""`anchorbot system`: the system graph (common/system.toml) as README's service table, the routers'
access control, the matrix of puts, or a launch profile (issue 13)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from anchorbot.common import system_graph
from anchorbot.tools.tool_shell import ToolError, run_tool


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="anchorbot system", description=__doc__.split("\n\n")[0])
    what = p.add_mutually_exclusive_group()
    what.add_argument("--table", action="store_true", help="README's service table (markdown; the default)")
    what.add_argument("--acl", action="store_true", help="the routers' access_control section (JSON)")
    what.add_argument("--puts", action="store_true", help="what each user may put, one row per user")
    what.add_argument("--profile", metavar="NAME", help="the nodes a launch profile starts, per machine")
    p.add_argument("--graph", metavar="PATH", type=Path, default=system_graph.GRAPH_FILE,
                   help="the graph file (default: common/system.toml)")
    return p


def _access_matrix():
    deploy = Path(__file__).resolve().parents[2] / "deploy"
    if str(deploy) not in sys.path:
        sys.path.insert(0, str(deploy))
    import access_matrix
    return access_matrix


def main(argv: list[str] | None = None) -> int:
    return run_tool(parser(), show, argv)


def show(args: argparse.Namespace) -> int:
    try:
        graph = system_graph.load(args.graph)
        if args.acl:
            print(json.dumps(_access_matrix().access_control(), indent=2))
        elif args.puts:
            print(_access_matrix().table())
        elif args.profile:
            graph.profile(args.profile)  # a one-line error for an unknown name
            for machine, members in graph.profiles[args.profile].machines.items():
                print(f"{machine}: {' '.join(members)}")
        else:
            print(graph.service_table())
    except system_graph.SystemGraphError as exc:
        raise ToolError(str(exc)) from exc
    return 0


if __name__ == "__main__":
    sys.exit(main())
