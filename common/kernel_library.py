"""Numba kernels compiled ahead of time: a service process loads them without importing numba.

Issue 15 (resident memory): importing numba costs a process about 55 MB (llvmlite's LLVM, scipy,
numba's modules) and its first kernel about 58 MB more (the CPU target's typing and lowering
registries, the JIT engine), loaded from numba's cache or not. `@kernel("u1[:,::1]", ...)` replaces
`@njit(cache=True)` on a kernel: when an extension module built by `build()` (numba.pycc, the same
LLVM code) exists for the current source of the kernel's file, the name is bound to its compiled
function and numba is never imported; otherwise it is `numba.njit(cache=True, **options)(fn)`,
compiled lazily as before. The argument specs (numba's type syntax: `u1[:,::1]` a C-contiguous
uint8 matrix, `f4` a float32 scalar, `i8` an int) are the types the callers pass; the return type
is inferred at build time. pycc does not check argument types (a wrong one crashes the process),
so every call of a compiled kernel checks them as numba's `typeof` would type them, and a call
outside the specs goes to the njit kernel (numba imported then, a warning logged once). What a
compiled call costs beyond numba's (measured on the leg kernels): about 0.3 us per array argument
checked and about 2 us per array it returns (pycc boxes returned arrays slowly), so a hot path
wants one coarse kernel per item that writes into arrays it is given and returns numbers
(services/base/leg_segments.scan_kernel: three calls were 7-10 us more per scan, one is even).

A module is keyed by the kernel file's bytes, the values of the constants it imports (int, float,
str, tuple, array), the files of kernels of other modules it uses, and the numba, numpy, Python
and CPU versions: any change makes the kernels JIT again until rebuilt (`anchorbot build-kernels`,
or `python -m anchorbot.common.kernel_library MODULE...`). Where the modules live: $ANCHORBOT_KERNEL_DIR, else
$NUMBA_CACHE_DIR/anchorbot-aot (the systemd units set it), else `__pycache__` beside the kernel
file (as numba's own cache); loading looks in each of them, in this order. ANCHORBOT_KERNELS=jit
forces numba (the build itself, tests that inspect the dispatchers). Building needs a C compiler (pycc links with it); without one the
kernels stay JIT. Like numba's cache=True this reads files at import: it is the kernels' loader,
not their maths.
"""
from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import logging
import os
import platform
import re
import sys
import threading
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

log = logging.getLogger(__name__)

MODE_ENV = "ANCHORBOT_KERNELS"      # "jit": never load compiled modules
DIR_ENV = "ANCHORBOT_KERNEL_DIR"
SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]

_DTYPES = {"u1": np.uint8, "i1": np.int8, "u2": np.uint16, "i2": np.int16, "u4": np.uint32, "i4": np.int32,
           "u8": np.uint64, "i8": np.int64, "f4": np.float32, "f8": np.float64, "b1": np.bool_}
_SPEC = re.compile(r"^(u1|i1|u2|i2|u4|i4|u8|i8|f4|f8|b1)(?:\[([:, 1]*)\])?$")


