"""The robust controller structure: model-based feedforward plus a collocated joint PID.

Why: the exact law of eq. (28) feeds the measured modal coordinates back through the model's
elastic forces, so a 1 % stiffness error destabilizes it (``design.mismatch_closed_loop_eigenvalues``).
Collocated joint feedback (motor torque and joint angle at the same joint) is passive and
cannot be destabilized by link stiffness, mass or damping errors (De Luca & Siciliano 1993); the
vibration is then suppressed by the *shape* of the reference, which degrades gracefully.

Per control tick of period ``T`` (the digital controller the C runs):

    th_k      joint encoders (th = (phi1, phi2 - phi1): each motor's own angle, collocated), rounded to the encoder LSB
    v_k       = (th_k - th_{k-1}) / T                       backward-difference velocity
    th_m      = th_k + (T/2) v_k                                predicted to mid-tick
    th_r      = c(p_m),  thd_r = c'(p_m) pd_m                  joint reference at mid-tick
    z         = clamp(z_{k-1} + Ki T (th_r - th_m), +-z_max)    integrator (anti-windup)
    Y         = du_ff/dm_p (p_m, pd_m, pdd_m)                    payload regressor (u_ff is affine in m_p)
    u         = u_ff(p_m, pd_m, pdd_m) + Kp (th_r - th_m) + Kd (thd_r - v_k) + z + m_{k-1} Y
    m_k       = clamp(m_{k-1} + g Y.z, +-m_max);  z_k = z - (m_k - m_{k-1}) Y     payload transfer

The payload transfer leaves this tick's torque unchanged (z + m Y is conserved); it moves the
part of the held torque that a payload error explains into the estimate ``m``, whose torque
``m Y`` then follows the pose. A plain integrator holds a constant: along a move with the wrong
payload it lags the changing gravity torque, and the lag is what excites the modes (6-period
preset, payload x1.5, computed torque: residual 2.0e-5 -> 4.8e-6 m, end error 2.2e-4 -> 4.8e-5 m
with the transfer; tests/test_joint_servo.py).

``c(p)`` is the rigid inverse kinematics of the controlled point's path ``P(p)`` as a polynomial
(exact to 1e-10 rad on the arc), so ``p(t)`` from the harmonic tables gives the joint reference.
``u_ff`` is the linearizing law of the locked-mode model (modal coordinates at zero): the rigid
two-link inverse dynamics along the path, ``B_a u = M_aa(phi_r) phidd_r - F_a(phi_r, phid_r)``.
Gains: see :func:`build_servo`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from codegen.model.names import SCALAR_PARAMS
from codegen.model.arm import ArmModel
from codegen.motion.path import ArcPath, rigid_ik

#: polynomial degree of the joint reference c(p) (IVM_JC_DEG of the kernel)
DEGREE = 7
#: largest accepted error of the joint-reference polynomial against the exact inverse kinematics [rad]
IK_FIT_TOL = 1e-9
#: phases the derivative loop's crossover may lose to half a tick of ZOH plus the delay margin [rad],
#: tried in this order: the first whose sampled loop is stable on every stability plant is taken.
#: 0.5 capped the preset's joint-1 Kd at 20 against 26 wanted, which left the first flexible mode at
#: zeta 0.11 with a 1.5x payload and its end error 2e-4 m on a 6-period move; 0.75 gives 26 there, but
#: at 1 kHz it destabilizes the lightly damped high modes with 2 ticks of delay (measured: 1.0028
#: spectral radius, the C rang to 596 N m), where 0.4 is stable.
DELAY_PHASE_BUDGETS_RAD = (0.75, 0.6, 0.5, 0.4, 0.3)
#: the sampled loop must decay at least this fraction of the plant's own slowest modal decay with the
#: joints clamped (clamped_modal_decay): the servo may damp the modes, not leave one near the stability
#: edge.  An absolute floor would not do: a heavy payload's first mode decays at 0.007/s clamped (1.5x
#: of 1.5 kg at half damping), 0.07/s in the servo loop, whatever Kd is
MIN_DECAY_FRACTION = 0.5
#: derivative gain against the PID's own damping: Kd = KD_FACTOR J w (unless the delay caps it)
KD_FACTOR = 1.4
#: position of the payload mass in the model's parameter vector (the kernel's jc[30])
PAYLOAD_INDEX = SCALAR_PARAMS.index("m_p")
#: coordinates the kernel's strain rows hold (IVM_STRAIN_MAXN)
STRAIN_MAXN = 32
#: strain-rate gains build_servo tries, largest first [N m per strain/s] (control.strain_rate_gain < 0).
#: The backward-difference rate reaches the lightly damped high modes, which the delay margin's phase
#: lag turns unstable: at 2 kHz with 2 ticks of margin the preset keeps 20; 200 and 600 diverge with
#: 2 ticks of delay (benchmarks/bench_strain_damping.py prints the radii and residuals)
STRAIN_GAINS = (2000.0, 1000.0, 500.0, 200.0, 100.0, 50.0, 20.0, 10.0, 5.0, 2.0, 1.0)


def strain_rows(n1: int, n2: int, l1: float, l2: float, offset_m: float) -> np.ndarray:
    """``(2, 2 + n1 + n2)``: surface strain at each link's root per coordinate, for a gauge
    ``offset_m`` from the neutral axis: ``eps = offset w''(0)``, ``w(s) = L sum X_i(s/L) delta_i``, so
    ``d eps / d delta_i = offset X_i''(0) / L`` (positive where the link bends towards positive
    deflection)."""
    from codegen.model.beam_modes import shape
    out = np.zeros((2, 2 + n1 + n2))
    for i in range(n1):
        out[0, 2 + i] = offset_m * float(shape(i, 0.0, 2)) / l1
    for i in range(n2):
        out[1, 2 + n1 + i] = offset_m * float(shape(i, 0.0, 2)) / l2
    return out


class ServoError(ValueError):
    """The joint servo cannot be built for this design (path, gains, sampling)."""


@dataclass(frozen=True)
class JointServo:
    kp: tuple[float, float]
    kd: tuple[float, float]
    ki: tuple[float, float]
    z_max: tuple[float, float]      # integrator bound [N m]
    z0: tuple[float, float]         # integrator at start: holding torque minus feedforward at p = 0
    ik: np.ndarray                  # (2, DEGREE + 1): c_j(p) = sum ik[j, k] p^k
    bandwidth_hz: float
    inertia: tuple[float, float]    # locked-mode joint inertias the gains were placed on [kg m^2]
    payload_gain: float = 0.0       # g of the payload transfer [kg / (N m)^2 per tick]; 0: none
    payload_limit_kg: float = 0.0   # bound of the payload estimate m (relative to the model's payload)
    phase_budget_rad: float = 0.0   # the derivative cap's phase budget build_servo chose (0: not recorded)
    # root strain gauges ([sensors] strain): u_j += strain_gain_j * d(strain_j)/dt [N m per strain/s];
    # strain_rows (2, n): each gauge's strain per coordinate q (strain_rows()); None: no strain sensing
    strain_gain: tuple[float, float] = (0.0, 0.0)
    strain_rows: np.ndarray | None = None

    def block(self, encoder_lsb_rad: float = 0.0, delay_ticks: int = 0, strain_lsb: float = 0.0,
              strain_noise: float = 0.0, seed: int = 0) -> np.ndarray:
        """The kernel's IVM_JC parameter block for one run (sensing, noise and delay are the plant's)."""
        if not 0 <= delay_ticks <= 16:
            raise ServoError(f"delay_ticks must be in [0, 16], got {delay_ticks}")
        head = [*self.kp, *self.kd, *self.ki, *self.z_max, *self.z0, float(encoder_lsb_rad), float(delay_ticks)]
        tail = [self.payload_gain, self.payload_limit_kg, float(PAYLOAD_INDEX)]
        rows = np.zeros((2, STRAIN_MAXN))
        if self.strain_rows is not None:
            rows[:, : self.strain_rows.shape[1]] = self.strain_rows
        strain = [*self.strain_gain, float(strain_lsb), float(strain_noise), float(seed)]
        return np.concatenate([head, self.ik.ravel(), tail, strain, rows.ravel()])

    def to_dict(self) -> dict:
        return {"kp": list(self.kp), "kd": list(self.kd), "ki": list(self.ki), "integrator_limit_nm": list(self.z_max),
                "integrator_start_nm": list(self.z0), "bandwidth_hz": self.bandwidth_hz,
                "inertia_kgm2": list(self.inertia), "ik_polynomial": self.ik.tolist(),
                "payload_transfer_gain": self.payload_gain, "payload_limit_kg": self.payload_limit_kg,
                "phase_budget_rad": self.phase_budget_rad, "strain_rate_gain": list(self.strain_gain),
                "strain_rows": self.strain_rows.tolist() if self.strain_rows is not None else None}


def joint_angles(phi: np.ndarray) -> np.ndarray:
    """Absolute link angles ``(phi1, phi2)`` -> joint angles ``(phi1, phi2 - phi1)`` (what each motor's
    encoder measures), unwrapped along the first axis."""
    phi = np.asarray(phi, float)
    th = np.stack([phi[..., 0], phi[..., 1] - phi[..., 0]], axis=-1)
    return np.unwrap(th, axis=0) if th.ndim > 1 else th


def fit_joint_reference(path: ArcPath, l1: float, l2: float, elbow_sign: float) -> np.ndarray:
    """``(2, DEGREE + 1)`` monomial coefficients of the joint angles of the rigid IK of ``P(p)`` on ``[0, L]``."""
    L = path.length
    # Chebyshev nodes on [0, L]: the least-squares fit is then near-minimax
    s = 0.5 * L * (1 - np.cos(np.pi * (np.arange(64) + 0.5) / 64))
    phi = joint_angles(np.array([rigid_ik(path.eval(v)[0], l1, l2, elbow_sign) for v in s]))
    out = np.empty((2, DEGREE + 1))
    for j in range(2):
        poly = np.polynomial.Polynomial.fit(s, phi[:, j], DEGREE, domain=[0.0, L]).convert()
        c = np.zeros(DEGREE + 1)
        c[: len(poly.coef)] = poly.coef
        out[j] = c
    check = np.linspace(0.0, L, 257)
    exact = joint_angles(np.array([rigid_ik(path.eval(v)[0], l1, l2, elbow_sign) for v in check]))
    # align the branch of the exact solution with the fit at p = 0
    exact += 2 * math.pi * np.round((out[:, 0] - exact[0]) / (2 * math.pi))
    err = np.max(np.abs(np.stack([np.polynomial.polynomial.polyval(check, out[j]) for j in range(2)], axis=1) - exact))
    if err > IK_FIT_TOL:
        raise ServoError(f"the joint reference polynomial (degree {DEGREE}) misses the inverse kinematics of the "
                         f"path by {err:.3g} rad (> {IK_FIT_TOL:g}); shorten path.span_rad or keep the elbow away "
                         "from the singularity")
    return out


def locked_inertia(model: ArmModel, params: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Inertia with the modes locked in joint coordinates ``th = B_a^T phi`` (diagonal of
    ``B_a^-1 M_aa B_a^-T``), the inertia each joint's motor drives."""
    q0 = np.zeros(model.n)
    q0[:2] = q[:2]
    return np.diag(joint_inertia(model.mass(q0, params)[:2, :2], model.B[:2])).copy()


