"""design.json, report.md and the figures of a design (written into a directory)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from codegen.design.pipeline import DesignResult  # noqa: E402
from codegen.report.render import render_figures  # noqa: E402

METHOD_LABEL = {"computed_torque": "computed torque", "invariant": "invariant (harmonics)",
                "zv": "ZV shaper", "zvd": "ZVD shaper", "ei": "EI shaper", "robust": "robust invariant"}


def _save(fig, path: Path) -> None:
    """Every figure: tight layout, one resolution, and the figure closed (no leak across figures)."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_natural(res: DesignResult, path: Path) -> None:
    d = res.diagnostics
    nat, spec = d["natural"], d["spectrum"]
    pr = res.problem
    defl = (pr.model.tip_deflections_m(nat.x[0, :, : pr.model.n], pr.params)
            - pr.model.tip_deflections_m(pr.nominal.q_end, pr.params))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(nat.t, defl[:, 0] * 1e3, label="link 1 tip")
    ax[0].plot(nat.t, defl[:, 1] * 1e3, label="link 2 tip")
    ax[0].axvline(d["natural_move_s"], color="k", ls=":", lw=1, label="end of w_A move")
    ax[0].set(xlabel="t [s]", ylabel="tip deflection - static [mm]", title="Natural motion: residual vibration")
    ax[0].legend()
    ax[1].semilogy(spec.freqs_hz, spec.psd)
    ax[1].axvline(spec.peak_hz, color="r", ls="--", label=f"f_N = {spec.peak_hz:.4f} Hz (PSD)")
    ax[1].axvline(d["f_eigen"], color="g", ls=":", label=f"eigen {d['f_eigen']:.4f} Hz")
    ax[1].set(xlim=(0, 40), xlabel="f [Hz]", ylabel="PSD (normalized)", title="Welch PSD of the modal coordinates")
    ax[1].legend()
    _save(fig, path)


def base_markdown(mv: dict) -> str:
    """What w_A is (design.json move.base; absent in designs written before it: the quintic)."""
    b = mv.get("base") or {"name": "quintic"}
    septic = b.get("degree", 5) == 7
    poly = "septic (jerk continuous at both ends, `base_degree = 7`)" if septic else "quintic"
    if b["name"] == "quintic":
        if not septic:
            return "`w_A`: the paper's rest-to-rest quintic over the whole move (`[harmonics] base = \"quintic\"`)."
        return (f"`w_A`: the rest-to-rest {poly} over the whole move; computed torque, the baseline of every dB figure, "
                "is the paper's quintic over T.")
    imp = ", ".join(f"{a:.4f} at {t:.4f} s" for a, t in zip(b["amplitudes"], b["times_s"]))
    return (f"`w_A`: the {poly} over T - {b['times_s'][-1]:.4f} s shaped by {b['name'].upper()} at f_N (impulses {imp}), so that it "
            "still ends at T (`[harmonics] base`); the harmonics `w_I` span the whole move, and computed torque, the baseline "
            "of every dB figure, is the plain quintic over T.")


def base_choice(bc: dict | None) -> str:
    """How w_A's degree was chosen (design.json base_check: ``[harmonics] base_degree = 0``), a sentence."""
    if not bc:
        return ""
    bound = f"`harmonics.max_torque_change` {100 * bc['max_torque_change']:g} %"
    if not bc["dropped"]:
        return (f" The degree was chosen by the design: the septic base alone changes computed torque's torque by "
                f"{100 * bc['torque_change_ratio']:.2f} %, within {bound}.")
    why = "; ".join(f"degree {d['degree']}: {100 * d['torque_change_ratio']:.2f} %" for d in bc["dropped"])
    text = (f" The degree was chosen by the design: the base alone changed computed torque's torque by more than "
            f"{bound} ({why}), so `w_A` is the degree-{bc['degree']} polynomial")
    return text + ("." if bc.get("within_bound", True) else ", and the design's torque change is still past that bound.")