@dataclass(frozen=True)
class ArgSpec:
    """One argument's type: dtype, and for arrays the number of dimensions and C contiguity."""

    text: str
    dtype: Any
    ndim: int          # 0: a scalar
    c_contiguous: bool

    @classmethod
    def parse(cls, text: str) -> "ArgSpec":
        m = _SPEC.match(text.replace(" ", ""))
        if m is None:
            raise ValueError(f"kernel argument spec {text!r}: want a dtype (u1 i4 i8 f4 f8 ...) with an optional "
                             f"array part like [:, ::1]")
        dims = m.group(2)
        if dims is None:
            return cls(text, np.dtype(_DTYPES[m.group(1)]), 0, False)
        parts = dims.split(",")
        if any(p not in (":", "::1") for p in parts) or any(p == "::1" for p in parts[:-1]):
            raise ValueError(f"kernel argument spec {text!r}: only ':' dimensions, '::1' last (C order)")
        return cls(text, np.dtype(_DTYPES[m.group(1)]), len(parts), parts[-1] == "::1")

    def condition(self, var: str, env: dict) -> str:
        """A Python expression true when numba's typeof(var) is this type, i.e. the compiled code reads
        it correctly (names it needs are put into env). Exact types: a subclass, a byte-swapped
        dtype, a read-only or misaligned array is not accepted (numba types those as other types too)."""
        if self.ndim == 0:
            exact = {np.dtype(np.int64): (int, np.int64), np.dtype(np.float64): (float, np.float64),
                     np.dtype(np.bool_): (bool, np.bool_)}.get(self.dtype, (self.dtype.type,))
            env[f"_t_{self.dtype.str[1:]}"] = exact
            return f"type({var}) in _t_{self.dtype.str[1:]}"
        mask = _ALIGNED | _WRITEABLE | (_C_CONTIGUOUS if self.c_contiguous else 0)
        env["_nd"], env[f"_d_{self.dtype.str[1:]}"] = np.ndarray, self.dtype
        d = f"_d_{self.dtype.str[1:]}"   # arrays made by compiled code have equal, not the same, dtypes
        return (f"type({var}) is _nd and ({var}.dtype is {d} or {var}.dtype == {d}) and {var}.ndim == {self.ndim} "
                f"and {var}.flags.num & {mask} == {mask}")

    def accepts(self, value: Any) -> bool:
        """`condition` evaluated on one value."""
        env: dict = {}
        return bool(eval(self.condition("x", env), env, {"x": value}))


_C_CONTIGUOUS, _ALIGNED, _WRITEABLE = 0x0001, 0x0100, 0x0400   # numpy's flags.num bits


@dataclass
class Kernel:
    """A kernel as declared: its Python function, njit options and argument specs."""

    name: str
    fn: Callable
    options: dict
    specs: tuple[ArgSpec, ...]
    dispatcher: Any = None     # the njit dispatcher (JIT mode, the build, or after a fallback)


@dataclass
class KernelFile:
    """The kernels of one source file and how they were bound (compiled module or numba)."""

    path: Path
    module: str
    key: str = ""
    compiled: Any = None        # the loaded extension module, or None (numba)
    kernels: dict[str, Kernel] = field(default_factory=dict)
    fallbacks: list[str] = field(default_factory=list)   # kernels called outside their specs
    lock: threading.Lock = field(default_factory=threading.Lock)


FILES: dict[str, KernelFile] = {}     # module name -> its kernels
# the project's kernel modules (`anchorbot build-kernels` builds these; one of them without a
# @kernel, i.e. still on numba.njit, is skipped)
PROJECT_KERNELS = ("anchorbot.services.vision.eigenface", "anchorbot.services.vision.face_verifier", "anchorbot.services.vision.face_pipeline",
                   "anchorbot.services.vision.skin_model",
                   "anchorbot.services.base.leg_segments", "anchorbot.services.base.occupancy_grid", "anchorbot.services.base.leg_motion")


def kernel(*arg_specs: str, **options: Any) -> Callable[[Callable], Any]:
    """Decorator: the compiled kernel when built for this source, else numba.njit(cache=True, **options)."""
    specs = tuple(ArgSpec.parse(s) for s in arg_specs)

    def wrap(fn: Callable) -> Any:
        kf = _file_of(fn)
        k = Kernel(fn.__name__, fn, dict(options), specs)
        kf.kernels[k.name] = k
        if kf.compiled is not None:  # a kernel without specs is only called by others: numba if ever called
            return _checked(kf, k, getattr(kf.compiled, k.name) if k.specs else None)
        k.dispatcher = _njit(fn, options)
        return k.dispatcher

    return wrap


def _njit(fn: Callable, options: dict) -> Any:
    import numba
    return numba.njit(cache=True, **options)(fn)


