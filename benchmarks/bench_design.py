"""Wall time of each stage of `invctl design` on a preset (default neusser2022).

    python benchmarks/bench_design.py [--preset NAME] [--cold]

--cold uses an empty cache directory, so the sympy derivation and the C kernel
build are included (what a first run on a fresh machine costs).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="neusser2022")
    ap.add_argument("--cold", action="store_true")
    args = ap.parse_args()
    if args.cold:
        os.environ["INVCTL_CACHE_DIR"] = tempfile.mkdtemp(prefix="invctl-bench-")
    from codegen.design.config import load_preset
    from codegen.design.pipeline import design
    from codegen.model.arm import ArmModel
    from codegen.report.design_report import write_design

    cfg = load_preset(args.preset)
    t0 = time.perf_counter()
    ArmModel.get(*cfg.arm_params().n_modes)
    t_model = time.perf_counter() - t0
    t = time.perf_counter()
    res = design(cfg)
    t_design = time.perf_counter() - t
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        write_design(res, Path(d) / "out")
    t_report = time.perf_counter() - t
    total = time.perf_counter() - t0
    print(f"preset {args.preset} ({'cold cache' if args.cold else 'warm cache'}), {os.cpu_count()} cores")
    print(f"  model derivation + C kernel load : {t_model:7.2f} s")
    for k, v in res.timings.items():
        print(f"  {k:33s}: {v:7.2f} s")
    print(f"  design() as a whole              : {t_design:7.2f} s")
    print(f"  figures and report               : {t_report:7.2f} s")
    print(f"  total                            : {total:7.2f} s")
    print(f"  optimizer: {res.summary['optimizer']['simulations']} simulations; attenuation "
          f"{res.summary['attenuation_db']:.1f} dB")
    # the kernel-bound estimate (issue 12): simulations x time per simulation, the latter measured
    # as the throughput of one batch of 8 runs of the move and hold on the nominal plant (every core).
    # forks=False: the 8 are copies, which the fork plan would integrate once; and since the
    # optimizer's perturbed runs start from their base's state, the estimate is an upper bound
    import math
    from codegen.control.sim import simulate
    from codegen.design.problem import Reference
    pr = res.problem

    def per_simulation(p) -> float:
        n_steps = int(math.ceil((p.duration + cfg.move.hold_s) / p.dt / p.ctrl_substeps)) * p.ctrl_substeps
        t = time.perf_counter()
        simulate(p.model, [p.run(Reference(p.quintic()))] * 8, p.dt, n_steps, 20, p.ctrl_substeps, forks=False)
        return (time.perf_counter() - t) / 8

    per_sim = per_simulation(pr)
    # the optimizer's finite differences (zero amplitudes and one step per amplitude) run on the
    # sensitivity grid (optimizer.sensitivity_dt_s), its residual and chord steps on the design's
    coarse = pr.coarse(cfg.optimizer.sensitivity_dt_s)
    # (the optimizer's runs on the design grid: the residual at zero amplitudes and one per chord step)
    n_sens = res.summary["optimizer"]["simulations"] - 1 - res.summary["optimizer"]["iterations"] if coarse is not pr else 0
    per_coarse = per_simulation(coarse) if n_sens else per_sim
    n_opt, n_eval = res.summary["optimizer"]["simulations"], len(res.runs)
    est_opt = n_sens * per_coarse + (n_opt - n_sens) * per_sim
    grid = (f"{n_sens} x {per_coarse * 1e3:.0f} ms (sensitivity grid) + {n_opt - n_sens} x {per_sim * 1e3:.0f} ms"
            if n_sens else f"{n_opt} simulations x {per_sim * 1e3:.0f} ms")
    for stage, label, est, key in (("optimizer", grid, est_opt, "optimizer_s"),
                                   ("evaluation", f"{n_eval} simulations x {per_sim * 1e3:.0f} ms", n_eval * per_sim,
                                    "evaluation_s")):
        print(f"  kernel-bound {stage:10s}: {label} = {est:6.2f} s; "
              f"measured {res.timings[key]:6.2f} s (ratio {res.timings[key] / est:.2f})")

if __name__ == "__main__":
    main()
