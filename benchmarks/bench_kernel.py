"""What one simulation costs in the C kernel, and what the batch shortcuts save.

    python benchmarks/bench_kernel.py [--preset NAME] [--runs 64] [--steps 20000]

* per step and trajectory (wall time x cores / runs / steps, best of 3) of a batch of ``--runs``
  joint-servo runs (the robust structure's loop) and of free motion (the plant alone), with the
  scalar integrator and with the lane integrator;
* the optimizer's sensitivity batch (zero amplitudes and one step per amplitude) with its
  references as full rows of samples and as harmonic terms (the reference arrays' size and the
  whole simulate() call), and with its perturbed runs forked from the base run.  Every path gives
  the same numbers (tests/test_kernel_batch.py).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _best(fn, n: int = 3) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="neusser2022")
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args()
    from codegen.control.sim import MODE_ZERO_U, Run, reference_samples, reference_terms, simulate
    from codegen.design.config import load_preset
    from codegen.design.problem import Reference, prepare
    from codegen.design.robust import robust_base

    pr = prepare(load_preset(a.preset))[0]
    cores = os.cpu_count() or 1
    x0 = np.concatenate([pr.nominal.q_start, np.zeros(pr.model.n)])
    batches = {
        "joint servo": [pr.run(Reference(pr.quintic()), pr.nominal)] * a.runs,
        "free motion": [Run(pr.params, pr.params, pr.path, Reference(pr.quintic()), x0, mode=MODE_ZERO_U)] * a.runs,
    }
    print(f"preset {a.preset}: {pr.model.n1}+{pr.model.n2} modes, dt {pr.dt:g} s, {cores} cores, "
          f"{a.runs} runs x {a.steps} steps")
    for name, runs in batches.items():
        t = {}
        for lanes in (False, True):
            # forks=False: these runs are copies of one another, which the fork plan would integrate once
            t[lanes] = _best(lambda: simulate(pr.model, runs, pr.dt, a.steps, 20, pr.ctrl_substeps, lanes=lanes,
                                              forks=False))
            print(f"  {name:12s} {'lanes ' if lanes else 'scalar'}: {t[lanes] * cores / len(runs) / a.steps * 1e6:6.3f} us "
                  f"per step and trajectory")
        print(f"  {name:12s} lanes / scalar: {t[True] / t[False]:.2f}")

    base = robust_base(pr, list(pr.config.harmonics.k))
    n_amp = len(base.amplitude_vector())
    step = pr.config.optimizer.step
    refs = [base.with_amplitudes(v) for v in [np.zeros(n_amp)] + [step * e for e in np.eye(n_amp)]]
    n = pr.n_move + int(round(pr.config.move.hold_s / pr.dt))
    rows, _ = reference_samples(refs, pr.dt, n)
    rt = reference_terms(refs, pr.dt, n, 8)
    size = sum(x.nbytes for x in (rt.rows, rt.terms, rt.amps, rt.shape, rt.period, rt.divisor))
    print(f"sensitivity batch: {len(refs)} references over {n} steps: full rows {rows.nbytes / 1e6:.0f} MB, "
          f"harmonic terms {size / 1e6:.1f} MB")
    del rows
    runs = [pr.run(r) for r in refs]
    for terms, forks in ((False, False), (True, False), (True, True)):
        w = _best(lambda: simulate(pr.model, runs, pr.dt, n, n, pr.ctrl_substeps, ref_terms=terms, forks=forks), 2)
        print(f"  simulate() of the batch, {'harmonic terms' if terms else 'full rows     '}"
              f"{', forked runs' if forks else '              '}: {w:6.2f} s")


if __name__ == "__main__":
    main()
