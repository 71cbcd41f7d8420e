"""Robust invariant harmonics: amplitudes designed against a set of plant models.

For every plant model the end-of-move state is almost affine in the amplitudes,
``r_m(A) = r_m + G_m A`` (energy-norm weighted, as in the nominal design). One batched
simulation gives all ``G_m``; the robust amplitudes then solve a stacked problem:

* ``minimax``: an LP minimizing the worst component of ``w_m (r_m + G_m A)`` over all
  models, with ``w_m = 1 / ||r_m||`` (relative to computed torque on that plant, which is
  exactly what the target "x dB below computed torque on every plant" asks), and the
  predicted torque change bounded linearly (the torque is affine in A as well);
* ``weighted_sum``: the Tikhonov-regularized least squares of the same stacked residuals.

The residual of a fixed design oscillates quickly with the plant's frequency (the free
vibration's phase at the end of the move turns by 2 pi * periods * df / f_N), so a few
models leave bumps in between. An exchange step (as in Remez' algorithm) screens a grid
of plants, adds the worst one to the model set and solves again, until every grid plant
meets the target margin or the round budget is spent.

Invariance is untouched: the amplitudes are per full period of each harmonic, so
``p(T)`` and ``pdot(T)`` are those of the quintic whatever the optimizer picks, and the
move time is the nominal one.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from codegen.common.tasks import TaskPool
from codegen.control.sim import simulate
from codegen.design.optimize import (backward_sensitivity, difference_columns, memory_chunks, period_counts,
                                     step_batch)
from codegen.motion.trajectory import Harmonic, Reference, periods_in_move

Progress = Callable[[str], None]


@dataclass
class RobustResult:
    reference: Reference
    models: list[tuple[float, float]]          # (stiffness, payload) the amplitudes were designed against
    added_models: list[tuple[float, float]]    # of which added by the exchange step
    screening: list[dict]                      # last screening grid: plant, relative residual [dB]
    harmonics_k: list[float]
    predicted_torque_change: float
    simulations: int
    wall_s: float
    history: list[dict] = field(default_factory=list)
    sensitivity_dt_s: float = 0.0     # the grid of the sensitivities and the screening (offsets and rounds: the design's)
    active: np.ndarray | None = None  # the amplitudes the sensitivities measured (the others zero); None: all


def robust_harmonic_ks(problem, rc) -> list[float]:
    """The nominal harmonics plus the configured extra ones (all must fit the move)."""
    ks = list(problem.config.harmonics.k)
    for k in rc.extra_k:
        if k not in ks:
            ks.append(k)
    return ks


def robust_base(problem, ks: list[float]) -> Reference:
    cfg = problem.config.harmonics
    hs = []
    for k in ks:
        n = periods_in_move(k, problem.f_n, problem.duration)
        hs.append(Harmonic(k, problem.f_n, (0.0,) * n, cfg.phase_rad, cfg.basis))
    return problem.base(tuple(hs))


def _aligned_steps(problem, base: Reference, dt_target: float) -> tuple[float, int]:
    """A step close to ``dt_target`` that puts every period boundary on a step boundary.

    With a sampled (digital) controller the grid is the problem's: the control tick fixes it.
    """
    if problem.ctrl_substeps:
        return problem.dt, problem.n_move
    lcm = 1
    for h in base.harmonics:
        c = len(h.amplitudes)
        lcm = lcm * c // math.gcd(lcm, c)
    n = int(math.ceil(problem.duration / dt_target / lcm)) * lcm
    return problem.duration / n, n


def sensitivity_grid(problem, rc):
    """``problem`` on the grid of the robust design's sensitivity and screening runs
    (``rc.sensitivity_dt_s``, 0: the design's step; :meth:`Problem.coarse`)."""
    return problem.coarse(rc.sensitivity_dt_s or problem.config.move.dt_s)


def _model_plant(problem, key: tuple[float, float]):
    """A plant of the model set (stiffness, payload) as the optimizer sees it: exact joint sensing, since
    finite-difference sensitivities through encoder rounding would be noise (the verification on the
    screening grid, robust_summary, runs the real encoders)."""
    return problem.plant(*key, encoder_lsb_rad=0.0)


def grid(lo_hi: tuple[float, float], step: float) -> list[float]:
    lo, hi = lo_hi
    n = max(1, int(round((hi - lo) / step)))
    return [round(lo + (hi - lo) * i / n, 6) for i in range(n + 1)]


def local_residuals(problem, base: Reference, dt: float, n_steps: int, plants, amps: list[np.ndarray],
                    substeps: int = 0) -> np.ndarray:
    """``(len(plants), len(amps), n_res)`` end residuals of ``base`` with each amplitude vector on
    each plant, one batched simulation in this process; ``substeps`` > 0: the robust structure's
    runs on that grid (:meth:`Problem.coarse`) instead of the design's."""
    from codegen.design.problem import end_residual, residual_weights
    pr = problem.with_substeps(substeps) if substeps and problem.servo is not None else problem
    if pr.servo is not None:   # the real loop's residual over the hold window (Problem.residuals)
        R = pr.residuals([(base.with_amplitudes(a), pl) for pl in plants for a in amps])
        return R.reshape(len(plants), len(amps), -1)
    runs = [pr.run(base.with_amplitudes(a), pl) for pl in plants for a in amps]
    res = simulate(pr.model, runs, dt, n_steps, decimate=n_steps, ctrl_substeps=pr.ctrl_substeps)
    xf = res.x_final.reshape(len(plants), len(amps), -1)
    return np.stack([end_residual(pr, xf[i], pl, "lsq", residual_weights(pr, pl)) for i, pl in enumerate(plants)])


@lru_cache(maxsize=2)
def _worker_problem(config_json: str):
    """The design problem of a config, built once per worker process (prepare is deterministic:
    the same config gives the client's problem, natural motion and servo included)."""
    from codegen.design.config import config_from_dict
    from codegen.design.problem import prepare
    data = json.loads(config_json)
    return prepare(config_from_dict(data, name=data.get("name", "custom")))[0]


def residuals_task(config_json: str, base: Reference, dt: float, n_steps: int, plants, amps,
                   substeps: int = 0) -> np.ndarray:
    """:func:`local_residuals` on a worker (the task ``design --robust --workers/--scheduler`` submits)."""
    return local_residuals(_worker_problem(config_json), base, dt, n_steps, plants, amps, substeps)


class _Models:
    """Per-model offsets, sensitivities and weights, extended model by model.

    The offsets ``r0`` and every residual the rounds solve against are on the design grid; the
    sensitivities ``G`` are on ``sens_substeps`` steps per tick where that is coarser (the runs
    that are 64 of each model's 65)."""

    def __init__(self, problem, base: Reference, dt: float, n_steps: int, step: float, pool: TaskPool | None = None,
                 sens_substeps: int = 0, known: dict | None = None):
        self.problem, self.base, self.dt, self.n, self.step = problem, base, dt, n_steps, step
        self.sens_substeps = sens_substeps
        # (stiffness, payload) -> (r0, G) computed elsewhere with these very runs (nominal_sensitivity)
        self.known = dict(known or {})
        # a distributed pool gets the batches as tasks, each worker rebuilding the problem from the config
        self.pool = pool if pool is not None and pool.distributed else None
        self._config_json = json.dumps(problem.config.to_dict()) if self.pool is not None else ""
        self.n_amp = len(base.amplitude_vector())
        #: the amplitudes the sensitivities measure (optimize.backward_sensitivity); None: all
        self.active: np.ndarray | None = None
        self.keys: list[tuple[float, float]] = []
        self.r0: list[np.ndarray] = []
        self.G: list[np.ndarray] = []
        self.simulations = 0

    def residuals(self, plants, amps: list[np.ndarray], substeps: int = 0, base: Reference | None = None) -> np.ndarray:
        """``(len(plants), len(amps), n_res)`` end residuals (``substeps``: see :func:`local_residuals`)
        of ``base`` (None: the models' family) with each amplitude vector: one batch here, or one task
        per group of plants (every simulation is independent, so the split changes no number)."""
        base = self.base if base is None else base
        self.simulations += len(plants) * len(amps)
        if self.pool is None or len(plants) < 2:
            return local_residuals(self.problem, base, self.dt, self.n, plants, amps, substeps)
        n_chunks = min(len(plants), 4 * max(self.pool.workers, 2))
        chunks = [c for c in np.array_split(np.arange(len(plants)), n_chunks) if len(c)]
        parts = self.pool.map(residuals_task, [(self._config_json, base, self.dt, self.n, [plants[i] for i in c], amps,
                                                substeps) for c in chunks], label="robust batch")
        return np.concatenate(parts, axis=0)

    def add(self, keys: list[tuple[float, float]]) -> None:
        keys = [k for k in keys if k not in self.keys]
        if not keys:
            return
        got = {k: self.known[k] for k in keys if k in self.known}
        todo = [k for k in keys if k not in got]
        if todo:
            plants = [_model_plant(self.problem, k) for k in todo]
            cols = None if self.active is None else np.flatnonzero(self.active)
            amps = step_batch(self.n_amp, self.step, cols)
            R = self.residuals(plants, amps, self.sens_substeps)
            r0 = self.residuals(plants, amps[:1])[:, 0] if self.sens_substeps else R[:, 0]
            for k, Rm, r in zip(todo, R, r0):
                got[k] = (r, difference_columns(Rm, self.step, self.n_amp, cols))
        for k in keys:
            self.keys.append(k)
            self.r0.append(got[k][0])
            self.G.append(got[k][1])


def torque_sensitivity(problem, base: Reference, dt: float, n_steps: int, step: float,
                       active: np.ndarray | None = None) -> tuple[np.ndarray, float, int]:
    """``D`` with ``u(A) - u(0) ~ D A`` over the move on the nominal plant, and max |u(0)|; ``active``:
    only those columns (the others zero)."""
    n_amp = len(base.amplitude_vector())
    cols = None if active is None else np.flatnonzero(active)
    amps = step_batch(n_amp, step, cols)
    runs = [problem.run(base.with_amplitudes(a)) for a in amps]
    dec = max(1, int(round(1e-3 / dt)))      # 1 ms samples: the torque of 100+ runs must fit in memory
    res = simulate(problem.model, runs, dt, n_steps, decimate=dec, ctrl_substeps=problem.ctrl_substeps)
    U = res.u.reshape(len(amps), -1)
    return difference_columns(U, step, n_amp, cols), float(np.max(np.abs(U[0]))), len(runs)


@dataclass
class Cuts:
    """The lazy rows a cutting-plane solve ended with, to start the next solve of an LP with the same
    rows (a round's chord step changes only the offsets): it then needs one or two relaxations
    instead of five (on the frontier's 16-period point: 1.1-1.9 s each)."""
    rows: np.ndarray | None = None
    shape: tuple[int, int] | None = None


def solve_minimax(r0: list[np.ndarray], G: list[np.ndarray], w: np.ndarray, D: np.ndarray, u_max: float,
                  torque_limit: float, l1_penalty: float, hard: np.ndarray | None = None,
                  time_limit: float | None = None, cuts: Cuts | None = None) -> np.ndarray:
    """min_A max_{m,i} |w_m (r_m + G_m A)_i| + eps sum|A|  s.t.  |D A| <= limit * u_max (LP).

    ``hard[m]`` (> 0) replaces model m's share of the worst case by the fixed bound
    ``|w_m (r_m + G_m A)_i| <= hard[m]``: the nominal plant must keep its attenuation, and a
    weight on it in the minimax would trade robustness for it instead. ``cuts``: start from (and
    leave) the rows of an earlier solve of the same rows (:class:`Cuts`).
    """
    return _minimax_lp(r0, G, w, D, u_max, torque_limit, l1_penalty, hard, time_limit, cuts=cuts)[:G[0].shape[1]]


def _minimax_lp(r0, G, w, D, u_max, torque_limit, l1_penalty, hard=None, time_limit=None,
                stop_above: float | None = None, cuts: Cuts | None = None) -> np.ndarray:
    """:func:`solve_minimax`'s LP solution ``x = [A, t, s]``. ``stop_above`` (with no L1 term, so
    the objective is the worst weighted residual ``t``): stop at the first cutting-plane relaxation
    whose ``t`` exceeds it; a relaxation's optimum bounds the whole LP's from below, so the whole
    LP's ``t`` exceeds it too."""
    if stop_above is not None and l1_penalty:
        raise ValueError("stop_above needs l1_penalty = 0 (the objective is then the worst residual)")
    n = G[0].shape[1]
    hard = np.zeros(len(G)) if hard is None else np.asarray(hard, float)
    soft = [i for i in range(len(G)) if not hard[i] > 0]
    fixed = [i for i in range(len(G)) if hard[i] > 0]
    Gs = np.vstack([w[i] * G[i] for i in soft])
    rs = np.concatenate([w[i] * r0[i] for i in soft])
    Gh = np.vstack([w[i] * G[i] for i in fixed] or [np.zeros((0, n))])
    rh = np.concatenate([w[i] * r0[i] for i in fixed] or [np.zeros(0)])
    bh = np.concatenate([np.full(len(r0[i]), hard[i]) for i in fixed] or [np.zeros(0)])
    m, k, h = Gs.shape[0], D.shape[0], Gh.shape[0]
    # x = [A (n), t, s (n)]
    one_m = np.ones((m, 1))
    Zm, Zk, Zh, I = np.zeros((m, n)), np.zeros((k, n)), np.zeros((h, n)), np.eye(n)
    A_ub = np.block([
        [Gs, -one_m, Zm], [-Gs, -one_m, Zm],
        [Gh, np.zeros((h, 1)), Zh], [-Gh, np.zeros((h, 1)), Zh],
        [D, np.zeros((k, 1)), Zk], [-D, np.zeros((k, 1)), Zk],
        [I, np.zeros((n, 1)), -I], [-I, np.zeros((n, 1)), -I],
    ])
    b_ub = np.concatenate([-rs, rs, bh - rh, bh + rh, np.full(2 * k, torque_limit * u_max), np.zeros(2 * n)])
    c = np.concatenate([np.zeros(n), [1.0], np.full(n, l1_penalty)])
    bounds = [(None, None)] * n + [(0, None)] * (n + 1)
    stop = None if stop_above is None else (n, stop_above)
    return _linprog_cutting(c, A_ub, b_ub, bounds, n_lazy=2 * (m + h + k), time_limit=time_limit, stop=stop,
                            cuts=cuts)


#: first cut of the lazy rows: every LAZY_STRIDE-th; violated rows join until none is left
LAZY_STRIDE = 16
LAZY_ROUNDS = 50
#: HiGHS time limit of the nominal polish's LP [s] (the polish is optional: past it, it is rejected).
#: That LP (the nominal residual held at its bound) can be nearly infeasible: on the preset
#: `invctl design --robust` sat in HiGHS on it for more than 20 min; the rounds' LPs take a few
#: seconds each with the cutting planes (benchmarks/bench_robust_lp.py)
POLISH_TIME_LIMIT_S = 30.0
#: HiGHS time limit of the polish's first question, the nominal rows alone [s]: a second or so when
#: the bound is out of reach; on a shaped base ([harmonics] base) the nominal rows can nearly reach it,
#: and that LP then sat the whole 30 s in every 16-period frontier point (49.5 s against 20.4 s)
NOMINAL_CHECK_TIME_LIMIT_S = 5.0


def _linprog_cutting(c: np.ndarray, A_ub: np.ndarray, b_ub: np.ndarray, bounds, n_lazy: int,
                     time_limit: float | None = None, stop: tuple[int, float] | None = None,
                     cuts: Cuts | None = None) -> np.ndarray:
    """``linprog`` (HiGHS) of ``min c x, A_ub x <= b_ub`` whose first ``n_lazy`` rows are added only as
    they are violated (a cutting-plane loop).  The minimax LP has ~80,000 rows (each model's residual
    samples and the torque bound at every 1 ms) of which a few hundred are active: solving on a
    sixteenth of them, adding the violated rows and solving again, reaches the same optimum (every
    row holds to 1e-9 of the right-hand side's scale, so the last relaxation's optimum is feasible for
    the whole LP and hence optimal for it) in a fraction of the whole LP's time
    (benchmarks/bench_robust_lp.py times both).  After LAZY_ROUNDS relaxations, or one HiGHS cannot
    solve, the whole LP is solved instead.
    ``time_limit`` [s] bounds the whole loop (None: no limit); past it a RuntimeError says so.
    ``stop = (i, v)``: return the first relaxation's solution whose ``x[i]`` exceeds ``v`` (where
    ``c = e_i`` that is a lower bound of the optimum above ``v``: enough to know the optimum is too).
    ``cuts``: the first relaxation also holds the rows an earlier solve of an LP of this shape ended
    with; this solve's final rows are left there (the optimum is the whole LP's either way)."""
    from scipy.optimize import linprog     # here, not at import (see codegen.design.optimize._l1_step)
    lazy = np.arange(n_lazy)
    rest = np.arange(n_lazy, A_ub.shape[0])
    sel = lazy[::LAZY_STRIDE]
    if cuts is not None and cuts.rows is not None and cuts.shape == A_ub.shape:
        sel = np.union1d(sel, cuts.rows)
    tol = 1e-9 * max(1e-12, float(np.max(np.abs(b_ub[:n_lazy]))) if n_lazy else 1.0)
    deadline = None if time_limit is None else time.perf_counter() + time_limit   # the whole loop's

    def solve(rows: np.ndarray | None):
        opts = {}
        if deadline is not None:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            opts["time_limit"] = left
        A, b = (A_ub, b_ub) if rows is None else (A_ub[rows], b_ub[rows])
        return linprog(c, A_ub=A, b_ub=b, bounds=bounds, method="highs", options=opts)

    for _ in range(LAZY_ROUNDS):
        sol = solve(np.concatenate([sel, rest]))
        if sol is None or not sol.success:
            break            # a relaxation HiGHS cannot settle: the whole LP decides
        if stop is not None and sol.x[stop[0]] > stop[1]:
            return sol.x
        viol = A_ub[:n_lazy] @ sol.x - b_ub[:n_lazy]
        new = np.setdiff1d(np.flatnonzero(viol > tol), sel)
        if not len(new):
            if cuts is not None:
                cuts.rows, cuts.shape = sel, A_ub.shape
            return sol.x
        sel = np.union1d(sel, new)
    sol = solve(None)
    if sol is None or not sol.success:
        if sol is None or (time_limit is not None and sol.status == 1):
            raise RuntimeError(f"robust minimax LP not solved within {time_limit:g} s (HiGHS)"
                               + (f": {sol.message}" if sol is not None else ""))
        raise RuntimeError(f"robust minimax LP failed: {sol.message}")
    return sol.x


def solve_weighted_sum(r0: list[np.ndarray], G: list[np.ndarray], w: np.ndarray, regularization: float) -> np.ndarray:
    Gs = np.vstack([wi * g for wi, g in zip(w, G)])
    rs = np.concatenate([wi * r for wi, r in zip(w, r0)])
    s1 = np.linalg.norm(Gs, 2)
    return -np.linalg.solve(Gs.T @ Gs + regularization * s1 * s1 * np.eye(Gs.shape[1]), Gs.T @ rs)


def nominal_best(r0: np.ndarray, G: np.ndarray, w: float, D: np.ndarray, u_max: float, torque_limit: float,
                 stop_above: float | None = None, time_limit: float | None = None) -> float:
    """``min_A max_i |w (r0 + G A)_i|`` within the torque bound: the smallest bound the nominal plant
    can be held at (an LP on the nominal model's rows alone, a second or so). With ``stop_above``,
    a value above it may be a lower bound of that optimum (a cutting-plane relaxation's): all the
    polish needs to know is that the bound is out of reach. ``time_limit`` [s]: past it a RuntimeError
    says so (HiGHS can sit on this LP: 0.5 kg / 1.2 rad / 20 periods / 1 kHz with a 1.5 s hold and
    robust.extra_k = [1.5] had not returned after 14 min)."""
    x = _minimax_lp([r0], [G], np.array([w]), D, u_max, torque_limit, 0.0, time_limit=time_limit,
                    stop_above=stop_above)
    n = G.shape[1]
    if stop_above is not None and x[n] > stop_above:
        return float(x[n])
    return float(np.max(np.abs(w * (r0 + G @ x[:n]))))


def _nominal_bounded(keys, r0, G, w, D, u_max, rc, nominal_bound: float) -> np.ndarray:
    """The worst case over the other models with the nominal plant held at its bound (LP).

    Infeasible when the nominal plant alone cannot reach the bound within the torque limit: that is
    asked first, of the nominal rows alone, because HiGHS on the whole LP can take minutes to say so
    (on the preset it had not after 20 min; POLISH_TIME_LIMIT_S then cut it off)."""
    lim = 0.8 * rc.max_torque_change
    i = keys.index((1.0, 1.0))
    best = nominal_best(r0[i], G[i], w[i], D, u_max, lim, stop_above=nominal_bound * (1 + 1e-6),
                        time_limit=NOMINAL_CHECK_TIME_LIMIT_S)
    if best > nominal_bound * (1 + 1e-6):
        raise RuntimeError(f"infeasible: within the torque bound the nominal plant's residual stays at least "
                           f"{20 * math.log10(best / nominal_bound):.1f} dB above its bound "
                           f"({rc.nominal_attenuation_db:g} dB below computed torque)")
    hard = np.array([nominal_bound if k == (1.0, 1.0) else 0.0 for k in keys])
    return solve_minimax(r0, G, w, D, u_max, lim, rc.l1_penalty, hard, POLISH_TIME_LIMIT_S)


def nominal_sensitivity(problem, rc, opt) -> dict:
    """``{(1.0, 1.0): (r0, G)}`` from the nominal optimizer's result ``opt`` where its runs are the ones
    :class:`_Models` would make for the nominal model: the robust structure (both call
    ``Problem.residuals`` of the same problem on the same plant: exact joint sensing, nominal
    parameters), the same harmonics (no ``robust.extra_k`` beyond them), the same finite-difference
    step and the same sensitivity grid. Else ``{}``: the robust design simulates them itself."""
    cfg = problem.config
    if opt is None or opt.sensitivity is None or problem.servo is None:
        return {}
    if robust_harmonic_ks(problem, rc) != list(cfg.harmonics.k):
        return {}
    if problem.coarse(cfg.optimizer.sensitivity_dt_s).ctrl_substeps != sensitivity_grid(problem, rc).ctrl_substeps:
        return {}
    return {(1.0, 1.0): (opt.initial_residual, opt.sensitivity)}


def robust_design(problem, rc, progress: Progress | None = None, pool: TaskPool | None = None,
                  nominal=None) -> RobustResult:
    """Amplitudes against the plant set of ``rc`` (a :class:`codegen.design.config.RobustConfig`);
    the model set's and the screening grid's plant batches run on ``pool`` (an open
    :class:`codegen.common.tasks.TaskPool`; None or a pool of one process: here). ``nominal``: the
    nominal optimizer's :class:`OptimizerResult`, whose sensitivity stands in for the nominal
    model's where it is the same (:func:`nominal_sensitivity`)."""
    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    ks = robust_harmonic_ks(problem, rc)
    base = robust_base(problem, ks)
    dt_s = rc.sensitivity_dt_s or problem.config.move.dt_s
    dt, n_steps = _aligned_steps(problem, base, dt_s)
    coarse = sensitivity_grid(problem, rc)
    sens_sub = coarse.ctrl_substeps if coarse is not problem else 0
    step = problem.config.optimizer.step
    known = nominal_sensitivity(problem, rc, nominal)
    M = _Models(problem, base, dt, n_steps, step, pool, sens_sub, known)
    tol = problem.config.optimizer.memory_tol
    if known:
        M.active = nominal.active      # the nominal optimizer's measured set (None: every period)
    elif problem.servo is not None and tol > 0:
        # which periods reach the residual, measured on the nominal model from the end backwards
        # (optimize.backward_sensitivity); every model's sensitivity then measures those
        key = (1.0, 1.0)
        pl = [_model_plant(problem, key)]
        bs = backward_sensitivity(lambda amps: M.residuals(pl, amps, sens_sub)[0], period_counts(base), step, tol,
                                  memory_chunks(base))
        r_nom = M.residuals(pl, [np.zeros(M.n_amp)])[0, 0] if sens_sub else bs.residual
        M.known[key] = (r_nom, bs.G)
        M.active = bs.active
    on = np.arange(M.n_amp) if M.active is None else np.flatnonzero(M.active)

    def reduced(G: list[np.ndarray]) -> list[np.ndarray]:
        """The LPs' variables are the measured amplitudes only."""
        return G if M.active is None else [g[:, on] for g in G]

    def full(a: np.ndarray) -> np.ndarray:
        if M.active is None:
            return a
        A = np.zeros(M.n_amp)
        A[on] = a
        return A
    initial = [(float(k), float(m)) for k in rc.stiffness_scales for m in rc.payload_scales]
    # The screening grid spans the model set's box; computed torque's residual there is
    # computed once. The grid is screened on the sensitivity grid: it only picks the plant
    # the next round adds and the round kept; robust_summary verifies on the design grid.
    ks_grid = grid((min(rc.stiffness_scales), max(rc.stiffness_scales)), rc.screen_stiffness_step)
    ms_grid = grid((min(rc.payload_scales), max(rc.payload_scales)), rc.screen_payload_step)
    cand = list(itertools.product(ks_grid, ms_grid))
    cand_plants = [_model_plant(problem, c) for c in cand]
    # computed torque: the family with every amplitude zero, but on a shaped base the plain quintic
    # (problem.computed_torque_reference)
    ct_ref = base if base.on_plain_quintic else Reference(problem.quintic())

    def ct_norms(plants) -> np.ndarray:
        zero = np.zeros(len(ct_ref.amplitude_vector()))
        return np.linalg.norm(M.residuals(plants, [zero], sens_sub, base=ct_ref)[:, 0], axis=-1)
    ct_norm = ct_norms(cand_plants)
    grid_note = f"{coarse.dt:.3g} s ({sens_sub} per tick; offsets and rounds at {dt:.3g} s)" if sens_sub else f"{dt:.3g} s"
    fresh = [k for k in initial if k not in known]
    reused = " (the nominal model's from the optimizer)" if len(fresh) < len(initial) else ""
    of = f"{len(on)} of {M.n_amp}" if M.active is not None else f"{M.n_amp}"
    say(f"robust: sensitivities of {of} amplitudes (k = {', '.join(f'{k:g}' for k in ks)}) on "
        f"{len(initial)} plant models, {(len(on) + 1) * len(fresh)} simulations at dt {grid_note}{reused}")
    M.add(initial)
    D, u_max, n_sim = torque_sensitivity(coarse, base, coarse.dt, coarse.n_move if sens_sub else n_steps, step,
                                         M.active)
    M.simulations += n_sim
    Don = D if M.active is None else D[:, on]
    floor = rc.weight_floor * float(np.median(ct_norm))
    ct_of = dict(zip(cand, ct_norm))
    added: list[tuple[float, float]] = []
    hist: list[dict] = []
    A = np.zeros(M.n_amp)
    screening: list[dict] = []
    best: tuple | None = None
    lim = 0.8 * rc.max_torque_change

    def screen(A: np.ndarray) -> tuple[np.ndarray, list[dict]]:
        rob = np.linalg.norm(M.residuals(cand_plants, [A], sens_sub)[:, 0], axis=-1)
        db = 20 * np.log10(np.maximum(ct_norm, floor) / np.maximum(rob, 1e-300))
        return db, [{"stiffness_scale": c[0], "payload_scale": c[1], "relative_residual_db": float(v)}
                    for c, v in zip(cand, db)]

    # per component, so that the whole energy-norm residual meets the bound
    nominal_bound = 10 ** (-rc.nominal_attenuation_db / 20) / math.sqrt(len(M.r0[0]))
    for rnd in range(rc.exchange_rounds + 1):
        w = 1.0 / np.maximum([np.linalg.norm(r) for r in M.r0], floor)
        if rc.criterion == "minimax":
            cuts = Cuts()
            A = full(solve_minimax(M.r0, reduced(M.G), w, Don, u_max, lim, rc.l1_penalty, cuts=cuts))
            # one chord step on the true residuals of the models (the response is affine to ~1e-3);
            # the same rows but for the offsets, so it starts from the first solve's cuts
            Rm = M.residuals([_model_plant(problem, k) for k in M.keys], [A])[:, 0]
            A = full(solve_minimax([r - g @ A for r, g in zip(Rm, M.G)], reduced(M.G), w, Don, u_max, lim,
                                   rc.l1_penalty, cuts=cuts))
        else:
            A = full(solve_weighted_sum(M.r0, reduced(M.G), w, rc.regularization))
        db, screening = screen(A)
        j = int(np.argmin(db))
        if best is None or db[j] > best[0]:
            best = (float(db[j]), A.copy(), screening)      # a later round may screen worse: keep the best
        hist.append({"round": rnd, "models": len(M.keys), "worst_screen_db": float(db[j]), "worst_plant": list(cand[j])})
        say(f"robust round {rnd}: {len(M.keys)} models, worst screened plant {cand[j]} at {db[j]:.1f} dB below computed torque")
        if db[j] >= rc.target_margin_db or rnd == rc.exchange_rounds or cand[j] in M.keys:
            break
        added.append(cand[j])
        M.add([cand[j]])
    best_db, A, screening = best
    # Final polish, only once the model set covers the box: if the nominal plant misses its
    # bound, solve again with the nominal residual held at the bound, and keep that only if
    # the screened worst case loses at most the slack. Bounding it from the first round
    # (or weighting it) spent freedom that then showed up as bumps between the models.
    if rc.criterion == "minimax" and (1.0, 1.0) in M.keys:
        w = 1.0 / np.maximum([np.linalg.norm(r) for r in M.r0], floor)
        Rm = M.residuals([_model_plant(problem, k) for k in M.keys], [A])[:, 0]
        r_off = [r - g @ A for r, g in zip(Rm, M.G)]
        i = M.keys.index((1.0, 1.0))
        if not base.on_plain_quintic:
            # the rows are scaled by each model's base residual (a probe with `design --robust`: a better worst case than
            # scaling by computed torque's, 33.7 against 29.5 dB on the preset); the bound is below
            # computed torque, which on a shaped or septic base is not the base
            if (1.0, 1.0) not in ct_of:     # a screening grid without the nominal point
                ct_of[(1.0, 1.0)] = float(ct_norms([_model_plant(problem, (1.0, 1.0))])[0])
            nominal_bound *= ct_of[(1.0, 1.0)] / max(float(np.linalg.norm(M.r0[i])), floor)
        if np.max(np.abs(w[i] * Rm[i])) > nominal_bound:
            try:
                A2 = full(_nominal_bounded(M.keys, r_off, reduced(M.G), w, Don, u_max, rc, nominal_bound))
            except RuntimeError as e:    # infeasible within the torque bound, or unsolved: keep the minimax design
                A2 = None
                hist.append({"round": "nominal polish", "models": len(M.keys), "infeasible": True, "accepted": False,
                             "reason": str(e)})
                say(f"robust nominal polish: no solution within the torque bound (rejected): {e}")
            if A2 is not None:
                db2, scr2 = screen(A2)
                ok = float(np.min(db2)) >= best_db - rc.robust_slack_db
                hist.append({"round": "nominal polish", "models": len(M.keys), "worst_screen_db": float(np.min(db2)),
                             "accepted": bool(ok)})
                say(f"robust nominal polish: worst screened {np.min(db2):.1f} dB ({'accepted' if ok else 'rejected'})")
                if ok:
                    A, screening = A2, scr2
    tc = float(np.max(np.abs(D @ A)) / u_max)
    return RobustResult(base.with_amplitudes(A), list(M.keys), added, screening, ks, tc, M.simulations,
                        time.perf_counter() - t0, hist, coarse.dt if sens_sub else dt, M.active)


def _plant_key(p) -> tuple:
    return (p.stiffness_scale, p.payload_scale, p.damping_scale, p.delay_ticks, p.encoder_lsb_rad, p.strain_noise,
            p.seed, p.params.tobytes())


def robust_summary(problem, rob: RobustResult, runs: list) -> dict:
    """design.json ``robust`` without its harmonics (DesignArtifact writes those from the typed set):
    the model set, what the optimizer chose, and its verification at the design step with the full
    hold on the screening grid (computed torque vs robust)."""
    from codegen.design.problem import computed_torque_reference, metrics, run_methods
    cfg = problem.config
    rc, hold = cfg.robust, cfg.move.hold_s
    nominal = {r.name: r for r in runs if r.plant is problem.nominal}
    ct, rb = nominal["computed_torque"], nominal["robust"]
    move = ct.t <= problem.duration + 1e-12
    torque_change = float(np.max(np.abs(rb.u[move] - ct.u[move])) / np.max(np.abs(ct.u[move])))
    res_ct = metrics(problem, ct, hold)["peak_beam_deflection_m"]
    res_rb = metrics(problem, rb, hold)["peak_beam_deflection_m"]
    pT = rob.reference.eval(np.array([problem.duration]))
    pA = problem.base().eval(np.array([problem.duration]))

    # verification box: every screened plant, at the design dt, peak deflection over the hold
    # A box plant the evaluation already ran both methods on is taken from there: the same plant and
    # reference give the same numbers to the bit, and the peak is over [T, T + hold] whatever the
    # run's length (the evaluation's runs last as long as its longest shaper).
    box = [problem.plant(r["stiffness_scale"], r["payload_scale"]) for r in rob.screening]
    done: dict = {}
    for r in runs:
        if r.name in ("computed_torque", "robust"):
            done.setdefault(_plant_key(r.plant), {})[r.name] = r
    have = [p for p in box if len(done.get(_plant_key(p), {})) == 2]
    todo = [p for p in box if len(done.get(_plant_key(p), {})) != 2]
    vr = [done[_plant_key(p)][m] for p in have for m in ("computed_torque", "robust")]
    if todo:
        vr += run_methods(problem, {"computed_torque": computed_torque_reference(problem, rob.reference),
                                    "robust": rob.reference}, todo, hold)
    by: dict = {(p.stiffness_scale, p.payload_scale): {} for p in box}     # rows in the screening's order
    for r in vr:
        by[(r.plant.stiffness_scale, r.plant.payload_scale)][r.name] = \
            metrics(problem, r, hold)["peak_beam_deflection_m"]
    rows = []
    for (k, m), v in by.items():
        rows.append({"stiffness_scale": k, "payload_scale": m, "computed_torque_m": v["computed_torque"],
                     "robust_m": v["robust"],
                     "below_computed_torque_db": 20 * math.log10(v["computed_torque"] / max(v["robust"], 1e-300))})
    worst = min(rows, key=lambda r: r["below_computed_torque_db"])
    worst_abs = max(rows, key=lambda r: r["robust_m"])
    att = 20 * math.log10(res_ct / max(res_rb, 1e-300))
    return {
        "criterion": rc.criterion,
        "models": [{"stiffness_scale": k, "payload_scale": m, "added_by_exchange": (k, m) in rob.added_models}
                   for k, m in rob.models],
        "box": {"stiffness": [min(rc.stiffness_scales), max(rc.stiffness_scales)],
                "payload": [min(rc.payload_scales), max(rc.payload_scales)],
                "stiffness_step": rc.screen_stiffness_step, "payload_step": rc.screen_payload_step},
        "worst_case_peak_beam_deflection_m": worst_abs["robust_m"],
        "worst_case_plant": [worst_abs["stiffness_scale"], worst_abs["payload_scale"]],
        "worst_case_below_computed_torque_db": worst["below_computed_torque_db"],
        "worst_case_relative_plant": [worst["stiffness_scale"], worst["payload_scale"]],
        "nominal_attenuation_db": att,
        "nominal_peak_beam_deflection_m": res_rb,
        "torque_change_ratio": torque_change,
        "predicted_torque_change_ratio": rob.predicted_torque_change,
        "invariance_error": {"p_end": float(abs(pT[0][0] - pA[0][0])), "pdot_end": float(abs(pT[1][0] - pA[1][0]))},
        "targets": {"below_computed_torque_db": 20.0, "nominal_attenuation_db": 40.0, "torque_change_ratio": 0.10,
                    "met": bool(worst["below_computed_torque_db"] >= 20 and att >= 40 and torque_change <= 0.10)},
        "verification": rows,
        "optimizer": {"simulations": rob.simulations, "wall_s": rob.wall_s, "history": rob.history,
                      "sensitivity_dt_s": rob.sensitivity_dt_s, "design_dt_s": problem.dt,
                      "measured_amplitudes": int(rob.active.sum()) if rob.active is not None
                      else len(rob.reference.amplitude_vector())},
    }
