"""Build C from Python: cached cffi modules, sanitizer runs, Cortex-M4 cross builds.

* ``build_module``: cffi API-mode extension, named ``<stem>_<hash>`` after all
  inputs (sources, cdef, flags, compiler), cached in the ``cffi/`` folder of the
  invctl cache (:func:`codegen.common.cache.cache_dir`) and reused: the one builder
  of the generated controller, the test harnesses and the simulation kernel.
  Strict flags by default; ``-fno-wrapv`` comes after CPython's ``-fwrapv`` so
  signed overflow stays undefined and UBSan can see it.
* ``run_sanitized``: an ASan extension can only be loaded in a process that
  has libasan first in its link map, so sanitized modules run in a child
  Python with ``LD_PRELOAD=libasan.so``; its stderr is scanned for reports.
* ``cross_compile_cortex_m4`` / ``check_no_float``: object sizes and the
  undefined symbols of an arm-none-eabi build, and a check that no
  soft-float helper is referenced.
"""
from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from codegen.common.cache import cache_dir as invctl_cache_dir
from codegen.common.cache import content_key, file_lock

# -ffp-contract=off: no fused multiply-add behind the C (a float32 build then computes the bits the target does)
STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fno-wrapv", "-ffp-contract=off", "-O2")
# -O0 (after STRICT_CFLAGS' -O2, so it wins): the instrumentation is source-level, so no check is
# optimized away, and gcc's sanitized build of the exact law's 3,800-op function stays quick (at -O2
# it took minutes and most of a 24 GB machine's memory).
SANITIZE_FLAGS = ("-fsanitize=undefined,address", "-fno-sanitize-recover=undefined",
                  "-fno-omit-frame-pointer", "-g", "-O0")
# cffi's own wrapper code is not -pedantic clean (function/object pointer
# casts), so the user sources are compiled strictly on their own (once, to the
# objects the module links) and the wrapper gets the same flags minus -pedantic.
_WRAPPER_RELAX = ("-pedantic",)

Sources = Mapping[str, str] | Sequence[str | os.PathLike]


class BuildError(RuntimeError):
    """A C compile or link step failed."""


class SanitizerError(RuntimeError):
    """A sanitized child process reported undefined behaviour or a memory error."""


def cache_dir() -> Path:
    """Where built extensions live: the ``cffi/`` folder of the invctl cache."""
    return invctl_cache_dir() / "cffi"


def _read_sources(sources: Sources) -> dict[str, str]:
    if isinstance(sources, Mapping):
        return {str(k): str(v) for k, v in sources.items()}
    out: dict[str, str] = {}
    for p in sources:
        p = Path(p)
        if p.name in out:
            raise ValueError(f"duplicate source file name {p.name}")
        out[p.name] = p.read_text()
    return out


_CDEF_DEFINE = re.compile(r"#define\s+\w+\s+(?:-?(?:0[xX][0-9a-fA-F]+|\d+)[uUlL]*|\.\.\.)")


def _check_cdef(cdef: str) -> None:
    """cffi's cdef takes no preprocessor lines except integer constants (``#define N 42`` or ``...``)."""
    for line in cdef.splitlines():
        st = line.strip()
        if st.startswith("#") and not _CDEF_DEFINE.fullmatch(st):
            raise ValueError(f"cdef must not contain preprocessor lines, got: {st!r}")


@dataclass(frozen=True)
class BuiltModule:
    """A compiled (not necessarily loaded) cffi extension."""

    name: str
    path: Path
    sanitize: bool


@functools.lru_cache(maxsize=None)   # part of every cache key: one --version per compiler and process
def compiler_version(cc: str = "gcc") -> str:
    """``cc --version`` (a build cache's key must change with the compiler); "unknown" if it will not run."""
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


@functools.lru_cache(maxsize=None)
def host_arch_flags(cc: str = "gcc") -> tuple[str, ...]:
    """``-march=<this CPU>`` as the compiler resolves ``-march=native`` (rocketlake, znver3, ...), or ()
    if it cannot tell.  Spelled out rather than ``native`` so that the flag, and with it a cached
    module's name, differs between CPUs: a cache shared by machines (a cluster's workers on one file
    system) never hands an AVX-512 build to a CPU without it.  Only code whose numbers do not
    depend on the instruction set may use it (IEEE arithmetic with -ffp-contract=off: no fused
    multiply-add, so vector and scalar instructions round alike)."""
    try:
        out = subprocess.run([cc, "-march=native", "-Q", "--help=target"], capture_output=True, text=True,
                             check=True, env=_without_preload()).stdout
    except (OSError, subprocess.CalledProcessError):
        return ()
    m = re.search(r"^\s*-march=\s+(\S+)\s*$", out, re.MULTILINE)
    return (f"-march={m.group(1)}",) if m and m.group(1) != "native" else ()


