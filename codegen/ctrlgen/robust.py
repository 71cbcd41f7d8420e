"""The robust structure (control.structure = "robust") lowered into the fixed-point IR.

Per tick of T = 1/rate (codegen/joint_servo.py, the kernel's joint_law and ivm_joint_ff):

    th_j   = enc_j * lsb                        joint angle from encoder counts, lsb = 2 pi / counts_per_rev
    v_j    = (enc_j - enc_prev_j) * lsb * rate  backward-difference velocity (first step: enc_prev = enc)
    th_m   = th + (T/2) v = lsb (enc + (enc - enc_prev) / 2)
    th_r   = c(p), thd_r = c'(p) pd, thdd_r = c''(p) pd^2 + c'(p) pdd    (Horner, degree 7)
    u_ff   = B_a^-1 (M_aa a - F_a) at q = (th_r0, th_r0 + th_r1, modes 0), qd likewise,
             a = (thdd_r0, thdd_r0 + thdd_r1): u1 = r1, u0 = r0 + r1
    z'_j   = clamp(z_j + Ki_j T (th_r - th_m)_j, +-z_max_j)             (the IR's clamp op)
    Y      = du_ff/dm_p: the same law with dM/dm_p, dF/dm_p (u_ff is affine in the payload mass)
    u_j    = u_ff_j + Kp_j (th_r - th_m)_j + Kd_j (thd_r - v)_j + z'_j + m Y_j
    m'     = clamp(m + g (Y . z'), +-m_max);   z''_j = z'_j - (m' - m) Y_j    (payload transfer)

IR inputs: enc0, enc1, enc_prev0, enc_prev1 (counts, Q0), z0, z1 (integrator, Q q_z), z2 (the
payload estimate m [kg], Q q_m), z3, z4 (the integrators' remainders, Q q_z + REMAINDER_EXTRA_BITS),
p, pd, pdd (the reference tables' formats); outputs u0, u1 (torque Q), z0_next, z1_next (z'', Q q_z),
z2_next (m', Q q_m), z3_next, z4_next. Each integrator rounds once per tick into q_z, of
z + (Ki T e + r), and r' keeps what that rounding and the payload transfer's left (|r| <= 1 LSB): the
C's integrator then follows the float one to an LSB however small the increments (with a 24-bit
motor encoder, Ki T times a count is a fifth of the LSB of q_z: without the remainder the integrator
stood still for errors below 3-11 counts, and the arm drifted and dithered in HOLD).  The sums z + Ki T e and
m + g Y.z' are held in the state's own format, so each state is exact in it (q_z, q_m from the
limits with INTEGRATOR_HEADROOM: a tick's increment may overshoot a limit that much before it
saturates).  Without the payload transfer (g = 0) z2 passes through unchanged.
"""
from __future__ import annotations

import hashlib
import math
import pickle
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import sympy as sp

from codegen.fixedpoint import evaluate
from codegen.fixedpoint.builder import ProgramBuilder
from codegen.fixedpoint.ir import Node, Program
from codegen.fixedpoint.formats import qformat_for
from codegen.control.joint_servo import PAYLOAD_INDEX, JointServo, feedforward_many, payload_regressor, payload_regressor_many
from codegen.model.arm import ArmModel, symbolic_arm
from codegen.common.cache import cached_pickle
from codegen.control.sim import MODE_JOINT, Run, simulate
from codegen.model.statics import static_equilibrium

from codegen.ctrlgen.encoders import encoder_lsb
from codegen.ctrlgen.reference import RefTables, eval_ref
from codegen.ctrlgen.spec import DesignSpec, GenerateError

