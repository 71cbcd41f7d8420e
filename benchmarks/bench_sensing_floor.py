"""What the joint encoders' resolution allows: the design's figure against finer encoders, and why no
estimator on the configured counts gets below them.

    python benchmarks/bench_sensing_floor.py [--config FILE.toml] [--preset NAME]

Prints the servoed arm's modes (joint_servo.loop_frequencies) and designs twice (robust structure): with the
config's optimizer, and keeping every direction of the
sensitivity (``optimizer.rcond = 1e-4``, ``memory_tol = 0``). For each design it runs the float64 robust law
(codegen.ctrlgen.robust.float_law, the generated C's reference) on verify's ZOH plant, nominal, for computed
torque and the designed invariant reference, with the joint angles counted on encoders 1, 4, 16 and 2^20 times
finer than the configured one (the last: exact angles for this purpose), and prints the peak residual tip
deflection over the hold, the dB below computed torque, and the invariant reference's peak in the first
0.1 s after arrival and from then on (a lightly damped link mode ringing at arrival shows in the first).

Then the reference-aided estimate on the configured counts: the law reads, instead of the count's centre, the
point of the measured count's cell nearest to the angles of the exact-angle run (the arm's expected angles, a
prior no drive has better). It prints how far the arm strays from that prior, in counts: inside a cell the
counts say nothing, so the deviation grows open loop until it reaches the cell's edge, and the residual is
back on the count's floor. That is the figure behind README's "What limits 60 dB": the floor is the count's
size, not how the counts are used.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_velocity_floor import RING_WINDOW_S, run  # noqa: E402
from robust_config import robust_config  # noqa: E402

#: encoders this many times finer than the configured one (2**20: exact angles for the purpose)
RESOLUTIONS = (1, 4, 16, 2**20)
#: the instants [s] the prior run's deviation is printed at (and the arrival, and the end of the hold)
INSTANTS_S = (0.5, 1.0, 2.0, 4.0)


def controller(cfg):
    """(design summary, controller) of ``cfg``."""
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.design.pipeline import design
    from codegen.report.design_report import write_design

    res = design(cfg)
    with tempfile.TemporaryDirectory(prefix="bench-sensing-") as tmp:
        out = Path(tmp) / "design"
        write_design(res, out)
        return res.summary, build_controller(out, Options())


def db(r: dict) -> float:
    return 20 * math.log10(r["computed_torque"] / r["invariant"])


def main() -> None:
    cfg = robust_config("bench_sensing_floor", "the sensing floor")
    full = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, rcond=1e-4, memory_tol=0.0))
    from codegen.control.joint_servo import loop_frequencies
    from codegen.model.arm import ArmModel
    cpr = cfg.sensors.encoder_counts_per_rev
    print(f"{cfg.move.control_rate_hz:g} Hz, {cpr} counts/rev ({math.log2(cpr):.1f} bits at the joint)")
    for label, c_ in (("the config's optimizer", cfg), ("every direction (rcond 1e-4, memory_tol 0)", full)):
        t0 = time.perf_counter()
        summary, c = controller(c_)
        print(f"\n{label}: design {time.perf_counter() - t0:.0f} s, {summary['attenuation_db']:.1f} dB below "
              f"computed torque in the design's loop")
        if c_ is cfg:
            sp = c.spec
            f, zeta = loop_frequencies(ArmModel.get(*sp.n_modes), sp.params, sp.q_end, sp.servo)
            print("the servoed arm's modes: " + ", ".join(f"{a:.2f} Hz (damping {b:.3f})" for a, b in zip(f, zeta)))
        ring = f"invariant <{RING_WINDOW_S:g} s / later"
        print(f"{'encoder':>22} {'computed torque [m]':>20} {'invariant [m]':>14} {'dB below':>9} {ring:>24} "
              f"{'wall [s]':>9}")
        for f in RESOLUTIONS:
            t = time.perf_counter()
            r = run(c, "diff", 1, float(f))
            name = f"{f}x ({math.log2(cpr * f):.1f} bits)" if f < 2**20 else "exact angles"
            early, late = r["invariant_split"]
            print(f"{name:>22} {r['computed_torque']:20.3e} {r['invariant']:14.3e} {db(r):9.1f} "
                  f"{early:11.3e} / {late:10.3e} {time.perf_counter() - t:9.1f}")
    # the prior: the exact-angle run of the last design (every direction)
    rate = c.opts.rate_hz
    lsb = 2 * math.pi / cpr
    prior = r["angles"]
    t = time.perf_counter()
    p = run(c, "diff", 1, 1.0, prior)
    arrival = c.tables.move_ticks
    dev = np.max(np.abs(p["angles"][:, 1] - prior[:, 1]), axis=1) / lsb    # invariant reference, worse joint
    at = [(f"{s:g} s", int(round(s * rate))) for s in INSTANTS_S] + [("arrival", arrival), ("end", len(dev) - 1)]
    print(f"\nreference-aided estimate on the configured counts (prior: the exact-angle run): computed torque "
          f"{p['computed_torque']:.3e} m, invariant {p['invariant']:.3e} m, {db(p):.1f} dB below "
          f"({time.perf_counter() - t:.1f} s)")
    print("  the invariant run's largest joint deviation from the prior [counts]: "
          + ", ".join(f"{nm} {dev[min(k, len(dev) - 1)]:.2g}" for nm, k in at))


if __name__ == "__main__":
    main()
