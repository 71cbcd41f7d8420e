"""What w_A's polynomial leaves on the nominal plant, against the joint encoder's resolution.

    python benchmarks/bench_base_floor.py [--config FILE.toml] [--preset NAME]

For the quintic and the septic (``[harmonics] base_degree`` 5 and 7) on the config's base shaper:
the base alone (no harmonics) in the design's loop (kernel, joint servo) on the nominal plant with
joint encoders of 2^28, 2^30 and 2^34 counts per revolution, the configured one and exact angles;
dB below computed torque (the paper's quintic, same plant and encoder), the peak over the hold,
when it comes after arrival, and what is left from 1 s after arrival on. README "The septic base": with
exact angles the quintic's residual peaks milliseconds after arrival on the links' first mode
under the servo, rung by its end jerk; the septic's does not, and the encoder becomes the floor.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402


def main() -> None:
    cfg = robust_config("bench_base_floor", "the base floor")
    from codegen.design.problem import computed_torque_reference, prepare, run_methods
    from codegen.motion.trajectory import BASE_DEGREES

    counts = [2**28, 2**30, 2**34, cfg.sensors.encoder_counts_per_rev, 0]
    hold = cfg.move.hold_s
    print(f"base {cfg.harmonics.base!r}, {cfg.move.control_rate_hz:g} Hz, hold {hold:g} s; configured encoder "
          f"{cfg.sensors.encoder_counts_per_rev} counts/rev")
    print(f"{'polynomial':>10} {'encoder [counts/rev]':>22} {'base peak [m]':>14} {'dB below CT':>12} "
          f"{'peak at [ms]':>13} {'from 1 s on [m]':>16}")
    for degree in BASE_DEGREES:
        t = time.perf_counter()
        c = replace(cfg, harmonics=replace(cfg.harmonics, base_degree=degree))
        pr, _ = prepare(c)
        plants = [pr.plant(encoder_lsb_rad=2 * math.pi / n if n else 0.0) for n in counts]
        runs = run_methods(pr, {"ct": computed_torque_reference(pr), "base": pr.base()}, plants, hold)
        peaks = {}
        for r in runs:
            T = r.duration
            d = pr.model.residual_deflection_m(r.x[:, :pr.model.n], r.plant.q_end, pr.params)
            after = (r.t >= T - 1e-12) & (r.t <= T + hold + 1e-12)
            i = int(np.argmax(np.where(after, d, -1.0)))
            late = after & (r.t >= T + 1.0)
            peaks[(r.name, id(r.plant))] = (float(d[i]), 1e3 * (r.t[i] - T),
                                           float(np.max(d[late])) if late.any() else math.nan)
        name = type(pr.base().quintic).name
        for n, pl in zip(counts, plants):
            pk, at, late = peaks[("base", id(pl))]
            ct = peaks[("ct", id(pl))][0]
            enc = "exact" if n == 0 else (f"{n} (configured)" if n == cfg.sensors.encoder_counts_per_rev else f"2^{round(math.log2(n))}")
            print(f"{name:>10} {enc:>22} {pk:14.3e} {20 * math.log10(ct / pk):12.1f} {at:13.1f} {late:16.3e}")
        print(f"{'':>10} ({time.perf_counter() - t:.1f} s)")


if __name__ == "__main__":
    main()