#: part of the cache key of the built IR: bump when the lowering changes
ROBUST_IR_VERSION = 6
INPUTS = ("enc0", "enc1", "enc_prev0", "enc_prev1", "z0", "z1", "z2", "z3", "z4", "p", "pd", "pdd")
OUTPUTS = ("u0", "u1", "z0_next", "z1_next", "z2_next", "z3_next", "z4_next")
#: states carried between ticks: two joint integrators, the payload estimate and the integrators' remainders
N_Z = 5
INTEGRATOR_HEADROOM = 4.0
#: fractional bits of the integrators' remainders (z3, z4) beyond the integrators' own
REMAINDER_EXTRA_BITS = 10
# envelope margins (the exact structure's envelope.py has the same role), wide enough for the
# transients of a mismatched plant (stiffness 0.8..1.2, payload 0.5..1.5, 2 ticks of delay start
# away from the nominal holding torque): the servo must not fault where it is meant to be robust
JOINT_Q_MARGIN = 0.05        # rad: least envelope margin of each joint angle about the nominal motion
JOINT_QD_MARGIN = 1.0        # rad/s: least margin of each joint rate
#: the envelope also covers the joint error a payload off by this fraction leaves under Kp before the
#: integrator takes it over (the mismatch grid's payload 0.5..1.5): on a 1.5 kg payload with a 1 Hz
#: servo at 1 kHz, payload x1.5 saturated the q31 law 0.4 s into the move with the fixed 0.05 rad
PAYLOAD_ENVELOPE_SCALE = 0.5
REF_REL_MARGIN = 0.02


def _rational(x: float) -> sp.Rational:
    return sp.Rational(float(x))


def _horner(coef, p: Node) -> Node:
    acc = p.prog.const(Fraction(float(coef[-1])))
    for c in reversed(coef[:-1]):
        acc = acc * p + Fraction(float(c))
    return acc


def _build(n1: int, n2: int, params: np.ndarray, servo: JointServo, counts_per_rev: int, rate_hz: float
           ) -> tuple[Program, dict[str, int]]:
    arm = symbolic_arm(n1, n2)
    n = len(arm.q)
    sub = {s: _rational(v) for s, v in zip(arm.params, params)}
    sub.update({arm.q[i]: 0 for i in range(2, n)})
    sub.update({arm.qd[i]: 0 for i in range(2, n)})
    M = arm.M[:2, :2].xreplace(sub)
    F = arm.F[:2, :].xreplace(sub)
    transfer = servo.payload_gain > 0
    if transfer:
        mp = arm.params[PAYLOAD_INDEX]
        dM = sp.diff(arm.M[:2, :2], mp).xreplace(sub)
        dF = sp.diff(arm.F[:2, :], mp).xreplace(sub)
    b = ProgramBuilder()
    enc = [b.add_input(f"enc{j}") for j in range(2)]
    prev = [b.add_input(f"enc_prev{j}") for j in range(2)]
    z = [b.add_input(f"z{j}") for j in range(2)]
    m_in = b.add_input("z2")
    r_in = [b.add_input(f"z{3 + j}") for j in range(2)]
    p, pd, pdd = (b.add_input(nm) for nm in ("p", "pd", "pdd"))
    lsb = Fraction(encoder_lsb(counts_per_rev))
    rate = Fraction(rate_hz)
    thr, thdr, thddr = [], [], []
    for j in range(2):
        c = [float(v) for v in servo.ik[j]]
        c1 = [k * c[k] for k in range(1, len(c))]
        c2 = [k * (k - 1) * c[k] for k in range(2, len(c))]
        f, d1, d2 = _horner(c, p), _horner(c1, p), _horner(c2, p)
        thr.append(f)
        thdr.append(d1 * pd)
        thddr.append(d2 * pd.square() + d1 * pdd)
    # the feedforward's model symbols are bound to the joint reference
    qs = [thr[0], thr[0] + thr[1]]
    qds = [thdr[0], thdr[0] + thdr[1]]
    for i in range(2):
        b.bind(arm.q[i], qs[i])
        b.bind(arm.qd[i], qds[i])
    nodes = b.add_exprs({"M": M, "F": F, **({"dM": dM, "dF": dF} if transfer else {})})
    Mn, Fn = nodes["M"], nodes["F"]
    a = [thddr[0], thddr[0] + thddr[1]]

    def joint_torques(Mx, Fx):
        r = [Mx[i][0] * a[0] + Mx[i][1] * a[1] - Fx[i][0] for i in range(2)]
        return [r[0] + r[1], r[1]]            # B_a = [[1, -1], [0, 1]]

    uff = joint_torques(Mn, Fn)
    Y = joint_torques(nodes["dM"], nodes["dF"]) if transfer else None
    out: dict[str, int] = {f"_Y{j}": Y[j].id for j in range(2)} if transfer else {}
    zn, u, rem = [], [], []
    for j in range(2):
        d = enc[j] - prev[j]
        v = d * (lsb * rate)
        thm = (enc[j] + d.mul_pow2(-1)) * lsb
        e = thr[j] - thm
        # the integrator's increment plus what earlier ticks' rounding left over (r): one rounding per
        # tick into the integrator's format, whose remainder carries on, so increments below its LSB
        # (a count of a fine encoder times Ki T) still add up instead of rounding to 0 every tick
        acc = e * (Fraction(servo.ki[j]) / rate) + r_in[j]
        zsum = z[j] + acc
        zmax = Fraction(servo.z_max[j])
        zn.append(zsum.clamp(-zmax, zmax))
        rem.append(acc - (zsum - z[j]))
        out[f"_e{j}"], out[f"_zn{j}"], out[f"_rem{j}"] = e.id, zn[j].id, rem[j].id
        uj = uff[j] + e * Fraction(servo.kp[j]) + (thdr[j] - v) * Fraction(servo.kd[j]) + zn[j]
        u.append(uj + m_in * Y[j] if transfer else uj)
        out[f"_zsum{j}"] = zsum.id
    if transfer:
        msum = m_in + (Y[0] * zn[0] + Y[1] * zn[1]) * Fraction(servo.payload_gain)
        mlim = Fraction(servo.payload_limit_kg)
        mn = msum.clamp(-mlim, mlim)
        dm = mn - m_in
        z_out = []
        for j in range(2):
            dmy = dm * Y[j]
            zo = b.program.node(b.program.emit("rescale", ((zn[j] - dmy).id,)))   # rounded to the integrator's Q
            z_out.append(zo)
            out[f"_zout{j}"] = zo.id
            rem[j] = rem[j] + ((zn[j] - zo) - dmy)
        out["_msum"] = msum.id
    else:
        mn, z_out = m_in, zn
    for j in range(2):
        out[f"u{j}"] = u[j].id
        out[f"z{j}_next"] = z_out[j].id
        out[f"z{3 + j}_next"] = rem[j].id
    out["z2_next"] = mn.id
    return b.program, out


