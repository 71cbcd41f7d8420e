"""What the encoders leave of each method on the issue's plant box.

    python benchmarks/bench_encoder_box.py [--config FILE.toml] [--preset NAME] [--robust]

Designs (robust structure, the default; ``--robust`` also runs ``design --robust``), then runs
computed torque, the invariant harmonics, ZVD and EI (and the robust harmonics) on every plant of
stiffness 0.9/1/1.1 x payload 0.8/1/1.2 with exact joint angles, the configured encoder, and one
16x finer (a 24-bit motor encoder where the configured one is a 20-bit). Prints each method's dB
below computed torque on each plant and the worst over the box: what shaping buys under the joint
servo once the sensing is out of the way, and what the encoders' floor (the D term's quantization,
see bench_encoder_floor.py) leaves of it.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402

BOX = [(k, m) for k in (0.9, 1.0, 1.1) for m in (0.8, 1.0, 1.2)]
LSB_SCALES = [0.0, 1.0, 1.0 / 16]


def main() -> None:
    robust = "--robust" in sys.argv
    if robust:
        sys.argv.remove("--robust")
    cfg = robust_config("bench_encoder_box", "the encoder box")
    if robust:
        cfg = replace(cfg, robust=replace(cfg.robust, enabled=True))
    from codegen.design.pipeline import design
    from codegen.design.problem import Reference, metrics, run_methods, shaped_reference

    t = time.perf_counter()
    res = design(cfg)
    pr = res.problem
    lsb = pr.nominal.encoder_lsb_rad
    print(f"design {time.perf_counter() - t:.0f} s; {cfg.move.control_rate_hz:g} Hz, basis {cfg.harmonics.basis!r}, "
          f"encoder {cfg.sensors.encoder_counts_per_rev} counts/rev (LSB {lsb:.3g} rad)")
    refs = {"computed_torque": Reference(pr.quintic()), "invariant": res.reference}
    if robust:
        refs["robust"] = next(r.reference for r in res.runs if r.name == "robust")
    refs["zvd"] = shaped_reference(pr, "zvd")
    refs["ei"] = shaped_reference(pr, "ei")
    methods = [m for m in refs if m != "computed_torque"]
    hold = cfg.move.hold_s
    print(f"{'encoder':>9} {'plant':>10} " + " ".join(f"{m:>10}" for m in methods) + "   (dB below computed torque)")
    for scale in LSB_SCALES:
        plants = [pr.plant(k, m, encoder_lsb_rad=scale * lsb) for k, m in BOX]
        runs = run_methods(pr, refs, plants, hold)
        peak = {(r.plant.label, r.name): metrics(pr, r, hold)["peak_beam_deflection_m"] for r in runs}
        name = f"{scale:g}x" if scale else "exact"
        worst = {m: math.inf for m in methods}
        for (k, m), pl in zip(BOX, plants):
            db = {x: 20 * math.log10(peak[(pl.label, "computed_torque")] / peak[(pl.label, x)]) for x in methods}
            worst = {x: min(worst[x], db[x]) for x in methods}
            print(f"{name:>9} {f'k{k:g} m{m:g}':>10} " + " ".join(f"{db[x]:10.1f}" for x in methods))
        print(f"{name:>9} {'worst':>10} " + " ".join(f"{worst[x]:10.1f}" for x in methods))


if __name__ == "__main__":
    main()
