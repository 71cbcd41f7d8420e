"""``invctl verify`` of a robust design (control.structure = "robust"), and the closed loop of
either structure on a perturbed plant (``--plant``, the mismatch grid).

Robust verification: the generated C through cffi against the Python integer model of the same
IR (random envelope samples, every reference tick, every closed-loop step including the
integrator state), the torques against the float64 reference (the kernel's feedforward
``codegen.control.joint_servo.feedforward`` plus the PID of its joint_law), the closed loop (C on
``ZohPlant`` at the design's rate and substeps, encoder counts from the plant state) against the
design's residual, and the sanitizer build.
"""
from __future__ import annotations

import math
import time

import numpy as np

from codegen.common import cbuild
from codegen.model.arm import ArmModel
from codegen.control.sim import MODE_JOINT, Run, SimulationError, simulate
from codegen.model.statics import static_equilibrium
from codegen.motion.trajectory import Quintic, Reference

from codegen.ctrlgen import robust
from codegen.ctrlgen.encoders import encoder_lsb, measured_joint_angles_many, plant_encoder
from codegen.ctrlgen.generate import Controller
from codegen.ctrlgen.plant import ZohPlant
from codegen.ctrlgen.plants import END_ERROR_BOUND_M, SETTLE_S, PlantSpec, arm_params, grid
from codegen.ctrlgen.reference import eval_ref
from codegen.ctrlgen.verify import STATE_NAMES, CController, CControllers, build, loop_metrics, sanitizer_run

N_RANDOM = 10_000
FAULT = 3


class RobustCController(CController):
    """The generated robust C through cffi: sensors are two encoder counts."""

    #: law_batch: (n, len(robust.INPUTS)) inputs -> (n, len(robust.OUTPUTS)) outputs u0, u1, z0_next .. z4_next
    N_OUT = len(robust.OUTPUTS)

    def step(self, enc, tick: int | None = None):
        self.s.enc = [int(v) for v in enc]
        return self._step(tick)

    @property
    def z(self) -> tuple[int, ...]:
        return tuple(int(self.c.z[i]) for i in range(robust.N_Z))


def python_law(c: Controller, qi: dict[str, np.ndarray]):
    from codegen.fixedpoint import evaluate
    out, fl = evaluate.eval_int(c.program, c.formats, qi)
    return np.stack([out[k] for k in robust.OUTPUTS], axis=1), fl


# --- closed loop on a (perturbed) plant ------------------------------------------------------
def plant_arrangement(c: Controller, ps: PlantSpec) -> tuple[ArmModel, np.ndarray, np.ndarray, np.ndarray]:
    """The plant ``ps`` asks for: (model, parameter vector, static rest at the path's start and end).
    The nominal plant rests where the design says; a perturbed one where its own statics put it."""
    spec = c.spec
    model = ArmModel.get(*spec.n_modes)
    if ps.stiffness_scale == ps.payload_scale == ps.damping_scale == 1.0:
        pp, q0, q1 = spec.params, spec.q_start, spec.q_end
    else:
        pp = arm_params(spec).scaled(ps.stiffness_scale, ps.payload_scale, ps.damping_scale).vector()
        q0 = static_equilibrium(model, pp, spec.path.eval(0.0)[0], spec.q_start)[0]
        q1 = static_equilibrium(model, pp, spec.path.eval(spec.path.length)[0], spec.q_end)[0]
    return model, pp, q0, q1


def loop_ticks(c: Controller, ps: PlantSpec | None = None) -> int:
    hold = c.spec.hold_s if ps is None or ps.nominal else max(c.spec.hold_s, SETTLE_S + 0.5)
    return c.tables.move_ticks + int(math.ceil(hold * c.opts.rate_hz - 1e-9))


#: closed_loop controls: name -> call on the controller (the fault is a COMMAND fault, as the bus's STOP)
CONTROLS = {"start": lambda lib, c: lib.ivc_ctrl_start(c), "enable": lambda lib, c: lib.ivc_ctrl_enable(c),
            "fault": lambda lib, c: (lib.ivc_ctrl_fault(c, 3), 0)[1]}


#: the move-fault-ENABLE-move-back sequence: hold after the first move before the fault, FAULT before
#: ENABLE, hold before the move back [s] (closed_loop's and invctl hil --sequence's schedule)
SEQUENCE_HOLD_S, SEQUENCE_FAULT_S, SEQUENCE_ENABLED_S = 0.3, 0.05, 0.1