def _ancestors(prog: Program, roots) -> set[int]:
    seen, stack = set(), list(roots)
    while stack:
        i = stack.pop()
        if i not in seen:
            seen.add(i)
            stack.extend(prog.ops[i].args)
    return seen


def float32_fixed_values(prog: Program, ids: dict[str, int]) -> frozenset[int]:
    """After :func:`attach`: the values the float32 build computes in fixed point, as the q31 build
    does: each joint's error e = th_r - th_m with everything it is made of (the counts, the reference
    polynomial in p), the integrators with their remainders and the payload transfer. float32 carries
    a joint angle near 1 rad to 1.2e-7 rad, 16 counts of the preset's 2^29.6-count encoder, an
    integrator to 2^-24 of itself and a 1 kg payload estimate to 6e-8 kg, so the float32 law used to
    see every count change as a 16-count step, to drop the increments below that rounding (its closed
    loop landed +9 to +11 dB above the design on the preset) and to move torque between the payload
    estimate and the integrators in float32 steps of the estimate. The feedforward, its payload regressor Y (rounded
    into its q31 format where the transfer reads it) and the PD terms' products stay float32."""
    fixed = _ancestors(prog, [ids[f"_{nm}{j}"] for nm in ("e", "zn", "rem") for j in range(2)])
    transfer = "_msum" in ids
    if transfer and "_Y0" not in ids:
        raise ValueError("robust IR without its payload regressor markers (_Y0, _Y1): a stale cache entry")
    floats = _ancestors(prog, [ids[f"_Y{j}"] for j in range(2)]) - fixed if transfer else set()
    # the state outputs as attached (each rescaled into its state's format)
    fixed |= _ancestors(prog, [prog.outputs[f"z{j}_next"] for j in range(5)]) - floats
    return frozenset(fixed)


def build_robust_law(n1: int, n2: int, params: np.ndarray, servo: JointServo, counts_per_rev: int,
                     rate_hz: float) -> tuple[Program, dict[str, int]]:
    """The robust law's IR and its value ids (cached on disk: sympy cse of M, F)."""
    from codegen.model import names
    key = hashlib.sha256(pickle.dumps((ROBUST_IR_VERSION, names.DERIVATION_VERSION, n1, n2,
                                       [float(v) for v in params], pickle.dumps(servo.to_dict()),
                                       int(counts_per_rev), float(rate_hz)))).hexdigest()[:20]
    return cached_pickle(f"robust-ir-{key}.pkl", lambda: _build(n1, n2, params, servo, counts_per_rev, rate_hz))


