"""The encoder floor's source: which velocity the robust law's D term reads.

    python benchmarks/bench_velocity_floor.py [--config FILE.toml] [--preset NAME]

Designs (robust structure), then runs the float64 robust law (codegen.ctrlgen.robust.float_law, the
generated C's reference) on verify's ZOH plant, nominal, for computed torque and the designed invariant
reference, with the D term's velocity taken five ways:

  diff    differenced end-of-tick counts (what the C does);
  mt      the M/T method: at a count change, the counts since the previous change over the time since it;
          without a change, the last estimate bounded by one count over the time since the last change;
  os4/16  the mean of 4 / 16 position samples per tick (an encoder interface sampled at the current loop's
          rate), differenced, and predicted to mid-tick from the mean's own instant;
  truev   the plant's true joint velocity, positions still in counts;
  exact   true velocity and true angles.

Prints the peak residual tip deflection over the hold and the dB below computed torque: the figures behind
README's "What limits 60 dB" (a velocity measured apart from the counts is what lifts the floor).
"""
from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robust_config import robust_config  # noqa: E402

VARIANTS = ("diff", "mt", "os4", "os16", "truev", "exact")
#: run()'s "invariant_split": the invariant residual's peak before and after this long past arrival [s]
RING_WINDOW_S = 0.1


