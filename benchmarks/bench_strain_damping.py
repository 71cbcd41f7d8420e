"""What root strain gauges would bring: strain-rate damping on the robust loop, measured.

    python benchmarks/bench_strain_damping.py [--config FILE.toml] [--preset NAME]

Designs the harmonics once (robust structure, encoders only), then runs computed torque and the
invariant harmonics in the design's sampled loop with strain-rate damping ``u_j += Ks d(strain_j)/dt``
added (codegen.control.joint_servo, kernel jc[31..]): Ks = 0, the gain ``control.strain_rate_gain < 0`` picks
(the largest of STRAIN_GAINS whose sampled loop stays stable on the corner plants with the delay
margin) and two larger ones, each with noise-free gauges and with the configured noise, on the
nominal plant with 0 and ``control.delay_margin_ticks`` ticks of delay. Prints the peak residual tip
deflection over the hold and the sampled loop's spectral radius on the nominal plant.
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
    cfg = robust_config("bench_strain_damping", "strain-rate damping")
    from codegen.design.problem import Reference, prepare, run_methods
    from codegen.design.pipeline import design
    from codegen.control.joint_servo import sampled_spectral_radius
    from codegen.control.sim import SimulationError

    t0 = time.perf_counter()
    res = design(replace(cfg, sensors=replace(cfg.sensors, strain=False)))
    pr = res.problem
    auto = prepare(replace(cfg, sensors=replace(cfg.sensors, strain=True),
                           control=replace(cfg.control, strain_rate_gain=-1.0)))[0].servo
    rows, g_auto = auto.strain_rows, auto.strain_gain[0]
    noise = cfg.sensors.strain_noise
    margin = cfg.control.delay_margin_ticks
    print(f"design {time.perf_counter() - t0:.0f} s; {cfg.move.control_rate_hz:g} Hz, gauge offset "
          f"{cfg.sensors.strain_gauge_offset_m:g} m, LSB {cfg.sensors.strain_lsb:g}, noise {noise:g} RMS; "
          f"automatic gain {g_auto:g} N m per strain/s (delay margin {margin} ticks)")
    refs = {"computed_torque": Reference(pr.quintic()), "invariant": res.reference}
    sv = pr.servo
    print(f"{'Ks':>8} {'noise':>8} {'delay':>5} {'radius':>9} {'computed torque [m]':>20} {'invariant [m]':>14} {'dB':>6}")
    for g in sorted({0.0, g_auto, 10 * max(g_auto, 10.0), 30 * max(g_auto, 10.0)}):
        prg = replace(pr, servo=replace(sv, strain_gain=(g, g), strain_rows=rows))
        for d in sorted({0, margin}):
            rad = sampled_spectral_radius(pr.model, pr.params, pr.nominal.q_end, sv.kp, sv.kd, sv.ki,
                                          cfg.move.control_rate_hz, d, (g, g), rows)
            for nz in (0.0, noise):
                plant = prg.plant(delay_ticks=d, strain_noise=nz)
                try:
                    runs = run_methods(prg, refs, [plant], cfg.move.hold_s)
                except SimulationError:
                    print(f"{g:8g} {nz:8.2g} {d:5d} {rad:9.6f} {'diverged':>20} {'diverged':>14}")
                    continue
                peak = {r.name: _peak(prg, r) for r in runs}
                ct, inv = peak["computed_torque"], peak["invariant"]
                print(f"{g:8g} {nz:8.2g} {d:5d} {rad:9.6f} {ct:20.3e} {inv:14.3e} {20 * math.log10(ct / inv):6.1f}")


def _peak(problem, r) -> float:
    T = r.duration
    after = (r.t >= T) & (r.t <= T + problem.config.move.hold_s)
    d = problem.model.residual_deflection_m(r.x[:, :problem.model.n], r.plant.q_end, problem.params)
    return float(np.max(d[after]))


if __name__ == "__main__":
    main()