def _fig_parameter(res: DesignResult, path: Path) -> None:
    pr = res.problem
    t = np.linspace(0, pr.duration, 4000)
    p, pd, pdd = res.reference.eval(t)
    dp, dpd, dpdd = res.reference.invariant(t)
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for a, v, lab in zip(ax, (p, pd, pdd, dp), ("p [rad]", "pdot [rad/s]", "pddot [rad/s^2]", "Δp [rad]")):
        a.plot(t, v)
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    poly = "septic" if res.reference.quintic.degree == 7 else "quintic"
    base = poly if res.reference.shaper is None else f"{res.reference.shaper.name.upper()}-shaped {poly}"
    ax[0].set_title(f"Parameter p: {base} w_A plus invariant harmonics w_I (paper Figs. 3, 5)")
    ax[-1].set_xlabel("t [s]")
    _save(fig, path)


def _fig_torques(res: DesignResult, path: Path) -> None:
    ct, inv = res.run("computed_torque"), res.run("invariant")
    fig, ax = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for j in range(2):
        ax[0, j].plot(ct.t, ct.u[:, j], label="computed torque")
        ax[0, j].plot(inv.t, inv.u[:, j], "--", label="invariant")
        ax[0, j].set(ylabel=f"u{j + 1} [N m]", title=f"Torque u{j + 1} (paper Fig. {6 + j})")
        ax[0, j].legend()
        ax[1, j].plot(ct.t, inv.u[:, j] - ct.u[:, j], color="r", label="invariant - computed torque")
        after = np.where(ct.t > ct.duration, ct.u[:, j] - res.problem.nominal.u_end[j], np.nan)
        ax[1, j].plot(ct.t, after, color="b", lw=0.8, label="computed torque: residual after the move")
        ax[1, j].set(xlabel="t [s]", ylabel=f"Δu{j + 1} [N m]")
        ax[1, j].legend(fontsize=8)
        for a in ax[:, j]:
            a.axvline(res.problem.duration, color="k", ls=":", lw=1)
    _save(fig, path)


