"""``invctl verify``: build the generated C (strict, and sanitized), compare with the Python
integer model and the float64 sampled law, run the closed loop on the plant at the design's
control rate; write verify.json.

The float reference of the closed loop is the design's own sampled loop (the simulation
kernel's law at the mid-tick prediction, ZOH, same RK4 grid), i.e. what the harmonics were
optimized against; design.json's residual.invariant.peak_beam_deflection_m is its figure.
"""
from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from codegen.common import cbuild
from codegen.common.resources import repo_root
from codegen.control.law import law_eq28
from codegen.fixedpoint import evaluate
from codegen.model.arm import ArmModel

from codegen.ctrlgen import envelope
from codegen.ctrlgen.emit import HOST_SOURCES, cdef_text
from codegen.ctrlgen.generate import Controller
from codegen.ctrlgen.law import predict_float
from codegen.ctrlgen.plant import ZohPlant
from codegen.ctrlgen.reference import eval_ref

N_RANDOM = 10_000
PREAMBLE = '#include "ivc_ctrl.h"\n#include "ivc_hooks.h"'
STATE_NAMES = ("IDLE", "MOVE", "HOLD", "FAULT")


def host_sources(files: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in files.items() if k.endswith(".h") or k in HOST_SOURCES}


def build(files: dict[str, str], sanitize: bool = False):
    built = cbuild.compile_module(host_sources(files), cdef_text(files), sanitize=sanitize, preamble=PREAMBLE)
    return built if sanitize else cbuild.load_module(built)


class CController:
    """The generated C through cffi."""

    def __init__(self, ffi, lib):
        self.ffi, self.lib = ffi, lib
        self.c = ffi.new("ivc_ctrl_t *")
        self.s = ffi.new("ivc_sensors_t *")
        self.o = ffi.new("ivc_command_t *")
        lib.ivc_ctrl_init(self.c)
        self.tick = 0

    #: outputs of the law per sample in ivc_hook_law_batch (u0, u1)
    N_OUT = 2

    def step(self, q_raw, qd_raw, tick: int | None = None):
        self.s.q = [int(v) for v in q_raw]
        self.s.qd = [int(v) for v in qd_raw]
        return self._step(tick)

    def _step(self, tick: int | None):
        """One ivc_ctrl_step on the sensors already in ``self.s``."""
        self.s.tick = self.tick if tick is None else tick
        self.tick += 1
        self.lib.ivc_ctrl_step(self.c, self.s, self.o)
        return (int(self.o.u[0]), int(self.o.u[1])), int(self.o.state), int(self.o.fault_reason), int(self.o.flags)

    def law_batch(self, x: np.ndarray):
        x = np.ascontiguousarray(x, dtype=np.int32)
        n = len(x)
        u = np.zeros((n, self.N_OUT), np.int32)
        fl = np.zeros(n, np.uint32)
        ffi = self.ffi
        self.lib.ivc_hook_law_batch(ffi.cast("int32_t *", ffi.from_buffer(x)), ffi.cast("int32_t *", ffi.from_buffer(u)),
                                    ffi.cast("uint32_t *", ffi.from_buffer(fl)), n)
        return u.astype(np.int64), fl

    def ref_batch(self, k: np.ndarray):
        k = np.ascontiguousarray(k, dtype=np.uint32)
        out = np.zeros((len(k), 3), np.int32)
        fl = np.zeros(len(k), np.uint32)
        ffi = self.ffi
        self.lib.ivc_hook_ref_batch(ffi.cast("uint32_t *", ffi.from_buffer(k)), ffi.cast("int32_t *", ffi.from_buffer(out)),
                                    ffi.cast("uint32_t *", ffi.from_buffer(fl)), len(k))
        return out.astype(np.int64), fl


def _field(ffi, buf, ctype: str, n: int, name: str, dtype, count: int) -> np.ndarray:
    """A writable ``(n, count)`` numpy view of field ``name`` of the C array ``buf`` of ``n`` ``ctype``s
    (offsets and size from cffi, so the view follows the compiled layout)."""
    size = ffi.sizeof(ctype)
    raw = np.frombuffer(ffi.buffer(buf, n * size), dtype=np.uint8).reshape(n, size)
    off = ffi.offsetof(ctype, name)
    width = np.dtype(dtype).itemsize * count
    return raw[:, off:off + width].view(dtype)


