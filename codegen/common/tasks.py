"""Independent tasks, run serially or on a Dask cluster, with progress.

:func:`run_tasks`: ``fn(*args)`` for every ``args`` of a list, results in the list's order
whatever order the tasks finish in; :class:`TaskPool` keeps one cluster open across several such
calls (the robust design's batches).

* ``workers == 1`` and no scheduler: in this process, one after the other.
* ``workers > 1``: a ``dask.distributed.LocalCluster`` of that many single-threaded worker
  processes, started for the call and closed after it.
* ``scheduler = "tcp://HOST:8786"``: the tasks go to that existing cluster (its workers need
  invctl installed; each builds the C kernel into its own cache on first use).

Worker processes get ``OMP_NUM_THREADS=1``: the simulation kernel parallelizes a batch over
OpenMP threads, which several workers per machine would oversubscribe.  The thread count does
not change any result (every simulation of a batch is independent), so a distributed run gives
the serial run's numbers bit for bit (tests/test_sweep.py compares them).

Progress: on a terminal a tqdm bar with ETA on stderr; otherwise (CI logs, pipes) the caller's
plain timestamped lines, one per finished task.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable, Sequence

Say = Callable[[str], None]

#: environment of every Dask worker process this module starts
WORKER_ENV = {"OMP_NUM_THREADS": "1"}
#: seconds to wait for a --scheduler to answer
CONNECT_TIMEOUT_S = 30.0


class TaskError(RuntimeError):
    """A task failed, or the cluster could not be reached; names the task or the address."""


class WorkersError(ValueError):
    """A bad --workers / --scheduler value."""


def _bar_wanted(say: Say | None) -> bool:
    return say is not None and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


class _Progress:
    """A tqdm bar on a terminal, else one ``say`` line per finished task. The ETA weighs the tasks
    by ``cost`` where given (the frontier starts its costliest points first: counted by tasks, the
    first line after a long point said 349 s for a 76 s run)."""

    def __init__(self, total: int, label: str, say: Say | None, cost: Sequence[float] | None = None):
        self.total, self.label, self.say, self.done = total, label, say, 0
        self.cost_total = float(sum(cost)) if cost is not None else float(total)
        self.cost_done = 0.0
        self.t0 = time.perf_counter()
        self.bar = None
        if _bar_wanted(say):
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=label, unit="task", file=sys.stderr, dynamic_ncols=True)

    def step(self, what: str, cost: float = 1.0) -> None:
        self.done += 1
        self.cost_done += cost
        if self.bar is not None:
            self.bar.set_postfix_str(what, refresh=False)
            self.bar.update(1)
        elif self.say is not None:
            el = time.perf_counter() - self.t0
            left = max(0.0, self.cost_total - self.cost_done)
            eta = el / self.cost_done * left if self.cost_done > 0 else 0.0
            self.say(f"{self.label}: {self.done}/{self.total} done ({what}; ETA {eta:.0f} s)")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def check_workers(workers: int, scheduler: str | None) -> None:
    """Refuse a bad ``--workers``/``--scheduler`` pair before any work starts."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise WorkersError(f"--workers must be an integer >= 1 (got {workers!r})")
    if scheduler is not None:
        if workers != 1:
            raise WorkersError("give either --workers N (a local cluster) or --scheduler ADDRESS (an existing one), not both")
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise WorkersError(f"--scheduler wants a Dask scheduler address such as tcp://HOST:8786 (got {scheduler!r})")


class TaskPool:
    """Where tasks run, for as long as the ``with`` block lasts: in this process (``workers == 1``,
    no scheduler), on a LocalCluster of ``workers`` processes started on entry and closed on exit,
    or on the cluster of ``scheduler``.  A caller with many batches (the robust design) opens one
    pool for all of them instead of a cluster per batch."""

    def __init__(self, workers: int = 1, scheduler: str | None = None):
        check_workers(workers, scheduler)
        self.workers, self.scheduler = workers, scheduler
        self._client = None
        self._cluster = None

    @property
    def distributed(self) -> bool:
        return self.workers > 1 or self.scheduler is not None

    def __enter__(self) -> "TaskPool":
        if self.distributed:
            self._client, self._cluster = _connect(self.workers, self.scheduler)
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple], *, label: str = "tasks",
            names: Sequence[str] | None = None, say: Say | None = None,
            on_result: Callable[[int, Any], Any] | None = None, cost: Sequence[float] | None = None) -> list:
        """``[fn(*t) for t in tasks]`` here or on the pool's cluster; see :func:`run_tasks`."""
        names = list(names) if names is not None else [f"{label} {i}" for i in range(len(tasks))]
        if len(names) != len(tasks):
            raise ValueError(f"{len(names)} names for {len(tasks)} tasks")
        if cost is not None and len(cost) != len(tasks):
            raise ValueError(f"{len(cost)} costs for {len(tasks)} tasks")
        keep = on_result or (lambda i, r: r)
        weights = list(cost) if cost is not None else [1.0] * len(tasks)
        prog = _Progress(len(tasks), label, say, weights)
        try:
            if not self.distributed:
                out = []
                for i, (t, nm) in enumerate(zip(tasks, names)):
                    try:
                        r = fn(*t)
                    except Exception as e:
                        raise TaskError(f"{nm}: {type(e).__name__}: {e}") from e
                    out.append(keep(i, r))
                    prog.step(nm, weights[i])
                return out
            if self._client is None:
                raise RuntimeError("TaskPool.map outside its with block")
            return _map_dask(self._client, fn, tasks, names, prog, keep, weights, ordered=cost is not None)
        finally:
            prog.close()