def joint_inertia(Maa: np.ndarray, Ba: np.ndarray) -> np.ndarray:
    Bi = np.linalg.inv(Ba)
    return Bi @ Maa @ Bi.T


def feedforward(model: ArmModel, servo: JointServo, params: np.ndarray, ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kernel feedforward at one reference ``(p, pd, pdd)``: ``(u_ff, phi_ref, phid_ref)``."""
    u, phi, phid = feedforward_many(model, servo, params, np.asarray(ref, float)[None, :])
    return u[0], phi[0], phid[0]


def feedforward_many(model: ArmModel, servo: JointServo, params: np.ndarray, refs: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`feedforward` at each row ``(p, pd, pdd)`` of ``refs`` ``(m, 3)``: three ``(m, 2)`` arrays."""
    ffi, lib = model.ffi, model.lib
    jc = np.ascontiguousarray(servo.block(), float)
    pc = np.ascontiguousarray(params, float)
    r = np.ascontiguousarray(refs, float)
    m = r.shape[0]
    u, phi, phid = np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2))
    ptr = lambda a: ffi.cast("double *", ffi.from_buffer(a))  # noqa: E731
    pj, pp, pr, pu, pf, pd = ptr(jc), ptr(pc), ptr(r), ptr(u), ptr(phi), ptr(phid)
    for i in range(m):
        if not lib.ivm_joint_ff(pj, pp, pr + 3 * i, pu + 2 * i, pf + 2 * i, pd + 2 * i):
            raise ServoError(f"feedforward is not finite at the reference {tuple(r[i])}")
    return u, phi, phid