def _fig_residual(res: DesignResult, path: Path) -> None:
    pr = res.problem
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for name in res.summary["residual"]:
        r = res.run(name)
        after = r.t >= r.duration
        d = pr.model.residual_deflection_m(r.x[after, : pr.model.n], pr.nominal.q_end, pr.params)
        ax.semilogy(r.t[after] - r.duration, np.maximum(d, 1e-16), label=METHOD_LABEL.get(name, name), lw=0.8)
    ax.set(xlabel="time after arrival [s]", ylabel="|tip deflection - static| [m]",
           title="Residual beam deflection after the move (nominal plant)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    _save(fig, path)


def _fig_robustness(res: DesignResult, path: Path) -> None:
    rows = res.summary["robustness"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for m in dict.fromkeys(r["method"] for r in rows):
        pts = sorted((r["stiffness_scale"], r["peak_beam_deflection_m"]) for r in rows if r["method"] == m and r["payload_scale"] == 1.0)
        ax.semilogy([a for a, _ in pts], [b for _, b in pts], "o-", label=METHOD_LABEL.get(m, m))
    ax.set(xlabel="plant link stiffness / nominal", ylabel="peak residual deflection [m]",
           title="Robustness: nominal designs on perturbed plants")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    _save(fig, path)


def _fig_path(res: DesignResult, path: Path) -> None:
    errs = res.diagnostics["path_errors"]
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    for name in ("computed_torque", "invariant"):
        s = errs[name]["_series"]
        ax[0].semilogy(s["t"], np.maximum(s["controlled"], 1e-18), label=METHOD_LABEL[name])
        ax[1].plot(s["t"], s["true_endpoint"] * 1e3, label=METHOD_LABEL[name])
    ax[0].set(xlabel="t [s]", ylabel="|y - P(p(t))| [m]", title="Controlled point: distance from P(p(t))")
    ax[1].set(xlabel="t [s]", ylabel="distance from the arc [mm]", title="True endpoint: deviation from the arc")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    _save(fig, path)


def _fig_robust(res: DesignResult, path: Path) -> None:
    """Left: dB below computed torque over the design box; right: every method over the sweep."""
    rb = res.summary["robust"]
    rows = rb["verification"]
    ks = sorted({r["stiffness_scale"] for r in rows})
    ms = sorted({r["payload_scale"] for r in rows})
    Z = np.full((len(ms), len(ks)), np.nan)
    for r in rows:
        Z[ms.index(r["payload_scale"]), ks.index(r["stiffness_scale"])] = r["below_computed_torque_db"]
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.8))
    im = ax[0].pcolormesh(ks, ms, Z, shading="nearest", cmap="viridis", vmin=min(0.0, np.nanmin(Z)))
    fig.colorbar(im, ax=ax[0], label="robust residual below computed torque [dB]")
    for mdl in rb["models"]:
        ax[0].plot(mdl["stiffness_scale"], mdl["payload_scale"], "wx" if mdl["added_by_exchange"] else "w^", ms=7)
    ax[0].set(xlabel="link stiffness / nominal", ylabel="payload / nominal",
              title=f"Robust design (worst {rb['worst_case_below_computed_torque_db']:.1f} dB; ^ models, x added)")
    rob = res.summary["robustness"]
    for j, m in enumerate(dict.fromkeys(r["method"] for r in rob)):
        for pay, ls in ((1.0, "-"), (min(r["payload_scale"] for r in rob), ":"), (max(r["payload_scale"] for r in rob), "--")):
            pts = sorted((r["stiffness_scale"], r["peak_beam_deflection_m"]) for r in rob if r["method"] == m and r["payload_scale"] == pay)
            if len(pts) > 1:
                ax[1].semilogy([a for a, _ in pts], [b for _, b in pts], ls, color=f"C{j}",
                               label=METHOD_LABEL.get(m, m) if pay == 1.0 else None)
    ax[1].set(xlabel="link stiffness / nominal", ylabel="peak residual deflection [m]",
              title="All methods: payload x1 (solid), min (dotted), max (dashed)")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3, which="both")
    _save(fig, path)


def _grid_note(rb: dict) -> str:
    o = rb["optimizer"]
    sd, dd = o.get("sensitivity_dt_s"), o.get("design_dt_s")
    if not sd or not dd or sd <= dd * (1 + 1e-9):
        return ""
    return (f" The sensitivities and the screening ran at a {1e3 * sd:g} ms step, the models' offsets and every"
            f" round's chord step at the design's {1e3 * dd:g} ms (`robust.sensitivity_dt_s`; 0: the design step throughout).")


