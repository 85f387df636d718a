"""One import namespace (issue 13 item 7): every module is imported as anchorbot.common.X,
anchorbot.services.X, anchorbot.tools.X. The same file imported as `common.X` too would be a
second module object (its classes fail isinstance against the first's), so nothing in the tree may
import, spawn (`-m services.x`) or name a module in the old form; the wheel's package list covers
every folder of the tree."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import anchorbot
from anchorbot.common import keys

ROOT = Path(__file__).resolve().parents[1]
OLD = ("common", "services", "tools")
OLD_IN_TEXT = re.compile(r"(?<![\w./-])(?:-m\s+|[\"'])(?:common|services|tools)\.\w")  # -m services.x, "tools.cli"
OLD_IMPORT_IN_TEXT = re.compile(r"(?<![\w.])(?:from|import)\s+(?:common|services|tools)(?:\.\w+)*(?=[\s,;]|$)")
MODULE_NAME = re.compile(r"(?:common|services|tools)(?:\.\w+)+(?::\w+)?")


def old_namespace_uses(source: str, name: str = "<text>") -> list[str]:
    """What in one Python file still uses the old top-level names: imports, module-name strings
    ("services.base", "tools.cli:main"), `-m tools.x` and `import common...` inside strings."""
    found = []
    for node in ast.walk(ast.parse(source, name)):
        if isinstance(node, ast.Import):
            found += [f"{node.lineno}: import {a.name}" for a in node.names if a.name.split(".")[0] in OLD]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] in OLD:
            found.append(f"{node.lineno}: from {node.module} import ...")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            text = node.value
            if MODULE_NAME.fullmatch(text.strip()) or OLD_IN_TEXT.search(text) or OLD_IMPORT_IN_TEXT.search(text):
                found.append(f"{node.lineno}: string {text[:60]!r}")
    return found


def tracked(pattern: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", pattern], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / f for f in out if (ROOT / f).is_file() and not (ROOT / f).is_symlink()]


def test_the_checker_finds_each_old_form():
    assert old_namespace_uses("import common.keys\n") == ["1: import common.keys"]
    assert old_namespace_uses("from services.base import service\n") == ["1: from services.base import ..."]
    assert len(old_namespace_uses('argv = [sys.executable, "-m", "tools.ops.record"]\n')) == 1
    assert len(old_namespace_uses('CMD = {"up": ("tools.ops.up:main", "run")}\n')) == 1
    assert len(old_namespace_uses('code = "import json; from tools.bench import latency"\n')) == 1
    assert len(old_namespace_uses('doc = "run `python -m services.sim` first"\n')) == 1
    new = ('import anchorbot.common.keys\nfrom anchorbot.services.base import service\n'
           'argv = ["-m", "anchorbot.tools.ops.record"]\nx = services.items()\nfrom . import common\n'
           'doc = "the services. They use tools, common sense"\n')
    assert old_namespace_uses(new) == []


def test_no_python_file_uses_the_old_top_level_names():
    bad = {str(p.relative_to(ROOT)): uses for p in tracked("*.py") if p != Path(__file__).resolve() and (uses := old_namespace_uses(p.read_text(), str(p)))}
    assert not bad, ("these still import or name common/services/tools at the top level (write anchorbot.common.X, "
                     f"`-m anchorbot.services.X`): {bad}")


def test_units_graph_and_scripts_name_modules_in_the_namespace():
    files = [*tracked("deploy/*"), *tracked("*.toml"), *tracked("*.sh"), ROOT / "tools" / "anchorbot", ROOT / ".ci" / "run"]
    bad = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in files if p.suffix != ".py"
           for m in re.finditer(r"-m\s+(?:common|services|tools)\.\w+|[\"'](?:common|services|tools)\.\w+[\w.:]*[\"']",
                                p.read_text())]
    assert not bad, bad


def test_pyproject_installs_only_anchorbot_and_lists_every_folder():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    st = project["tool"]["setuptools"]
    assert project["project"]["scripts"]["anchorbot"] == "anchorbot.tools.cli:main"
    assert project["tool"]["ruff"]["lint"]["isort"]["known-first-party"] == ["anchorbot"]
    assert {p.split(".")[0] for p in st["packages"]} == {"anchorbot"}
    folders = {f"anchorbot.{'.'.join(p.parent.relative_to(ROOT).parts)}"
               for top in (*OLD, "config") for p in (ROOT / top).rglob("*")
               if p.is_file() and "__pycache__" not in p.parts and p.suffix in {".py", ".json", ".json5", ".npz",
                                                                                 ".toml", ".html"}}
    assert folders - set(st["packages"]) == set(), "folders with modules or data missing from [tool.setuptools] packages"
    for top in (*OLD, "config"):
        assert st["package-dir"][f"anchorbot.{top}"] == top


def test_the_checkout_maps_the_namespace_onto_the_folders():
    assert Path(keys.__file__).resolve() == ROOT / "common" / "keys.py"
    assert str(ROOT) in anchorbot.__path__  # the checkout: the root joins the package's path
    assert anchorbot.IMPORT_ROOT == str(ROOT)  # what tools put on their children's PYTHONPATH
    out = subprocess.run([sys.executable, "-c", "import sys, anchorbot.common.keys, anchorbot.tools.cli; "
                          "print(sorted(m for m in sys.modules if m.split('.')[0] in ('common', 'services', 'tools')))"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"a second copy under the old top-level names was imported: {out.stdout}"