def sequence_ticks(move_ticks: int, rate_hz: float, start_tick: int = 0) -> dict[str, int]:
    """Ticks of the sequence's events: start, fault, enable, start_back."""
    at = {"start": start_tick}
    at["fault"] = at["start"] + move_ticks + int(round(SEQUENCE_HOLD_S * rate_hz))
    at["enable"] = at["fault"] + int(round(SEQUENCE_FAULT_S * rate_hz))
    at["start_back"] = at["enable"] + int(round(SEQUENCE_ENABLED_S * rate_hz))
    return at


def sequence_schedule(c: Controller, settle_s: float = 1.5) -> tuple[dict[int, list[str]], int, dict[str, int]]:
    """closed_loop controls of the sequence (sequence_ticks; the fault is a COMMAND fault); (controls,
    ticks, tick of each event).  The run ends ``settle_s`` after the move back."""
    at = sequence_ticks(c.tables.move_ticks, c.opts.rate_hz)
    ticks = at["start_back"] + c.tables.move_ticks + int(settle_s * c.opts.rate_hz)
    return {0: ["start"], at["fault"]: ["fault"], at["enable"]: ["enable"], at["start_back"]: ["start"]}, ticks, at


def max_tip_distance(model: ArmModel, params: np.ndarray, q_rows: np.ndarray, point: np.ndarray) -> float:
    """Largest distance of the rigid tip of configurations ``q_rows`` (..., n) from ``point`` [m]."""
    return max(float(np.linalg.norm(model.points(q, params)["rigid_tip"] - point)) for q in q_rows)


def closed_loop(c: Controller, lib_ffi, ps: PlantSpec, ticks: int | None = None,
                controls: dict[int, list[str]] | None = None) -> dict:
    """The C controller (either structure) on the plant ``ps``, ZOH at the design's rate, the
    design's RK4 substeps, commands through a FIFO of ``delay_ticks``.  ``controls`` (tick -> names
    of CONTROLS, called before that tick's step; their return codes in ``control_returns``)
    replaces the single START before tick 0."""
    return closed_loop_many(c, lib_ffi, [ps], [ticks] if ticks else None, controls)[0]