def _without_preload() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("LD_PRELOAD", None)  # compilers must not run under a preloaded ASan
    return env


def compile_objects(sources: Sequence[Path], obj_dir: Path, cflags: Sequence[str],
                    include_dirs: Sequence[str | os.PathLike]) -> list[Path]:
    """Compile each source once, with the full flag set (warnings are errors in a strict build), to
    position-independent objects in ``obj_dir`` (cffi links them beside its own wrapper; the HIL node
    links the controller's); up to one compiler per core at a time.

    Objects are cached under the hash of the flags, the compiler and the unit's preprocessed text
    (ccache's preprocessor mode): controller variants that differ only in a header's macros or in
    another file (--safe-torque, the float32 twin's hooks) share the exact law's object, which takes
    gcc about 10 s at -O2."""
    cflags = list(cflags)
    incs = [f"-I{d}" for d in include_dirs]
    objects, jobs = [], []
    for src in sources:
        name = Path(src).name
        obj = obj_dir / (Path(name).stem + ".o")
        objects.append(obj)
        cmd = ["gcc", *cflags, "-fPIC", *incs, "-c", str(src), "-o", str(obj)]
        pre = subprocess.run(["gcc", *cflags, "-fPIC", *incs, "-E", "-P", str(src)],
                             capture_output=True, env=_without_preload())
        cached = None
        if pre.returncode == 0:      # else the compile itself reports the error
            cached = _object_cache() / f"{Path(name).stem}_{content_key([*cflags, compiler_version(), pre.stdout], 24)}.o"
            if cached.is_file():
                shutil.copyfile(cached, obj)
                continue
        jobs.append((name, obj, cmd, cached))
    width = max(1, os.cpu_count() or 1)
    running: list[tuple[str, Path, list[str], Path | None, subprocess.Popen]] = []
    errors: list[str] = []

    def reap(job) -> None:
        name, obj, cmd, cached, proc = job
        _, err = proc.communicate()
        if proc.returncode != 0:
            errors.append(f"compile of {name} failed:\n{' '.join(cmd)}\n{err}")
        elif cached is not None:
            tmp = cached.with_name(f"{cached.name}.{os.getpid()}.tmp")
            shutil.copyfile(obj, tmp)
            tmp.replace(cached)

    for name, obj, cmd, cached in jobs:
        if len(running) >= width:
            reap(running.pop(0))
        running.append((name, obj, cmd, cached, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                                                 text=True, env=_without_preload())))
    for job in running:
        reap(job)
    if errors:
        raise BuildError("\n".join(errors))
    return objects


def _object_cache() -> Path:
    d = cache_dir() / "objects"
    d.mkdir(parents=True, exist_ok=True)
    return d


def compile_module(sources: Sources, cdef: str, include_dirs: Sequence[str | os.PathLike] = (),
                   extra_cflags: Sequence[str] = (), sanitize: bool = False,
                   preamble: str | None = None, *, stem: str = "_ivc", strict: bool = True,
                   units: Sequence[str] | None = None, extra_ldflags: Sequence[str] = ()) -> BuiltModule:
    """Compile (or find in the cache) a cffi API-mode module without loading it.

    sources: file name -> text, or paths; ``.h`` files are written next to the
    ``.c`` files (so ``#include "x.h"`` works) and, unless ``preamble`` is
    given, all ``.h`` files are included in the wrapper in the given order.
    ``units``: the translation units (default: every ``.c`` file; a file that
    ``#include``s the others gives one unit the compiler can inline across).
    ``strict=False``: only ``-std=c99 -O2 -fno-wrapv`` plus ``extra_cflags`` (machine-
    generated code such as the sympy kernel, whose warnings say nothing).
    """
    import cffi

    _check_cdef(cdef)
    files = _read_sources(sources)
    incs = [str(Path(d).resolve()) for d in include_dirs]
    inc_texts = []
    for d in incs:  # headers from include dirs take part in the hash too
        for h in sorted(Path(d).glob("*.h")):
            inc_texts.append(f"{h.name}\0{h.read_text()}")
    base = STRICT_CFLAGS if strict else ("-std=c99", "-O2", "-fno-wrapv", "-ffp-contract=off")
    cflags = [*base, *extra_cflags, *(SANITIZE_FLAGS if sanitize else ())]
    ldflags = [*extra_ldflags, *(SANITIZE_FLAGS if sanitize else ())]
    units = [n for n in files if n.endswith(".c")] if units is None else list(units)
    missing = [u for u in units if u not in files]
    if missing:
        raise ValueError(f"translation units {missing} are not among the sources")
    if preamble is None:
        preamble = "\n".join(f'#include "{n}"' for n in files if n.endswith(".h"))
    name = f"{stem}_" + content_key([cdef, preamble, *cflags, *ldflags, *units, *inc_texts, sys.version, cffi.__version__,
                                     compiler_version(), *(f"{k}\0{v}" for k, v in sorted(files.items()))])
    final = cache_dir() / name
    found = sorted(final.glob(f"{name}*.so")) if final.is_dir() else []
    if found:
        return BuiltModule(name, found[0], sanitize)
    # one process builds, the others (parallel test workers, frontier jobs) wait and take its build
    with file_lock(f"cffi-{name}"):
        found = sorted(final.glob(f"{name}*.so")) if final.is_dir() else []
        if found:
            return BuiltModule(name, found[0], sanitize)
        return _build_module(name, final, files, cdef, preamble, units, cflags, ldflags, incs, sanitize)


