"""anchorbot: one import namespace for the project's folders common/, services/, tools/ and config/.

Installed from the wheel, those folders are sub-packages of this one (pyproject.toml maps
anchorbot.common to common/ etc.), so only `anchorbot` is put at the top level of site-packages and
nothing collides with other projects' `common` or `tools`. In the checkout the folders stay at the
repository root, beside this package: then the root joins `__path__`, so `anchorbot.common` is
<root>/common, the same files the editor and git see (only when a sub-folder is not already inside
the package, so the wheel's layout is left alone). Import them only as `anchorbot.X`: `common.X`
would load a second copy of each module (tests/test_import_namespace.py rejects it).
"""
from pathlib import Path as _Path

_HERE = _Path(__file__).resolve().parent
if not (_HERE / "common").is_dir():  # the checkout: <root>/anchorbot/__init__.py beside <root>/common
    __path__.append(str(_HERE.parent))

# Where `anchorbot` itself is imported from (the checkout's root, or site-packages): what a tool puts on
# PYTHONPATH for its children, never the folder of common/ etc. inside the installed package.
IMPORT_ROOT = str(_HERE.parent)