def closed_loop_many(c: Controller, lib_ffi, plants: list[PlantSpec], ticks: list[int] | None = None,
                     controls: dict[int, list[str]] | None = None) -> list[dict]:
    """:func:`closed_loop` on several plants at once: one controller instance per plant, all of
    them stepped in one C call per tick (``ivc_hook_step_many``) and all plants integrated in one
    batched kernel call.  Each plant's run is what it is alone: its own controller, command delay
    and encoder offset; the kernel's batch elements are independent and the sensor arithmetic is
    elementwise (tests/test_gen_robust.py compares with one plant at a time)."""
    ffi, lib = lib_ffi
    spec, rate = c.spec, c.opts.rate_hz
    arr = [plant_arrangement(c, ps) for ps in plants]
    model = arr[0][0]
    n, P = model.n, len(plants)
    plant = ZohPlant(model, np.stack([a[1] for a in arr]), rate, substeps=spec.substeps)
    ticks = list(ticks) if ticks else [loop_ticks(c, ps) for ps in plants]
    T = max(ticks)
    rob = c.structure == "robust"
    cc = CControllers(ffi, lib, P, rob, n)
    encoders = [plant_encoder(ps) for ps in plants]
    lsb_p = np.array([e[0] for e in encoders])
    offsets = np.stack([e[1] for e in encoders])
    delays = np.array([ps.delay_ticks for ps in plants])
    x = np.stack([np.concatenate([a[2], np.zeros(n)]) for a in arr])
    xs = np.full((P, T + 1, 2 * n), np.nan)
    xs[:, 0] = x
    width = 2 if rob else 2 * n
    raw_in = np.zeros((P, T, width), np.int64)
    z_before = np.zeros((P, T, robust.N_Z), np.int64)
    z_after = np.zeros((P, T, robust.N_Z), np.int64)
    u_c = np.zeros((P, T, 2), np.int64)
    states = np.zeros((P, T), np.int64)
    flags = np.zeros((P, T), np.int64)
    sq = None if rob else np.array(c.sensor_q)
    if controls is None:
        for i in range(P):
            assert lib.ivc_ctrl_start(cc.ptr(i)) == 0
    returns: list[list[tuple[int, str, int]]] = [[] for _ in plants]
    live = np.ones(P, bool)
    done = np.zeros(P, np.int64)
    lsb_c = encoder_lsb(spec.encoder_counts_per_rev) if rob else 0.0
    ticks_a = np.array(ticks)
    rows = np.arange(P)
    scale = 2.0 ** -c.q_torque
    for k in range(T):
        live &= k < ticks_a
        if not live.any():
            break
        for name in (controls or {}).get(k, ()):
            for i in np.flatnonzero(live):
                returns[i].append((k, name, int(CONTROLS[name](lib, cc.ptr(int(i))))))
        # the plants' encoders, every plant at once
        th = measured_joint_angles_many(x, lsb_p, offsets)
        if rob:
            raw = np.clip(np.floor(th / lsb_c + 0.5), -2**31, 2**31 - 1).astype(np.int64)
            z_before[:, k] = cc.z
            cc.enc[:] = raw
        else:
            xm = x.copy()
            xm[:, 0], xm[:, 1] = th[:, 0], th[:, 0] + th[:, 1]
            raw = np.clip(np.floor(xm * 2.0 ** sq + 0.5), -2**31, 2**31 - 1).astype(np.int64)
            cc.q[:], cc.qd[:] = raw[:, :n], raw[:, n:]
        cc.step(k)
        if rob:
            z_after[:, k] = cc.z
        raw_in[:, k], u_c[:, k], states[:, k], flags[:, k] = raw, cc.u, cc.state[:, 0], cc.flags[:, 0]
        # the command delay (the kernel's FIFO): tick k applies command k - delay, and before the
        # first command arrives the plant holds it
        u_apply = u_c[rows, np.maximum(k - delays, 0)] * scale
        x_next, ok = plant.step_many(x, u_apply)
        good = ok & np.all(np.isfinite(x_next), axis=1) & (np.max(np.abs(x_next[:, :2]), axis=1) <= 100)
        live &= good
        x[live] = x_next[live]
        xs[live, k + 1] = x_next[live]
        done[live] = k + 1
    runs = []
    for i, (ps, (_, pp, q0, q1)) in enumerate(zip(plants, arr)):
        d = int(done[i])
        diverged = d < ticks[i]
        runs.append({"t": np.arange(d + 1) / rate, "x": xs[i, : d + 1], "raw": raw_in[i, :d], "u": u_c[i, :d],
                     "states": states[i, :d], "flags": flags[i, :d], "z_before": z_before[i, :d],
                     "z_after": z_after[i, :d], "diverged": bool(diverged), "q_end_static": q1,
                     "q_start_static": q0, "model": model, "plant_params": pp, "control_returns": returns[i]})
    return runs


def plant_metrics(c: Controller, run: dict) -> dict:
    """Peak beam deflection after the move (against the plant's static deflection at the end),
    max path error of the controlled point, final rigid-endpoint error after SETTLE_S."""
    spec = c.spec
    model = run["model"]
    n = model.n
    t, x = run["t"], run["x"]
    T = c.tables.move_ticks / c.opts.rate_hz
    p = np.array(spec.reference.eval(np.minimum(t, spec.duration))[0])
    P = spec.path.eval(p)[0]
    pp = run["plant_params"]
    y = model.output_many(x[::4, :n], pp)
    after = t >= T
    settled = t >= T + SETTLE_S
    end = spec.path.eval(spec.path.length)[0]
    rigid = model.points_many(x[settled, :n], pp)["rigid_tip"]
    fin = float(np.max(np.linalg.norm(rigid - end, axis=1))) if len(rigid) else math.inf
    dev = model.residual_deflection_m(x[after, :n], run["q_end_static"], pp)
    peak = float(np.max(dev)) if after.any() else math.inf
    # not growing: the deflection envelope of the last 0.5 s is no larger than that of the first
    # 0.5 s after arrival (plus a quantization floor)
    w = int(0.5 * c.opts.rate_hz)
    stable = (not run["diverged"]) and len(dev) > 2 * w and \
        float(np.max(dev[-w:])) <= float(np.max(dev[:w])) + 1e-6
    return {"peak_beam_deflection_m": peak if not run["diverged"] else math.inf,
            "max_path_error_m": float(np.max(np.linalg.norm(y - P[::4], axis=1))),
            "final_position_error_m": fin if not run["diverged"] else math.inf,
            "stable": bool(stable)}


