"""Kernels compiled ahead of time (common/kernel_library.py, issue 15): a process that has them
does not import numba (about 110 MB resident less per service), computes what numba computes,
and a call with argument types outside the compiled ones goes to numba instead of crashing (pycc's
code does not check types: a float64 array for a float32 argument was a segmentation fault)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from anchorbot.common.kernel_library import ArgSpec
from tests.kernel_build import build_kernels_or_skip

ROOT = Path(__file__).resolve().parents[1]

TINY = textwrap.dedent('''
    import numpy as np
    from anchorbot.common.kernel_library import kernel

    SCALE = 3

    @kernel("f4[:, ::1]", "f4", fastmath=True)
    def row_sums(x, b):
        out = np.empty(x.shape[0], np.float32)
        for i in range(x.shape[0]):
            acc = np.float32(0.0)
            for j in range(x.shape[1]):
                acc += x[i, j]
            out[i] = acc * SCALE + b
        return out

    @kernel("f4[:, ::1]", "i8")
    def shifted(x, k):
        return row_sums(x, np.float32(k)), k + 1
''')

USE = textwrap.dedent('''
    import json, sys
    import numpy as np
    import tiny_kernels as t
    from anchorbot.common import kernel_library as kl
    x = np.arange(12, dtype=np.float32).reshape(3, 4)
    res = {"numba_before": "numba" in sys.modules,
           "ok": t.row_sums(x, np.float32(0.5)).tolist(), "nested": [t.shifted(x, 2)[0].tolist(), t.shifted(x, 2)[1]]}
    res["numba_after_good_calls"] = "numba" in sys.modules
    res["f8"] = t.row_sums(x.astype(np.float64), np.float32(0.5)).tolist()      # outside the specs
    res["strided"] = t.row_sums(np.asfortranarray(x), np.float32(0.5)).tolist()
    res["compiled"] = kl.FILES["tiny_kernels"].compiled is not None
    res["fallbacks"] = kl.FILES["tiny_kernels"].fallbacks
    print(json.dumps(res))
''')


def _run(code: str, env: dict, cwd: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_arg_specs_type_values_as_numba_would():
    c2 = ArgSpec.parse("f4[:, ::1]")
    x = np.zeros((3, 4), np.float32)
    assert c2.accepts(x) and not c2.accepts(x.T) and not c2.accepts(x.astype(np.float64))
    assert not c2.accepts(x[0]) and not c2.accepts(x.tolist())
    ro = x.copy()
    ro.flags.writeable = False
    assert not c2.accepts(ro)                       # numba types it as a read-only array
    assert ArgSpec.parse("f4[:, :]").accepts(x.T)   # any layout
    assert ArgSpec.parse("i8").accepts(3) and ArgSpec.parse("i8").accepts(np.int64(3))
    assert not ArgSpec.parse("i8").accepts(3.0) and not ArgSpec.parse("i8").accepts(True)
    assert not ArgSpec.parse("i8").accepts(np.int32(3))
    assert ArgSpec.parse("f8").accepts(0.5) and not ArgSpec.parse("f8").accepts(1)
    assert ArgSpec.parse("f4").accepts(np.float32(0.5)) and not ArgSpec.parse("f4").accepts(0.5)
    with pytest.raises(ValueError, match="dtype"):
        ArgSpec.parse("float32[:]")


def test_compiled_kernels_load_without_numba_compute_the_same_and_fall_back_on_other_types(tmp_path):
    pkg = tmp_path / "src"
    pkg.mkdir()
    (pkg / "tiny_kernels.py").write_text(TINY)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ANCHORBOT_", "NUMBA_"))}
    env.update(PYTHONPATH=f"{ROOT}{os.pathsep}{pkg}", ANCHORBOT_KERNEL_DIR=str(tmp_path / "aot"),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    jit = _run(USE, dict(env, ANCHORBOT_KERNELS="jit"), tmp_path)
    assert not jit["compiled"] and jit["numba_after_good_calls"]
    build = subprocess.run([sys.executable, "-m", "anchorbot.common.kernel_library", "tiny_kernels"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    assert len(list((tmp_path / "aot").glob("tiny_kernels_aot_*"))) == 1
    aot = _run(USE, env, tmp_path)
    assert aot["compiled"] and not aot["numba_before"] and not aot["numba_after_good_calls"]
    assert aot["ok"] == jit["ok"] == [18.5, 66.5, 114.5]
    assert aot["nested"] == jit["nested"]
    assert aot["f8"] == jit["f8"] and aot["strided"] == jit["strided"]   # numba's results, not a crash
    assert aot["fallbacks"] == ["row_sums"]
    # a changed source (here an imported constant's value in the file) is not the compiled one
    (pkg / "tiny_kernels.py").write_text(TINY.replace("SCALE = 3", "SCALE = 4"))
    changed = _run(USE, env, tmp_path)
    assert not changed["compiled"] and changed["ok"] == [24.5, 88.5, 152.5]


VISION = textwrap.dedent('''
    import json, sys
    from anchorbot.common import kernel_library as kl
    from anchorbot.common.settings import load_settings
    from anchorbot.common.transport import MemoryTransport
    from anchorbot.services.vision.service import VisionSettings, build_service
    from tests.vision_frames import orl_frame
    settings = load_settings(VisionSettings, env={"ANCHORBOT_VISION__PRESET": "verified",
                                                  "ANCHORBOT_VISION__IDENTITIES_FILE": sys.argv[1]})
    service = build_service(settings, MemoryTransport())
    rss = [int(l.split()[1]) / 1024 for l in open("/proc/self/status") if l.startswith("VmRSS")][0]
    pipe = service.shell.pipeline
    found = sum(len(pipe.process(orl_frame("s3", k), 0.0, 0.0, k)) for k in range(1, 4))
    print(json.dumps({"found": found, "rss_mb": rss, "files": {m: f.compiled is not None for m, f in kl.FILES.items()},
                      "fallbacks": sum((f.fallbacks for f in kl.FILES.values()), []),
                      "heavy": sorted(m for m in sys.modules if m.split(".")[0] in ("numba", "llvmlite", "scipy"))}))
''')


def test_vision_with_its_compiled_kernels_imports_neither_numba_nor_scipy(tmp_path):
    """The vision service's kernels built (once per change of their files: built here if stale),
    the service and the verifier's frames run without numba, llvmlite or scipy: 73-76 MB resident
    after the build instead of 186-192 MB (issue 15's 150 MB target)."""
    from tests.vision_frames import ORL
    if not ORL.is_dir():
        pytest.skip(f"ORL faces not found at {ORL} (../shared/data)")
    env = build_kernels_or_skip()
    out = subprocess.run([sys.executable, "-c", VISION, str(tmp_path / "ids.npz")], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["files"] == {"anchorbot.services.vision.eigenface": True, "anchorbot.services.vision.face_verifier": True,
                            "anchorbot.services.vision.skin_model": True, "anchorbot.services.vision.face_pipeline": True}
    assert res["found"] >= 2                  # the frames went through the verifier
    assert res["fallbacks"] == [] and res["heavy"] == []
    assert res["rss_mb"] < 150.0


def test_compiled_modules_are_looked_for_where_install_and_units_put_them(monkeypatch, tmp_path):
    """A unit sets NUMBA_CACHE_DIR (its state directory); modules built at install time without it
    are in __pycache__ beside the source, which is always searched last."""
    from anchorbot.common.kernel_library import KernelFile, kernel_dirs
    kf = KernelFile(tmp_path / "pkg" / "k.py", "pkg.k")
    monkeypatch.delenv("ANCHORBOT_KERNEL_DIR", raising=False)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "state"))
    assert kernel_dirs(kf) == [tmp_path / "state" / "anchorbot-aot", tmp_path / "pkg" / "__pycache__"]
    monkeypatch.setenv("ANCHORBOT_KERNEL_DIR", str(tmp_path / "k"))
    assert kernel_dirs(kf)[0] == tmp_path / "k"