def kernel_run(spec: DesignSpec, plant_params: np.ndarray, x0: np.ndarray, reference, lsb: float,
               delay_ticks: int = 0) -> Run:
    """The design kernel's robust loop (Problem.run of codegen.design.problem) on a plant."""
    return Run(plant_params, spec.params, spec.path, reference, x0, spec.gains, MODE_JOINT,
               spec.servo.block(lsb, delay_ticks))


def nominal_trajectory(spec: DesignSpec, rate_hz: float, hold_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) at every tick of move + hold: the design's robust loop on the nominal plant."""
    model = ArmModel.get(*spec.n_modes)
    sub = spec.substeps
    n_ticks = int(math.ceil(spec.duration * rate_hz - 1e-9)) + int(math.ceil(hold_s * rate_hz - 1e-9))
    x0 = np.concatenate([spec.q_start, np.zeros(model.n)])
    run = kernel_run(spec, spec.params, x0, spec.reference, encoder_lsb(spec.encoder_counts_per_rev))
    res = simulate(model, [run], 1.0 / rate_hz / sub, n_ticks * sub, decimate=sub, ctrl_substeps=sub)
    return res.t, res.x[0]


def joint_counts(x: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Encoder counts of th = (phi1, phi2 - phi1) of states ``x`` (..., 2n): round(th / lsb)."""
    lsb = encoder_lsb(counts_per_rev)
    th = np.stack([x[..., 0], x[..., 1] - x[..., 0]], axis=-1)
    return np.floor(th / lsb + 0.5)


def joint_margins(spec: DesignSpec) -> tuple[np.ndarray, np.ndarray]:
    """Envelope margins of each joint's angle [rad] and rate [rad/s] about the nominal motion: at least
    JOINT_Q_MARGIN / JOINT_QD_MARGIN, and twice the static joint error that a payload off by
    PAYLOAD_ENVELOPE_SCALE leaves under Kp (gravity torque change over the path at rest / Kp), with the
    rate that error has at the servo's bandwidth."""
    sv = spec.servo
    model = ArmModel.get(*spec.n_modes)
    m_p = float(spec.params[PAYLOAD_INDEX])
    y = np.max([np.abs(payload_regressor(model, sv, spec.params, (v, 0.0, 0.0)))
                for v in np.linspace(0.0, spec.path.length, 9)], axis=0)
    e = 2.0 * PAYLOAD_ENVELOPE_SCALE * m_p * y / np.asarray(sv.kp)
    q = np.maximum(JOINT_Q_MARGIN, e)
    qd = np.maximum(JOINT_QD_MARGIN, 2 * np.pi * sv.bandwidth_hz * q)
    return q, qd


def samples(spec: DesignSpec, tab: RefTables, x: np.ndarray, n: int, seed: int) -> dict[str, np.ndarray]:
    """Envelope samples of the IR inputs (floats; counts are integers): n of the forward move (nominal
    tick states with margins, the integrator anywhere in its bounds, the reference with margins), n
    of the move back (START in HOLD at the end: the same poses with rates and accelerations reversed)
    and n // 4 of holds anywhere on the path (ENABLE out of FAULT holds where the arm is)."""
    fwd = _samples_forward(spec, tab, x, n, seed)
    back = _samples_forward(spec, tab, x, n, seed + 1)
    for nm in ("pd", "pdd"):
        back[nm] = -back[nm]
    for j in range(2):
        back[f"enc_prev{j}"] = 2 * back[f"enc{j}"] - back[f"enc_prev{j}"]
    hold = _samples_forward(spec, tab, x, n // 4, seed + 2)
    rng = np.random.default_rng(seed + 3)
    hold["p"] = rng.uniform(0.0, tab.span * 2.0 ** -tab.q_p, n // 4)
    lsb = encoder_lsb(spec.encoder_counts_per_rev)
    q_margin, qd_margin = joint_margins(spec)
    for j in range(2):
        th = np.polynomial.polynomial.polyval(hold["p"], spec.servo.ik[j]) + rng.uniform(-q_margin[j], q_margin[j],
                                                                                      n // 4)
        v = rng.uniform(-qd_margin[j], qd_margin[j], n // 4)
        hold[f"enc{j}"] = np.floor(th / lsb + 0.5)
        hold[f"enc_prev{j}"] = hold[f"enc{j}"] - np.floor(v / tab.rate_hz / lsb + 0.5)
    for nm in ("pd", "pdd"):
        hold[nm] = hold[nm] * REF_REL_MARGIN
    return {nm: np.concatenate([fwd[nm], back[nm], hold[nm]]) for nm in INPUTS}


#: largest count the C and the sensor frame carry (int32)
COUNT_MAX = 2**31 - 1


def check_counts_fit(spec: DesignSpec, smp: dict[str, np.ndarray]) -> None:
    """The encoder counts are int32 in the C and on the bus: every envelope sample's count (the nominal
    motion with the envelope's margins, and the holds) must fit, or :class:`GenerateError` names the joint.
    Up to 2^32 counts per revolution this holds for joint angles inside (-pi, pi) less the margins."""
    for j in range(2):
        worst = max(float(np.max(np.abs(smp[f"enc{j}"]))), float(np.max(np.abs(smp[f"enc_prev{j}"]))))
        if worst > COUNT_MAX:
            rad = worst * encoder_lsb(spec.encoder_counts_per_rev)
            raise GenerateError(f"joint {j + 1} reaches {rad:.4g} rad with the envelope's margins: {worst:.0f} counts at "
                                f"{spec.encoder_counts_per_rev} counts/rev leave int32, the C's and the sensor "
                                f"frame's count (use fewer counts per revolution, sensors.encoder_counts_per_rev)")


def _samples_forward(spec: DesignSpec, tab: RefTables, x: np.ndarray, n: int, seed: int) -> dict[str, np.ndarray]:
    cpr = spec.encoder_counts_per_rev
    lsb = encoder_lsb(cpr)
    rate = tab.rate_hz
    nq = spec.q_start.size
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), n)
    k = np.minimum(idx, tab.move_ticks)
    pr, pdr, pddr, _ = eval_ref(tab, k)
    ref = [pr * 2.0**-tab.q_p, pdr * 2.0**-tab.q_pd, pddr * 2.0**-tab.q_pdd]
    th = np.stack([x[idx, 0], x[idx, 1] - x[idx, 0]], axis=1)
    thd = np.stack([x[idx, nq], x[idx, nq + 1] - x[idx, nq]], axis=1)
    out = {}
    q_margin, qd_margin = joint_margins(spec)
    for j in range(2):
        th_j = th[:, j] + rng.uniform(-q_margin[j], q_margin[j], n)
        v_j = thd[:, j] + rng.uniform(-qd_margin[j], qd_margin[j], n)
        enc = np.floor(th_j / lsb + 0.5)
        out[f"enc{j}"] = enc
        out[f"enc_prev{j}"] = enc - np.floor(v_j / rate / lsb + 0.5)
    for j in range(2):
        zm = spec.servo.z_max[j]
        out[f"z{j}"] = rng.uniform(-zm, zm, n)
    ml = spec.servo.payload_limit_kg
    out["z2"] = rng.uniform(-ml, ml, n) if ml > 0 else np.zeros(n)
    lsb_z = 2.0 ** -integrator_q(spec)
    for j in (3, 4):                 # the remainders: within one LSB of the integrators' format
        out[f"z{j}"] = rng.uniform(-lsb_z, lsb_z, n)
    for name, v in zip(("p", "pd", "pdd"), ref):
        scale = REF_REL_MARGIN * np.max(np.abs(v))
        out[name] = v + rng.uniform(-scale, scale, n)
    return {nm: out[nm] for nm in INPUTS}


def float_law(spec: DesignSpec, rate_hz: float, smp: dict[str, np.ndarray]) -> np.ndarray:
    """float64 reference (n, 5): u0, u1, z0_next, z1_next, z2_next from the kernel's feedforward
    (codegen.control.joint_servo.feedforward, payload_regressor) and the PID and payload transfer of its
    joint_law, at the same inputs."""
    model = ArmModel.get(*spec.n_modes)
    sv = spec.servo
    lsb = encoder_lsb(spec.encoder_counts_per_rev)
    m = len(smp["p"])
    refs = np.stack([smp["p"], smp["pd"], smp["pdd"]], axis=1)
    uff, thr, thdr = feedforward_many(model, sv, spec.params, refs)
    Y = payload_regressor_many(model, sv, spec.params, refs) if sv.payload_gain > 0 else np.zeros((m, 2))
    mh = np.asarray(smp["z2"], float)
    meas = np.stack([smp["enc0"], smp["enc1"]], axis=1) * lsb
    v = (meas - np.stack([smp["enc_prev0"], smp["enc_prev1"]], axis=1) * lsb) * rate_hz
    thm = meas + 0.5 * v / rate_hz
    e, ev = thr - thm, thdr - v
    kp, kd, ki, zm = (np.asarray(g, float) for g in (sv.kp, sv.kd, sv.ki, sv.z_max))
    z = np.stack([smp["z0"], smp["z1"]], axis=1)
    zz = np.minimum(np.maximum(z + ki / rate_hz * e, -zm), zm)
    out = np.empty((m, 5))
    out[:, :2] = uff + kp * e + kd * ev + zz + mh[:, None] * Y
    if sv.payload_gain > 0:
        mn = np.minimum(np.maximum(mh + sv.payload_gain * np.sum(Y * zz, axis=1), -sv.payload_limit_kg),
                        sv.payload_limit_kg)
    else:
        mn = mh
    out[:, 2:4] = zz - (mn - mh)[:, None] * Y
    out[:, 4] = mn
    return out


def integrator_q(spec: DesignSpec) -> int:
    """Fractional bits of the joint integrators' state (z0, z1): their limit with INTEGRATOR_HEADROOM."""
    return qformat_for(max(spec.servo.z_max), INTEGRATOR_HEADROOM)


def attach(prog: Program, ids: dict[str, int], tab: RefTables, spec: DesignSpec, smp: dict[str, np.ndarray],
           torque_headroom: float) -> tuple[int, int, int, int]:
    """Fix the interface formats (inputs, integrator, payload estimate, remainders, torque) and attach
    the outputs; (q_torque, q_z, q_m, q_r)."""
    q_z = integrator_q(spec)
    q_r = q_z + REMAINDER_EXTRA_BITS
    q_m = qformat_for(max(spec.servo.payload_limit_kg, 0.1), INTEGRATOR_HEADROOM)
    fixed = {"p": tab.q_p, "pd": tab.q_pd, "pdd": tab.q_pdd, "z0": q_z, "z1": q_z, "z2": q_m, "z3": q_r, "z4": q_r,
             "enc0": 0, "enc1": 0, "enc_prev0": 0, "enc_prev1": 0}
    for nm, vid in prog.inputs.items():
        prog.forced_q[vid] = fixed[nm]
    for j in range(2):
        prog.forced_q[ids[f"_zsum{j}"]] = q_z
        prog.forced_q[ids[f"z{3 + j}_next"]] = q_r
        if f"_zout{j}" in ids:
            prog.forced_q[ids[f"_zout{j}"]] = q_z
    if "_msum" in ids:
        prog.forced_q[ids["_msum"]] = q_m
    prog.outputs.clear()
    prog.outputs["u0"], prog.outputs["u1"] = ids["u0"], ids["u1"]
    u = evaluate.eval_float(prog, smp)
    q_t = qformat_for(max(float(np.max(np.abs(u["u0"]))), float(np.max(np.abs(u["u1"])))), torque_headroom)
    prog.outputs.clear()
    out_q = {"u0": q_t, "u1": q_t, "z0_next": q_z, "z1_next": q_z, "z2_next": q_m, "z3_next": q_r, "z4_next": q_r}
    for nm in OUTPUTS:
        prog.output(nm, prog.node(ids[nm]), q=out_q[nm])
    return q_t, q_z, q_m, q_r


# --- pose table: where the arm is on the path (FAULT's hold torque, ENABLE's hold point) -------
#: entries of the pose table along the path, both ends included
POSE_TABLE_POINTS = 33
#: ENABLE accepts a measured pose this fraction of the envelope's joint margin (joint_margins) off
#: the path: the hold reference then stays inside the fixed-point envelope the law was sized for
POSE_TOLERANCE_OF_MARGIN = 0.5


@dataclass(frozen=True)
class PoseTable:
    """Path points p_i (Q q_p, p_0 = 0 and p_last = the reference span exactly), the encoder counts of
    the servo's joint reference c(p_i) there, and the static holding torque at the path point (N m)."""
    p: tuple[int, ...]
    enc: tuple[tuple[int, int], ...]
    u_hold: tuple[tuple[float, float], ...]
    tol_counts: tuple[int, int]
    shift: int = 0          # ivc_pose_locate projects on counts / 2^shift (fine encoders keep int64)

    def describe(self) -> str:
        return (f"{len(self.p)} path points; ENABLE tolerance {self.tol_counts[0]}, {self.tol_counts[1]} "
                f"counts off the path; projection on counts / 2^{self.shift}")


#: largest right shift of the counts in the pose projection (2^12 counts is far below ENABLE's tolerance)
POSE_MAX_SHIFT = 12


def pose_table(spec: DesignSpec, tab: RefTables) -> PoseTable:
    """The pose table of a robust design, checked for the C's int64 projection arithmetic."""
    model = ArmModel.get(*spec.n_modes)
    lsb = encoder_lsb(spec.encoder_counts_per_rev)
    n = POSE_TABLE_POINTS
    p_raw = [tab.span * i // (n - 1) for i in range(n)]
    enc, u = [], []
    q_guess = np.asarray(spec.q_start, float)
    for v in p_raw:
        pv = v * 2.0 ** -tab.q_p
        th = [float(np.polynomial.polynomial.polyval(pv, spec.servo.ik[j])) for j in range(2)]
        enc.append(tuple(int(math.floor(t / lsb + 0.5)) for t in th))
        q_guess, uh = static_equilibrium(model, spec.params, spec.path.eval(pv)[0], q_guess)
        u.append((float(uh[0]), float(uh[1])))
    q_margin, _ = joint_margins(spec)
    tol = tuple(max(1, int(POSE_TOLERANCE_OF_MARGIN * q_margin[j] / lsb)) for j in range(2))
    # ivc_pose_locate projects on the segment in counts / 2^shift (C division, toward zero): the sum of
    # its squared steps (den) times a step in counts or in p must stay below 2^62 (num is clamped to
    # [0, den]), and each step below 2^28 (the unclamped num of any int32 pose). The smallest shift
    # that holds everywhere: 0 for the 20-bit preset, a few bits for finer encoders.
    segs = []
    for i in range(n - 1):
        d = [enc[i + 1][j] - enc[i][j] for j in range(2)]
        if d == [0, 0]:
            raise GenerateError(f"pose table: entries {i} and {i + 1} have the same encoder counts; the "
                                f"path moves the joints too little for {spec.encoder_counts_per_rev} counts/rev")
        segs.append((d, max(abs(d[0]), abs(d[1]), p_raw[i + 1] - p_raw[i], max(tol) + max(abs(d[0]), abs(d[1])))))

    def fits(shift: int) -> bool:
        for d, big in segs:
            ds = [int(v / 2 ** shift) for v in d]
            den = ds[0] ** 2 + ds[1] ** 2
            if den == 0 or den * big >= 2 ** 62 or den >= 2 ** 40 or max(abs(v) for v in ds) >= 2 ** 28:
                return False
        return True
    shift = next((sh for sh in range(POSE_MAX_SHIFT + 1) if fits(sh)), None)
    if shift is None:
        raise GenerateError(f"pose table: no projection shift up to {POSE_MAX_SHIFT} bits keeps the C's int64 "
                            f"arithmetic for {spec.encoder_counts_per_rev} counts/rev; use fewer counts per revolution")
    return PoseTable(tuple(p_raw), tuple(enc), tuple(u), tol, shift)


@dataclass(frozen=True)
class Plausibility:
    """Bounds on the encoder inputs outside of which a step faults IMPLAUSIBLE before the law runs:
    counts off the path (the law's envelope margin) and counts per tick (the nominal motion's
    largest joint rate plus the envelope's rate margin)."""
    off_path_counts: tuple[int, int]
    step_counts: tuple[int, int]


def plausibility(spec: DesignSpec, x: np.ndarray, rate_hz: float) -> Plausibility:
    lsb = encoder_lsb(spec.encoder_counts_per_rev)
    nq = spec.q_start.size
    q_margin, qd_margin = joint_margins(spec)
    thd = np.stack([x[:, nq], x[:, nq + 1] - x[:, nq]], axis=1)
    vmax = np.max(np.abs(thd), axis=0) + qd_margin
    off = tuple(int(math.ceil(q_margin[j] / lsb)) for j in range(2))
    step = tuple(int(math.ceil(vmax[j] / rate_hz / lsb)) for j in range(2))
    return Plausibility(off, step)