def plant_result(c: Controller, lib_ffi, ps: PlantSpec, run: dict | None = None) -> dict:
    """The verdict on plant ``ps`` from its closed loop (``run``: from :func:`closed_loop_many`)."""
    run = run if run is not None else closed_loop(c, lib_ffi, ps)
    m = plant_metrics(c, run)
    faulted = bool(np.any(run["states"] == FAULT))
    sat = bool(np.any(run["flags"] != 0))
    first_fault = int(np.argmax(run["states"] == FAULT)) if faulted else None
    ok = (not faulted) and (not sat) and (not run["diverged"]) and m["final_position_error_m"] <= END_ERROR_BOUND_M
    return {**ps.to_dict(), **m, "faulted": faulted, "saturation_flag": sat, "diverged": run["diverged"],
            "first_fault_tick": first_fault, "ticks": len(run["u"]), "ok": bool(ok)}


def computed_torque_peaks(c: Controller, plants: list[PlantSpec]) -> list[float | None]:
    """The kernel's float robust loop with the quintic-only reference on each plant, one batch."""
    if c.structure != "robust":
        return [None] * len(plants)
    spec = c.spec
    sub, rate = spec.substeps, c.opts.rate_hz
    runs, ends = [], []
    ref = Reference(Quintic(spec.path.length, spec.duration))
    lsb_c = encoder_lsb(spec.encoder_counts_per_rev)
    model = None
    for ps in plants:
        model, pp, q0, q1 = plant_arrangement(c, ps)
        lsb = encoder_lsb(ps.encoder_counts_per_rev) if ps.encoder_counts_per_rev else lsb_c
        runs.append(Run(pp, spec.params, spec.path, ref, np.concatenate([q0, np.zeros(model.n)]), spec.gains,
                        MODE_JOINT, spec.servo.block(lsb, ps.delay_ticks)))
        ends.append((pp, q1))
    ticks = max(loop_ticks(c, ps) for ps in plants)
    try:
        res = simulate(model, runs, 1.0 / rate / sub, ticks * sub, decimate=sub, ctrl_substeps=sub)
    except SimulationError:
        return [None] * len(plants)
    after = res.t >= c.tables.move_ticks / rate
    out = []
    for i, (pp, q1) in enumerate(ends):
        out.append(model.peak_residual_deflection_m(res.x[i, after, :model.n], q1, pp))
    return out


def mismatch_grid(c: Controller, lib_ffi, say=lambda s: None, full: bool = False,
                  runs: list[dict] | None = None, runs_s: float = 0.0) -> tuple[list[dict], dict]:
    """The mismatch grid's rows and summary; ``runs``: the C closed loops of ``grid(full)`` when the
    caller already has them (verify runs the nominal plant inside the grid's batch), which took
    ``runs_s`` seconds: the summary's ``seconds`` counts them."""
    plants = grid(full=full)
    say(f"mismatch grid: {len(plants)} plants (C closed loop each; computed-torque float loops in one batch)")
    t0 = time.perf_counter()
    ct = computed_torque_peaks(c, plants)
    rows = []
    runs = runs if runs is not None else closed_loop_many(c, lib_ffi, plants)
    for ps, ctp, run in zip(plants, ct, runs):
        r = plant_result(c, lib_ffi, ps, run)
        rows.append({"stiffness_scale": ps.stiffness_scale, "payload_scale": ps.payload_scale,
                     "damping_scale": ps.damping_scale, "delay_ticks": ps.delay_ticks, "stable": r["stable"],
                     "faulted": r["faulted"], "peak_beam_deflection_m": r["peak_beam_deflection_m"],
                     "computed_torque_peak_beam_deflection_m": ctp,
                     "final_position_error_m": r["final_position_error_m"], "max_path_error_m": r["max_path_error_m"]})
    worst = max(r["final_position_error_m"] for r in rows)
    summary = {"plants": len(rows), "full_product": full, "all_stable": all(r["stable"] for r in rows),
               "none_faulted": not any(r["faulted"] for r in rows),
               "worst_final_position_error_m": worst, "end_error_bound_m": END_ERROR_BOUND_M,
               "end_error_within_bound": worst <= END_ERROR_BOUND_M, "seconds": time.perf_counter() - t0 + runs_s}
    return rows, summary


