"""The design problem: the model on its path and move, the plants it runs on, and how a method is judged.

:func:`prepare` builds a :class:`Problem` from a configuration (model, path, move, natural motion,
servo); the functions below run references on plants and measure them. The pipeline that strings
them together is :mod:`codegen.design.pipeline`; the robust optimizer, :mod:`codegen.design.robust`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from codegen.design.config import DesignConfig
from codegen.control.law import kernel_law
from codegen.model.arm import ArmModel
from codegen.design.natural_motion import peak_frequency
from codegen.design.optimize import OptimizerResult, backward_sensitivity, memory_chunks, optimize, period_counts
from codegen.model.params import ArmParams
from codegen.motion.path import ArcPath, radius_from_elbow, rigid_ik
from codegen.control.joint_servo import JointServo, ServoError, build_servo, loop_frequencies, strain_rows
from codegen.control.arrival import SETTLE_S
from codegen.control.sim import MODE_JOINT, Run, SimResult, simulate
from codegen.model.statics import static_equilibrium
from codegen.motion.trajectory import Harmonic, Quintic, Reference, base_shaper, periods_in_move, rest_to_rest
from codegen.model.zero_dynamics import UnstableZeroDynamics, ZeroDynamics, check_stable, linearize

Progress = Callable[[str], None]

#: the robust structure's residual samples the tip deflections over the hold this often [s]
RESIDUAL_SAMPLE_S = 5e-3
#: control.joint_bandwidth_hz = 0: the bandwidths tried, highest first (pipeline.design)
JOINT_BANDWIDTHS_HZ = (2.0, 1.75, 1.5, 1.25, 1.0, 0.75, 0.5)


class DesignError(ValueError):
    """The configuration is valid on its own but not realizable (workspace, singularity, stability)."""


@dataclass
class Plant:
    """A plant (possibly perturbed) with its rest states at both ends of the move."""

    label: str
    stiffness_scale: float
    payload_scale: float
    params: np.ndarray
    q_start: np.ndarray
    q_end: np.ndarray
    u_end: np.ndarray
    damping_scale: float = 1.0
    delay_ticks: int = 0             # control ticks between command and applied torque (robust structure)
    encoder_lsb_rad: float = 0.0     # the plant's encoder resolution (robust structure; 0 = exact)
    strain_noise: float = 0.0        # RMS noise of the root strain gauges ([sensors] strain)
    seed: int = 0                    # of the strain noise


@dataclass
class Problem:
    """Everything fixed before the harmonics are chosen."""

    config: DesignConfig
    arm: ArmParams
    model: ArmModel
    params: np.ndarray
    arc: ArcPath                  # the nominal arc the true endpoint should follow
    path: ArcPath                 # the controlled point's path (arc, or sag-compensated)
    gains: tuple[float, float]
    f_n: float
    zeta_n: float
    duration: float
    dt: float
    n_move: int
    nominal: Plant
    ctrl_substeps: int = 0        # > 0: the law is sampled every ctrl_substeps steps (digital controller)
    servo: JointServo | None = None   # robust structure (control.structure = "robust"); None: eq. (28)

    @property
    def structure(self) -> str:
        return "robust" if self.servo is not None else "exact"

    def base(self, harmonics: tuple[Harmonic, ...] = ()) -> Reference:
        """w_A of ``[harmonics] base`` and ``base_degree`` with ``harmonics`` on it: the polynomial over the
        move, or shortened by the shaper's length and shaped at f_N, so that either ends at T."""
        hc = self.config.harmonics
        sh = base_shaper(hc.base, self.f_n, self.zeta_n)
        poly = rest_to_rest(hc.base_degree, self.path.length, self.duration - (sh.duration if sh else 0.0))
        return Reference(poly, tuple(harmonics), sh)

    def simulate(self, runs: list[Run], n_steps: int, decimate: int) -> SimResult:
        return simulate(self.model, runs, self.dt, n_steps, decimate, self.ctrl_substeps)

    def with_substeps(self, substeps: int) -> "Problem":
        """This problem with each control tick integrated in ``substeps`` RK4 steps (a sampled
        controller's grid: the tick, the move's ticks and everything else unchanged)."""
        if not self.ctrl_substeps or substeps < 1:
            raise ValueError(f"with_substeps({substeps}) needs a sampled controller and substeps >= 1")
        if substeps == self.ctrl_substeps:
            return self
        T = self.dt * self.ctrl_substeps
        return replace(self, dt=T / substeps, ctrl_substeps=substeps,
                       n_move=self.n_move // self.ctrl_substeps * substeps)

    def coarse(self, dt_target: float) -> "Problem":
        """This problem on the grid of the robust structure's sensitivity runs: each control tick in
        ``round(T / dt_target)`` RK4 steps (at least one) instead of ``control.substeps``. The plant,
        servo, sensing and reference are the same; only the plant's integration is coarser, which
        moves the residual's sensitivities by far less than a chord step on the design grid corrects
        (``optimize``, ``robust_design``). Exact structure, or no coarser grid: this problem itself."""
        cs = self.ctrl_substeps
        if self.servo is None or not cs or not dt_target:
            return self
        sub = max(1, int(round(self.dt * cs / dt_target)))
        return self.with_substeps(sub) if sub < cs else self

    def plant(self, stiffness: float = 1.0, payload: float = 1.0, damping: float = 1.0, delay_ticks: int = 0,
              encoder_lsb_rad: float | None = None, strain_noise: float | None = None, seed: int = 0) -> Plant:
        """A perturbed plant, at rest with the controlled point on the path at both ends. Exact
        encoders (``encoder_lsb_rad = 0``) come with exact, noise-free strain gauges."""
        lsb = self.nominal.encoder_lsb_rad if encoder_lsb_rad is None else encoder_lsb_rad
        noise = self.nominal.strain_noise if strain_noise is None else strain_noise
        if lsb == 0.0:
            noise = 0.0
        if stiffness == 1.0 and payload == 1.0 and damping == 1.0 and delay_ticks == 0 and \
                lsb == self.nominal.encoder_lsb_rad and noise == self.nominal.strain_noise and seed == self.nominal.seed:
            return self.nominal
        pp = self.arm.scaled(stiffness, payload, damping).vector()
        q0, _ = static_equilibrium(self.model, pp, self.path.eval(0.0)[0], self.nominal.q_start)
        q1, u1 = static_equilibrium(self.model, pp, self.path.eval(self.path.length)[0], self.nominal.q_end)
        label = f"k{stiffness:g}-m{payload:g}" + (f"-c{damping:g}" if damping != 1.0 else "") + \
            (f"-d{delay_ticks}" if delay_ticks else "")
        return Plant(label, stiffness, payload, pp, q0, q1, u1, damping, delay_ticks, lsb, noise, seed)

    def run(self, reference: Reference, plant: Plant | None = None) -> Run:
        """The design's reference on ``plant`` under the controller structure that will run.

        Robust structure: the nominal model's feedforward and the joint PID (codegen.control.joint_servo)
        on the plant, sampled like the C, with the plant's encoder resolution and delay: the real
        loop. Exact structure (eq. 28): the linearizing law is built on the plant's own model
        (ideal output tracking), so only the zero dynamics see the perturbation; the nominal law
        on a plant 1 % stiffer drags the joints off in the sampled loop (tests/test_joint_servo.py),
        which is why that structure is kept only for the paper's comparison.
        """
        plant = plant or self.nominal
        x0 = np.concatenate([plant.q_start, np.zeros(self.model.n)])
        if self.servo is not None:
            return Run(plant.params, self.params, self.path, reference, x0, self.gains, MODE_JOINT,
                       self.servo_block(plant))
        return Run(plant.params, plant.params, self.path, reference, x0, self.gains)

    def servo_block(self, plant: Plant) -> np.ndarray:
        """The kernel's joint-servo block for ``plant``'s sensing (encoders, strain gauges) and delay."""
        exact = plant.encoder_lsb_rad == 0.0
        strain_lsb = 0.0 if exact or self.servo.strain_rows is None else self.config.sensors.strain_lsb
        return self.servo.block(plant.encoder_lsb_rad, plant.delay_ticks, strain_lsb, plant.strain_noise, plant.seed)

    def residuals(self, pairs: list[tuple[Reference, "Plant"]], objective: str = "lsq") -> np.ndarray:
        """``(len(pairs), n_res)`` residual vectors of each reference on its plant, one batched
        simulation; the quantity the harmonics are chosen to make small.

        Exact structure: the modal state at the end of the move (``end_residual``): with ideal
        output tracking nothing else moves afterwards. Robust structure: the joints are still
        servoing (tracking error, integrator) when the move ends, so the end state of the
        beams alone does not say what follows; the residual is the tip deflection of each link
        against its static value, sampled every 5 ms over the hold window (``move.hold_s``),
        which is the deflection the metrics report.
        """
        runs = [self.run(ref, pl) for ref, pl in pairs]
        if self.servo is None:
            res = self.simulate(runs, self.n_move, decimate=self.n_move)
            return np.stack([end_residual(self, res.x_final[i], pl, objective, residual_weights(self, pl))
                             for i, (_, pl) in enumerate(pairs)])
        # samples a whole number of control ticks apart, so that the design's grid and the coarser one
        # of the sensitivities (Problem.coarse) sample the same instants: at 1.5 kHz 5 ms is 7.5 ticks,
        # and rounding it in integration steps gave the two grids residuals of different lengths
        cs = max(1, self.ctrl_substeps)
        dec = max(1, int(round(RESIDUAL_SAMPLE_S / (self.dt * cs)))) * cs
        n_hold = int(math.ceil(self.config.move.hold_s / self.dt / dec)) * dec
        n_move = int(math.ceil(self.n_move / dec)) * dec
        res = self.simulate(runs, n_move + n_hold, decimate=dec)
        after = res.t >= self.duration - 1e-12
        d = self.model.tip_deflections_m(res.x[:, after, : self.model.n], self.params)
        out = np.stack([(d[i] - self.model.tip_deflections_m(pl.q_end, self.params)).ravel()
                        for i, (_, pl) in enumerate(pairs)])
        return out / math.sqrt(d.shape[1])

    def quintic(self, duration: float | None = None) -> Quintic:
        return Quintic(self.path.length, duration or self.duration)


# --- geometry and statics ----------------------------------------------------------------
def arc_path(cfg: DesignConfig) -> ArcPath:
    m, pc = cfg.model, cfg.path
    l1, l2 = m.link1.length_m, m.link2.length_m
    r = pc.radius_m or radius_from_elbow(l1, l2, pc.elbow_angle_rad)
    lo, hi = abs(l1 - l2), l1 + l2
    margin = 1e-3 * hi
    if not lo + margin < r < hi - margin:
        raise DesignError(
            f"path.radius_m = {r:.6g} m leaves the workspace or reaches a kinematic singularity: "
            f"the reachable annulus is ({lo:.6g}, {hi:.6g}) m and its boundary is singular"
        )
    return ArcPath(r, pc.start_angle_rad, pc.span_rad)


def _check_path(model: ArmModel, p: np.ndarray, path: ArcPath, elbow_sign: float, min_sin: float = 0.05) -> None:
    """The elbow must stay away from the stretched/folded singularity along the whole path."""
    for s in np.linspace(0.0, path.length, 33):
        P = path.eval(s)[0]
        phi = rigid_ik(P, p[0], p[1], elbow_sign)
        if abs(math.sin(phi[1] - phi[0])) < min_sin:
            raise DesignError(
                f"path passes near a kinematic singularity at p = {s:.4g} rad (elbow angle "
                f"{phi[1] - phi[0]:.4g} rad); change path.radius_m or path.elbow_angle_rad"
            )


def _compensate(model: ArmModel, p: np.ndarray, arc: ArcPath, q_guess: list[np.ndarray]) -> ArcPath:
    """Shift the controlled path so that the *true* endpoint rests on the arc at both ends."""
    rho, alpha = [0.0, 0.0], [0.0, 0.0]
    for i, s in enumerate((0.0, arc.length)):
        target = arc.nominal_point(s)
        y_target = target.copy()
        q = q_guess[i]
        for _ in range(6):
            q, _ = static_equilibrium(model, p, y_target, q)
            y, _ = model.output(q, p)
            tip = model.points(q, p)["tip"]
            y_target = y_target + (target - tip)
        th = arc.start_rad + arc.direction * s
        rho[i] = float(np.hypot(*y_target) - arc.radius)
        alpha[i] = float(math.atan2(y_target[1], y_target[0]) - th)
        alpha[i] = (alpha[i] + math.pi) % (2 * math.pi) - math.pi
    return arc.compensated(tuple(rho), tuple(alpha))


def zero_dynamics_along(model: ArmModel, p: np.ndarray, path: ArcPath, elbow_sign: float, n: int = 9) -> list[tuple[float, ZeroDynamics, np.ndarray]]:
    out = []
    q = None
    for s in np.linspace(0.0, path.length, n):
        q, _ = static_equilibrium(model, p, path.eval(s)[0], q, elbow_sign)
        out.append((float(s), linearize(model, p, q), q.copy()))
    return out


def lambda_stability_limit(model: ArmModel, arm: ArmParams, path: ArcPath, elbow_sign: float, tol: float = 1e-3,
                           along: bool = False) -> float:
    """Largest lambda in [0, 1] with stable zero dynamics (bisection): at both ends of the path, or
    with ``along`` at the path points the design's refusal checks (:func:`zero_dynamics_along`)."""
    def stable(lam: float) -> bool:
        p = arm.with_lambda(lam).vector()
        if along:
            return max(z.max_real for _, z, _ in zero_dynamics_along(model, p, path, elbow_sign)) <= 0.0
        for s in (0.0, path.length):
            q, _ = static_equilibrium(model, p, path.eval(s)[0], None, elbow_sign)
            if linearize(model, p, q).max_real > 0:
                return False
        return True

    if stable(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


# --- residual measures -------------------------------------------------------------------
@dataclass
class MethodRun:
    name: str
    plant: Plant
    reference: Reference
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    @property
    def duration(self) -> float:
        return self.reference.duration


def residual_ratio(m: dict) -> float:
    """Peak residual deflection over the hold against the move's own peak dynamic deflection, of a
    :func:`metrics` dict (design.json's ``residual`` rows are such dicts): the frontier's and the
    sweep's residual ratio."""
    return m["peak_beam_deflection_m"] / max(m["peak_dynamic_deflection_m"], 1e-300)


def metrics(problem: Problem, r: MethodRun, hold_s: float) -> dict:
    n = problem.model.n
    T = r.duration
    q = r.x[:, :n]
    after = (r.t >= T - 1e-12) & (r.t <= T + hold_s + 1e-12)
    during = r.t <= T + 1e-12
    residual = problem.model.residual_deflection_m(q, r.plant.q_end, problem.params)
    peak_defl = float(np.max(residual[after]))
    ripple = float(np.max(np.abs(r.u[after] - r.plant.u_end)))
    settle = r.t >= T + min(SETTLE_S, hold_s) - 1e-12
    y_end = problem.path.eval(problem.path.length)[0]
    y = problem.model.output_many(q[settle][:: max(1, int(settle.sum() // 50))], problem.params)
    # dp: the harmonics' share over their base w_A; a shaper baseline's departure from its quintic
    ref = r.reference
    pa = Reference(ref.quintic, (), ref.shaper if ref.harmonics else None).eval(r.t)[0]
    dp = ref.eval(r.t)[0] - pa
    return {
        "peak_beam_deflection_m": peak_defl,
        "peak_torque_ripple_nm": ripple,
        "max_torque_nm": float(np.max(np.abs(r.u))),
        "duration_s": float(T),
        "max_abs_delta_p_rad": float(np.max(np.abs(dp[during]))),
        "peak_dynamic_deflection_m": float(np.max(residual[during])),
        # the controlled point against the end of the path from 1 s after arrival on (integral action)
        "final_position_error_m": float(np.max(np.linalg.norm(y - y_end, axis=1))),
    }


def path_errors(problem: Problem, r: MethodRun, stride: int = 1) -> dict:
    """Controlled point against ``P(p(t))`` and true endpoint against the arc."""
    m, pc = problem.model, problem.params
    idx = np.arange(0, len(r.t), stride)
    p_t = r.reference.eval(r.t[idx])[0]
    P = problem.path.eval(p_t)[0]
    ctrl = m.output_many(r.x[idx, : m.n], pc)
    tip = m.points_many(r.x[idx, : m.n], r.plant.params)["tip"]
    tip_arc = problem.arc.distance_from_arc(tip)
    return {
        "controlled_point_max_error_m": float(np.max(np.linalg.norm(ctrl - P, axis=1))),
        "true_endpoint_max_deviation_m": float(np.max(tip_arc)),
        "true_endpoint_start_deviation_m": float(tip_arc[0]),
        "true_endpoint_end_deviation_m": float(tip_arc[-1]),
        "_series": {"t": r.t[idx], "controlled": np.linalg.norm(ctrl - P, axis=1), "true_endpoint": tip_arc},
    }


# --- pipeline ------------------------------------------------------------------------------
def prepare(cfg: DesignConfig, progress: Progress | None = None,
            bandwidths_hz: tuple[float, ...] = JOINT_BANDWIDTHS_HZ) -> tuple[Problem, dict]:
    """Model, path, stability checks and the natural motion; returns the problem and diagnostics.

    ``control.joint_bandwidth_hz = 0`` takes the first of ``bandwidths_hz`` whose servo builds; the
    problem's config then names it, so every later step (the robust design's workers included) builds
    the same servo. ``diag["bandwidth_trials"]`` lists the refused ones."""
    say = progress or (lambda s: None)
    arm = cfg.arm_params()
    say(f"model: {arm.n_modes[0]}+{arm.n_modes[1]} assumed modes (derivation and C kernel cached)")
    model = ArmModel.get(*arm.n_modes)
    p = arm.vector()
    arc = arc_path(cfg)
    sign = cfg.path.elbow_sign
    _check_path(model, p, arc, sign)

    zd_path = zero_dynamics_along(model, p, arc, sign)
    worst = max(zd_path, key=lambda e: e[1].max_real)
    try:
        check_stable(arm.output_lambda, worst[1].max_real, f" at p = {worst[0]:.3g} rad")
    except UnstableZeroDynamics as e:
        lim = lambda_stability_limit(model, arm, arc, sign, along=True)
        lim = math.floor(lim * 1000) / 1000      # printed rounded down, so the number given is stable
        raise UnstableZeroDynamics(f"{e}; the largest stable lambda on this arm and path is {lim:.3f}") from None
    q_start, q_end = zd_path[0][2], zd_path[-1][2]
    path = _compensate(model, p, arc, [q_start, q_end]) if cfg.path.compensate_static_sag else arc
    if path is not arc:
        q_start, _ = static_equilibrium(model, p, path.eval(0.0)[0], q_start)
        q_end, _ = static_equilibrium(model, p, path.eval(path.length)[0], q_end)

    zd_end = linearize(model, p, q_end)
    f_eig = float(zd_end.frequencies_hz()[0])
    zeta = float(zd_end.damping_ratios()[0])
    wc = 2 * math.pi * cfg.move.tracking_bandwidth_hz
    if cfg.move.tracking_bandwidth_hz > 0.5 * f_eig:
        raise DesignError(
            f"move.tracking_bandwidth_hz = {cfg.move.tracking_bandwidth_hz:g} Hz is not well below the "
            f"first zero-dynamics mode ({f_eig:.4g} Hz); use at most {0.5 * f_eig:.3g} Hz"
        )
    gains = (wc * wc, 2 * wc)

    rate = cfg.move.control_rate_hz
    if rate > 0:
        cs = 2 * int(math.ceil(1.0 / (rate * cfg.move.dt_s * 2)))
        dt_grid = 1.0 / (rate * cs)
    else:
        cs, dt_grid = 0, cfg.move.dt_s
    u_start = static_equilibrium(model, p, path.eval(0.0)[0], q_start)[1]
    u_end = static_equilibrium(model, p, path.eval(path.length)[0], q_end)[1]
    servo, lsb, cfg, trials = _servo(cfg, model, p, path, q_start, u_start, q_end, u_end, bandwidths_hz)
    if servo is not None:
        # the arm's first mode under the joint servo, not with the output held (zero dynamics)
        f_loop, z_loop = loop_frequencies(model, p, q_end, servo)
        f_eig, zeta = float(f_loop[0]), float(z_loop[0])

    # natural motion: w_A only over natural_motion_duration_s, then hold
    say("natural motion: w_A-only move and residual vibration" + (" (joint servo)" if servo else ""))
    Tn = cfg.move.natural_motion_duration_s
    dtn = dt_grid if rate > 0 else min(cfg.move.dt_s * 2, 5e-4)
    nn = int(round((Tn + cfg.move.natural_motion_hold_s) / dtn))
    if cs:
        nn = int(math.ceil(nn / cs)) * cs
    x0 = np.concatenate([q_start, np.zeros(model.n)])
    dec = max(1, int(round(1e-3 / dtn)))
    nat_ref = Reference(Quintic(path.length, Tn))
    strain_on = servo is not None and servo.strain_rows is not None
    strain_noise = cfg.sensors.strain_noise if strain_on else 0.0
    nat_run = (Run(p, p, path, nat_ref, x0, gains, MODE_JOINT,
                   servo.block(lsb, 0, cfg.sensors.strain_lsb if strain_on else 0.0, strain_noise)) if servo
               else Run(p, p, path, nat_ref, x0, gains))
    nat = simulate(model, [nat_run], dtn, nn, dec, cs)
    after = nat.t >= Tn + 0.5
    sig = nat.x[0, after, 2 : model.n]
    if servo is not None:
        # tip deflections in metres, not unit-variance modal coordinates: under the servo the higher
        # modes carry encoder-quantization noise that normalization would make dominant
        sig = model.tip_deflections_m(nat.x[0, after, : model.n], p)
        spec = peak_frequency(sig, fs=1.0 / (dtn * dec), min_hz=0.5, detrend="linear")
    else:
        spec = peak_frequency(sig, fs=1.0 / (dtn * dec))
    f_n = spec.peak_hz
    if not 0.05 <= f_n <= 1000.0:
        raise DesignError(f"natural motion: the residual vibration's PSD peaks at {f_n:.4g} Hz, outside [0.05, 1000] Hz; "
                          "the move.natural_motion_* settings or the arm are not giving a usable vibration")

    duration = cfg.move.periods / f_n
    sh = base_shaper(cfg.harmonics.base, f_n, zeta)
    if sh is not None and not sh.duration <= duration / 2:
        raise DesignError(f"harmonics.base = {cfg.harmonics.base!r}: the shaper lasts {sh.duration:.4g} s at f_N = {f_n:.4g} Hz, "
                          f"more than half the {duration:.4g} s move (move.periods = {cfg.move.periods}); "
                          "use more periods or base = \"quintic\"")
    counts = _period_counts(cfg.harmonics.k, "harmonics.k", cfg, f_n, duration)
    lcm = 1
    for c in counts + _robust_extra_counts(cfg, f_n, duration):
        lcm = lcm * c // math.gcd(lcm, c)
    if cs:
        # digital controller: the grid is the control tick split in cs steps; the law samples
        # the reference at mid-tick, so period boundaries need not fall on the grid
        dt = dt_grid
        n_move = int(math.ceil(duration / dt / cs)) * cs
    else:
        n_move = int(math.ceil(duration / cfg.move.dt_s / lcm)) * lcm
        dt = duration / n_move
    nominal = Plant("nominal", 1.0, 1.0, p, q_start, q_end, u_end, encoder_lsb_rad=lsb, strain_noise=strain_noise)
    problem = Problem(cfg, arm, model, p, arc, path, gains, f_n, zeta, duration, dt, n_move, nominal, cs, servo)
    problem, base_check = choose_base_degree(problem, say)
    diag = {
        "f_psd": f_n, "f_eigen": f_eig, "zeta": zeta, "spectrum": spec, "natural": nat,
        "natural_move_s": Tn, "zero_dynamics_path": [(s, z.max_real) for s, z, _ in zd_path],
        "zero_dynamics_end": zd_end, "period_counts": counts, "bandwidth_trials": trials, "base_check": base_check,
    }
    return problem, diag


#: [harmonics] base_degree = 0: the degrees tried in turn; the last is taken whatever its torque change
AUTO_BASE_DEGREES = (7, 5)


def base_torque_change(problem: Problem) -> float:
    """max |u_base - u_ct| / max |u_ct| over the move on the nominal plant: how far w_A alone (every
    amplitude zero) moves the controller's torque from computed torque's (the plain quintic), on the
    sensitivity runs' grid. The design's torque_change_ratio is this plus the harmonics' share (1e-5 to
    1e-3 of computed torque's peak on the robust structure, whose optimizer keeps only strong directions)."""
    pr = problem.coarse(problem.config.optimizer.sensitivity_dt_s)
    ct, base = run_methods(pr, {"computed_torque": Reference(pr.quintic()), "base": pr.base()}, [pr.nominal], 0.0)
    n = min(len(ct.t), len(base.t))
    move = ct.t[:n] <= pr.duration + 1e-12
    return float(np.max(np.abs(base.u[:n][move] - ct.u[:n][move])) / np.max(np.abs(ct.u[:n][move])))


def choose_base_degree(problem: Problem, progress: Progress | None = None) -> tuple[Problem, dict | None]:
    """``[harmonics] base_degree = 0``: the problem on the first of AUTO_BASE_DEGREES whose base alone
    changes the torque by at most ``harmonics.max_torque_change`` (:func:`base_torque_change`), else on
    the last; the problem's config then names the degree, so every later step builds the same w_A. The
    septic comes first: its jerk is zero at both ends, so the impulses' ends ring no link mode (3 to 23 dB
    more below computed torque than the quintic on the configs measured), but its peak acceleration is
    7.5 span/T^2 against the quintic's 5.8, so on long light arms its torques differ more from computed
    torque's. Returns the record for design.json (``base_check``), None for an explicit degree."""
    hc = problem.config.harmonics
    if hc.base_degree != 0:
        return problem, None
    say = progress or (lambda s: None)

    def on(degree: int) -> Problem:
        return replace(problem, config=replace(problem.config, harmonics=replace(hc, base_degree=degree)))

    rec = {"automatic": True, "max_torque_change": hc.max_torque_change, "dropped": []}
    *tried, last = AUTO_BASE_DEGREES
    for degree in tried:
        pr = on(degree)
        change = base_torque_change(pr)
        if change <= hc.max_torque_change:
            return pr, {**rec, "degree": degree, "torque_change_ratio": change}
        rec["dropped"].append({"degree": degree, "torque_change_ratio": change})
        say(f"harmonics.base_degree = 0: the degree-{degree} base changes the torque by {100 * change:.2f} % "
            f"(harmonics.max_torque_change {100 * hc.max_torque_change:g} %); trying degree {last}")
    return on(last), {**rec, "degree": last}


def _servo(cfg: DesignConfig, model: ArmModel, p: np.ndarray, path: ArcPath, q_start, u_start, q_end, u_end,
           candidates: tuple[float, ...] = JOINT_BANDWIDTHS_HZ) -> tuple[JointServo | None, float, DesignConfig, list[dict]]:
    """The robust structure's joint servo, the encoder LSB [rad], ``cfg`` with the bandwidth that servo
    has and the automatic bandwidths refused on the way ({bandwidth_hz, refused}); (None, 0, cfg, [])
    for the exact law."""
    ctl = cfg.control
    if ctl.structure == "exact":
        if cfg.sensors.strain:
            raise DesignError("sensors.strain = true needs control.structure = \"robust\": the exact structure "
                              "measures every modal coordinate already and has no strain-rate term")
        return None, 0.0, cfg, []
    if cfg.move.control_rate_hz <= 0:
        raise DesignError("control.structure = \"robust\" is a digital controller: move.control_rate_hz must be > 0 "
                          "(or use control.structure = \"exact\" for the continuous-time law)")
    if cfg.model.output_lambda != 0.0:
        raise DesignError(f"control.structure = \"robust\" servos the joints onto the rigid inverse kinematics of the "
                          f"path, so the controlled point must be the rigid endpoint: model.output_lambda must be 0 "
                          f"(got {cfg.model.output_lambda:g}); use control.structure = \"exact\" for lambda > 0")
    m = cfg.model
    plants = _stability_plants(cfg, model, path, q_end)
    u_scale = float(max(np.max(np.abs(u_start)), np.max(np.abs(u_end))))

    def build(bw: float) -> JointServo:
        return build_servo(model, p, path, m.link1.length_m, m.link2.length_m, cfg.path.elbow_sign, q_start,
                           u_start, q_end, bw, cfg.move.control_rate_hz, ctl.integrator_limit_nm, u_scale,
                           ctl.delay_margin_ticks, ctl.payload_transfer_s, ctl.payload_limit_kg, plants, _strain(cfg))

    lsb = 2 * math.pi / cfg.sensors.encoder_counts_per_rev
    if ctl.joint_bandwidth_hz > 0:
        try:
            return build(ctl.joint_bandwidth_hz), lsb, cfg, []
        except ServoError as e:
            raise DesignError(str(e)) from None
    trials = []
    for bw in candidates:
        try:
            servo = build(bw)
        except ServoError as e:
            trials.append({"bandwidth_hz": bw, "refused": str(e)})
            continue
        return servo, lsb, replace(cfg, control=replace(ctl, joint_bandwidth_hz=bw)), trials
    why = "; ".join(f"{t['bandwidth_hz']:g} Hz: {t['refused']}" for t in trials) or "none is left to try"
    raise DesignError(f"control.joint_bandwidth_hz = 0 (automatic): no bandwidth of {list(candidates)} Hz gives a "
                      f"usable servo ({why})")


def strain_record(problem: Problem) -> dict | None:
    """design.json's control.strain: the gauges the controller reads, or None without them."""
    sv, s = problem.servo, problem.config.sensors
    if sv is None or sv.strain_rows is None:
        return None
    return {"gauge_offset_m": s.strain_gauge_offset_m, "lsb": s.strain_lsb, "noise_rms": s.strain_noise,
            "rate_gain": list(sv.strain_gain), "rows": sv.strain_rows.tolist()}


def _strain(cfg: DesignConfig) -> tuple[np.ndarray, float] | None:
    """The root strain gauges' rows and the configured strain-rate gain, or None without strain sensing."""
    s, m = cfg.sensors, cfg.model
    if not s.strain:
        return None
    n1, n2 = cfg.arm_params().n_modes
    return (strain_rows(n1, n2, m.link1.length_m, m.link2.length_m, s.strain_gauge_offset_m),
            cfg.control.strain_rate_gain)


#: the plants the servo's sampled loop must be stable on (with the delay margin): the corners of
#: verify's mismatch grid (stiffness, payload) with half the modal damping
STABILITY_CORNERS = [(k, m, 0.5) for k in (0.8, 1.2) for m in (0.5, 1.5)]


def _stability_plants(cfg: DesignConfig, model: ArmModel, path: ArcPath, q_end: np.ndarray
                      ) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for k, m, c in STABILITY_CORNERS:
        pp = cfg.arm_params().scaled(k, m, c).vector()
        out.append((pp, static_equilibrium(model, pp, path.eval(path.length)[0], q_end)[0]))
    return out


def configured_plant(problem: Problem) -> Plant:
    """The ``[plant]`` section as a Plant (the nominal one when it asks for nothing else). The exact
    structure's loop models neither delay nor encoders: asking for them there is an error."""
    pc = problem.config.plant
    if problem.servo is None and (pc.delay_ticks or pc.encoder_counts_per_rev):
        raise DesignError("plant.delay_ticks and plant.encoder_counts_per_rev need control.structure = \"robust\": "
                          "the exact structure's loop measures every state exactly and has no command delay")
    lsb = 2 * math.pi / pc.encoder_counts_per_rev if pc.encoder_counts_per_rev else None
    noise = pc.strain_noise if pc.strain_noise >= 0 else None
    return problem.plant(pc.stiffness_scale, pc.payload_scale, pc.damping_scale, pc.delay_ticks, lsb, noise, pc.seed)


def _period_counts(ks, field: str, cfg: DesignConfig, f_n: float, duration: float) -> list[int]:
    """Full periods of each ``k f_N`` in the move; a harmonic that does not fit names ``field``."""
    out = []
    for k in ks:
        try:
            out.append(periods_in_move(k, f_n, duration))
        except ValueError as e:
            raise DesignError(f"{field}: {e} (move.periods = {cfg.move.periods})") from None
    return out


def _robust_extra_counts(cfg: DesignConfig, f_n: float, duration: float) -> list[int]:
    """Period counts of the robust design's extra harmonics: their period boundaries must fall
    on step boundaries too (``pddot`` of the paper's basis jumps there). Empty unless robust
    design is enabled, so the nominal design's step is unchanged."""
    if not cfg.robust.enabled:
        return []
    return _period_counts(cfg.robust.extra_k, "robust.extra_k", cfg, f_n, duration)


def mismatch_closed_loop_eigenvalues(problem: Problem, stiffness: float) -> np.ndarray:
    """Eigenvalues of the closed loop at rest when the law keeps the nominal model and the
    plant's stiffness is scaled (linearized by central differences)."""
    m = problem.model
    pp = problem.arm.scaled(stiffness).vector()
    ref = np.array([problem.path.length, 0.0, 0.0])

    def f(x):
        q, qd = x[: m.n], x[m.n :]
        u = kernel_law(m, q, qd, problem.params, problem.path, ref, problem.gains)
        return np.concatenate([qd, m.accel(q, qd, u, pp)])

    x = np.concatenate([problem.nominal.q_end, np.zeros(m.n)])
    A = np.empty((2 * m.n, 2 * m.n))
    h = 1e-7
    for k in range(2 * m.n):
        e = np.zeros(2 * m.n)
        e[k] = h
        A[:, k] = (f(x + e) - f(x - e)) / (2 * h)
    return np.linalg.eigvals(A)


def invariant_reference(problem: Problem, amplitudes: np.ndarray | None = None) -> Reference:
    cfg = problem.config.harmonics
    hs, k0 = [], 0
    for k in cfg.k:
        n = periods_in_move(k, problem.f_n, problem.duration)
        a = np.zeros(n) if amplitudes is None else amplitudes[k0 : k0 + n]
        hs.append(Harmonic(k, problem.f_n, tuple(float(v) for v in a), cfg.phase_rad, cfg.basis))
        k0 += n
    return problem.base(tuple(hs))


def residual_weights(problem: Problem, plant: Plant | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Energy-norm weights of the modal coordinates: ``||r||^2 / 2`` is the linearized
    residual vibration energy of the beams at the end of the move.

    The joints are left out on purpose: with exact tracking they are on the path anyway, and
    with a sampled controller their small tracking error is the output loop's to remove
    (slowly, far below the first mode), not the harmonics'.
    """
    from codegen.model.statics import force_jacobians
    plant = plant or problem.nominal
    m = problem.model
    z = slice(2, m.n)
    M = m.mass(plant.q_end, plant.params)[z, z]
    K, _ = force_jacobians(m, plant.q_end, np.zeros(m.n), plant.params)
    K = -0.5 * (K + K.T)[z, z]
    w, V = np.linalg.eigh(K)
    floor = 1e-6 * np.max(np.abs(w))
    Kw = (V * np.sqrt(np.maximum(np.abs(w), floor))) @ V.T
    Mw = np.linalg.cholesky(M).T
    return Kw, Mw


def end_residual(problem: Problem, x_end: np.ndarray, plant: Plant, objective: str,
                 weights: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    n = problem.model.n
    dq = x_end[..., :n] - plant.q_end
    dv = x_end[..., n:]
    if objective == "lsq":
        Kw, Mw = weights
        return np.concatenate([dq[..., 2:] @ Kw.T, dv[..., 2:] @ Mw.T], axis=-1)
    a = problem.config.optimizer.l1_weights
    wn = 2 * math.pi * problem.f_n
    a3 = a[2] or 1.0 / wn
    a4 = a[3] or 1.0 / wn
    return np.concatenate([a[0] * dq[..., :2], a[1] * dq[..., 2:], a3 * dv[..., :2], a4 * dv[..., 2:]], axis=-1)


#: the sensitivity's singular-value cut per structure (optimizer.rcond = 0). Robust structure:
#: the servo already damps the modes, so computed torque leaves little residual; the sensitivity
#: then has a few strong directions and a cliff of weak ones (preset: 5.8e-5, 1.6e-5, 1.2e-5, then
#: 7.6e-8 ...), and the amplitudes along the weak ones are large (max |dp| 0.03 rad against 4e-4)
#: for a few dB on the model itself while they multiply the residual of every mismatched plant
#: (payload x1.5: 30x computed torque's). Measured in tests/test_design.py.
RCOND_DEFAULT = {"exact": 1e-6, "robust": 1e-2}


def optimizer_rcond(problem: Problem) -> float:
    return problem.config.optimizer.rcond or RCOND_DEFAULT[problem.structure]


def optimize_harmonics(problem: Problem, progress: Progress | None = None) -> tuple[Reference, OptimizerResult]:
    cfg = problem.config.optimizer
    base = invariant_reference(problem)
    n_amp = len(base.amplitude_vector())
    # the sensitivities are finite differences: encoder quantization would make them noise, so the
    # amplitudes are fitted with exact joint sensing (every evaluation then runs the real encoders)
    plant = problem.plant(encoder_lsb_rad=0.0)

    coarse = problem.coarse(cfg.sensitivity_dt_s)

    def evaluate(amps: list[np.ndarray], pr: Problem = problem) -> np.ndarray:
        return pr.residuals([(base.with_amplitudes(a), plant) for a in amps], cfg.objective)

    # the finite differences on the coarser grid, the residual and every chord step on the design's
    sens = None if coarse is problem else (lambda amps: evaluate(amps, coarse))
    measured = None
    if problem.servo is not None and cfg.memory_tol > 0:
        def measured():
            return backward_sensitivity(sens or evaluate, period_counts(base), cfg.step, cfg.memory_tol,
                                        memory_chunks(base))
    opt = optimize(evaluate, n_amp, cfg.objective, cfg.step, cfg.max_iterations, cfg.tolerance,
                   rcond=optimizer_rcond(problem), progress=progress, sensitivity=sens, measured=measured)
    return base.with_amplitudes(opt.amplitudes), opt


def computed_torque_reference(problem: Problem, family: Reference | None = None) -> Reference:
    """Computed torque's reference: the quintic alone, written as ``family`` (an invariant reference)
    with every amplitude zero. That sums to the quintic's numbers to the bit, and a batch then runs
    ``family``'s references on the same plant as forks of it from their first nonzero period
    (:func:`codegen.control.sim.fork_plan`) instead of from rest: under the robust structure the
    optimizer leaves the move's first periods at zero (optimize.backward_sensitivity). A family on a
    shaped or septic base (``[harmonics] base``, ``base_degree``) is not computed torque with its amplitudes
    zero: the plain quintic."""
    if family is None or problem.servo is None or not family.on_plain_quintic:
        return Reference(problem.quintic())
    return family.with_amplitudes(np.zeros(len(family.amplitude_vector())))


def shaped_reference(problem: Problem, name: str) -> Reference:
    return Reference(problem.quintic(), (), base_shaper(name, problem.f_n, problem.zeta_n))


def run_methods(problem: Problem, refs: dict[str, Reference], plants: list[Plant], hold_s: float) -> list[MethodRun]:
    """Every method on every plant in one batched simulation, through ``hold_s`` after each move."""
    longest = max(r.duration for r in refs.values()) + hold_s
    n_steps = int(math.ceil(longest / problem.dt))
    dec = max(1, int(round(1e-3 / problem.dt)))
    step = dec * max(1, problem.ctrl_substeps) // math.gcd(dec, max(1, problem.ctrl_substeps))
    n_steps = int(math.ceil(n_steps / step)) * step
    combos = [(name, ref, pl) for pl in plants for name, ref in refs.items()]
    res = problem.simulate([problem.run(ref, pl) for _, ref, pl in combos], n_steps, dec)
    return [MethodRun(name, pl, ref, res.t, res.x[i], res.u[i]) for i, (name, ref, pl) in enumerate(combos)]