class CControllers:
    """``n`` independent instances of the generated C, stepped in one call (``ivc_hook_step_many``):
    the sensors are written into, the commands (and, robust, the law states ``z``) read from numpy
    views of the C arrays."""

    def __init__(self, ffi, lib, n: int, robust: bool, nx: int = 0):
        self.ffi, self.lib, self.n = ffi, lib, n
        self.c = ffi.new("ivc_ctrl_t[]", n)
        self.s = ffi.new("ivc_sensors_t[]", n)
        self.o = ffi.new("ivc_command_t[]", n)
        for i in range(n):
            lib.ivc_ctrl_init(self.ptr(i))
        f = lambda buf, ct, name, dt, cnt: _field(ffi, buf, ct, n, name, dt, cnt)  # noqa: E731
        if robust:
            self.enc = f(self.s, "ivc_sensors_t", "enc", np.int32, 2)
            from codegen.ctrlgen.robust import N_Z
            self.z = f(self.c, "ivc_ctrl_t", "z", np.int32, N_Z)
        else:
            self.q = f(self.s, "ivc_sensors_t", "q", np.int32, nx)
            self.qd = f(self.s, "ivc_sensors_t", "qd", np.int32, nx)
        self.tick = f(self.s, "ivc_sensors_t", "tick", np.uint32, 1)
        self.u = f(self.o, "ivc_command_t", "u", np.int32, 2)
        self.state = f(self.o, "ivc_command_t", "state", np.uint8, 1)
        self.flags = f(self.o, "ivc_command_t", "flags", np.uint32, 1)

    def ptr(self, i: int):
        return self.ffi.addressof(self.c, i)

    def step(self, tick: int) -> None:
        """One ivc_ctrl_step of every instance on the sensors already in the views."""
        self.tick[:] = tick
        self.lib.ivc_hook_step_many(self.c, self.s, self.o, self.n)