# --- the verification of a robust controller ---------------------------------------------------
def loop_inputs(c: Controller, run: dict) -> dict[str, np.ndarray]:
    """Integer law inputs of every closed-loop step as the C state machine forms them."""
    ticks = len(run["u"])
    raw = run["raw"]
    prev = np.concatenate([raw[:1], raw[:-1]])
    pr = eval_ref(c.tables, np.minimum(np.arange(ticks), c.tables.move_ticks))
    return {"enc0": raw[:, 0], "enc1": raw[:, 1], "enc_prev0": prev[:, 0], "enc_prev1": prev[:, 1],
            **{f"z{i}": run["z_before"][:, i] for i in range(robust.N_Z)}, "p": pr[0], "pd": pr[1], "pdd": pr[2]}


SANITIZER_SCRIPT = """
import json, numpy as np
from codegen.common.cbuild import build_module
from codegen.ctrlgen.verify import PREAMBLE
from codegen.ctrlgen.verify_robust import RobustCController
ffi, lib = build_module(json.load(open({src!r})), open({cdef!r}).read(), sanitize=True, preamble=PREAMBLE)
d = np.load({vec!r})
cc = RobustCController(ffi, lib)
x = d["x"]
x = np.concatenate([x, np.full_like(x[:50], 2**31 - 1), np.full_like(x[:50], -2**31)])
u, fl = cc.law_batch(x)
r, rf = cc.ref_batch(np.concatenate([d["k"], [0xFFFFFFFF, 2**20]]).astype(np.uint32))
cc.lib.ivc_ctrl_start(cc.c)
for i in range(200):
    cc.step(x[i, :2])
cc.step([2**31 - 1, 0])
print("sanitized ok", len(x), int((fl != 0).sum()))
"""


