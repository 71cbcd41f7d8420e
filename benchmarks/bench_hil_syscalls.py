"""System calls per lock-step HIL tick, counted by strace inside the vcan environment.

    python benchmarks/bench_hil_syscalls.py DESIGN_DIR [--short 1] [--long 4]

Runs ``invctl hil DESIGN_DIR`` (lock-step) twice, for ``--short`` and ``--long`` seconds of simulated
time, with the guest's ``python -m hil.session`` under ``strace -f -c`` (plant and node together), and
prints each system call's count per tick as the difference of the two runs over the difference of
their ticks: start-up, the node's clock fit and the shutdown cancel out, the loop's calls remain.
Inside User-Mode Linux each of them traps to the host (``bench_hil_tick.py`` prints what one costs).
Calls made per unit of time rather than per tick (the TSC clock's re-anchoring every 50 ms,
``ivc_clock.h``) come out too high: strace slows the loop several times over.
Needs strace (Debian: apt-get install strace); DESIGN_DIR needs ``invctl generate`` first.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _counts(path: Path) -> dict[str, int]:
    """``strace -c`` summary: syscall -> calls."""
    out: dict[str, int] = {}
    for line in path.read_text().splitlines():
        f = line.split()
        if len(f) >= 5 and f[0][0].isdigit() and f[-1] not in ("total",):
            calls = f[3]
            if calls.isdigit():
                out[f[-1]] = int(calls)
    return out


def run(design_dir: str, seconds: float, trace: Path) -> tuple[dict[str, int], int]:
    import hil.harness as harness
    from codegen.cli import main as cli
    strace = shutil.which("strace")
    orig = harness.run_in_vcan

    def traced(argv, *a, **k):
        return orig([strace, "-f", "-c", "-o", str(trace), *argv], *a, **k)
    harness.run_in_vcan = traced
    try:
        rc = cli(["hil", design_dir, "--duration", str(seconds), "--quiet"])
    finally:
        harness.run_in_vcan = orig
    if rc != 0:
        raise SystemExit(f"invctl hil {design_dir} --duration {seconds} exited {rc}")
    ticks = json.loads((Path(design_dir) / "hil" / "hil.json").read_text())["n_ticks"]
    return _counts(trace), int(ticks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design_dir")
    ap.add_argument("--short", type=float, default=1.0)
    ap.add_argument("--long", type=float, default=4.0)
    a = ap.parse_args()
    if shutil.which("strace") is None:
        raise SystemExit("bench_hil_syscalls: strace not found (Debian: apt-get install strace)")
    if not a.long > a.short > 0:
        raise SystemExit(f"bench_hil_syscalls: need --long > --short > 0 (got {a.short:g}, {a.long:g})")
    with tempfile.TemporaryDirectory() as tmp:
        c1, n1 = run(a.design_dir, a.short, Path(tmp) / "short.txt")
        c2, n2 = run(a.design_dir, a.long, Path(tmp) / "long.txt")
    per = {k: (c2.get(k, 0) - c1.get(k, 0)) / (n2 - n1) for k in set(c1) | set(c2)}
    rows = sorted(((v, k) for k, v in per.items() if v >= 0.01), reverse=True)
    print(f"lock-step HIL, {n1} and {n2} ticks; system calls per tick of the loop (plant and node):")
    for v, k in rows:
        print(f"  {k:20s} {v:6.2f}")
    print(f"  {'total':20s} {sum(v for v, _ in rows):6.2f}")


if __name__ == "__main__":
    main()
