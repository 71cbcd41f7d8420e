"""The on-disk cache of invctl: one root, one lock helper, for every stage that caches.

``$INVCTL_CACHE_DIR`` or ``~/.cache/invctl``. Built C extensions live in its ``cffi/`` folder
(:mod:`codegen.common.cbuild`); derivations and lowered IR beside them, named by what they hold.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import pickle
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")


def cache_dir() -> Path:
    """``$INVCTL_CACHE_DIR`` or ``~/.cache/invctl`` (created)."""
    d = Path(os.environ.get("INVCTL_CACHE_DIR", Path.home() / ".cache" / "invctl"))
    d.mkdir(parents=True, exist_ok=True)
    return d


@contextmanager
def file_lock(name: str) -> Iterator[None]:
    """Inter-process lock, so parallel workers do not build the same thing twice."""
    path = cache_dir() / f"{name}.lock"
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def cached_pickle(name: str, build: Callable[[], T]) -> T:
    """``build()``'s result, pickled under ``name`` in the cache and read back from there next time.

    One process builds while the others wait on the lock. A pickle that no longer loads (written by
    an older invctl whose classes moved or changed) is a miss: it is rebuilt, not an error.
    """
    path = cache_dir() / name
    with file_lock(name):
        if path.exists():
            try:
                with open(path, "rb") as fh:
                    return pickle.load(fh)
            except (ImportError, AttributeError, EOFError, pickle.UnpicklingError):
                pass
        value = build()
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump(value, fh)
        tmp.replace(path)
        return value


def content_key(parts: Iterable[str | bytes], length: int = 20) -> str:
    """A build's name from everything it reads: sha256 over ``parts`` (each closed by a separator
    byte, so ("ab", "c") and ("a", "bc") differ), hex, ``length`` digits."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else part.encode())
        h.update(b"\1")
    return h.hexdigest()[:length]


def cached_file(path: Path, build: Callable[[Path], None]) -> Path:
    """``path``, built once: under a lock, ``build(tmp)`` writes a temporary file beside it, which
    then replaces ``path``; parallel callers wait and take that file. A failed build (``build``
    raises) leaves neither file behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(f"{path.parent.name}-{path.name}"):
        if not path.is_file():
            tmp = path.with_name(path.name + ".tmp")
            try:
                build(tmp)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            tmp.replace(path)
    return path