def verify(c: Controller, files: dict[str, str], say=lambda s: None, sanitize: bool = True,
           mismatch: bool = True) -> dict:
    from codegen.fixedpoint import evaluate
    t_start = time.perf_counter()
    spec = c.spec
    lib_ffi = build(files)
    ffi, lib = lib_ffi
    cc = RobustCController(ffi, lib)
    say("bit-exact: reference at every tick of the move")
    k = np.arange(c.tables.move_ticks + 1)
    r_c, rf_c = cc.ref_batch(k)
    r_py = eval_ref(c.tables, k)
    ref_mis = int(np.sum(np.any(r_c != np.stack(r_py[:3], axis=1), axis=1) | (rf_c != r_py[3])))
    say(f"bit-exact: law on {N_RANDOM} random envelope states")
    smp = robust.samples(spec, c.tables, c.nominal_x, N_RANDOM, seed=2)
    qi = evaluate.quantize_inputs(c.program, c.formats, smp)
    X = np.stack([qi[nm] for nm in robust.INPUTS], axis=1)
    u_c, f_c = cc.law_batch(X)
    u_py, f_py = python_law(c, qi)
    rnd_mis = int(np.sum(np.any(u_c != u_py, axis=1) | (f_c != f_py)))
    say("accuracy: against the float64 reference (kernel feedforward + PID)")
    ref = robust.float_law(spec, c.opts.rate_hz, smp)
    err = np.abs(u_c[:, :2] * 2.0 ** -c.q_torque - ref[:, :2])
    z_err = np.abs(u_c[:, 2:4] * 2.0 ** -c.q_integrator - ref[:, 2:4])
    m_err = np.abs(u_c[:, 4] * 2.0 ** -c.q_payload - ref[:, 4])
    u_range = float(np.max(np.abs(ref[:, :2])))
    say(f"closed loop: C controller on the ZOH plant at {c.opts.rate_hz:g} Hz (move + {spec.hold_s:g} s hold)"
        + (", the nominal plant in the mismatch grid's batch" if mismatch else ""))
    nominal = PlantSpec()
    if mismatch:
        # the grid holds the nominal plant: one batch gives both (a plant's run is the same in a batch)
        plants = grid()
        t_grid = time.perf_counter()
        grid_runs = closed_loop_many(c, lib_ffi, plants)
        grid_s = time.perf_counter() - t_grid
        run_c = grid_runs[plants.index(nominal)]
    else:
        run_c = closed_loop(c, lib_ffi, nominal)
    u_loop, fl_loop = python_law(c, loop_inputs(c, run_c))
    run_ok = run_c["states"] != FAULT
    loop_out = np.concatenate([run_c["u"], run_c["z_after"]], axis=1)
    loop_mis = int(np.sum((np.any(u_loop != loop_out, axis=1) | (fl_loop != run_c["flags"])) & run_ok))
    m_c = loop_metrics(c, run_c)
    m_f = loop_metrics(c, {"t": c.nominal_t, "x": c.nominal_x})
    pm = plant_metrics(c, run_c)
    design_peak = spec.design_peak_beam_deflection_m
    db = 20 * math.log10(max(m_c["peak_beam_deflection_m"], 1e-300) / max(design_peak, 1e-300))
    db_f = 20 * math.log10(max(m_c["peak_beam_deflection_m"], 1e-300) / max(m_f["peak_beam_deflection_m"], 1e-300))
    states = {STATE_NAMES[s]: int(np.sum(run_c["states"] == s)) for s in range(4)}
    result = {
        "structure": "robust", "numeric": c.opts.numeric, "rate_hz": c.opts.rate_hz, "design_sha256": spec.design_hash,
        "random_states": N_RANDOM, "move_ticks": c.tables.move_ticks,
        "bit_exact_mismatches": (rnd_mis + ref_mis + loop_mis) if c.opts.numeric == "q31" else None,
        "bit_exact_detail": {"random_law": rnd_mis, "reference_ticks": ref_mis, "closed_loop_ticks": loop_mis,
                             "closed_loop_steps_compared": int(np.sum(run_ok))},
        "saturated_random_states": int(np.sum(f_c != 0)),
        "max_abs_error_nm": float(np.max(err)), "max_rel_error": float(np.max(err) / u_range),
        "max_abs_integrator_error_nm": float(np.max(z_err)),
        "max_abs_payload_estimate_error_kg": float(np.max(m_err)),
        "torque_range_nm": u_range,
        "closed_loop": {**m_c, "design_peak_beam_deflection_m": design_peak, "deflection_vs_design_db": db,
                        "float_sampled_loop": m_f, "deflection_vs_float_loop_db": db_f, "states": states,
                        "final_position_error_m": pm["final_position_error_m"],
                        "hold_s": spec.hold_s, "ticks": len(run_c["u"]), "plant_substeps": spec.substeps,
                        "encoder_counts_per_rev": spec.encoder_counts_per_rev},
    }
    if sanitize:
        say("sanitizer build (-fsanitize=undefined,address) over the same vectors")
        result["sanitizer"] = sanitizer_run(files, X[:2000].astype(np.int64), k, SANITIZER_SCRIPT)
    checks = {
        # the servo tracks the joints, not the controlled point: its path error is the design's
        # own float loop's, so the C loop is held to that within 10 %
        "closed_loop_path_error_within_10pct_of_float_loop":
            m_c["max_path_error_m"] <= 1.1 * m_f["max_path_error_m"] + 1e-6,
        "closed_loop_deflection_within_3db_of_design": db <= 3.0,
        "in_envelope_no_saturation": result["saturated_random_states"] == 0,
        "state_machine_reached_hold": states["HOLD"] > 0 and states["FAULT"] == 0,
    }
    if c.opts.numeric == "q31":
        checks["bit_exact"] = result["bit_exact_mismatches"] == 0
        checks["torque_error_below_1e-4_of_range"] = result["max_rel_error"] < 1e-4
    if mismatch:
        rows, summary = mismatch_grid(c, lib_ffi, say, runs=grid_runs, runs_s=grid_s)
        result["mismatch"] = rows
        result["mismatch_summary"] = summary
        checks["mismatch_all_stable"] = summary["all_stable"]
        checks["mismatch_none_faulted"] = summary["none_faulted"]
        checks["mismatch_end_error_below_bound"] = summary["end_error_within_bound"]
    result["compiled_with"] = list(cbuild.STRICT_CFLAGS)   # the build raises on any warning
    result["checks"] = checks
    result["ok"] = all(checks.values())
    result["seconds"] = time.perf_counter() - t_start
    return result
