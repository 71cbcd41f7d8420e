"""Figures drawn in two processes (codegen.report.render): every figure is written, a failure in
either process names its figure, and a process with other threads draws them itself."""
from __future__ import annotations

import os
import threading

import pytest

from codegen.report.render import RenderError, render_figures


def _writer(tag: str):
    def fn(data, path):
        path.write_text(f"{tag} {data} {os.getpid()}")
    return fn


def _broken(data, path):
    raise ValueError(f"no data for {path.name}")


@pytest.mark.parametrize("n", [1, 2, 5])
def test_every_figure_is_written_and_the_work_is_split(tmp_path, n):
    jobs = [(_writer(f"f{i}"), tmp_path / f"f{i}.txt") for i in range(n)]
    render_figures(jobs, "D", cost=lambda j: float(j[1].stem[1:]) + 1.0)
    texts = [p.read_text().split() for _, p in jobs]
    assert [t[0] for t in texts] == [f"f{i}" for i in range(n)] and all(t[1] == "D" for t in texts)
    pids = {t[2] for t in texts}
    forked = n >= 2 and threading.active_count() == 1      # (pytest's own process has one thread)
    assert len(pids) == (2 if forked else 1) and str(os.getpid()) in pids


@pytest.mark.parametrize("where", [0, 1])
def test_a_failing_figure_is_named_whichever_process_drew_it(tmp_path, where):
    jobs = [(_writer("a"), tmp_path / "a.txt"), (_writer("b"), tmp_path / "b.txt")]
    jobs[where] = (_broken, tmp_path / "broken.png")
    with pytest.raises(RenderError, match=r"figure broken\.png: ValueError: no data for broken\.png"):
        render_figures(jobs, "D", cost=lambda j: 2.0 if j[1].name == "broken.png" and where == 0 else 1.0)
    if threading.active_count() == 1:                        # forked: the other process finished its figure
        assert jobs[1 - where][1].read_text().startswith(("a", "b"))


def test_with_other_threads_running_the_figures_are_drawn_here(tmp_path):
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        jobs = [(_writer(f"f{i}"), tmp_path / f"f{i}.txt") for i in range(3)]
        render_figures(jobs, "D")
    finally:
        stop.set()
        t.join()
    assert {p.read_text().split()[2] for _, p in jobs} == {str(os.getpid())}
