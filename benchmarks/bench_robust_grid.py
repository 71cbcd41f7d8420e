"""The robust design's coarse sensitivity grid against the design grid, on tests/test_robust_grid.py's
two configs (the preset's 2 kHz and a 1 kHz non-preset one, 6-period moves): the coarse finite
difference's relative error against the fine one for one amplitude, and the worst case below computed
torque of a robust design on each grid, both measured on the design grid over 15 plants.

    python benchmarks/bench_robust_grid.py

The test asserts bounds (5 %, 1 dB); this prints the figures.
"""
from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    from codegen.design.problem import Reference, prepare
    from codegen.design.robust import _Models, _model_plant, robust_base, robust_design
    from tests.test_robust_grid import CONFIGS, _config
    for label, kw in CONFIGS.items():
        pr = prepare(_config(**kw))[0]
        rc = pr.config.robust
        c = pr.coarse(rc.sensitivity_dt_s)
        base = robust_base(pr, list(pr.config.harmonics.k))
        step = pr.config.optimizer.step
        M = _Models(pr, base, pr.dt, pr.n_move, step, None, c.ctrl_substeps)
        M.add([(1.1, 0.8)])
        pl = _model_plant(pr, (1.1, 0.8))
        j = M.n_amp // 2
        pert = np.zeros(M.n_amp)
        pert[j] = step
        fine = pr.residuals([(base, pl), (base.with_amplitudes(pert), pl)])
        g_fine = (fine[1] - fine[0]) / step
        g_err = np.linalg.norm(M.G[0][:, j] - g_fine) / np.linalg.norm(g_fine)
        t = time.perf_counter()
        rob_fine = robust_design(pr, replace(rc, sensitivity_dt_s=0.0))
        t_fine = time.perf_counter() - t
        t = time.perf_counter()
        rob_coarse = robust_design(pr, rc)
        t_coarse = time.perf_counter() - t
        plants = [_model_plant(pr, (k, m)) for k in (0.9, 0.95, 1.0, 1.05, 1.1) for m in (0.8, 1.0, 1.2)]
        refs = (Reference(pr.quintic()), rob_fine.reference, rob_coarse.reference)
        R = pr.residuals([(r, p) for r in refs for p in plants])
        norm = np.linalg.norm(R, axis=1).reshape(3, len(plants))
        db = 20 * np.log10(norm[0] / norm[1:])
        print(f"{label}: {pr.ctrl_substeps} steps per tick on the design grid, {c.ctrl_substeps} on the coarse one")
        print(f"  sensitivity of amplitude {j}: coarse against fine {100 * g_err:.3g} %")
        print(f"  worst case below computed torque over 15 plants: design grid {db[0].min():.2f} dB ({t_fine:.1f} s), "
              f"coarse {db[1].min():.2f} dB ({t_coarse:.1f} s), difference {db[1].min() - db[0].min():+.2f} dB")


if __name__ == "__main__":
    main()
