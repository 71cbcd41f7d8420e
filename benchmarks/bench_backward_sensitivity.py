"""The optimizer measuring its sensitivity backwards from the end of the move, against measuring every period.

    python benchmarks/bench_backward_sensitivity.py [--preset NAME | --config FILE.toml]

Runs the nominal optimizer (codegen.design.problem.optimize_harmonics) with the config's
optimizer.memory_tol and with 0 (every period), and prints for each: the amplitudes measured, the
simulations, the residual and the wall time; then, from the run that measured every period, each
harmonic's finite-difference columns' norms relative to the largest (earliest period first): the
decay that backward_sensitivity stops on (README, "the robust structure").
"""
from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402


def main() -> None:
    cfg = robust_config("bench_backward_sensitivity", "the backward sensitivity")
    from codegen.design.problem import optimize_harmonics, prepare
    problem = prepare(cfg)[0]
    print(f"{cfg.name}: f_N {problem.f_n:.4g} Hz, move {problem.duration:.2f} s, {cfg.move.control_rate_hz:g} Hz; "
          f"optimizer.memory_tol {cfg.optimizer.memory_tol:g}")
    runs = {}
    for tol in (cfg.optimizer.memory_tol, 0.0):
        pr = replace(problem, config=replace(problem.config, optimizer=replace(cfg.optimizer, memory_tol=tol)))
        optimize_harmonics(pr)              # once untimed: the kernel and the model loaded
        t = time.perf_counter()
        ref, opt = optimize_harmonics(pr)
        wall = time.perf_counter() - t
        n = len(ref.amplitude_vector())
        measured = int(opt.active.sum()) if opt.active is not None else n
        runs[tol] = (ref, opt)
        print(f"  memory_tol {tol:<8g}: {measured} of {n} amplitudes measured, {opt.simulations} simulations, "
              f"residual {opt.residual_norm:.7e}, {wall:.2f} s")
    (_, a), (ref, b) = runs[cfg.optimizer.memory_tol], runs[0.0]
    print(f"  residual, relative difference: {abs(a.residual_norm - b.residual_norm) / b.residual_norm:.1e}")
    norms = np.linalg.norm(b.sensitivity, axis=0)
    norms = norms / norms.max()
    k0 = 0
    print("  column norms relative to the largest, earliest period first:")
    for h in ref.harmonics:
        n = len(h.amplitudes)
        print(f"    k = {h.k:g} ({n} periods): " + " ".join(f"{v:.1e}" for v in norms[k0: k0 + n]))
        k0 += n


if __name__ == "__main__":
    main()
