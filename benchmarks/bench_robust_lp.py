"""The robust design's minimax LPs: cutting planes against the whole LP.

    python benchmarks/bench_robust_lp.py [--config FILE.toml] [--preset NAME] [--whole-limit S]
                                         [--frontier-periods N] [--cold-chord]

Runs ``robust_design`` on the config (robust structure) and, for every LP it solves, times the
cutting-plane solve (:func:`codegen.design.robust._linprog_cutting`, what the design uses) and
the whole LP (every row given to HiGHS at once, at most ``--whole-limit`` seconds, default 120),
and prints the rows, both times, the cutting planes' HiGHS solves (and whether the solve started
from an earlier one's cuts: a round's chord step) and the largest difference of the solutions.  The
design itself goes on with the cutting-plane solution, as it always does.  ``--frontier-periods N``
runs the robust design of the frontier's point at N / f_N instead (``invctl frontier``'s config for
it); ``--cold-chord`` starts every solve cold, as before the chord step reused the round's cuts.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="neusser2022")
    ap.add_argument("--config")
    ap.add_argument("--whole-limit", type=float, default=120.0)
    ap.add_argument("--frontier-periods", type=int)
    ap.add_argument("--cold-chord", action="store_true")
    a = ap.parse_args()
    from scipy.optimize import linprog

    import scipy.optimize

    from codegen.design import robust
    from codegen.design.config import ConfigError, load_config, load_preset
    from codegen.design.frontier import point_config
    from codegen.design.problem import prepare

    try:
        cfg = load_config(a.config) if a.config else load_preset(a.preset)
        if a.frontier_periods is not None:
            cfg = point_config(cfg, a.frontier_periods)
    except ConfigError as e:
        sys.exit(f"bench_robust_lp: {e}")
    if a.whole_limit <= 0:
        sys.exit(f"bench_robust_lp: --whole-limit must be > 0 seconds (got {a.whole_limit:g})")
    cutting = robust._linprog_cutting
    rows = []
    solves = []          # one entry per HiGHS solve the cutting planes ask for
    real = scipy.optimize.linprog
    scipy.optimize.linprog = lambda *args, **kw: solves.append(1) or real(*args, **kw)

    def timed(c, A_ub, b_ub, bounds, n_lazy, time_limit=None, stop=None, cuts=None):
        if a.cold_chord:
            cuts = None
        warm = cuts is not None and cuts.rows is not None and cuts.shape == A_ub.shape
        solves.clear()
        t = time.perf_counter()
        try:
            x = cutting(c, A_ub, b_ub, bounds, n_lazy, time_limit, stop, cuts)
        except RuntimeError as e:
            rows.append((A_ub.shape, time.perf_counter() - t, len(solves), warm, None, None, str(e)))
            raise
        t_cut = time.perf_counter() - t
        n_solves = len(solves)
        t = time.perf_counter()
        whole = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs",
                        options={"time_limit": a.whole_limit})
        t_whole = time.perf_counter() - t
        dx = float(np.max(np.abs(whole.x - x))) if whole.success else None
        note = "" if whole.success else whole.message[:60]
        if stop is not None and x[stop[0]] > stop[1]:
            note = "polish pre-check: stopped at a relaxation above the bound (x differs by design)"
        rows.append((A_ub.shape, t_cut, n_solves, warm, t_whole, dx, note))
        return x

    robust._linprog_cutting = timed
    problem = prepare(cfg)[0]
    t0 = time.perf_counter()
    robust.robust_design(problem, cfg.robust)
    print(f"robust design ({cfg.name}) {time.perf_counter() - t0:.0f} s with the whole-LP comparisons")
    print(f"{'LP':>3} {'rows x cols':>14} {'cutting [s]':>12} {'solves':>7} {'start':>6} {'whole [s]':>10} "
          f"{'max |dx|':>10}  note")
    for i, (shape, tc, ns, warm, tw, dx, note) in enumerate(rows, 1):
        tw_s = f"{tw:10.1f}" if tw is not None else f"{'-':>10}"
        dx_s = f"{dx:10.1e}" if dx is not None else f"{'-':>10}"
        print(f"{i:>3} {f'{shape[0]} x {shape[1]}':>14} {tc:12.1f} {ns:>7} {'warm' if warm else 'cold':>6} {tw_s} "
              f"{dx_s}  {note}")


if __name__ == "__main__":
    main()