def _build_module(name: str, final: Path, files: dict[str, str], cdef: str, preamble: str, units: list[str],
                  cflags: list[str], ldflags: list[str], incs: list[str], sanitize: bool) -> BuiltModule:
    import cffi

    cache_dir().mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=name + ".", dir=cache_dir()))
    try:
        for fname, text in files.items():
            (tmp / fname).write_text(text)
        objects = compile_objects([tmp / u for u in units], tmp, cflags, [str(tmp), *incs])
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(
            name, preamble,
            extra_objects=[str(o) for o in objects],
            include_dirs=[str(tmp), *incs],
            extra_compile_args=[f for f in cflags if f not in _WRAPPER_RELAX],
            extra_link_args=ldflags,
        )
        saved = os.environ.pop("LD_PRELOAD", None)
        try:
            so = ffi.compile(tmpdir=str(tmp), verbose=False)
        except Exception as exc:  # distutils raises several types
            raise BuildError(f"cffi build of {name} failed: {exc}") from exc
        finally:
            if saved is not None:
                os.environ["LD_PRELOAD"] = saved
        try:
            tmp.rename(final)
        except OSError:  # another process won the race; use its build
            shutil.rmtree(tmp, ignore_errors=True)
        found = sorted(final.glob(f"{name}*.so"))
        if not found:
            raise BuildError(f"no shared object produced for {name} ({so})")
        return BuiltModule(name, found[0], sanitize)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def load_module(built: BuiltModule) -> tuple[Any, Any]:
    """Import a built module; returns (ffi, lib)."""
    if built.sanitize and "libasan" not in os.environ.get("LD_PRELOAD", ""):
        raise RuntimeError("an ASan-instrumented module can only be loaded in a process started with "
                           "LD_PRELOAD=libasan.so; use codegen.common.cbuild.run_sanitized")
    if built.name in sys.modules:
        mod = sys.modules[built.name]
    else:
        loader = importlib.machinery.ExtensionFileLoader(built.name, str(built.path))
        spec = importlib.util.spec_from_file_location(built.name, str(built.path), loader=loader)
        assert spec is not None
        mod = importlib.util.module_from_spec(spec)
        loader.exec_module(mod)
        sys.modules[built.name] = mod
    return mod.ffi, mod.lib


def build_module(sources: Sources, cdef: str, include_dirs: Sequence[str | os.PathLike] = (),
                 extra_cflags: Sequence[str] = (), sanitize: bool = False,
                 preamble: str | None = None) -> tuple[Any, Any]:
    """Compile (cached) and load a cffi module; returns (ffi, lib).

    With sanitize=True this only works inside run_sanitized's child process.
    """
    return load_module(compile_module(sources, cdef, include_dirs, extra_cflags, sanitize, preamble))


# ------------------------------------------------------------------ sanitizers

_SAN_PATTERNS = ("runtime error:", "ERROR: AddressSanitizer", "ERROR: LeakSanitizer",
                 "UndefinedBehaviorSanitizer")


def asan_runtime() -> str:
    path = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True,
                          check=True).stdout.strip()
    if not os.path.isabs(path) or not os.path.exists(path):
        raise BuildError("gcc has no libasan.so (install libasan / gcc with sanitizers)")
    return os.path.realpath(path)