def _checked(kf: KernelFile, k: Kernel, compiled: Callable | None) -> Callable:
    """The compiled function behind one generated check of every argument (a loop over the specs
    cost the leg detector about 1 us per argument), with the kernel's own parameter names and
    defaults (pycc's functions take every argument positionally); other types go to numba."""
    code = k.fn.__code__
    params = list(code.co_varnames[:code.co_argcount])
    env: dict[str, Any] = {"_compiled": compiled, "_fallback": lambda: _fallback(kf, k)}
    defaults = k.fn.__defaults__ or ()
    sig = []
    for i, p in enumerate(params):
        j = i - (len(params) - len(defaults))
        if j >= 0:
            env[f"_default{j}"] = defaults[j]
            sig.append(f"{p}=_default{j}")
        else:
            sig.append(p)
    names = ", ".join(params)
    if compiled is None or len(k.specs) != len(params):
        body = f"    return _fallback()({names})\n"
    else:
        test = " and ".join(s.condition(p, env) for s, p in zip(k.specs, params))
        body = f"    if {test}:\n        return _compiled({names})\n    return _fallback()({names})\n"
    exec(f"def {k.name}({', '.join(sig)}):\n{body}", env)
    call = env[k.name]
    call.__qualname__ = k.name
    call.__module__ = kf.module  # as the njit dispatcher has it: source_key of a file calling this kernel sees it
    call.__doc__ = k.fn.__doc__
    call.__wrapped__ = k.fn
    call.compiled = compiled
    return call


def _fallback(kf: KernelFile, k: Kernel) -> Any:
    """The njit kernel for a call outside the compiled specs: every kernel of the file gets an
    njit twin whose globals name the other twins (numba cannot call the compiled wrappers)."""
    with kf.lock:
        if k.dispatcher is None:
            log.warning("kernel %s.%s called with types outside its compiled specs (%s): numba compiles it in "
                        "this process (about 110 MB more resident memory)", kf.module, k.name,
                        ", ".join(s.text for s in k.specs))
            kf.fallbacks.append(k.name)
            mod = sys.modules[kf.module]
            env = dict(vars(mod))
            for other in kf.kernels.values():
                if other.dispatcher is None:
                    f = other.fn
                    twin = types.FunctionType(f.__code__, env, f.__name__, f.__defaults__, f.__closure__)
                    other.dispatcher = _njit(twin, other.options)
                env[other.name] = other.dispatcher
        return k.dispatcher


# ---------------------------------------------------------------- which module, where


def _file_of(fn: Callable) -> KernelFile:
    name = fn.__module__
    kf = FILES.get(name)
    if kf is None:
        kf = FILES[name] = KernelFile(Path(fn.__code__.co_filename).resolve(), name)
        kf.key = source_key(kf.path, fn.__globals__)
        if os.environ.get(MODE_ENV, "") != "jit":
            kf.compiled = _load(kf)
    return kf


def source_key(path: Path, module_globals: dict) -> str:
    """Hash of what the compiled code depends on (module docstring)."""
    h = hashlib.sha256()
    h.update(path.read_bytes())
    for name in sorted(module_globals):
        v = module_globals[name]
        if name.startswith("__"):
            continue
        if _plain(v):
            h.update(f"{name}={v!r};".encode())
        elif isinstance(v, np.ndarray):
            h.update(name.encode() + hashlib.sha256(np.ascontiguousarray(v).tobytes()).digest())
        else:
            other = FILES.get(getattr(v, "__module__", "") or "")
            if other is not None and other.path != path and callable(v):
                h.update(f"{name}@{other.key};".encode())   # a kernel of another file
    for dist in ("numba", "llvmlite", "numpy"):
        try:
            h.update(f"{dist}={importlib.metadata.version(dist)};".encode())
        except importlib.metadata.PackageNotFoundError:
            pass
    h.update(f"{sys.version};{platform.machine()};{_cpu()}".encode())
    return h.hexdigest()[:16]


def _plain(v: Any) -> bool:
    """A constant whose repr is its value (not an object's address, which differs per process)."""
    if isinstance(v, (bool, int, float, str, bytes)) or v is None:
        return True
    return isinstance(v, tuple) and all(_plain(x) for x in v)


_CPU: str | None = None


def _cpu() -> str:
    """The CPU model and flags (the modules are compiled for the host CPU)."""
    global _CPU
    if _CPU is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
            lines = [ln for ln in text.splitlines() if ln.startswith(("model name", "flags"))][:2]
            _CPU = hashlib.sha256("\n".join(lines).encode()).hexdigest()[:12]
        except OSError:
            _CPU = platform.processor()
    return _CPU


def module_name(kf: KernelFile) -> str:
    return f"{kf.path.stem}_aot_{kf.key}"


