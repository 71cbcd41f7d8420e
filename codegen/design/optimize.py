"""Amplitudes of the invariant harmonics (eq. 30), exploiting the near-linear response.

The end-of-move state is almost affine in the amplitudes (the zero dynamics are
driven by the small ``Δp``), so a finite-difference sensitivity ``G`` from one
batched simulation and a few chord (fixed-Jacobian Newton) steps solve it. The
least-squares step uses the pseudo-inverse: among the many amplitude sets that
zero the residual it takes the one of least norm. The paper's weighted L1
objective is solved as a linear program per step, with a small L1 penalty on the
amplitudes to pick the smallest among equally good solutions.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


#: a chord step that lowers the residual by less than this (relative) is the last one: on the preset
#: the third step gained nothing measurable (3.931e-09 three times), on a 10-period 1 kHz config
#: steps 2-6 gained 1e-4 together, each a simulation of the whole move
MIN_GAIN = 1e-3


@dataclass
class OptimizerResult:
    amplitudes: np.ndarray
    residual_norm: float          # objective value at the solution
    initial_residual_norm: float  # with zero amplitudes (computed torque)
    iterations: int
    simulations: int
    wall_s: float
    history: list[float] = field(default_factory=list)
    #: the finite-difference sensitivity at zero amplitudes and the residual there (robust_design
    #: takes the nominal model's from here instead of simulating them again)
    sensitivity: np.ndarray | None = None
    initial_residual: np.ndarray | None = None
    #: the amplitudes the sensitivity measured (:func:`backward_sensitivity`); the others are held at
    #: zero. None: all of them
    active: np.ndarray | None = None


@dataclass
class BackwardSensitivity:
    """A sensitivity measured from the last period of each harmonic backwards (:func:`backward_sensitivity`)."""

    G: np.ndarray             # (n_res, n_amp), zero in the columns not measured
    active: np.ndarray        # (n_amp,) bool: the measured columns
    residual: np.ndarray      # the residual at zero amplitudes of the runs that measured it
    simulations: int
    rounds: int


def step_batch(n_amp: int, step: float, cols=None) -> list[np.ndarray]:
    """A finite-difference batch: zero amplitudes, then one ``step`` along each amplitude of ``cols``
    (None: every one), in that order."""
    eye = np.eye(n_amp)
    return [np.zeros(n_amp)] + [step * eye[i] for i in (range(n_amp) if cols is None else cols)]


def difference_columns(R: np.ndarray, step: float, n_amp: int, cols=None) -> np.ndarray:
    """The sensitivity ``(R[1:] - R[0]).T / step`` from the residuals ``R`` of a :func:`step_batch`; with
    ``cols``, as those columns of an ``(n_res, n_amp)`` matrix that is zero in the others."""
    d = (R[1:] - R[0]).T / step
    if cols is None:
        return d
    G = np.zeros((d.shape[0], n_amp))
    G[:, cols] = d
    return G


def backward_sensitivity(evaluate: Callable[[list[np.ndarray]], np.ndarray], counts: list[int], step: float,
                         tol: float, chunks: list[int] | None = None) -> BackwardSensitivity:
    """The finite-difference sensitivity of the amplitudes that reach the residual, from the end backwards.

    ``counts``: the periods of each harmonic, in the amplitude vector's order (each harmonic's
    periods in time order). Under a feedback loop that damps the motion (the robust structure's
    joint servo) a period's effect on the residual after arrival decays with its distance from the
    end: on the preset each period of the k = 1 harmonic reaches about 1/7 of the next one's,
    and the first half of the move sits at the difference's round-off (1e-9 of the last period's).
    So the columns are measured in rounds going back from the last period: ``chunks[h]`` periods of
    harmonic h (default 4) first, then as many as the decay measured so far says reach ``tol`` times
    the largest column, plus one. A harmonic stops at the first round whose earliest column is below
    that; the periods before it keep amplitude zero. Each round is one batch (its zero-amplitude run
    and the perturbed runs forked from it), and a column is the number the batch of every column
    would give, to the bit. ``tol = 0`` measures every column (one round of all of them).
    """
    chunks = [4] * len(counts) if chunks is None else [int(c) for c in chunks]
    if tol < 0 or len(chunks) != len(counts) or any(c < 1 for c in chunks):
        raise ValueError(f"backward_sensitivity needs tol >= 0 and a chunk >= 1 per harmonic (got {tol}, {chunks})")
    offs = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    n_amp = int(offs[-1])
    active = np.zeros(n_amp, bool)
    G: np.ndarray | None = None
    r = np.zeros(0)
    todo = {h: int(c) for h, c in enumerate(counts) if c}   # harmonic -> its first period measured so far
    size = {h: (int(c) if tol == 0 else chunks[h]) for h, c in enumerate(counts)}
    peak, sims, rounds = 0.0, 0, 0
    while todo:
        idx = [offs[h] + i for h, f in todo.items() for i in range(max(0, f - size[h]), f)]
        R = evaluate(step_batch(n_amp, step, idx))
        sims += len(idx) + 1
        rounds += 1
        r = R[0]
        if G is None:
            G = np.zeros((R.shape[1], n_amp))
        G[:, idx] = difference_columns(R, step, n_amp)
        active[idx] = True
        peak = max(peak, float(np.max(np.linalg.norm(G[:, idx], axis=0))))
        nxt = {}
        for h, f in todo.items():
            lo = max(0, f - size[h])
            c = np.linalg.norm(G[:, offs[h] + lo: offs[h] + counts[h]], axis=0)
            if lo > 0 and c[0] >= tol * peak:
                nxt[h] = lo
                size[h] = _periods_to_tol(c, tol * peak, size[h])
        todo = nxt
    if G is None:
        raise ValueError("backward_sensitivity: no amplitudes")
    return BackwardSensitivity(G, active, r, sims, rounds)


def _periods_to_tol(c: np.ndarray, bound: float, chunk: int) -> int:
    """How many periods before the earliest measured one the next round takes: the count at which the
    slowest decay per period among the norms ``c`` measured (earliest first) falls below ``bound``,
    plus one; at least ``chunk``. The last period is left out of the decay where there are three or
    more: it reaches the residual directly, 6-25x more than the one before it on the preset, while
    the earlier ones fall off by a steady 2-7x each. Where they do not decay, every period that is left."""
    if len(c) < 2 or not np.all(c > 0):
        return chunk
    ratios = c[:-1] / c[1:] if len(c) == 2 else c[:-2] / c[1:-1]
    rho = float(np.max(ratios))                       # per period, going back in time
    if not rho < 1.0:
        return 1 << 30
    return max(chunk, int(math.ceil(math.log(bound / c[0]) / math.log(rho))) + 1)


def period_counts(reference) -> list[int]:
    """The periods of each harmonic of ``reference``, in its amplitude vector's order."""
    return [len(h.amplitudes) for h in reference.harmonics]