def run_sanitized(script: str, *, cwd: str | os.PathLike | None = None, timeout: float = 600,
                  env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``python -c script`` with ASan preloaded; raise SanitizerError on a report.

    The script typically calls ``build_module(..., sanitize=True)`` (a cache
    hit if the parent compiled it with compile_module first) and exercises the
    library.  A non-zero exit also raises (UBSan aborts on the first error
    because of -fno-sanitize-recover).
    """
    child_env = dict(os.environ)
    child_env.update(env or {})
    child_env["LD_PRELOAD"] = asan_runtime()
    child_env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=0"
    child_env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1"
    from codegen.common.resources import repo_root
    root = str(repo_root())
    child_env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [child_env.get("PYTHONPATH")])])
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=cwd, env=child_env, timeout=timeout)
    if any(p in res.stderr for p in _SAN_PATTERNS):
        raise SanitizerError(f"sanitizer report:\n{res.stderr[-6000:]}")
    if res.returncode != 0:
        raise SanitizerError(f"sanitized child exited with {res.returncode}:\n{res.stderr[-6000:]}")
    return res


# ------------------------------------------------------------------- Cortex-M4

CORTEX_M4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-std=c99",
                   "-Wall", "-Wextra", "-Werror", "-pedantic")

# Soft-float / libm symbols whose presence means floating point leaked in.
_FLOAT_SYMBOL = re.compile(
    r"^(?:__aeabi_(?:[fd]\w+|u?[il]2[fd]|u?l2[fd]|c[fd]\w+)"  # AEABI float/double helpers
    r"|__\w*(?:sf|df|tf)\d?"                                  # libgcc: __addsf3, __floatsidf, ...
    r"|(?:sin|cos|tan|asin|acos|atan|atan2|sqrt|exp|log|pow|fabs|floor|ceil|fmod|hypot)[fl]?)$")


@dataclass(frozen=True)
class CrossBuild:
    text: int
    data: int
    bss: int
    undefined_symbols: tuple[str, ...]
    per_object: dict[str, tuple[int, int, int]]

    def as_dict(self) -> dict[str, Any]:
        return {"text": self.text, "data": self.data, "bss": self.bss,
                "undefined_symbols": list(self.undefined_symbols)}


def arm_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise BuildError(f"{name} not found: install the cross toolchain with "
                         "'apt-get install gcc-arm-none-eabi'")
    return path


def cross_compile_cortex_m4(sources: Sources, include_dirs: Sequence[str | os.PathLike] = (),
                            extra_cflags: Sequence[str] = ()) -> CrossBuild:
    """Compile each .c with arm-none-eabi-gcc for Cortex-M4 (soft float ABI), -c only.

    Returns summed text/data/bss (arm-none-eabi-size) and the sorted union of
    undefined symbols (arm-none-eabi-nm -u), which are what a link would need.
    """
    gcc, size, nm = (arm_tool("arm-none-eabi-" + t) for t in ("gcc", "size", "nm"))
    files = _read_sources(sources)
    with tempfile.TemporaryDirectory(prefix="ivc_m4_") as tmp:
        tmpd = Path(tmp)
        for fname, text in files.items():
            (tmpd / fname).write_text(text)
        per_object: dict[str, tuple[int, int, int]] = {}
        undefined: set[str] = set()
        defined: set[str] = set()
        for fname in files:
            if not fname.endswith(".c"):
                continue
            obj = tmpd / (fname[:-2] + ".o")
            cmd = [gcc, *CORTEX_M4_FLAGS, *extra_cflags,
                   *[f"-I{d}" for d in [str(tmpd), *map(str, include_dirs)]], "-c", str(tmpd / fname), "-o", str(obj)]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise BuildError(f"arm-none-eabi-gcc failed on {fname}:\n{res.stderr}")
            out = subprocess.run([size, str(obj)], capture_output=True, text=True, check=True).stdout
            t, d, b = (int(v) for v in out.splitlines()[1].split()[:3])
            per_object[fname] = (t, d, b)
            syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout
            for line in syms.splitlines():
                parts = line.split()
                if len(parts) == 2 and parts[0] == "U":
                    undefined.add(parts[1])
                elif len(parts) == 3:
                    defined.add(parts[2])
        return CrossBuild(
            text=sum(v[0] for v in per_object.values()),
            data=sum(v[1] for v in per_object.values()),
            bss=sum(v[2] for v in per_object.values()),
            undefined_symbols=tuple(sorted(undefined - defined)),
            per_object=per_object,
        )


def float_symbols(symbols: Sequence[str]) -> list[str]:
    return [s for s in symbols if _FLOAT_SYMBOL.match(s)]


def check_no_float(build: CrossBuild) -> None:
    """Raise if the cross build references any floating-point helper or libm function."""
    bad = float_symbols(build.undefined_symbols)
    if bad:
        raise BuildError(f"floating-point symbols referenced: {', '.join(bad)}")