def robust_markdown(res: DesignResult) -> str:
    s = res.summary
    rb = s["robust"]
    rows = s["robustness"]
    ks = sorted({r["stiffness_scale"] for r in rows})
    pays = sorted({r["payload_scale"] for r in rows})
    methods = list(dict.fromkeys(r["method"] for r in rows))
    tabs = []
    for pay in pays:
        t = []
        for m in methods:
            row = [METHOD_LABEL.get(m, m)]
            for k in ks:
                v = [r["peak_beam_deflection_m"] for r in rows if r["method"] == m and r["stiffness_scale"] == k and r["payload_scale"] == pay]
                row.append(f"{v[0]:.2e}" if v else "")
            t.append(row)
        tabs.append(f"Payload x {pay:g}:\n\n" + _table(t, ["method"] + [f"k x {k:g}" for k in ks]))
    models = ", ".join(f"({m['stiffness_scale']:g}, {m['payload_scale']:g}){'*' if m['added_by_exchange'] else ''}" for m in rb["models"])
    harm = _table([[h["k"], f"{h['frequency_hz']:.4f}", h["periods"], f"{h['max_abs_amplitude']:.3e}", f"{h['rms_amplitude']:.3e}"]
                   for h in rb["harmonics"]], ["k", "f [Hz]", "periods", "max |A| [rad/s²]", "rms A [rad/s²]"])
    tg = rb["targets"]
    hist = "; ".join(
        f"{h['models']} models: worst {h['worst_screen_db']:.1f} dB" if isinstance(h["round"], int) else
        (f"nominal polish: {'infeasible' if h.get('infeasible') else 'worst %.1f dB' % h['worst_screen_db']}, "
         f"{'accepted' if h['accepted'] else 'rejected'}") for h in rb["optimizer"]["history"])
    return f"""
## Robust invariant design (`[robust]`, `invctl design --robust`)
The amplitudes are designed against a set of plant models (stiffness scale, payload scale):
{models} (* added by the exchange step). Criterion: **{rb['criterion']}** of the end-of-move energy-norm residual
of every model relative to computed torque on that model (an LP; if the nominal model's residual is then above {s['config']['robust']['nominal_attenuation_db']:g} dB below computed torque, a final LP
holds it there and is kept only if the screened worst case loses at most {s['config']['robust']['robust_slack_db']:g} dB),
with the torque change bounded linearly. After each solve a grid of plants over the box is screened and the worst
one joins the model set (exchange step): {hist}. {rb['optimizer']['simulations']} simulations, {rb['optimizer']['wall_s']:.1f} s.{_grid_note(rb)}

What the optimizer chose (per harmonic; all amplitudes are per full period, so invariance is exact and the move
time is unchanged: |p(T) - p_A(T)| = {rb['invariance_error']['p_end']:.1e} rad, |pdot(T) - pdot_A(T)| = {rb['invariance_error']['pdot_end']:.1e} rad/s):

{harm}

Verification at the design step with the {s['config']['move']['hold_s']:g} s hold, on the stiffness x payload grid
{rb['box']['stiffness']} x {rb['box']['payload']} in steps {rb['box']['stiffness_step']:g} x {rb['box']['payload_step']:g}:

| figure | value | target | met |
|---|---|---|---|
| worst residual below computed torque | {rb['worst_case_below_computed_torque_db']:.1f} dB at {tuple(rb['worst_case_relative_plant'])} | >= {tg['below_computed_torque_db']:g} dB | {rb['worst_case_below_computed_torque_db'] >= tg['below_computed_torque_db']} |
| nominal attenuation | {rb['nominal_attenuation_db']:.1f} dB | >= {tg['nominal_attenuation_db']:g} dB | {rb['nominal_attenuation_db'] >= tg['nominal_attenuation_db']} |
| torque change | {100 * rb['torque_change_ratio']:.2f} % (LP prediction {100 * rb['predicted_torque_change_ratio']:.2f} %) | <= {100 * tg['torque_change_ratio']:g} % | {rb['torque_change_ratio'] <= tg['torque_change_ratio']} |
| worst peak residual deflection | {rb['worst_case_peak_beam_deflection_m']:.2e} m at {tuple(rb['worst_case_plant'])} | | |

![robust](robust.png)

Peak residual deflection [m] of every method over the robustness sweep:

""" + "\n\n".join(tabs) + "\n"


FIGURES = {
    "natural_motion.png": _fig_natural,
    "parameter.png": _fig_parameter,
    "torques.png": _fig_torques,
    "residual.png": _fig_residual,
    "robustness.png": _fig_robustness,
    "path_error.png": _fig_path,
}

#: relative drawing time of each figure on the preset (s, measured), to split them between two processes
FIGURE_COST = {"natural_motion.png": 0.3, "parameter.png": 0.2, "torques.png": 0.45, "residual.png": 0.3,
               "robustness.png": 0.22, "path_error.png": 0.35, "robust.png": 0.4}


