"""tools/tool_shell.py: the tools' shared start-up (input errors as one line and an exit code, the
memory cap, BLAS threads, stopping on signals), and the tools that use it restoring their signal
handlers when the network cannot be joined."""
from __future__ import annotations

import argparse
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from anchorbot.common.settings import SettingsError
from anchorbot.tools.tool_shell import ToolError, run_tool, stop_on_signals

ROOT = Path(__file__).resolve().parents[1]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="anchorbot demo")
    p.add_argument("--n", type=int, default=1)
    p.add_argument("--memory-gb", type=float, default=3.0)
    return p


def test_the_body_gets_the_parsed_arguments_and_its_return_is_the_exit_code():
    assert run_tool(parser(), lambda args: args.n * 3, ["--n", "4"]) == 12
    assert run_tool(parser(), lambda args: None, []) == 0


@pytest.mark.parametrize("exc, code, line", [
    (ToolError("--n must be positive"), 2, "anchorbot demo: --n must be positive"),
    (ToolError("cannot join the network", exit_code=1), 1, "anchorbot demo: cannot join the network"),
    (SettingsError("config/x.toml: no such file"), 2, "anchorbot demo: config/x.toml: no such file"),
])
def test_an_input_error_is_one_line_on_stderr_and_an_exit_code(capsys, exc, code, line):
    def body(args):
        raise exc
    assert run_tool(parser(), body, []) == code
    assert capsys.readouterr().err == line + "\n"


def test_name_replaces_the_prog_in_the_error_line(capsys):
    def body(args):
        raise ToolError("bad")
    assert run_tool(parser(), body, [], name="eval track") == 2
    assert capsys.readouterr().err == "eval track: bad\n"


def test_a_bug_is_not_an_input_error_and_keeps_its_traceback():
    def body(args):
        raise KeyError("oops")
    with pytest.raises(KeyError):
        run_tool(parser(), body, [])


def test_blas_is_limited_while_the_body_runs_and_restored_after():
    import numpy  # noqa: F401 - loads the BLAS that threadpoolctl reports
    from threadpoolctl import threadpool_info

    def blas_threads():
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    before = blas_threads()
    seen = []
    run_tool(parser(), lambda args: seen.extend(blas_threads()), [], blas_threads=1)
    assert seen and set(seen) == {1}
    assert blas_threads() == before


def _in_child(code: str) -> str:
    """Run code in a fresh interpreter (the address-space cap cannot be raised again in this one)."""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_memory_is_capped_from_a_number_or_from_the_arguments_and_never_raised():
    got = _in_child(
        "import resource, argparse\n"
        "from anchorbot.tools.tool_shell import run_tool, cap_memory\n"
        "p = argparse.ArgumentParser(); p.add_argument('--memory-gb', type=float, default=3.0)\n"
        "soft = lambda: resource.getrlimit(resource.RLIMIT_AS)[0]\n"
        "a = []\n"
        "run_tool(p, lambda args: a.append(soft()), [], memory_gb=lambda args: args.memory_gb)\n"
        "run_tool(p, lambda args: a.append(soft()), [], memory_gb=2)\n"
        "cap_memory(8 << 30); a.append(soft())\n"
        "print(' '.join(str(x >> 20) for x in a))\n")
    assert got == f"{3 << 10} {2 << 10} {2 << 10}"


def test_cap_memory_keeps_the_hard_limit():
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    got = _in_child("import resource\nfrom anchorbot.tools.tool_shell import cap_memory\ncap_memory(5 << 30)\n"
                    "print(resource.getrlimit(resource.RLIMIT_AS)[1])\n")
    assert int(got) == hard


def test_a_signal_sets_the_stop_event_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        assert not stop.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(10)
    assert signal.getsignal(signal.SIGTERM) is before


def test_the_old_handler_comes_back_when_the_block_raises():
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(ToolError), stop_on_signals():
        raise ToolError("x")
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.parametrize("module, argv", [
    ("anchorbot.tools.ops.record", ["-o", "never.mcap", "--duration", "0.1"]),
    ("anchorbot.tools.ops.foxglove_bridge", ["--duration", "0.1", "--port", "0"]),
])
def test_a_tool_that_cannot_join_the_network_says_so_and_restores_its_signal_handlers(
        module, argv, tmp_path, monkeypatch, capsys):
    """Bug: record and foxglove installed their SIGINT/SIGTERM handlers, then returned on a
    transport error without putting the old ones back (a later Ctrl-C set a dead event)."""
    import importlib
    monkeypatch.chdir(tmp_path)
    tool = importlib.import_module(module)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert tool.main([*argv, "--connect", "not-an-endpoint"]) == 1
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"anchorbot {'record' if 'record' in module else 'foxglove'}: ")
    assert not (tmp_path / "never.mcap").exists()
