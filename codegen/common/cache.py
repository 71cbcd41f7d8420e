"""The on-disk cache of invctl: one root, one lock helper, for every stage that caches.

``$INVCTL_CACHE_DIR`` or ``~/.cache/invctl``. Built C extensions live in its ``cffi/`` folder
(:mod:`codegen.common.cbuild`); derivations and lowered IR beside them, named by what they hold.
"""
from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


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
