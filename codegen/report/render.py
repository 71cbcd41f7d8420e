"""Figures of a report drawn in two processes: matplotlib holds the GIL, so a thread would not help,
and a design's figures (about 2 s of Agg rendering on the preset) are independent of each other.

The second process is a fork of this one: it inherits the result to draw without pickling it. A
process with other threads running (a Dask client's event loop, a sweep's worker) is not forked,
since a lock another thread held at the fork would stay held in the child; its figures are drawn
here, one after the other.
"""
from __future__ import annotations

import os
import threading
import traceback
from pathlib import Path
from typing import Callable, Sequence

Figure = tuple[Callable, Path]      # fn(*args, path) draws and saves one figure


class RenderError(RuntimeError):
    """A figure could not be drawn (in either process)."""


def render_figures(jobs: Sequence[Figure], *args, cost: Callable[[Figure], float] | None = None) -> None:
    """Draw ``fn(*args, path)`` for every ``(fn, path)`` of ``jobs``, split between this process and
    a forked child by ``cost`` (a relative estimate per job; default 1). Raises :class:`RenderError`
    naming the figure when one fails, after both processes have finished."""
    jobs = list(jobs)
    if len(jobs) < 2 or not hasattr(os, "fork") or threading.active_count() > 1:
        _draw(jobs, args)
        return
    # greedy split: the costliest job first to the process with less work so far
    weight = cost or (lambda j: 1.0)
    mine: list[Figure] = []
    theirs: list[Figure] = []
    load = [0.0, 0.0]
    for j in sorted(jobs, key=weight, reverse=True):
        k = 0 if load[0] <= load[1] else 1
        (mine if k == 0 else theirs).append(j)
        load[k] += weight(j)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                   # child: draw, report a failure through the pipe
        os.close(r)
        code = 0
        try:
            _draw(theirs, args)
        except BaseException as e:                 # noqa: BLE001 - everything goes back to the parent
            os.write(w, str(e).encode()[:4000] or type(e).__name__.encode())
            code = 1
        finally:
            os.close(w)
            os._exit(code)
    os.close(w)
    err = None
    try:
        _draw(mine, args)
    except RenderError as e:
        err = e
    finally:
        with os.fdopen(r, "rb") as f:
            msg = f.read().decode(errors="replace")
        _, status = os.waitpid(pid, 0)
    if err is not None:
        raise err
    if status != 0:
        raise RenderError(msg or f"the figure process ended with status {status}")


def _draw(jobs: list[Figure], args: tuple) -> None:
    for fn, path in jobs:
        try:
            fn(*args, path)
        except Exception as e:
            raise RenderError(f"figure {Path(path).name}: {type(e).__name__}: {e}\n{traceback.format_exc()}") from e
