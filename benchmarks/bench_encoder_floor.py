"""The encoder floor of the robust loop: residual vibration against encoder resolution.

    python benchmarks/bench_encoder_floor.py [--config FILE.toml] [--preset NAME]

Designs (robust structure, the default), then runs computed torque and the invariant harmonics
on the nominal plant with exact sensing and with encoders of 1x, 4x and 16x the configured LSB.
Prints the peak residual tip deflection over the hold and from 1 s after arrival on: the figures
behind README's "at the encoders' floor" (each count a joint crosses steps the D term's torque by Kd*LSB/T).
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402


def main() -> None:
    cfg = robust_config("bench_encoder_floor", "the encoder floor")
    from codegen.design.problem import Reference, run_methods
    from codegen.design.pipeline import design

    t = time.perf_counter()
    res = design(cfg)
    pr = res.problem
    lsb = pr.nominal.encoder_lsb_rad
    print(f"design {time.perf_counter() - t:.0f} s; {cfg.move.control_rate_hz:g} Hz, Kp {np.round(pr.servo.kp, 2)}, "
          f"encoder LSB {lsb:.3g} rad ({cfg.sensors.encoder_counts_per_rev} counts/rev)")
    refs = {"computed_torque": Reference(pr.quintic()), "invariant": res.reference}
    scales = [0.0, 1.0, 4.0, 16.0]
    plants = [pr.plant(encoder_lsb_rad=s * lsb) for s in scales]
    hold = cfg.move.hold_s
    runs = run_methods(pr, refs, plants, hold)
    print(f"{'encoder':>14} {'method':>16} {'peak residual [m]':>18} {'from 1 s on [m]':>16}")
    for r in runs:
        T = r.duration
        d = pr.model.residual_deflection_m(r.x[:, :pr.model.n], r.plant.q_end, pr.params)
        after = (r.t >= T) & (r.t <= T + hold)
        late = (r.t >= T + 1.0) & (r.t <= T + hold)
        s = r.plant.encoder_lsb_rad / lsb if lsb else math.nan
        name = "exact" if r.plant.encoder_lsb_rad == 0 else f"{s:g}x LSB"
        print(f"{name:>14} {r.name:>16} {np.max(d[after]):18.3e} {np.max(d[late]) if late.any() else math.nan:16.3e}")


if __name__ == "__main__":
    main()