def prev_over_gap(now: int, prev: int, gap: int) -> int:
    """Python twin of the runtime's ivc_prev_over_gap: the previous sample as one tick back when
    ``gap`` ticks passed (now - round((now - prev) / gap), halves away from zero, int32-saturated)."""
    d = int(now) - int(prev)
    q = (d + gap // 2) // gap if d >= 0 else -((-d + gap // 2) // gap)
    return max(-2**31, min(2**31 - 1, int(now) - q))


def step_toward(frm: int, to: int, max_step: int) -> int:
    """Python twin of ivc_step_toward: one tick of FAULT's ramp from ``frm`` toward ``to``."""
    d = int(to) - int(frm)
    return int(frm) + max_step if d > max_step else int(frm) - max_step if d < -max_step else int(to)


def torque_check(u: int, u_prev: int, have_prev: bool, lim: int, max_step: int) -> int:
    """Python twin of ivc_torque_check: 0 within the limits, 1 beyond the torque limit, 2 a step
    beyond the per-tick limit."""
    if abs(int(u)) > lim:
        return 1
    if have_prev and abs(int(u) - int(u_prev)) > max_step:
        return 2
    return 0


def int_inputs(c: Controller, smp: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return evaluate.quantize_inputs(c.program, c.formats, smp)


def stack_inputs(c: Controller, qi: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([qi[k] for k in c.program.inputs], axis=1)


def python_law(c: Controller, qi: dict[str, np.ndarray]):
    out, fl = evaluate.eval_int(c.program, c.formats, qi)
    return np.stack([out["u0"], out["u1"]], axis=1), fl


def float_law(c: Controller, smp: dict[str, np.ndarray]) -> np.ndarray:
    """float64 sampled law: law_eq28 at the mid-tick prediction of (q, qd, qd_prev)."""
    model = ArmModel.get(*c.spec.n_modes)
    names = list(c.program.inputs)
    n = c.spec.q_start.size
    X = np.stack([smp[k] for k in names], axis=1)
    qm, qdm = predict_float(X[:, :n], X[:, n:2 * n], X[:, 2 * n:3 * n], c.opts.rate_hz)
    return np.array([law_eq28(model, qm[i], qdm[i], c.spec.params, c.spec.path, X[i, 3 * n:], c.gains)
                     for i in range(len(X))])


def loop_ticks(c: Controller, hold_s: float) -> int:
    return c.tables.move_ticks + int(math.ceil(hold_s * c.opts.rate_hz - 1e-9))


def closed_loop(c: Controller, cc: CController, hold_s: float) -> dict:
    """ZOH loop over move + hold at the design's rate: the C controller on the plant, stepped with
    the design's RK4 grid (control.substeps per tick); sensors = the state rounded to the sensor
    formats (the controller keeps qd_prev itself)."""
    spec, rate = c.spec, c.opts.rate_hz
    model = ArmModel.get(*spec.n_modes)
    n = model.n
    plant = ZohPlant(model, spec.params, rate, substeps=spec.substeps)
    ticks = loop_ticks(c, hold_s)
    x = np.concatenate([spec.q_start, np.zeros(n)])
    xs = np.empty((ticks + 1, 2 * n))
    xs[0] = x
    sq = np.array(c.sensor_q)
    raw_in = np.zeros((ticks, 2 * n), np.int64)
    u_c = np.zeros((ticks, 2), np.int64)
    states = np.zeros(ticks, np.int64)
    assert cc.lib.ivc_ctrl_start(cc.c) == 0
    for k in range(ticks):
        raw = np.clip(np.floor(x * 2.0 ** sq + 0.5), -2**31, 2**31 - 1).astype(np.int64)
        raw_in[k] = raw
        ui, st, _, _ = cc.step(raw[:n], raw[n:])
        u_c[k], states[k] = ui, st
        x = plant.step(x, np.array(ui, float) * 2.0 ** -c.q_torque)
        xs[k + 1] = x
    return {"t": np.arange(ticks + 1) / rate, "x": xs, "raw": raw_in, "u": u_c, "states": states}


def float_loop(c: Controller) -> dict:
    """The design's sampled float64 loop (kernel), at every tick: computed at generation."""
    return {"t": c.nominal_t, "x": c.nominal_x}


def loop_inputs(c: Controller, run: dict) -> dict[str, np.ndarray]:
    """Integer law inputs of every closed-loop step, as the C state machine forms them."""
    ticks = len(run["u"])
    n = c.spec.q_start.size
    names = list(c.program.inputs)
    raw = run["raw"]
    qd_prev = np.concatenate([raw[:1, n:], raw[:-1, n:]])          # first step: qd itself
    pr = eval_ref(c.tables, np.minimum(np.arange(ticks), c.tables.move_ticks))
    qi = {nm: raw[:, i] for i, nm in enumerate(names[: 2 * n])}
    qi.update({nm: qd_prev[:, i] for i, nm in enumerate(names[2 * n: 3 * n])})
    qi.update({"p": pr[0], "pd": pr[1], "pdd": pr[2]})
    return qi


def loop_metrics(c: Controller, run: dict) -> dict:
    spec = c.spec
    model = ArmModel.get(*spec.n_modes)
    n = model.n
    t, x = run["t"], run["x"]
    T = c.tables.move_ticks / c.opts.rate_hz
    p = np.array(spec.reference.eval(np.minimum(t, spec.duration))[0])
    P = spec.path.eval(p)[0]
    y = model.output_many(x[:, :n], spec.params)
    tip = model.points_many(x[:, :n], spec.params)["tip"]
    after = t >= T
    return {"max_path_error_m": float(np.max(np.linalg.norm(y - P, axis=1))),
            "true_endpoint_max_deviation_m": float(np.max(spec.path.distance_from_arc(tip))),
            "peak_beam_deflection_m": model.peak_residual_deflection_m(x[after, :n], spec.q_end, spec.params)}


#: the exact structure's sanitized run (format fields: src, cdef, vec): the random vectors, the
#: extremes, and a state-machine run ending on a saturated input
SANITIZER_SCRIPT = """
import json, numpy as np
from codegen.common.cbuild import build_module
from codegen.ctrlgen.verify import CController, PREAMBLE
ffi, lib = build_module(json.load(open({src!r})), open({cdef!r}).read(), sanitize=True, preamble=PREAMBLE)
d = np.load({vec!r})
cc = CController(ffi, lib)
x = d["x"]
x = np.concatenate([x, np.full_like(x[:50], 2**31 - 1), np.full_like(x[:50], -2**31)])
u, fl = cc.law_batch(x)
r, rf = cc.ref_batch(np.concatenate([d["k"], [0xFFFFFFFF, 2**20]]).astype(np.uint32))
cc.lib.ivc_ctrl_start(cc.c)
for i in range(200):
    cc.step(x[i, :8], x[i, 8:16])  # q, qd (the controller keeps qd_prev)
cc.step(np.full(8, 2**31 - 1), np.zeros(8))
print("sanitized ok", len(x), int((fl != 0).sum()))
"""


def sanitizer_run(files: dict[str, str], x_in: np.ndarray, ticks: np.ndarray, script: str = SANITIZER_SCRIPT) -> str:
    """Sanitized build (ASan/UBSan) over the same vectors + extremes + a state-machine run, in a
    child process; ``script`` is the structure's driver (fields src, cdef, vec)."""
    cbuild.compile_module(host_sources(files), cdef_text(files), sanitize=True, preamble=PREAMBLE)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src.json"
        src.write_text(json.dumps(host_sources(files)))
        cdef = Path(tmp) / "cdef.txt"
        cdef.write_text(cdef_text(files))
        vec = Path(tmp) / "vec.npz"
        np.savez(vec, x=x_in, k=ticks)
        res = cbuild.run_sanitized(script.format(src=str(src), cdef=str(cdef), vec=str(vec)),
                                   cwd=str(repo_root()))
        return res.stdout.strip()


def verify(c: Controller, files: dict[str, str], say=lambda s: None, sanitize: bool = True) -> dict:
    spec = c.spec
    ffi, lib = build(files)
    cc = CController(ffi, lib)
    say("bit-exact: reference at every tick of the move")
    k = np.arange(c.tables.move_ticks + 1)
    r_c, rf_c = cc.ref_batch(k)
    r_py = eval_ref(c.tables, k)
    ref_mis = int(np.sum(np.any(r_c != np.stack(r_py[:3], axis=1), axis=1) | (rf_c != r_py[3])))
    say(f"bit-exact: law on {N_RANDOM} random envelope states")
    smp = envelope.samples(spec, c.tables, c.nominal_x, N_RANDOM, seed=2)
    qi = int_inputs(c, smp)
    X = stack_inputs(c, qi)
    u_c, f_c = cc.law_batch(X)
    u_py, f_py = python_law(c, qi)
    rnd_mis = int(np.sum(np.any(u_c != u_py, axis=1) | (f_c != f_py)))
    say("accuracy: against the float64 sampled law (law_eq28 at the mid-tick prediction)")
    u_ref = float_law(c, smp)
    err = np.abs(u_c * 2.0 ** -c.q_torque - u_ref)
    u_range = float(np.max(np.abs(u_ref)))
    say(f"closed loop: C controller on the ZOH plant at {c.opts.rate_hz:g} Hz (move + {spec.hold_s:g} s hold)")
    run_c = closed_loop(c, cc, spec.hold_s)
    # every step of the closed loop: C command == Python integer model of the same step
    u_loop, _ = python_law(c, loop_inputs(c, run_c))
    run_ok = run_c["states"] != 3
    loop_mis = int(np.sum(np.any(u_loop != run_c["u"], axis=1) & run_ok))
    m_c, m_f = loop_metrics(c, run_c), loop_metrics(c, float_loop(c))
    design_peak = spec.design_peak_beam_deflection_m
    db = 20 * math.log10(max(m_c["peak_beam_deflection_m"], 1e-300) / max(design_peak, 1e-300))
    db_f = 20 * math.log10(max(m_c["peak_beam_deflection_m"], 1e-300) / max(m_f["peak_beam_deflection_m"], 1e-300))
    states = {STATE_NAMES[s]: int(np.sum(run_c["states"] == s)) for s in range(4)}
    result = {
        "numeric": c.opts.numeric, "rate_hz": c.opts.rate_hz, "design_sha256": spec.design_hash,
        "random_states": N_RANDOM, "move_ticks": c.tables.move_ticks,
        "bit_exact_mismatches": (rnd_mis + ref_mis + loop_mis) if c.opts.numeric == "q31" else None,
        "bit_exact_detail": {"random_law": rnd_mis, "reference_ticks": ref_mis, "closed_loop_ticks": loop_mis,
                             "closed_loop_steps_compared": int(np.sum(run_ok))},
        "saturated_random_states": int(np.sum(f_c != 0)),
        "max_abs_error_nm": float(np.max(err)), "max_rel_error": float(np.max(err) / u_range),
        "torque_range_nm": u_range,
        "closed_loop": {**m_c, "design_peak_beam_deflection_m": design_peak,
                        "deflection_vs_design_db": db,
                        "float_sampled_loop": m_f, "deflection_vs_float_loop_db": db_f, "states": states,
                        "hold_s": spec.hold_s, "ticks": len(run_c["u"]), "plant_substeps": spec.substeps,
                        "tracking_gains": list(c.gains)},
    }
    if sanitize:
        say("sanitizer build (-fsanitize=undefined,address) over the same vectors")
        result["sanitizer"] = sanitizer_run(files, X[:2000].astype(np.int64), k)
    checks = {
        "closed_loop_path_error_below_0.1mm": m_c["max_path_error_m"] < 1e-4,
        "closed_loop_deflection_within_3db_of_design": db <= 3.0,
        "in_envelope_no_saturation": result["saturated_random_states"] == 0,
        "state_machine_reached_hold": states["HOLD"] > 0 and states["FAULT"] == 0,
    }
    if c.opts.numeric == "q31":
        checks["bit_exact"] = result["bit_exact_mismatches"] == 0
        checks["torque_error_below_1e-4_of_range"] = result["max_rel_error"] < 1e-4
    result["compiled_with"] = list(cbuild.STRICT_CFLAGS)   # the build raises on any warning
    result["checks"] = checks
    result["ok"] = all(checks.values())
    return result
