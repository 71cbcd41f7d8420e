"""The offline design pipeline: model -> path and move -> natural motion -> invariant harmonics -> evaluation.

``design(config)`` returns a :class:`DesignResult` (serializable to design.json); nothing here writes
files (see :mod:`codegen.report.design_report` and the CLI). The pieces it runs live below it:
:mod:`codegen.design.problem` (the design problem, its plants and metrics), :mod:`codegen.design.robust`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from codegen import __version__
from codegen.design.config import DesignConfig
from codegen.design.optimize import OptimizerResult
from codegen.control.arrival import END_ERROR_BOUND_M
from codegen.design.problem import (DesignError, JOINT_BANDWIDTHS_HZ, STABILITY_CORNERS, MethodRun, Problem,
                                    Progress, strain_record, computed_torque_reference, configured_plant,
                                    lambda_stability_limit, metrics, optimize_harmonics, optimizer_rcond, path_errors,
                                    prepare, run_methods, shaped_reference)
from codegen.common.tasks import TaskPool
from codegen.design.robust import robust_design, robust_summary
from codegen.design.artifact import ControlRecord, DesignArtifact, MoveRecord, TorqueEnvelope
from codegen.motion.trajectory import Reference


@dataclass
class DesignResult:
    """The design and its evaluation; ``to_json()`` is design.json."""

    problem: Problem
    reference: Reference
    optimizer: OptimizerResult
    diagnostics: dict
    runs: list[MethodRun]
    artifact: DesignArtifact
    summary: dict               # artifact.to_json(), once
    timings: dict = field(default_factory=dict)

    def run(self, method: str, plant_label: str = "nominal") -> MethodRun:
        for r in self.runs:
            if r.name == method and r.plant.label == plant_label:
                return r
        raise KeyError((method, plant_label))

    def to_json(self) -> dict:
        return self.summary


def corner_end_errors(problem: Problem, reference: Reference) -> list[dict]:
    """``reference`` in the real loop on verify's corner plants (stiffness 0.8/1.2 x payload 0.5/1.5, half
    damping, the servo's delay margin): the controlled point's largest distance from the path's end from
    SETTLE_S after arrival on, the figure verify's mismatch grid bounds by END_ERROR_BOUND_M. One batch, on
    the sensitivity runs' grid (optimizer.sensitivity_dt_s): errors near the bound are the design grid's to
    0.1 % there (preset and two other configs; below 1e-6 m they differ at the encoder floor), at 30-60 %
    of its cost."""
    cfg = problem.config
    pr = problem.coarse(cfg.optimizer.sensitivity_dt_s)
    d = cfg.control.delay_margin_ticks
    plants = [problem.plant(k, m, c, d) for k, m, c in STABILITY_CORNERS]
    hold = cfg.move.hold_s
    return [{"stiffness_scale": r.plant.stiffness_scale, "payload_scale": r.plant.payload_scale,
             "damping_scale": r.plant.damping_scale, "delay_ticks": r.plant.delay_ticks,
             "final_position_error_m": metrics(pr, r, hold)["final_position_error_m"]}
            for r in run_methods(pr, {"invariant": reference}, plants, hold)]


def design(cfg: DesignConfig, progress: Progress | None = None, pool: TaskPool | None = None) -> DesignResult:
    """Run the whole offline design on ``cfg``; ``pool``: an open TaskPool the robust design's plant
    batches run on (None: here).

    Robust structure: the nominal harmonics run on verify's corner plants (:func:`corner_end_errors`)
    before anything else uses them. With ``control.joint_bandwidth_hz = 0`` a bandwidth whose corners
    end farther than END_ERROR_BOUND_M from the path is dropped and the design starts again at the
    next lower one of JOINT_BANDWIDTHS_HZ; where none is within the bound it ends on the one that came
    closest, with a warning. An explicit bandwidth is kept and its excess reported. design.json
    ``servo_check`` records the choice."""
    return _design(cfg, progress, pool, (), None, {})


def _design(cfg: DesignConfig, progress: Progress | None, pool: TaskPool | None, _tried: tuple[dict, ...],
            _only_hz: float | None, _dropped: dict) -> DesignResult:
    """:func:`design` with the bandwidths dropped so far (``_tried``; ``_dropped``: their problem, harmonics
    and corner check by bandwidth) or, at the end of the automatic search, the one bandwidth to take
    (``_only_hz``, one of ``_dropped``: taken as it was, not recomputed)."""
    say = progress or (lambda s: None)
    auto = cfg.control.joint_bandwidth_hz == 0
    if _only_hz is not None:
        problem, diag, configured, ref_inv, opt, corners, timings = _dropped[_only_hz]
        trials = ()                # the ones refused above it are in _tried already
    else:
        timings = {}
        t = time.perf_counter()
        below = _tried[-1]["bandwidth_hz"] if _tried else math.inf
        try:
            problem, diag = prepare(cfg, say, tuple(b for b in JOINT_BANDWIDTHS_HZ if b < below))
        except DesignError:
            checked = [d for d in _tried if "corner_end_error_m" in d]
            if not (auto and checked):
                raise
            # no lower bandwidth builds: end on the closest one tried
            best = min(checked, key=lambda d: d["corner_end_error_m"])
            return _design(cfg, progress, pool, _tried, best["bandwidth_hz"], _dropped)
        configured = configured_plant(problem)     # before any long work: a bad [plant] fails fast
        timings["model_and_natural_motion_s"] = time.perf_counter() - t

        t = time.perf_counter()
        say(f"invariant control: optimizing {sum(diag['period_counts'])} amplitudes ({cfg.optimizer.objective})")
        ref_inv, opt = optimize_harmonics(problem, say)
        timings["optimizer_s"] = time.perf_counter() - t
        corners = None
        if problem.servo is not None:
            t = time.perf_counter()
            corners = corner_end_errors(problem, ref_inv)
            timings["servo_check_s"] = time.perf_counter() - t
        trials = tuple(diag["bandwidth_trials"])

    servo_check = None
    if problem.servo is not None:
        bw = problem.servo.bandwidth_hz
        worst = max(c["final_position_error_m"] for c in corners)
        tried = tuple(d for d in _tried if d["bandwidth_hz"] != bw) + trials
        if worst > END_ERROR_BOUND_M:
            msg = (f"control.joint_bandwidth_hz = {bw:g} Hz: on verify's corner plants the controlled point is still "
                   f"{worst:.3g} m from the path's end 1 s after arrival (bound {END_ERROR_BOUND_M:g} m)")
            if auto and _only_hz is None:
                say(msg + "; trying a lower bandwidth")
                _dropped[bw] = (problem, diag, configured, ref_inv, opt, corners, timings)
                return _design(cfg, progress, pool, tried + ({"bandwidth_hz": bw, "corner_end_error_m": worst},), None,
                               _dropped)
            say("warning: " + msg + ("; no automatic bandwidth is within it, this one came closest" if auto else "")
                + "; invctl verify's end-error check will fail" + ("" if auto else " (0 chooses the bandwidth)"))
        servo_check = {"bandwidth_hz": bw, "automatic": auto, "dropped": sorted(tried, key=lambda d: -d["bandwidth_hz"]),
                       "corners": corners, "worst_final_position_error_m": worst,
                       "end_error_bound_m": END_ERROR_BOUND_M, "within_bound": worst <= END_ERROR_BOUND_M}

    rob = None
    if cfg.robust.enabled:
        t = time.perf_counter()
        rob = robust_design(problem, cfg.robust, say, pool, nominal=opt)
        timings["robust_s"] = time.perf_counter() - t

    t = time.perf_counter()
    say("evaluating computed torque, invariant and input-shaping baselines, and the robustness sweep")
    refs = {"computed_torque": computed_torque_reference(problem, ref_inv), "invariant": ref_inv}
    shapers = list(cfg.evaluation.shapers)
    if rob is not None:
        refs["robust"] = rob.reference
        shapers += [s for s in ("zvd", "ei") if s not in shapers]   # the robust baselines to beat
    for s in shapers:
        refs[s] = shaped_reference(problem, s)
    plants = [problem.nominal] + [problem.plant(k) for k in cfg.evaluation.stiffness_scales]
    if problem.servo is not None:
        plants += [problem.plant(damping=c) for c in cfg.evaluation.damping_scales]
        plants += [problem.plant(delay_ticks=int(d)) for d in cfg.evaluation.delay_ticks]
    if configured is not problem.nominal:
        plants.append(configured)
    if rob is not None:
        seen = {(p.stiffness_scale, p.payload_scale) for p in plants}
        for k in cfg.robust.sweep_stiffness_scales:
            for m in cfg.robust.sweep_payload_scales:
                if (k, m) not in seen:
                    seen.add((k, m))
                    plants.append(problem.plant(k, m))
    runs = run_methods(problem, refs, plants, cfg.move.hold_s)
    timings["evaluation_s"] = time.perf_counter() - t

    nominal = {r.name: r for r in runs if r.plant is problem.nominal}
    residual = {name: metrics(problem, r, cfg.move.hold_s) for name, r in nominal.items()}
    ct, inv = nominal["computed_torque"], nominal["invariant"]
    move = ct.t <= problem.duration + 1e-12
    du = np.max(np.abs(inv.u[move] - ct.u[move]))
    torque_change = float(du / np.max(np.abs(ct.u[move])))
    att = 20 * math.log10(residual["computed_torque"]["peak_beam_deflection_m"] / max(residual["invariant"]["peak_beam_deflection_m"], 1e-300))
    base_check = diag.get("base_check")
    if base_check is not None:
        base_check = {**base_check, "within_bound": torque_change <= base_check["max_torque_change"]}
        if not base_check["within_bound"]:
            say(f"warning: harmonics.base_degree = 0 took the degree-{base_check['degree']} base, and the design "
                f"still changes the torque by {100 * torque_change:.2f} % (harmonics.max_torque_change "
                f"{100 * base_check['max_torque_change']:g} %)")

    # invariance: p(T), pdot(T) with and without w_I
    pT = ref_inv.eval(np.array([problem.duration]))
    pA = problem.base().eval(np.array([problem.duration]))
    inv_err = {"p_end": float(abs(pT[0][0] - pA[0][0])), "pdot_end": float(abs(pT[1][0] - pA[1][0]))}
    errs = {name: path_errors(problem, r, stride=4) for name, r in nominal.items()}
    robustness = [
        {"stiffness_scale": r.plant.stiffness_scale, "payload_scale": r.plant.payload_scale,
         "damping_scale": r.plant.damping_scale, "delay_ticks": r.plant.delay_ticks, "method": r.name,
         "loop": "real" if problem.servo is not None else "ideal_output_tracking",
         "configured_plant": r.plant is configured and configured is not problem.nominal,
         "peak_beam_deflection_m": metrics(problem, r, cfg.move.hold_s)["peak_beam_deflection_m"]}
        for r in runs
    ]
    largest_step = {}
    for name, r in nominal.items():
        largest_step[name] = float(np.max(np.abs(np.diff(r.u, axis=0))))
    # per joint, over every method on every evaluated plant: what the generated controller's torque
    # limits are derived from (invctl generate --torque-limit)
    envelope = np.max([np.max(np.abs(r.u), axis=0) for r in runs], axis=0)
    zd = diag["zero_dynamics_end"]
    evaluation = {
        "zero_dynamics": {
            "output_lambda": problem.arm.output_lambda,
            "max_real_part_along_path": max(v for _, v in diag["zero_dynamics_path"]),
            "frequencies_hz_at_end": [float(f) for f in zd.frequencies_hz()],
            "damping_ratio_first_mode": diag["zeta"],
            "lambda_stability_limit": lambda_stability_limit(problem.model, problem.arm, problem.arc, cfg.path.elbow_sign),
        },
        "invariance_error": inv_err,
        "residual": residual,
        "attenuation_db": att,
        "torque_change_ratio": torque_change,
        "largest_torque_step_nm": largest_step,
        "path_error": {k: {a: b for a, b in v.items() if not a.startswith("_")} for k, v in errs.items()},
        "robustness": robustness,
        "optimizer": {"objective": cfg.optimizer.objective, "rcond": optimizer_rcond(problem), "wall_s": opt.wall_s, "simulations": opt.simulations,
                      # the grid of the finite-difference runs (the design's where no coarser one applies)
                      "sensitivity_dt_s": problem.coarse(cfg.optimizer.sensitivity_dt_s).dt, "design_dt_s": problem.dt,
                      # the periods whose sensitivity was measured, from the end backwards (the others stay
                      # zero); memory_tol 0 where every one was
                      "memory_tol": cfg.optimizer.memory_tol if opt.active is not None else 0.0,
                      "measured_amplitudes": int(opt.active.sum()) if opt.active is not None else len(ref_inv.amplitude_vector()),
                      "iterations": opt.iterations, "initial_residual": opt.initial_residual_norm,
                      "final_residual": opt.residual_norm, "history": opt.history},
    }
    if servo_check is not None:
        evaluation["servo_check"] = servo_check
    if base_check is not None:
        evaluation["base_check"] = base_check
    if problem.servo is not None:
        # what the residual figures mean against the sensing: one count of the base joint's encoder moves
        # the controlled point by the arc's radius times the LSB
        evaluation["encoder_count_at_tip_m"] = problem.arc.radius * 2 * math.pi / cfg.sensors.encoder_counts_per_rev
    if rob is not None:
        t = time.perf_counter()
        say("robust: verifying on the screening grid at the design step")
        evaluation["robust"] = robust_summary(problem, rob, runs)
        timings["robust_verification_s"] = time.perf_counter() - t
    servo = problem.servo
    artifact = DesignArtifact(
        generator_version=__version__, preset=cfg.name, config=cfg, arm=problem.arm,
        param_vector=tuple(float(v) for v in problem.params),
        q_start=tuple(float(v) for v in problem.nominal.q_start), q_end=tuple(float(v) for v in problem.nominal.q_end),
        u_end_nm=(float(problem.nominal.u_end[0]), float(problem.nominal.u_end[1])),
        move=MoveRecord(problem.path, problem.duration, problem.dt, problem.n_move, cfg.path.compensate_static_sag,
                        problem.base().shaper, problem.config.harmonics.base_degree),
        control=ControlRecord(problem.structure, servo, cfg.sensors.encoder_counts_per_rev if servo is not None else None,
                              strain_record(problem), problem.gains[0], problem.gains[1], cfg.move.control_rate_hz,
                              problem.ctrl_substeps),
        f_psd_hz=diag["f_psd"], f_eigen_hz=diag["f_eigen"], harmonics=tuple(ref_inv.harmonics),
        torque_envelope=TorqueEnvelope((float(envelope[0]), float(envelope[1])), len(runs), len({id(r.plant) for r in runs})),
        robust_harmonics=tuple(rob.reference.harmonics) if rob is not None else None,
        evaluation=evaluation)
    diag["path_errors"] = errs
    return DesignResult(problem, ref_inv, opt, diag, runs, artifact, artifact.to_json(), timings)
