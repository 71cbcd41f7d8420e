"""The rejected structure, measured: the flexible model's exact-law trajectory as feedforward.

    python benchmarks/bench_flexible_feedforward.py [--config FILE.toml] [--preset NAME]

The default (robust) structure feeds forward the locked-mode model's torques along the rigid
inverse kinematics of the path, and its joint PID about that reference damps the coupled first
mode. The alternative the issue names, "the linearizing law on a nominal model state propagated on
board", feeds forward the exact law of eq. (28) evaluated on the nominal flexible model that is
itself integrated on board: the torques and joint angles of the exact structure's sampled loop on
the nominal model. This benchmark computes that trajectory offline (what the on-board propagation
would produce tick by tick: the exact law's sampled loop replayed on the ZOH plant reproduces it to
the bit, checked below) and closes the same joint PID (the robust design's gains) about its joint
angles, with the plant's encoders, on the nominal plant and on perturbed ones: once on the reference
angle minus the reading, once in counts (the reference read through the same encoder quantizer, a
drive's following error in counts, zero to the bit while the plant replays the table).

Both structures run at matched move times: the exact structure's harmonics are designed with the
number of periods of its own f_N closest to the robust design's move time. Prints, per plant and
encoder resolution, the peak residual tip deflection over the hold of computed torque and of the
invariant harmonics in each structure, and the attenuation in dB; then the exact law on the payload
plants' own models (the payload known exactly) and the size the trajectory would take as a table.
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

PLANTS = [(1.0, 1.0), (0.9, 1.0), (1.1, 1.0), (1.0, 0.8), (1.0, 1.2), (0.9, 0.8), (1.1, 1.2), (1.2, 1.5), (0.8, 0.5)]
LSB_SCALES = [0.0, 1.0, 1.0 / 16]   # exact angles, the configured encoder, one 16x finer (24-bit motor encoder on the preset)


def matched_periods(ks: list[float], f_n: float, duration: float) -> int:
    """The number of periods of ``f_n`` closest to ``duration`` for which every k x periods is whole."""
    fits = [n for n in range(1, 4 * int(duration * f_n) + 8) if all(abs(k * n - round(k * n)) < 1e-9 for k in ks)]
    return min(fits, key=lambda n: abs(n / f_n - duration))


def table_loop(pe, servo, x_nom: np.ndarray, u_nom: np.ndarray, plants: list, lsbs: list[float],
               counts: bool = False) -> np.ndarray:
    """Joint PID of ``servo`` about the nominal joint trajectory with ``u_nom`` fed forward, every plant
    of ``plants`` at each encoder LSB of ``lsbs`` in one batch; the states ``(B, n_ticks + 1, 2n)``.
    ``counts``: the error is taken between counts, the reference read through the plant's own encoder
    quantizer (a drive's following error in counts), so on the nominal plant it is zero to the bit."""
    from codegen.ctrlgen.encoders import measured_joint_angles_many
    from codegen.ctrlgen.plant import ZohPlant

    n, rate = pe.model.n, pe.config.move.control_rate_hz
    dt = 1.0 / rate
    combos = [(pl, lsb) for pl in plants for lsb in lsbs]
    zoh = ZohPlant(pe.model, np.stack([pl.params for pl, _ in combos]), rate, substeps=pe.ctrl_substeps)
    lsb = np.array([lsb for _, lsb in combos])
    offsets = np.random.default_rng(1).uniform(0.0, 1.0, (len(combos), 2)) * lsb[:, None]
    x = np.stack([np.concatenate([pl.q_start, np.zeros(n)]) for pl, _ in combos])
    th_ref = np.stack([x_nom[:, 0], x_nom[:, 1] - x_nom[:, 0]], axis=1)
    kp, kd, ki, z_max = (np.asarray(v) for v in (servo.kp, servo.kd, servo.ki, servo.z_max))
    z = np.zeros((len(combos), 2))
    th_prev = measured_joint_angles_many(x, lsb, offsets)
    if counts:
        ref_x = np.zeros((len(combos), 2 * n))
        quant = []
        for k in range(len(th_ref)):
            ref_x[:, 0], ref_x[:, 1] = x_nom[k, 0], x_nom[k, 1]
            quant.append(measured_joint_angles_many(ref_x, lsb, offsets))
        th_ref = np.stack(quant, axis=0)                                  # (ticks, B, 2)
    else:
        th_ref = np.broadcast_to(th_ref[:, None, :], (len(th_ref), len(combos), 2))
    out = [x]
    for k in range(len(u_nom)):
        th = measured_joint_angles_many(x, lsb, offsets)
        e = th_ref[k] - th
        # velocity error by the backward difference of reference and measurement, as the C does
        ed = ((th_ref[k] - th_ref[max(k - 1, 0)]) - (th - th_prev)) / dt
        u = u_nom[k] + kp * e + kd * ed + z
        z = np.clip(z + ki * e * dt, -z_max, z_max)
        th_prev = th
        x, ok = zoh.step_many(x, u)
        if not ok.all():
            raise RuntimeError("a plant diverged in the feedforward-table loop")
        out.append(x)
    return np.stack(out, axis=1)


def main() -> None:
    cfg = robust_config("bench_flexible_feedforward", "the structure comparison")
    from codegen.ctrlgen.plant import ZohPlant
    from codegen.design.pipeline import design
    from codegen.design.problem import Reference, metrics, prepare, run_methods

    t0 = time.perf_counter()
    rob = design(cfg)
    pr = rob.problem
    exact_cfg = replace(cfg, control=replace(cfg.control, structure="exact"))
    f_exact = prepare(exact_cfg)[0].f_n
    periods = matched_periods(list(cfg.harmonics.k), f_exact, pr.duration)
    ex = design(replace(exact_cfg, move=replace(cfg.move, periods=periods)))
    pe = ex.problem
    hold, sub, n = cfg.move.hold_s, pe.ctrl_substeps, pe.model.n
    print(f"designs {time.perf_counter() - t0:.0f} s; robust: f_N {pr.f_n:.3f} Hz, move {pr.duration:.2f} s; "
          f"exact: f_N {pe.f_n:.3f} Hz, {periods} periods, move {pe.duration:.2f} s")

    refs_ex = {"computed_torque": Reference(pe.quintic()), "invariant": ex.reference}
    n_ticks = int(math.ceil((max(r.duration for r in refs_ex.values()) + hold) * cfg.move.control_rate_hz))
    sim = pe.simulate([pe.run(r) for r in refs_ex.values()], n_ticks * sub, decimate=sub)
    # the table is what an on-board propagation would give: replaying its torques on the ZOH plant
    # from its start state must reproduce its states exactly
    zoh = ZohPlant(pe.model, pe.nominal.params, cfg.move.control_rate_hz, substeps=sub)
    xr = sim.x[1, 0]
    for k in range(400):
        xr = zoh.step(xr, sim.u[1, k])
    replay = float(np.max(np.abs(xr - sim.x[1, 400])))
    print(f"replay of the exact loop's torques over 400 ticks: largest state difference {replay:.1e}")

    lsb0 = pr.nominal.encoder_lsb_rad
    lsbs = [s * lsb0 for s in LSB_SCALES]
    plants_ex = [pe.plant(s, p) for s, p in PLANTS]
    table = {}
    for counts in (False, True):
        for i, name in enumerate(refs_ex):
            xs = table_loop(pe, pr.servo, sim.x[i], sim.u[i, :n_ticks], plants_ex, lsbs, counts)
            t = np.arange(xs.shape[1]) / cfg.move.control_rate_hz
            after = (t >= refs_ex[name].duration - 1e-12) & (t <= refs_ex[name].duration + hold + 1e-12)
            for j, (pl, lsb) in enumerate((pl, lsb) for pl in plants_ex for lsb in lsbs):
                d = pe.model.residual_deflection_m(xs[j, after, :n], pl.q_end, pr.params)
                table[(pl.label, lsb, name, counts)] = float(np.max(d))

    refs_rob = {"computed_torque": Reference(pr.quintic()), "invariant": rob.reference}
    default = {}
    for lsb in lsbs:
        for r in run_methods(pr, refs_rob, [pr.plant(s, p, encoder_lsb_rad=lsb) for s, p in PLANTS], hold):
            default[(r.plant.label, lsb, r.name)] = metrics(pr, r, hold)["peak_beam_deflection_m"]

    print(f"{'plant':>12} {'encoder':>8} | {'default: CT [m]':>15} {'invariant [m]':>13} {'dB':>5} | "
          f"{'flexible ff: CT':>15} {'invariant [m]':>13} {'dB':>5} | {'in counts: CT':>13} {'invariant [m]':>13} {'dB':>5}")
    for (s, p), pl in zip(PLANTS, plants_ex):
        for scale, lsb in zip(LSB_SCALES, lsbs):
            lab = pr.plant(s, p, encoder_lsb_rad=lsb).label
            a, b = default[(lab, lsb, "computed_torque")], default[(lab, lsb, "invariant")]
            c, d = table[(pl.label, lsb, "computed_torque", False)], table[(pl.label, lsb, "invariant", False)]
            e, f = table[(pl.label, lsb, "computed_torque", True)], table[(pl.label, lsb, "invariant", True)]
            print(f"{f'k{s:g} m{p:g}':>12} {f'{scale:g}x' if scale else 'exact':>8} | {a:15.3e} {b:13.3e} {20 * math.log10(a / b):5.1f} | "
                  f"{c:15.3e} {d:13.3e} {20 * math.log10(c / d):5.1f} | {e:13.3e} {f:13.3e} {20 * math.log10(e / f):5.1f}")

    # the payload known exactly: the exact law on the mismatched plant's own model (ideal output
    # tracking), i.e. the table an on-board propagation with the right payload would give, the nominal harmonics
    known = [pe.plant(1.0, p) for p in (0.8, 1.2)]
    rows = {(r.plant.label, r.name): metrics(pe, r, hold)["peak_beam_deflection_m"] for r in run_methods(pe, refs_ex, known, hold)}
    for pl in known:
        a, b = rows[(pl.label, "computed_torque")], rows[(pl.label, "invariant")]
        print(f"payload x{pl.payload_scale:g} known exactly (exact law on its own model): computed torque {a:.3e} m, "
              f"invariant {b:.3e} m, {20 * math.log10(a / b):.1f} dB")
    move_ticks = int(math.ceil(pe.duration * cfg.move.control_rate_hz))
    print(f"as a table (two int32 torques and two int32 joint counts a tick, the move's {move_ticks} ticks): "
          f"{16 * move_ticks / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
