"""The User-Mode Linux guest runs pinned to one host CPU (hil.uml.guest_cpu, spawn_pinned).

UML hands its one virtual CPU between host processes through ptrace; spread over host CPUs every
hand-over is a cross-CPU wake-up.  The effect is a measurement (README, "invctl hil";
benchmarks/bench_hil_realtime.py); these tests hold the mechanism: which CPU is taken, that the
child really runs there, that the caller's affinity comes back, and that a bad setting is refused
before anything is written."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hil import uml
from hil.uml import CPU_ENV, VcanUnavailable, claim_cpu, cpu_preference, guest_cpu, spawn_pinned

ALLOWED = sorted(os.sched_getaffinity(0))


@pytest.mark.parametrize("before,after,want", [
    ({0: 100, 1: 100}, {0: 150, 1: 101}, 1),     # CPU 0 busy in the window
    ({0: 100, 1: 100}, {0: 101, 1: 160}, 0),     # CPU 1 busy
    ({0: 5, 1: 7}, {0: 5, 1: 7}, 1),             # a tie: the highest number
    ({0: 0, 1: 0, 2: 0, 3: 0}, {0: 9, 1: 3, 2: 3, 3: 8}, 2),
])
def test_least_busy_cpu_first(before, after, want):
    assert cpu_preference(set(before), before, after)[0] == want


def test_only_allowed_cpus_are_candidates():
    assert cpu_preference({1, 3}, {0: 0, 1: 0, 3: 0}, {0: 0, 1: 50, 3: 40}) == [3, 1]


def test_preference_orders_every_allowed_cpu():
    assert cpu_preference({0, 1, 2}, {0: 0, 1: 0, 2: 0}, {0: 5, 1: 9, 2: 5}) == [2, 0, 1]


def test_setting_off_and_explicit(monkeypatch, tmp_path):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setenv(CPU_ENV, "off")
    assert guest_cpu()[0] is None
    for c in ALLOWED:
        monkeypatch.setenv(CPU_ENV, str(c))
        assert guest_cpu()[0] == c
    monkeypatch.delenv(CPU_ENV)
    cpu, release = guest_cpu(sample_s=0.01)
    assert cpu in ALLOWED
    release()


def test_claims_spread_guests_and_release(monkeypatch, tmp_path):
    """Guests started together take different CPUs while there are free ones; then they share the
    first choice; a released CPU is free again."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    order = [3, 1, 2]
    a, rel_a = claim_cpu(order)
    b, rel_b = claim_cpu(order)
    c, rel_c = claim_cpu(order)
    d, rel_d = claim_cpu(order)
    assert (a, b, c, d) == (3, 1, 2, 3)            # the fourth shares the first choice
    rel_b()
    e, rel_e = claim_cpu(order)
    assert e == 1
    for r in (rel_a, rel_c, rel_d, rel_e):
        r()
    assert claim_cpu(order)[0] == 3


def test_a_claim_is_held_across_processes(monkeypatch, tmp_path):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    cpu, release = claim_cpu([ALLOWED[-1], ALLOWED[0]])
    code = ("import sys, tempfile; tempfile.tempdir = sys.argv[1]; from hil.uml import claim_cpu; "
            f"print(claim_cpu([{ALLOWED[-1]}, {ALLOWED[0]}])[0])")
    other = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                           cwd=str(Path(__file__).resolve().parent.parent), timeout=60)
    release()
    want = ALLOWED[0] if len(ALLOWED) > 1 else ALLOWED[-1]
    assert other.returncode == 0, other.stderr
    assert int(other.stdout) == want


@pytest.mark.parametrize("bad", ["x", "-1", "1.5", str(max(ALLOWED) + 1)])
def test_bad_setting_named(monkeypatch, bad):
    monkeypatch.setenv(CPU_ENV, bad)
    with pytest.raises(VcanUnavailable, match=rf"{CPU_ENV}='{bad}'.*'off' or one of this process's CPUs"):
        guest_cpu()


def test_bad_setting_refused_before_anything_is_written(monkeypatch, tmp_path):
    monkeypatch.setenv(CPU_ENV, "nope")
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with pytest.raises(VcanUnavailable, match=CPU_ENV):
        uml.run_in_uml(["true"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("cpu", ALLOWED)
def test_child_runs_on_the_cpu_and_the_caller_keeps_its_own(cpu):
    own = os.sched_getaffinity(0)
    # the child forks a grandchild: the whole tree is pinned, as UML's guest processes are
    code = ("import os, subprocess, sys; print(sorted(os.sched_getaffinity(0)));"
            "print(subprocess.run([sys.executable, '-c', 'import os; print(sorted(os.sched_getaffinity(0)))'],"
            " capture_output=True, text=True).stdout.strip())")
    p, got = spawn_pinned([sys.executable, "-c", code], cpu, stdout=subprocess.PIPE, text=True)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 0 and got == cpu
    assert out.split() == [f"[{cpu}]", f"[{cpu}]"]
    assert os.sched_getaffinity(0) == own


def test_unpinned_child_keeps_the_callers_affinity():
    p, got = spawn_pinned([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"], None,
                          stdout=subprocess.PIPE, text=True)
    out, _ = p.communicate(timeout=60)
    assert got is None and out.strip() == str(sorted(os.sched_getaffinity(0)))


def test_refused_affinity_runs_unpinned(monkeypatch):
    """A host that refuses the affinity (a CPU gone offline, a restrictive container) still runs the guest."""
    def refuse(pid, cpus):
        raise OSError(22, "Invalid argument")
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    p, got = spawn_pinned([sys.executable, "-c", "print('ran')"], ALLOWED[0], stdout=subprocess.PIPE, text=True)
    out, _ = p.communicate(timeout=60)
    assert got is None and out.strip() == "ran"