def test_without_a_c_compiler_the_build_says_so_in_a_line_and_the_kernels_stay_numbas(tmp_path):
    pkg = tmp_path / "src"
    pkg.mkdir()
    (pkg / "tiny_kernels.py").write_text(TINY)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ANCHORBOT_", "NUMBA_"))}
    env.update(PYTHONPATH=f"{ROOT}{os.pathsep}{pkg}", ANCHORBOT_KERNEL_DIR=str(tmp_path / "aot"),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"), CC="/nonexistent/cc", LDSHARED="/nonexistent/cc -shared")
    done = subprocess.run([sys.executable, "-m", "anchorbot.common.kernel_library", "tiny_kernels"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    failed = [ln for ln in done.stderr.splitlines() if "building failed" in ln]
    assert len(failed) == 1 and "compiler" in failed[0], done.stderr
    assert not list((tmp_path / "aot").glob("tiny_kernels_aot_*"))
    assert not _run(USE, env, tmp_path)["compiled"]


def test_the_key_holds_constants_values_not_objects_addresses(tmp_path):
    """A module global like (object(),) has a repr with its address, another in every process: in
    the key no compiled module would ever match. Constants' values do count."""
    from anchorbot.common.kernel_library import source_key
    f = tmp_path / "k.py"
    f.write_text("X = 1\n")
    assert source_key(f, {"MARK": (object(),)}) == source_key(f, {"MARK": (object(),)})
    assert source_key(f, {"CELL": 6, "BOX": (1, 2.0, "a")}) != source_key(f, {"CELL": 7, "BOX": (1, 2.0, "a")})
    assert source_key(f, {"W": np.zeros(3)}) != source_key(f, {"W": np.ones(3)})


USER = textwrap.dedent('''
    import numpy as np
    from anchorbot.common.kernel_library import kernel
    from tiny_kernels import row_sums

    @kernel("f4[:, ::1]")
    def total(x):
        return row_sums(x, np.float32(0.0)).sum()
''')


def test_a_file_calling_another_files_compiled_kernel_loads_compiled_too(tmp_path):
    """The key of a kernel file names the other kernel files whose kernels it calls. Built, those
    are njit dispatchers; loaded, they are the compiled wrappers, which must say which module they
    belong to, or the caller's key differs from the built one and it stays on numba (face_pipeline
    calling skin_model's kernels did: vision imported numba again, 151 MB against the 150 MB target)."""
    pkg = tmp_path / "src"
    pkg.mkdir()
    (pkg / "tiny_kernels.py").write_text(TINY)
    (pkg / "tiny_user.py").write_text(USER)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ANCHORBOT_", "NUMBA_"))}
    env.update(PYTHONPATH=f"{ROOT}{os.pathsep}{pkg}", ANCHORBOT_KERNEL_DIR=str(tmp_path / "aot"),
               NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    build = subprocess.run([sys.executable, "-m", "anchorbot.common.kernel_library", "tiny_kernels", "tiny_user"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    got = _run(textwrap.dedent('''
        import json, sys
        import numpy as np
        import tiny_user
        from anchorbot.common import kernel_library as kl
        x = np.arange(12, dtype=np.float32).reshape(3, 4)
        print(json.dumps({"total": float(tiny_user.total(x)), "numba": "numba" in sys.modules,
                          "compiled": {m: f.compiled is not None for m, f in kl.FILES.items()}}))
    '''), env, tmp_path)
    assert got["compiled"] == {"tiny_kernels": True, "tiny_user": True}
    assert not got["numba"] and got["total"] == 18.0 + 66.0 + 114.0