def _table(rows: list[list], head: list[str]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def structure_markdown(s: dict) -> str:
    """The controller structure that runs, with its gains (robust) or its fragility (exact)."""
    ctl = s["control"]
    if ctl.get("structure") != "robust":
        return ("## Controller structure: exact (eq. 28)\n"
                "The linearizing law of eq. (28) on all 16 measured states, sampled at the control rate. It is the paper's "
                "law and is kept for comparison: it is stable only on an exact twin of its model (see Robustness).\n")
    sv = ctl["servo"]
    return f"""## Controller structure: robust (feedforward + collocated joint PID)
Per tick: joint encoders ({ctl['encoder_counts_per_rev']} counts per revolution) of each motor's own angle, velocity by
backward difference, joint reference from the rigid inverse kinematics of the path (a degree-7 polynomial in p) at
mid-tick, feedforward from the linearizing law of the locked-mode model, and a PID per joint around it. No modal
coordinate is measured or fed back, so the loop is collocated and passive: stiffness, payload and damping errors
cannot destabilize it. The harmonics are optimized on this loop (residual: tip deflections over the hold window).

| joint | J locked [kg m²] | Kp [N m/rad] | Kd [N m s/rad] | Ki [N m/(rad s)] | integrator bound [N m] |
|---|---|---|---|---|---|
| 1 | {sv['inertia_kgm2'][0]:.4g} | {sv['kp'][0]:.4g} | {sv['kd'][0]:.4g} | {sv['ki'][0]:.4g} | {sv['integrator_limit_nm'][0]:.4g} |
| 2 | {sv['inertia_kgm2'][1]:.4g} | {sv['kp'][1]:.4g} | {sv['kd'][1]:.4g} | {sv['ki'][1]:.4g} | {sv['integrator_limit_nm'][1]:.4g} |

Bandwidth {sv['bandwidth_hz']:g} Hz{_bandwidth_choice(s)}; Kd is capped so that {s['config']['control']['delay_margin_ticks']} ticks of command
delay cost at most {sv.get('phase_budget_rad', 0.0):g} rad at the crossover of the joints' fast (modes-free) inertia, which is what limits low
control rates: the largest budget of 0.75, 0.6, 0.5, 0.4, 0.3 rad for which the sampled loop (ZOH plant, tick law, delay
FIFO), linearized at rest on verify's corner plants (stiffness 0.8/1.2 x payload 0.5/1.5, half damping) with 0 and that
many ticks of delay, decays at least half as fast as each plant's own modes with the joints clamped. Payload transfer: each tick the integrators' component along the payload regressor Y = du_ff/dm_p moves into a
payload estimate (gain {sv.get('payload_transfer_gain', 0.0):.3g} kg/(N m)² per tick, bound ±{sv.get('payload_limit_kg', 0.0):.3g} kg) whose torque
m·Y follows the pose, so a wrong payload does not leave the integrator lagging the changing gravity torque along the
move. Under this servo the first oscillatory mode is {s['natural_frequency_hz']['eigen']:.4g} Hz (linearized closed loop), the
frequency the natural motion's PSD should find. The residual figures include the encoders' quantization: the
velocity from differenced counts steps the torque by Kd·LSB/T whenever a joint crosses a count ({_d_over_p(s):.0f} times
the P term's Kp·LSB at this rate); that sets the residual left after arrival and scales with the LSB, while the
peak right at arrival is the same with exact sensing (benchmarks/bench_encoder_floor.py measures both).
{_counts_line(s)}

Alternatives measured and rejected (preset, robust loop): a first-order filter on the encoder velocity (cut-off
down to 0.1 of the rate) and an integrator dead band of 1–3 counts did not lower the residual (measured with
throwaway probes, not kept; at 10 Hz the filter cuts the residual 3x but computed torque's 7x); the servo's error
in counts, from a table of the encoders' rounding along the nominal motion added back in the C, holds only while
the C's arm follows the design's to a fraction of a count, and the q31 torque's own rounding moved it off within
50 ms (the C landed 22.9 dB above the design; a probe, not kept); feedforward from a nominal model state propagated on board (the exact law on the nominal flexible
model, benchmarks/bench_flexible_feedforward.py, at a matched move time) reaches 61 dB on the nominal plant only with
exact joint angles (27 dB with the preset's encoders), leaves 3-5x this structure's residual on every payload-mismatched
plant, and would run the 16-state model and the exact law (about 230,000 q31 instructions) per tick on the target; the harmonics through the uncut pseudo-inverse of the
sensitivity (rcond 1e-6) bought 2 dB on the model and 30x computed torque's residual at 1.5x payload, hence the
optimizer's cut (optimizer.rcond, 1e-2 for this structure); strain-rate damping from root strain gauges
([sensors] strain, benchmarks/bench_strain_damping.py): the gain the 2-tick delay margin allows (20 N m per strain/s)
costs 2.5 dB, larger ones diverge with the delay or lose the attenuation to the gauges' noise.
{_strain_line(ctl)}"""


def _d_over_p(s: dict) -> float:
    """Kd·LSB/T over Kp·LSB at joint 1: how much larger the D term's step per count is than the P term's."""
    sv, rate = s["control"]["servo"], s["control"]["rate_hz"]
    return sv["kd"][0] * rate / sv["kp"][0]


def _counts_line(s: dict) -> str:
    """The nominal residuals in counts of the base encoder at the controlled point."""
    lsb_m = s.get("encoder_count_at_tip_m")
    if not lsb_m:
        return ""
    ct = s["residual"]["computed_torque"]["peak_beam_deflection_m"]
    inv = s["residual"]["invariant"]["peak_beam_deflection_m"]
    return (f"One count of the base joint's encoder moves the controlled point by {lsb_m:.3g} m (path radius x LSB). On the "
            f"nominal plant computed torque's peak residual deflection is {ct / lsb_m:.2f} of those counts, the invariant "
            f"harmonics' {inv / lsb_m:.2f}: a dB figure below computed torque in this loop is a fraction of what the "
            f"joint encoders resolve at the tip, not of a visible vibration.")


def _strain_line(ctl: dict) -> str:
    st = ctl.get("strain")
    if not st:
        return ""
    return (f"\nThis design reads root strain gauges (offset {st['gauge_offset_m']:g} m, LSB {st['lsb']:g}, noise "
            f"{st['noise_rms']:g} RMS) with strain-rate gains {st['rate_gain'][0]:g} / {st['rate_gain'][1]:g} N m per "
            "strain/s in the design loop; invctl generate refuses it (the C reads encoders only).\n")


def report_markdown(res: DesignResult) -> str:
    s = res.summary
    nf, mv, zd = s["natural_frequency_hz"], s["move"], s["zero_dynamics"]
    rows = []
    for m, v in s["residual"].items():
        rows.append([METHOD_LABEL.get(m, m), f"{v['duration_s']:.4f}", f"{v['peak_beam_deflection_m']:.3e}",
                     f"{v['peak_torque_ripple_nm']:.3e}", f"{v['max_torque_nm']:.4f}", f"{v['max_abs_delta_p_rad']:.3e}",
                     f"{s['largest_torque_step_nm'][m]:.3e}"])
    rows_r = s["robustness"]
    cols = list(dict.fromkeys((r["stiffness_scale"], r.get("damping_scale", 1.0), r.get("delay_ticks", 0))
                              for r in rows_r if r["payload_scale"] == 1.0))
    methods = list(dict.fromkeys(r["method"] for r in rows_r))
    rob = []
    for m in methods:
        row = [METHOD_LABEL.get(m, m)]
        for k, c, d in cols:
            v = [r["peak_beam_deflection_m"] for r in rows_r
                 if r["method"] == m and r["payload_scale"] == 1.0 and
                 (r["stiffness_scale"], r.get("damping_scale", 1.0), r.get("delay_ticks", 0)) == (k, c, d)]
            row.append(f"{v[0]:.2e}" if v else "")
        rob.append(row)
    col_names = [f"k x {k:g}" + (f", damping x {c:g}" if c != 1.0 else "") + (f", delay {d}" if d else "") for k, c, d in cols]
    real = s["control"].get("structure") == "robust"
    if real:
        rob_intro = ("The same designs on plants that are not the model, each through the real loop: the nominal model's "
                     "feedforward and the joint PID on the plant's encoders, with the plant's stiffness, damping and "
                     "command delay. Peak residual deflection [m]:")
        rob_note = ("Every figure here is the loop that runs. Computed torque and the shapers use the same feedback, so the "
                    "comparison is fair.")
    else:
        rob_intro = ("The same designs on plants whose link stiffness is scaled, with **ideal output tracking**: the law is "
                     "built on each plant's own model, so the controlled point follows the designed p(t) exactly and only "
                     "the perturbed plant's zero dynamics respond. This is not the loop that would run. Peak residual "
                     "deflection [m]:")
        rob_note = ("The exact law built on the nominal model and applied to a plant of different stiffness is not robust: it "
                    "feeds the measured modal coordinates back through the model's elastic forces. In the sampled loop on the "
                    "preset, a 1 % stiffer plant drags the joints off by more than 1e-2 rad within half a second "
                    "(tests/test_joint_servo.py), and the generated C faults. Use `control.structure = \"robust\"` for an arm "
                    "that is not its model.")
    pe = s["path_error"]
    harm = _table([[h["k"], f"{h['frequency_hz']:.4f}", h["periods"], h["basis"],
                    f"{max(abs(a) for a in h['amplitudes']):.4e}"] for h in s["harmonics"]],
                  ["k", "f [Hz]", "periods", "basis", "max |A| [rad/s²]"])
    return f"""# invctl design report: {s['preset']}

Generated by invctl {s['generator']['version']}. Figures are in this folder; numbers are in `design.json`.

## Natural motion (paper sec. 2.3, 3.3.1)
A {res.diagnostics['natural_move_s']:g} s move with the quintic `w_A` only, then hold; the residual vibration of the modal
coordinates{' (tip deflections, under the joint servo)' if s['control'].get('structure') == 'robust' else ''} gives, by Welch PSD with parabolic peak interpolation, **f_N = {nf['psd']:.5f} Hz**. The eigenfrequency of the
{"servoed arm's closed loop" if s['control'].get('structure') == 'robust' else 'zero dynamics'} linearized at the end configuration is {nf['eigen']:.5f} Hz (relative difference {nf['relative_difference']:.2e}).

![natural motion](natural_motion.png)

{structure_markdown(s)}
## Zero dynamics and the controlled point
Controlled point `y = R_rigid + lambda * elastic`, lambda = {zd['output_lambda']:g}. Largest real part of the zero dynamics'
eigenvalues along the path: {zd['max_real_part_along_path']:.4g} 1/s (stable). The zero dynamics stay stable up to
lambda = {zd['lambda_stability_limit']:.3f}; above it (towards the true endpoint, lambda = 1) they are unstable and the tool refuses the choice.
Zero-dynamics frequencies at the end: {', '.join(f'{f:.2f}' for f in zd['frequencies_hz_at_end'])} Hz.

| method | controlled point max error [m] | true endpoint max deviation from arc [m] | at start [m] | at end [m] |
|---|---|---|---|---|
""" + "\n".join(
        f"| {METHOD_LABEL.get(m, m)} | {v['controlled_point_max_error_m']:.2e} | {v['true_endpoint_max_deviation_m']:.3e} | "
        f"{v['true_endpoint_start_deviation_m']:.3e} | {v['true_endpoint_end_deviation_m']:.3e} |" for m, v in pe.items()
    ) + f"""

The true endpoint's deviation is the static gravity sag plus the dynamic deflection; `path.compensate_static_sag = true`
shifts the controlled path so that the true endpoint rests on the arc at both ends (static sag compensated here: {mv['static_sag_compensated']}).

![path error](path_error.png)

## Move and invariant control
Arc of {math.degrees(mv['arc_rad']):.1f} deg at radius {mv['radius_m']:.4f} m, move time T = {mv['duration_s']:.5f} s
(= {s['config']['move']['periods']}/f_N), integration step {mv['dt_s']:.3e} s aligned with every harmonic period boundary.
{base_markdown(mv)}{base_choice(s.get("base_check"))}

{harm}

Invariance: |p(T) - p_A(T)| = {s['invariance_error']['p_end']:.2e} rad, |pdot(T) - pdot_A(T)| = {s['invariance_error']['pdot_end']:.2e} rad/s.
The paper's Table 1 lists 24 amplitudes for k = 2.5, but 16 periods of f_N hold 40 periods of 2.5 f_N: invctl uses the
consistent count (one amplitude per full period of each harmonic).

![parameter](parameter.png)

Optimizer ({s['optimizer']['objective']}): {s['optimizer']['simulations']} simulations, {s['optimizer']['wall_s']:.2f} s, end-of-move
residual {s['optimizer']['initial_residual']:.3e} -> {s['optimizer']['final_residual']:.3e}.

![torques](torques.png)

## Residual vibration: invariant control against computed torque and input shaping
Attenuation over computed torque: **{s['attenuation_db']:.1f} dB**; torque change during the move {100 * s['torque_change_ratio']:.2f} % of the
computed-torque peak (paper: within 5 %).

{_table(rows, ['method', 'duration [s]', 'peak residual deflection [m]', 'peak torque ripple [N m]', 'max torque [N m]', 'max |Δp| [rad]', 'largest torque step per ms [N m]'])}

Residual figures are over the {s['config']['move']['hold_s']:g} s after each method's arrival, relative to the static deflection at the end.

![residual](residual.png)

## Robustness
{rob_intro}

{_table(rob, ['method'] + col_names)}

{rob_note}

![robustness](robustness.png)
"""


def write_design(res: DesignResult, out: Path) -> None:
    """Write design.json, report.md and the figures into the (new, empty) directory ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "design.json").write_text(json.dumps(res.to_json(), indent=2, allow_nan=False) + "\n")
    jobs = [(fn, out / name) for name, fn in FIGURES.items()]
    if "robust" in res.summary:
        jobs.append((_fig_robust, out / "robust.png"))
    render_figures(jobs, res, cost=lambda j: FIGURE_COST.get(j[1].name, 1.0))
    text = report_markdown(res)
    if "robust" in res.summary:
        text += robust_markdown(res)
    (out / "report.md").write_text(text)


def _bandwidth_choice(s: dict) -> str:
    """How the servo's bandwidth was chosen (design.json servo_check), as a clause of the report."""
    sc = s.get("servo_check")
    if not sc:
        return ""
    dropped = [f"{d['bandwidth_hz']:g} Hz ({d['corner_end_error_m']:.2g} m)" if "corner_end_error_m" in d
               else f"{d['bandwidth_hz']:g} Hz (servo refused)" for d in sc["dropped"]]
    how = "chosen by the design" if sc["automatic"] else "as configured"
    verdict = "within" if sc["within_bound"] else "OUTSIDE"
    text = (f" ({how}: on verify's corner plants, stiffness 0.8/1.2 x payload 0.5/1.5 with half damping and the delay "
            f"margin, the nominal harmonics leave the controlled point {sc['worst_final_position_error_m']:.2g} m from "
            f"the path's end from 1 s after arrival on, {verdict} verify's {sc['end_error_bound_m']:g} m")
    return text + (f"; dropped: {', '.join(dropped)})" if dropped else ")")
