"""How far more harmonics take the robust loop's attenuation, and what they cost the optimizer.

    python benchmarks/bench_harmonic_authority.py [--config FILE.toml] [--preset NAME]

Issue 8 asks 60 dB below computed torque on the nominal plant.  Under the joint servo a period's
effect on the residual decays with its distance from the end of the move (about 1/7 per first-mode
period on the preset, ``optimize.backward_sensitivity``), so only the last periods of each harmonic
steer the arm's state at arrival, and the optimizer keeps only the strong directions of that
sensitivity (``optimizer.rcond``).  This designs the config with its own ``harmonics.k`` and with
harmonics added to it (k = 1.5, 2; then 3, 4; then 6, 8: more independent shapes in the last
periods), and prints for each: the optimizer's simulations, measured amplitudes and wall time, and
the peak residual over the hold below computed torque in dB on the nominal plant with exact joint
sensing and with the configured encoders, and with encoders on stiffness 0.9 / 1.1 and payload
0.8 / 1.2 plants (the robust design's box).  Every design here is the nominal one: no robust design.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402

ADDED = ((), (1.5, 2.0), (1.5, 2.0, 3.0, 4.0), (1.5, 2.0, 3.0, 4.0, 6.0, 8.0))


def main() -> None:
    cfg = robust_config("bench_harmonic_authority", "the harmonic authority")
    from codegen.design.pipeline import design
    from codegen.design.problem import computed_torque_reference, metrics, run_methods

    base_k = tuple(cfg.harmonics.k)
    print(f"{cfg.name}: {cfg.move.periods} periods at {cfg.move.control_rate_hz:g} Hz, "
          f"{cfg.sensors.encoder_counts_per_rev} counts/rev; harmonics.k = {list(base_k)}")
    cols = ("nominal exact", "nominal", "k 0.9", "k 1.1", "m 0.8", "m 1.2")
    print(f"{'harmonics':>9} {'sims':>5} {'measured':>8} {'optimizer':>9}  " + " ".join(f"{c:>13}" for c in cols)
          + "   (dB below computed torque)")
    for add in ADDED:
        ks = base_k + tuple(k for k in add if k not in base_k)
        if not all(abs(k * cfg.move.periods - round(k * cfg.move.periods)) < 1e-9 for k in ks):
            print(f"{len(ks):>9}  skipped: k * periods must be whole for k = {list(ks)}")
            continue
        c = replace(cfg, harmonics=replace(cfg.harmonics, k=ks))
        t = time.perf_counter()
        res = design(c)
        wall = time.perf_counter() - t
        pr, s = res.problem, res.summary
        refs = {"computed_torque": computed_torque_reference(pr, res.reference), "invariant": res.reference}
        plants = [pr.plant(encoder_lsb_rad=0.0), pr.nominal, pr.plant(0.9), pr.plant(1.1),
                  pr.plant(1.0, 0.8), pr.plant(1.0, 1.2)]
        runs = run_methods(pr, refs, plants, c.move.hold_s)
        peak = {(r.name, id(r.plant)): metrics(pr, r, c.move.hold_s)["peak_beam_deflection_m"] for r in runs}
        db = [20 * math.log10(peak[("computed_torque", id(p))] / peak[("invariant", id(p))]) for p in plants]
        o = s["optimizer"]
        print(f"{len(ks):>9} {o['simulations']:>5} {o['measured_amplitudes']:>8} {o['wall_s']:>8.2f}s  "
              + " ".join(f"{d:>13.1f}" for d in db) + f"   (design {wall:.1f} s, torque change "
              f"{100 * s['torque_change_ratio']:.2f} %)")


if __name__ == "__main__":
    main()