def payload_regressor(model: ArmModel, servo: JointServo, params: np.ndarray, ref) -> np.ndarray:
    """``Y = du_ff/dm_p`` at one reference ``(p, pd, pdd)`` (exact: u_ff is affine in the payload mass)."""
    return payload_regressor_many(model, servo, params, np.asarray(ref, float)[None, :])[0]


def payload_regressor_many(model: ArmModel, servo: JointServo, params: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """:func:`payload_regressor` at each row of ``refs`` ``(m, 3)``: ``(m, 2)``."""
    p1 = np.array(params, float)
    p1[PAYLOAD_INDEX] += 1.0
    return feedforward_many(model, servo, p1, refs)[0] - feedforward_many(model, servo, params, refs)[0]


def build_servo(model: ArmModel, params: np.ndarray, path: ArcPath, l1: float, l2: float, elbow_sign: float,
                q_start: np.ndarray, u_start: np.ndarray, q_end: np.ndarray, bandwidth_hz: float, rate_hz: float,
                integrator_limit_nm: float, u_scale_nm: float, delay_margin_ticks: int = 2,
                payload_transfer_s: float = 0.0, payload_limit_kg: float = 0.0,
                stability_plants: list[tuple[np.ndarray, np.ndarray]] = (),
                strain: tuple[np.ndarray, float] | None = None) -> JointServo:
    """Gains, joint reference and integrator start for the design's nominal model.

    Low frequencies: each joint's PID on the locked-mode inertia ``J``: ``Kp = J w^2``,
    ``Kd = 1.4 J w``, ``Ki = Kp w / 4``. High frequencies: the joints' inertia with the modes free
    (``J_fast``: rotor plus the fast part, far below ``J``) meets the derivative gain alone, a loop
    that crosses over at ``Kd / J_fast``. Sampling (half a tick of ZOH) and ``delay_margin_ticks``
    of transport delay must cost at most a phase budget ``b`` there, which caps
    ``Kd <= b J_fast / ((delay_margin_ticks + 1/2) T)``; this is what limits low control rates. ``b``
    is the largest of DELAY_PHASE_BUDGETS_RAD for which the sampled loop (sampled_spectral_radius)
    decays at MIN_DECAY_FRACTION of the clamped plant's slowest modal decay or faster on every
    ``stability_plants`` entry ``(params, q_rest)`` with 0 and ``delay_margin_ticks`` ticks of
    delay; none: ServoError.
    The capped ``Kd`` must still satisfy the Routh condition ``Kd Kp > J Ki`` of the PID.

    Payload transfer: ``g = T / (payload_transfer_s max|Y|^2)`` over the path at rest, so the
    integrator's payload component moves into ``m`` with that time constant (at most); 0 turns it off.
    ``payload_limit_kg`` bounds ``m`` (0: the model's payload mass, at least 0.1 kg).

    Root strain gauges (``strain = (rows, gain)``, rows from :func:`strain_rows`): strain-rate
    damping ``u_j += Ks d(strain_j)/dt`` with ``Ks = gain`` on both joints, or, for ``gain < 0``,
    the largest of STRAIN_GAINS whose sampled loop meets the same decay limits on every stability
    plant with 0 and ``delay_margin_ticks`` of delay (an explicit gain that does not: ServoError).
    """
    ik = fit_joint_reference(path, l1, l2, elbow_sign)
    J = locked_inertia(model, params, q_end)
    w = 2 * math.pi * bandwidth_hz
    T = 1.0 / rate_hz
    # free-mode (fast) inertia: Schur complement of the modal block at the end pose
    M = model.mass(q_end, params)
    a, z = slice(0, 2), slice(2, model.n)
    S = M[a, a] - M[a, z] @ np.linalg.solve(M[z, z], M[z, a])
    j_fast = np.diag(joint_inertia(S, model.B[:2]))
    kp = [float(J[i] * w * w) for i in range(2)]
    ki = [kp[i] * w / 4 for i in range(2)]
    limits = [math.exp(-MIN_DECAY_FRACTION * clamped_modal_decay(model, pp, qq) * T) for pp, qq in stability_plants]

    def excess(kd_, strain_gain=(0.0, 0.0), rows_=None) -> float:
        # how far the slowest stability plant's radius is above what it must reach (<= 0: all good)
        return max((sampled_spectral_radius(model, pp, qq, kp, kd_, ki, rate_hz, d, strain_gain, rows_) - lim
                    for (pp, qq), lim in zip(stability_plants, limits) for d in sorted({0, delay_margin_ticks})),
                   default=-1.0)

    kd, worst = None, None
    for budget in DELAY_PHASE_BUDGETS_RAD:
        cand = []
        for i in range(2):
            kd_max = budget * j_fast[i] / ((delay_margin_ticks + 0.5) * T)
            kdi = min(KD_FACTOR * J[i] * w, kd_max)
            if kdi * kp[i] <= 2.0 * J[i] * ki[i]:
                # a smaller budget only lowers Kd further: no gain left
                why = (f" (phase budget {budget:g} rad: larger budgets left the sampled loop {worst:+.2e} in spectral "
                       f"radius above what the corner plants' own damping allows)" if worst is not None else "")
                raise ServoError(
                    f"control.joint_bandwidth_hz = {bandwidth_hz:g} Hz: joint {i + 1} needs Kd >= "
                    f"{2 * J[i] * ki[i] / kp[i]:.3g} N m s/rad for a damped PID, but {delay_margin_ticks} ticks of "
                    f"delay margin at {rate_hz:g} Hz allow at most {kd_max:.3g}{why} (the joint's inertia with the "
                    f"modes free is {j_fast[i]:.3g} kg m^2); lower the bandwidth, raise move.control_rate_hz or lower "
                    f"control.delay_margin_ticks")
            cand.append(float(kdi))
        worst = excess(cand)
        if worst <= 0.0:
            kd, chosen = cand, budget
            break
    if kd is None:
        raise ServoError(
            f"control.joint_bandwidth_hz = {bandwidth_hz:g} Hz at {rate_hz:g} Hz: no derivative gain keeps the sampled "
            f"loop stable on every stability plant with {delay_margin_ticks} ticks of delay (spectral radius "
            f"{worst:+.2e} above what the plant's own damping allows); lower the bandwidth or "
            f"control.delay_margin_ticks, or raise move.control_rate_hz")
    ks, rows = (0.0, 0.0), None
    if strain is not None:
        rows, want = np.asarray(strain[0], float), float(strain[1])

        def stable(g: float) -> bool:
            return excess(kd, (g, g), rows) <= 0.0

        if want >= 0:
            if want > 0 and not stable(want):
                raise ServoError(
                    f"control.strain_rate_gain = {want:g} N m per strain/s leaves the sampled loop unstable (or decaying "
                    f"slower than the plant's own damping allows) on a stability plant with {delay_margin_ticks} ticks of "
                    f"delay at {rate_hz:g} Hz; lower it, or set it negative to choose it automatically")
            g = want
        else:
            g = next((c for c in STRAIN_GAINS if stable(c)), 0.0)
        ks = (g, g)
    zmax = integrator_limit_nm if integrator_limit_nm > 0 else 0.5 * u_scale_nm
    inertia = (float(J[0]), float(J[1]))
    servo = JointServo(tuple(kp), tuple(kd), tuple(ki), (zmax, zmax), (0.0, 0.0), ik, bandwidth_hz, inertia)
    # start with the integrator at the nominal holding torque's difference from the feedforward
    # (bumpless: the controller was holding at rest before the move)
    uff0, _, _ = feedforward(model, servo, params, (0.0, 0.0, 0.0))
    z0 = np.asarray(u_start) - uff0
    gain = 0.0
    if payload_transfer_s > 0:
        y2 = max(float(np.sum(payload_regressor(model, servo, params, (v, 0.0, 0.0)) ** 2))
                 for v in np.linspace(0.0, path.length, 9))
        if y2 > 0:
            gain = T / (payload_transfer_s * y2)
    m_lim = payload_limit_kg if payload_limit_kg > 0 else max(float(params[PAYLOAD_INDEX]), 0.1)
    return JointServo(tuple(kp), tuple(kd), tuple(ki), (zmax, zmax), (float(z0[0]), float(z0[1])), ik,
                      bandwidth_hz, inertia, gain, m_lim if gain > 0 else 0.0, chosen, ks, rows)


#: loop_frequencies: the largest damping ratio an arm mode under the servo is taken to have
LOOP_MODE_MAX_DAMPING = 0.5


def loop_frequencies(model: ArmModel, params: np.ndarray, q_end: np.ndarray, servo: JointServo) -> tuple[np.ndarray, np.ndarray]:
    """Oscillatory modes of the servoed arm at rest at the end (continuous-time PID on the
    linearized plant): frequencies [Hz] and damping ratios, ascending. The first one is what the
    natural motion's PSD should find. The servo's own PID poles (damping ratio 0.8 and more) are left
    out; the arm's first mode under the servo is damped by it to 0.28 on the preset and 0.34 on a 0.3 kg
    payload over a 2 rad arc, so the cut is at 0.5 (at 0.3 that arm's first mode fell out and a 37 Hz
    link mode was taken for it, 97 % from the PSD's 1.13 Hz)."""
    from codegen.model.statics import force_jacobians
    n = model.n
    Kq, Kv = force_jacobians(model, q_end, np.zeros(n), params)
    M = model.mass(q_end, params)
    B = model.B
    Kp, Kd, Ki = (np.diag(g) for g in (servo.kp, servo.kd, servo.ki))
    Mi = np.linalg.inv(M)
    A = np.zeros((2 * n + 2, 2 * n + 2))
    A[:n, n:2 * n] = np.eye(n)
    A[n:2 * n, :n] = Mi @ (Kq - B @ Kp @ B.T)
    A[n:2 * n, n:2 * n] = Mi @ (Kv - B @ Kd @ B.T)
    A[n:2 * n, 2 * n:] = -Mi @ B @ Ki
    A[2 * n:, :n] = B.T
    ev = np.linalg.eigvals(A)
    ev = ev[ev.imag > 1e-6]
    f = np.abs(ev) / (2 * math.pi)
    zeta = -ev.real / np.abs(ev)
    keep = zeta < LOOP_MODE_MAX_DAMPING
    order = np.argsort(f[keep])
    return f[keep][order], zeta[keep][order]


def clamped_modal_decay(model: ArmModel, params: np.ndarray, q_eq: np.ndarray) -> float:
    """Slowest decay rate [1/s] of the plant's flexible modes at rest at ``q_eq`` with the joints
    clamped: what the arm's own structural damping gives, the yardstick of the servo loop's decay."""
    from codegen.model.statics import force_jacobians
    n = model.n
    Kq, Kv = force_jacobians(model, q_eq, np.zeros(n), params)
    z = slice(2, n)
    Mi = np.linalg.inv(model.mass(q_eq, params)[z, z])
    m = n - 2
    A = np.block([[np.zeros((m, m)), np.eye(m)], [Mi @ Kq[z, z], Mi @ Kv[z, z]]])
    return float(-np.max(np.linalg.eigvals(A).real))


def sampled_spectral_radius(model: ArmModel, params: np.ndarray, q_eq: np.ndarray, kp, kd, ki, rate_hz: float,
                            delay_ticks: int, strain_gain=(0.0, 0.0), strain: np.ndarray | None = None) -> float:  # noqa: PLR0913
    """Spectral radius of the digital servo loop linearized at rest at ``q_eq`` on the plant ``params``:
    the plant discretized exactly under ZOH over T, the tick law of the kernel (backward-difference
    velocity, mid-tick prediction, integrator, strain-rate feedback through the gauges' rows
    ``strain`` (2, n); the payload transfer is bumpless and slow, left out) and ``delay_ticks`` of
    command FIFO. < 1: the sampled loop is stable there."""
    from scipy.linalg import expm
    from codegen.model.statics import force_jacobians
    n = model.n
    T = 1.0 / rate_hz
    Kq, Kv = force_jacobians(model, q_eq, np.zeros(n), params)
    Mi = np.linalg.inv(model.mass(q_eq, params))
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = Mi @ Kq
    A[n:, n:] = Mi @ Kv
    Bu = np.zeros((2 * n, 2))
    Bu[n:] = Mi @ model.B
    E = expm(np.block([[A, Bu], [np.zeros((2, 2 * n + 2))]]) * T)
    Phi, Gam = E[: 2 * n, : 2 * n], E[: 2 * n, 2 * n:]
    C = np.zeros((2, 2 * n))
    C[0, 0], C[1, 0], C[1, 1] = 1.0, -1.0, 1.0          # th = (phi1, phi2 - phi1)
    S = np.zeros((2, 2 * n))
    if strain is not None:
        S[:, :n] = strain
    Kp, Kd, KiT, Ks = np.diag(kp), np.diag(kd) / T, np.diag(ki) * T, np.diag(strain_gain) / T
    Ux = -(1.5 * Kp + Kd + 1.5 * KiT) @ C + Ks @ S     # u = Ux x + Up th_prev + Us s_prev + z'
    Up = 0.5 * Kp + Kd + 0.5 * KiT
    d = int(delay_ticks)
    nx = 2 * n + 6 + 2 * d
    ix, ip, iz, is_ = (slice(0, 2 * n), slice(2 * n, 2 * n + 2), slice(2 * n + 2, 2 * n + 4),
                       slice(2 * n + 4, 2 * n + 6))
    f0 = 2 * n + 6                                      # first FIFO slot
    U = np.zeros((2, nx))                               # the command computed this tick
    U[:, ix], U[:, ip], U[:, iz], U[:, is_] = Ux, Up, np.eye(2), -Ks
    Acl = np.zeros((nx, nx))
    applied = U if d == 0 else np.eye(nx)[f0: f0 + 2]
    Acl[ix] = Phi @ np.eye(nx)[ix] + Gam @ applied
    Acl[ip, ix] = C
    Acl[is_, ix] = S[:, :]
    Acl[iz] = np.eye(nx)[iz]
    Acl[iz, ix] += -1.5 * KiT @ C
    Acl[iz, ip] += 0.5 * KiT
    for i in range(d - 1):                              # FIFO: slot i takes slot i + 1
        Acl[f0 + 2 * i: f0 + 2 + 2 * i] = np.eye(nx)[f0 + 2 + 2 * i: f0 + 4 + 2 * i]
    if d:
        Acl[nx - 2:] = U
    return float(np.max(np.abs(np.linalg.eigvals(Acl))))