def kernel_dirs(kf: KernelFile) -> list[Path]:
    """Where compiled modules are looked for, in order; `build` writes into the first. The last is
    always `__pycache__` beside the kernel file, so modules built at install time (root, no
    NUMBA_CACHE_DIR) are found by the units, which set NUMBA_CACHE_DIR."""
    dirs = []
    if os.environ.get(DIR_ENV):
        dirs.append(Path(os.environ[DIR_ENV]).expanduser())
    if os.environ.get("NUMBA_CACHE_DIR"):
        dirs.append(Path(os.environ["NUMBA_CACHE_DIR"]).expanduser() / "anchorbot-aot")
    return dirs + [kf.path.parent / "__pycache__"]


def kernel_dir(kf: KernelFile) -> Path:
    return kernel_dirs(kf)[0]


def _load(kf: KernelFile) -> Any:
    found = [d / (module_name(kf) + SUFFIX) for d in kernel_dirs(kf)]
    path = next((p for p in found if p.is_file()), None)
    if path is None:
        log.debug("no compiled kernels %s: numba", found[0])
        return None
    try:
        spec = importlib.util.spec_from_file_location(module_name(kf), path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    except Exception as exc:  # a damaged or foreign file: numba as before
        log.warning("compiled kernels %s unusable (%s): numba compiles them", path, exc)
        return None


def status(modules: list[str]) -> dict[str, str]:
    """Per kernel module (imported now): 'compiled' or 'numba', with the fallbacks."""
    for m in modules:
        importlib.import_module(m)
    out = {}
    for m in modules:
        kf = FILES.get(m)
        if kf is None:
            out[m] = "no @kernel (numba.njit)"
        else:
            out[m] = ("compiled" if kf.compiled is not None else "numba") + (
                f" (fell back: {', '.join(kf.fallbacks)})" if kf.fallbacks else "")
    return out


# ---------------------------------------------------------------- building


def build(modules: list[str], progress: Callable[[str], None] = lambda s: None) -> dict[str, str]:
    """Compile the kernels of `modules` into extension modules (in this process, which must have
    ANCHORBOT_KERNELS=jit set before importing them: `main` runs it so). Returns module -> path."""
    if os.environ.get(MODE_ENV) != "jit":
        raise RuntimeError(f"build() needs {MODE_ENV}=jit before the kernel modules are imported")
    import logging as _logging
    import tempfile
    import warnings

    from numba import typeof  # noqa: F401  (numba is the compiler here)
    from numba.pycc import CC

    _logging.getLogger("numba").setLevel(_logging.WARNING)
    done = {}
    for m in modules:
        importlib.import_module(m)
        kf = FILES.get(m)
        if kf is None or not kf.kernels:
            if m in PROJECT_KERNELS:
                progress(f"{m}: no @kernel (numba.njit): skipped")
                continue
            raise ValueError(f"{m} declares no @kernel")
        out_dir = kernel_dir(kf)
        out_dir.mkdir(parents=True, exist_ok=True)
        name = module_name(kf)
        target = out_dir / (name + SUFFIX)
        if target.is_file():
            done[m] = str(target)
            progress(f"{m}: up to date ({target.name})")
            continue
        progress(f"{m}: compiling {len(kf.kernels)} kernels ...")
        cc = CC(name)
        cc.target_cpu = "host"   # as numba's JIT; the key holds the CPU
        cc.verbose = False
        for k in kf.kernels.values():
            if not k.specs:
                continue
            args = tuple(_numba_type(s) for s in k.specs)
            k.dispatcher.compile(args)
            ret = k.dispatcher.overloads[args].signature.return_type
            cc.export(k.name, ret(*args))(_forwarder(k))
        with tempfile.TemporaryDirectory(dir=out_dir, prefix=".build-") as tmp:
            cc.output_dir = tmp
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cc.compile()
            built = Path(tmp) / (name + SUFFIX)
            os.replace(built, target)
        for old in out_dir.glob(f"{kf.path.stem}_aot_*{SUFFIX}"):
            if old != target:
                old.unlink(missing_ok=True)
        done[m] = str(target)
        progress(f"{m}: {target}")
    return done


def _numba_type(spec: ArgSpec) -> Any:
    from numba import types as nt
    from numba.np.numpy_support import from_dtype
    t = from_dtype(spec.dtype)
    if spec.ndim == 0:
        return t
    return nt.Array(t, spec.ndim, "C" if spec.c_contiguous else "A")


def _forwarder(k: Kernel) -> Callable:
    """A function of the kernel's arity calling its dispatcher (which keeps its own fastmath etc.)."""
    names = ", ".join(f"a{i}" for i in range(len(k.specs)))
    env = {"_k": k.dispatcher}
    exec(f"def {k.name}({names}):\n    return _k({names})\n", env)
    return env[k.name]


def parser():
    import argparse
    p = argparse.ArgumentParser(
        prog="anchorbot build-kernels",
        description="Compile the numba kernels ahead of time (numba.pycc, needs a C compiler), so the services "
                    "load them without importing numba (about 110 MB resident less per process). Once per change "
                    "of a kernel's file; `up` and `bench latency` run it. Where: $ANCHORBOT_KERNEL_DIR, else "
                    "$NUMBA_CACHE_DIR/anchorbot-aot, else __pycache__ beside the kernel file.")
    p.add_argument("modules", nargs="*", metavar="MODULE",
                   help=f"kernel modules (default: {' '.join(PROJECT_KERNELS)})")
    p.add_argument("--check", action="store_true", help="only say which are compiled for their current source "
                                                        "(exit 1 when one is not)")
    return p


def main(argv: list[str]) -> int:
    """`anchorbot build-kernels`: nothing to do when every module is compiled for its source, else
    build in a child process with ANCHORBOT_KERNELS=jit (numba imported there only)."""
    import subprocess
    args = parser().parse_args(argv)
    modules = list(args.modules) or list(PROJECT_KERNELS)
    for m in modules:
        try:
            found = importlib.util.find_spec(m) if m and not m.startswith(".") else None
        except (ImportError, ValueError):
            found = None
        if found is None:
            print(f"anchorbot build-kernels: no module {m!r} (a kernel module is named like {PROJECT_KERNELS[0]})",
                  file=sys.stderr)
            return 2
    from anchorbot.common import kernel_library  # not __main__'s copy: the kernels register in the imported one
    if os.environ.get(MODE_ENV) == "jit":
        try:
            kernel_library.build(modules, progress=lambda s: print(s, file=sys.stderr, flush=True))
        except ValueError as exc:
            print(f"anchorbot build-kernels: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # no C compiler, a kernel that does not compile for its specs
            why = (str(exc).strip().splitlines() or [""])[0]
            print(f"anchorbot build-kernels: building failed: {type(exc).__name__}: {why}", file=sys.stderr)
            return 1
        return 0
    now = kernel_library.status(modules)
    done = all(v == "compiled" or v.startswith("no @kernel") for v in now.values())
    if args.check or done:
        for m, v in now.items():
            print(f"{m}: {v if v != 'numba' else 'not compiled for its current source (numba)'}")
        return 0 if done else 1
    env = dict(os.environ, **{MODE_ENV: "jit"})
    return subprocess.call([sys.executable, "-m", "anchorbot.common.kernel_library", *modules], env=env)


def ensure_built(timeout_s: float = 900.0) -> str:
    """Build the project's kernels if any is stale (a child process); one line saying what happened,
    for `up` and the benchmarks. Never raises: without a compiler the kernels stay numba's."""
    import subprocess
    try:
        done = subprocess.run([sys.executable, "-m", "anchorbot.common.kernel_library"], capture_output=True, text=True,
                              timeout=timeout_s)  # the caller's cwd: not the installed package's folder (sys.path[0])
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"kernels not compiled ({type(exc).__name__}): numba compiles them in each service"
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines() or ["?"]
        why = next((ln for ln in lines if "build-kernels:" in ln), lines[-1]).split("build-kernels: ")[-1][:200]
        return f"kernels not compiled ({why}): numba compiles them in each service"
    built = [ln for ln in done.stderr.splitlines() if "compiling" in ln]
    return (f"kernels compiled ahead of time ({len(built)} modules rebuilt)" if built
            else "kernels compiled ahead of time (up to date)")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