def memory_chunks(reference) -> list[int]:
    """Periods of each harmonic in the first round of :func:`backward_sensitivity`: eight first-mode
    periods of the move (a harmonic k f_N has round(8 k) of them; at least three, so that the round
    measures a decay without the last period). That is about what the robust structure's servo
    remembers to 1e-5 on the preset (its k = 1 columns are at 5e-7 of the largest eight periods
    before the end), so one round usually does, and a round's zero-amplitude run (a whole move on
    one core before its forked runs start) is paid once: 0.92 s for the optimizer instead of 1.20 s
    with two first-mode periods and a second round."""
    return [max(3, int(round(8 * h.k))) for h in reference.harmonics]


def optimize(evaluate: Callable[[list[np.ndarray]], np.ndarray], n_amp: int, objective: str = "lsq",
             step: float = 1e-3, max_iterations: int = 10, tolerance: float = 1e-13,
             rcond: float = 1e-6, progress: Callable[[str], None] | None = None,
             min_gain: float = MIN_GAIN,
             sensitivity: Callable[[list[np.ndarray]], np.ndarray] | None = None,
             measured: Callable[[], BackwardSensitivity] | None = None) -> OptimizerResult:
    """``evaluate(list of amplitude vectors) -> (len, n_res)`` weighted residual vectors.

    ``sensitivity``: the same residuals from a cheaper simulation (a coarser grid), for the
    finite-difference sensitivity only; the residual at zero amplitudes and every chord step then
    come from ``evaluate``, so the steps solve against the true residual.

    ``measured``: measures the sensitivity instead (:func:`backward_sensitivity`, on the grid
    ``sensitivity`` would use); the amplitudes it does not measure stay zero. The residual at zero
    amplitudes is simulated meanwhile, on a thread (the kernel releases the GIL, and a batch's first
    run leaves a core idle until its forked runs start). A chord step whose gain the linearized
    residual predicts below ``min_gain`` is then not simulated.

    ``objective`` ``"lsq"`` minimizes ``||r||_2``, ``"l1"`` minimizes ``||r||_1``. The chord steps
    stop at the first that does not lower the residual, or lowers it by less than ``min_gain``
    (relative; that step is kept).
    """
    t0 = time.perf_counter()
    norm = (lambda r: float(np.linalg.norm(r))) if objective == "lsq" else (lambda r: float(np.sum(np.abs(r))))
    A = np.zeros(n_amp)
    active = None
    if measured is not None:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(1) as ex:
            fut = ex.submit(evaluate, [A])
            bs = measured()
            r = fut.result()[0]
        G, active = bs.G, bs.active
        sims = bs.simulations + 1
    else:
        batch = step_batch(n_amp, step)
        if sensitivity is None:
            R = evaluate(batch)
            r = R[0]
            sims = len(batch)
        else:
            R = sensitivity(batch)
            r = evaluate([A])[0]
            sims = len(batch) + 1
        G = difference_columns(R, step, n_amp)
    r0_vec = r
    r0 = norm(r)
    hist = [r0]
    if progress:
        grid = " (differences on the sensitivity grid)" if sensitivity is not None or measured is not None else ""
        cols = f" of {int(active.sum())} of {n_amp} amplitudes" if active is not None else ""
        progress(f"sensitivity{cols} from {sims} simulations{grid}; computed-torque residual {r0:.3e}")
    # the steps move only the measured amplitudes (their pseudo-inverse, scattered)
    on = slice(None) if active is None else np.flatnonzero(active)
    Gon = G if active is None else G[:, on]
    # Directions the harmonics barely reach (the high assumed modes, far above k f_N)
    # carry next to no residual energy; truncating them keeps the amplitudes small.
    Gpinv = np.zeros((n_amp, G.shape[0]))
    Gpinv[on] = np.linalg.pinv(Gon, rcond=rcond)
    if progress:
        sv = np.linalg.svd(Gon, compute_uv=False)
        progress(f"sensitivity singular values {sv[0]:.3g} .. {sv[-1]:.3g}; kept {int(np.sum(sv > rcond * sv[0]))}")
    best_A, best = A.copy(), r0
    it = 0
    for it in range(1, max_iterations + 1):
        if objective == "lsq":
            dA = -Gpinv @ r
            if active is not None and it > 1 and \
                    np.linalg.norm(r + G @ dA) > (1.0 - min_gain) * np.linalg.norm(r):
                it -= 1
                break       # the linearized residual gains less than min_gain: not worth a simulation
        else:
            dA = np.zeros(n_amp)
            dA[on] = _l1_step(Gon, r, A[on])
        A_new = A + dA
        r_new = evaluate([A_new])[0]
        sims += 1
        v = norm(r_new)
        hist.append(v)
        if progress:
            progress(f"iteration {it}: residual {v:.3e}")
        if v < best:
            gain = (best - v) / best
            best, best_A = v, A_new.copy()
            A, r = A_new, r_new
            if gain < min_gain:
                break         # converged: the next chord step would cost a simulation for less
        else:
            break
        if v <= tolerance * r0:
            break
    return OptimizerResult(best_A, best, r0, it, sims, time.perf_counter() - t0, hist, G, r0_vec, active)


def _l1_step(G: np.ndarray, r: np.ndarray, A: np.ndarray, mu: float = 1e-9) -> np.ndarray:
    """min sum|r + G dA| + mu sum|A + dA| as an LP in (dA, t, s)."""
    from scipy.optimize import linprog     # here: scipy.optimize costs the lsq design's start 0.4 s
    m, n = G.shape
    # variables: dA (n, free), t (m >= 0), s (n >= 0)
    c = np.concatenate([np.zeros(n), np.ones(m), mu * np.ones(n) * max(1.0, np.abs(r).sum())])
    I_m, I_n = np.eye(m), np.eye(n)
    A_ub = np.block([
        [G, -I_m, np.zeros((m, n))],
        [-G, -I_m, np.zeros((m, n))],
        [I_n, np.zeros((n, m)), -I_n],
        [-I_n, np.zeros((n, m)), -I_n],
    ])
    b_ub = np.concatenate([-r, r, -A, A])
    bounds = [(None, None)] * n + [(0, None)] * (m + n)
    sol = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if not sol.success:
        raise RuntimeError(f"L1 amplitude step failed: {sol.message}")
    return sol.x[:n]
