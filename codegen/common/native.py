"""Build and load the double-precision model kernel (cffi API mode), cached on disk.

The module name carries a hash of its sources and flags: cffi rebuilds on every
``compile()`` and a re-imported extension of an existing name keeps the old code,
so a content hash is the only safe cache key.
"""
from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import cffi


def cache_dir() -> Path:
    """``$INVCTL_CACHE_DIR`` or ``~/.cache/invctl``."""
    d = Path(os.environ.get("INVCTL_CACHE_DIR", Path.home() / ".cache" / "invctl"))
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextmanager
def file_lock(name: str):
    """Inter-process lock, so parallel workers do not build the same thing twice."""
    path = cache_dir() / f"{name}.lock"
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


_LOADED: dict[str, ModuleType] = {}


def build_and_load(stem: str, sources: dict[str, str], cdef: str, main: str,
                   extra_compile_args: list[str] | None = None,
                   extra_link_args: list[str] | None = None) -> ModuleType:
    """Compile ``sources`` (file name -> text; ``main`` is the translation unit that
    includes the others) into an extension named ``<stem>_<hash>`` and import it."""
    cflags = ["-O2", "-std=c99", "-fno-wrapv"] + list(extra_compile_args or [])
    lflags = list(extra_link_args or [])
    h = hashlib.sha256()
    for k in sorted(sources):
        h.update(k.encode() + b"\0" + sources[k].encode() + b"\0")
    h.update(cdef.encode() + repr((cflags, lflags, main, sys.version_info[:2])).encode())
    name = f"{stem}_{h.hexdigest()[:16]}"
    if name in _LOADED:
        return _LOADED[name]
    root = cache_dir() / "ext"
    root.mkdir(exist_ok=True)
    with file_lock(name):
        found = list(root.glob(f"{name}.*.so")) + list(root.glob(f"{name}.so"))
        if not found:
            with tempfile.TemporaryDirectory(dir=root) as tmp:
                for fname, text in sources.items():
                    Path(tmp, fname).write_text(text)
                ffi = cffi.FFI()
                ffi.cdef(cdef)
                ffi.set_source(name, sources[main], include_dirs=[tmp],
                               extra_compile_args=cflags, extra_link_args=lflags)
                so = ffi.compile(tmpdir=tmp, verbose=False)
                shutil.move(so, root / Path(so).name)
            found = list(root.glob(f"{name}.*.so"))
    spec = importlib.util.spec_from_file_location(name, found[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _LOADED[name] = mod
    return mod