def run_tasks(fn: Callable[..., Any], tasks: Sequence[tuple], *, workers: int = 1, scheduler: str | None = None,
              label: str = "tasks", names: Sequence[str] | None = None, say: Say | None = None,
              on_result: Callable[[int, Any], Any] | None = None, cost: Sequence[float] | None = None) -> list:
    """``[fn(*t) for t in tasks]``, serially or on Dask (see the module docstring), on a pool opened
    for this call.

    ``on_result(i, result)``, when given, is called in this process as each task finishes (in
    completion order) and what it returns is kept instead of the result: a caller that writes a
    large result to disk keeps only a summary in memory.

    ``cost`` (one estimate per task, any unit): on a cluster the costliest tasks start first, so the
    longest one does not start last and run alone (longest processing time first); results keep the
    tasks' order either way, and a serial run runs them in order.
    """
    with TaskPool(workers, scheduler) as pool:
        return pool.map(fn, tasks, label=label, names=names, say=say, on_result=on_result, cost=cost)


def _connect(workers: int, scheduler: str | None):
    """A Dask client and the LocalCluster it runs on (None for an existing scheduler)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:   # a broken install; dask is a dependency
        raise TaskError(f"distributed execution needs dask.distributed ({e}); pip install 'dask[distributed]'") from e
    if scheduler is not None:
        try:
            return Client(scheduler, timeout=CONNECT_TIMEOUT_S), None
        except OSError as e:
            raise TaskError(f"cannot reach the Dask scheduler at {scheduler} within {CONNECT_TIMEOUT_S:g} s: {e}") from e
    # processes, one thread each (the kernel is not GIL-free Python); the dashboard on a free port
    # (":0"), so two runs on one machine do not compete for 8787
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               env=dict(WORKER_ENV), silence_logs=40)
    except RuntimeError as e:   # typically "Nanny failed to start"
        raise TaskError(f"could not start a local Dask cluster of {workers} workers ({e}); a script that runs "
                        "tasks must guard its entry point with `if __name__ == \"__main__\":` (the worker "
                        "processes import the main module)") from e
    return Client(cluster), cluster


def _map_dask(client, fn, tasks, names, prog: _Progress, keep, cost: Sequence[float], ordered: bool) -> list:
    """Every task submitted at once; ``ordered``: costliest first and only as many in flight as
    the cluster has threads, the next costliest submitted as one finishes: a worker that frees up
    then takes the costliest task left, instead of one the scheduler queued on a worker busy with a
    long task (longest processing time first: the frontier's 16-period point no longer starts last)."""
    from dask.distributed import as_completed
    n = len(tasks)
    order = list(range(n))
    if ordered:
        order.sort(key=lambda i: -cost[i])
        slots = max(1, sum(client.nthreads().values()))
    else:
        slots = n
    stamp = f"{os.getpid()}-{time.time_ns()}"

    def submit(i: int):
        # pure=False: equal arguments are still separate tasks (never merged by key)
        return client.submit(fn, *tasks[i], pure=False, key=f"invctl-{i}-{stamp}")
    futs = {i: submit(i) for i in order[:slots]}
    queue = order[slots:]
    index = {f.key: i for i, f in futs.items()}
    results: list = [None] * n
    done = as_completed(list(futs.values()))
    try:
        for f in done:
            i = index[f.key]
            if f.status == "error":
                err = f.exception()
                raise TaskError(f"{names[i]}: {type(err).__name__}: {err}") from err
            results[i] = keep(i, f.result())
            f.release()          # the result lives on only as what keep returned
            prog.step(names[i], cost[i])
            if queue:
                j = queue.pop(0)
                futs[j] = submit(j)
                index[futs[j].key] = j
                done.add(futs[j])
    except BaseException:
        client.cancel(list(futs.values()))      # a pool that stays open must not keep computing a failed batch
        raise
    return results