def run(c, method: str, samples_per_tick: int, resolution: float = 1.0, prior: np.ndarray | None = None) -> dict:
    """Peak residual [m] of computed torque and the invariant reference with the D term's ``method``
    (``"computed_torque"``, ``"invariant"``), and the joint angles at each tick's start (``"angles"``,
    ``(ticks + 1, 2, 2)``: tick, reference, joint).

    ``resolution``: encoders that many times finer than the configured one (counts stay in units of the
    configured count). ``prior`` (method ``"diff"`` only): angles ``(ticks + 1, 2, 2)`` the arm is expected
    at; the law then reads the point of the measured count's cell nearest to them (the expected angle
    while the arm is inside the cell, the cell's edge otherwise) instead of the cell's centre."""
    from codegen.ctrlgen import robust
    from codegen.ctrlgen.encoders import encoder_lsb
    from codegen.ctrlgen.plant import ZohPlant
    from codegen.ctrlgen.plants import PlantSpec
    from codegen.ctrlgen.verify import loop_metrics
    from codegen.ctrlgen.verify_robust import plant_arrangement
    from codegen.motion.trajectory import Quintic, Reference

    spec, rate = c.spec, c.opts.rate_hz
    lsb = encoder_lsb(spec.encoder_counts_per_rev)
    model, pp, q0, _ = plant_arrangement(c, PlantSpec())
    n = model.n
    refs = [Reference(Quintic(spec.path.length, spec.duration)), spec.reference]
    P, N = len(refs), samples_per_tick
    plant = ZohPlant(model, np.stack([pp] * P), rate * N, substeps=max(1, spec.substeps // N))
    ticks = c.tables.move_ticks + int(math.ceil(spec.hold_s * rate))
    x = np.stack([np.concatenate([q0, np.zeros(n)])] * P)
    xs = np.zeros((P, ticks + 1, 2 * n))
    xs[:, 0] = x
    z = np.zeros((P, 3))
    z[:, 0], z[:, 1] = spec.servo.z0
    angles = lambda x: np.stack([x[:, 0], x[:, 1] - x[:, 0]], axis=1)  # noqa: E731
    grid = lsb / resolution
    if prior is not None and method != "diff":
        raise ValueError(f"a prior goes with the differenced counts, not {method!r}")

    def count(th: np.ndarray, k: int) -> np.ndarray:
        """The encoders' reading in configured counts; with a prior, the point of the measured count's
        cell nearest the expected angle."""
        centre = np.floor(th / grid + 0.5) / resolution
        if prior is None:
            return centre
        return np.clip(prior[k], centre * lsb - 0.5 * grid, centre * lsb + 0.5 * grid) / lsb

    cnt_prev = count(angles(x), 0)
    mean_prev, mean_now = cnt_prev.copy(), cnt_prev.copy()
    last_change, v = np.zeros((P, 2)), np.zeros((P, 2))
    for k in range(ticks):
        th = angles(x)
        cnt = count(th, k)
        if method in ("diff", "mt"):
            d = cnt - cnt_prev
            if method == "mt":
                changed = d != 0
                since = np.maximum((k - last_change) / rate, 1.0 / rate)
                v = np.where(changed, d * lsb / since, np.sign(v) * np.minimum(np.abs(v), lsb / since))
                last_change = np.where(changed, k, last_change)
                d = v / (lsb * rate)
            enc = cnt
        elif method.startswith("os"):
            d = mean_now - mean_prev
            enc = mean_now + 0.5 * d      # the law predicts enc + d/2 to mid-tick: the mean's instant + 1 tick
        else:
            d = angles(x[:, n:]) / (lsb * rate)
            enc = th / lsb if method == "exact" else cnt
        tm = (k + 0.5) / rate
        moving = tm < spec.duration
        ev = [r.eval(np.array([min(tm, spec.duration)])) for r in refs]
        smp = {"enc0": enc[:, 0], "enc1": enc[:, 1], "enc_prev0": enc[:, 0] - d[:, 0], "enc_prev1": enc[:, 1] - d[:, 1],
               "z0": z[:, 0], "z1": z[:, 1], "z2": z[:, 2], "z3": np.zeros(P), "z4": np.zeros(P),
               "p": np.array([e[0][0] for e in ev]),
               "pd": np.array([e[1][0] if moving else 0.0 for e in ev]),
               "pdd": np.array([e[2][0] if moving else 0.0 for e in ev])}
        out = robust.float_law(spec, rate, smp)
        z = out[:, 2:5]
        cnt_prev = cnt
        acc = np.zeros((P, 2))
        for _ in range(N):
            x, ok = plant.step_many(x, out[:, :2])
            if not ok.all():
                raise RuntimeError(f"{method}: the plant diverged at tick {k}")
            acc += count(angles(x), k)      # oversampled methods have no prior
        mean_prev, mean_now = mean_now, acc / N
        xs[:, k + 1] = x
    t = np.arange(ticks + 1) / rate
    peaks = [loop_metrics(c, {"t": t, "x": xs[i]})["peak_beam_deflection_m"] for i in range(P)]
    # the invariant reference's peak in the first RING_WINDOW_S after arrival and from then on
    arrival = c.tables.move_ticks
    ring = arrival + int(round(RING_WINDOW_S * rate))
    split = [model.peak_residual_deflection_m(xs[1, a:b, :n], spec.q_end, spec.params)
             for a, b in ((arrival, ring), (ring, ticks + 1))]
    return {"computed_torque": peaks[0], "invariant": peaks[1], "invariant_split": split,
            "angles": np.stack([xs[:, :, 0], xs[:, :, 1] - xs[:, :, 0]], axis=-1).transpose(1, 0, 2)}


def main() -> None:
    cfg = robust_config("bench_velocity_floor", "the D term's velocity")
    from codegen.ctrlgen.generate import Options, build_controller
    from codegen.design.pipeline import design
    from codegen.report.design_report import write_design

    t0 = time.perf_counter()
    res = design(cfg)
    with tempfile.TemporaryDirectory(prefix="bench-velocity-") as tmp:
        out = Path(tmp) / "design"
        write_design(res, out)
        c = build_controller(out, Options())
    print(f"design {time.perf_counter() - t0:.0f} s: {res.summary['attenuation_db']:.1f} dB below computed torque, "
          f"{cfg.move.control_rate_hz:g} Hz, {cfg.sensors.encoder_counts_per_rev} counts/rev")
    print(f"{'velocity':>8} {'computed torque [m]':>20} {'invariant [m]':>14} {'dB below':>9} {'wall [s]':>9}")
    for m in VARIANTS:
        t = time.perf_counter()
        r = run(c, m, int(m[2:]) if m.startswith("os") else 1)
        db = 20 * math.log10(r["computed_torque"] / r["invariant"])
        print(f"{m:>8} {r['computed_torque']:20.3e} {r['invariant']:14.3e} {db:9.1f} {time.perf_counter() - t:9.1f}")


if __name__ == "__main__":
    main()
