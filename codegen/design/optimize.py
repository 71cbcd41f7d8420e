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


def optimize(evaluate: Callable[[list[np.ndarray]], np.ndarray], n_amp: int, objective: str = "lsq",
             step: float = 1e-3, max_iterations: int = 10, tolerance: float = 1e-13,
             rcond: float = 1e-6, progress: Callable[[str], None] | None = None,
             min_gain: float = MIN_GAIN,
             sensitivity: Callable[[list[np.ndarray]], np.ndarray] | None = None) -> OptimizerResult:
    """``evaluate(list of amplitude vectors) -> (len, n_res)`` weighted residual vectors.

    ``sensitivity``: the same residuals from a cheaper simulation (a coarser grid), for the
    finite-difference sensitivity only; the residual at zero amplitudes and every chord step then
    come from ``evaluate``, so the steps solve against the true residual.

    ``objective`` ``"lsq"`` minimizes ``||r||_2``, ``"l1"`` minimizes ``||r||_1``. The chord steps
    stop at the first that does not lower the residual, or lowers it by less than ``min_gain``
    (relative; that step is kept).
    """
    t0 = time.perf_counter()
    norm = (lambda r: float(np.linalg.norm(r))) if objective == "lsq" else (lambda r: float(np.sum(np.abs(r))))
    A = np.zeros(n_amp)
    batch = [A] + [A + step * e for e in np.eye(n_amp)]
    if sensitivity is None:
        R = evaluate(batch)
        sims = len(batch)
        r = R[0]
        G = (R[1:] - r).T / step
    else:
        R = sensitivity(batch)
        G = (R[1:] - R[0]).T / step
        r = evaluate([A])[0]
        sims = len(batch) + 1
    r0_vec = r
    r0 = norm(r)
    hist = [r0]
    if progress:
        grid = " (differences on the sensitivity grid)" if sensitivity is not None else ""
        progress(f"sensitivity from {sims} simulations{grid}; computed-torque residual {r0:.3e}")
    # Directions the harmonics barely reach (the high assumed modes, far above k f_N)
    # carry next to no residual energy; truncating them keeps the amplitudes small.
    Gpinv = np.linalg.pinv(G, rcond=rcond)
    if progress:
        sv = np.linalg.svd(G, compute_uv=False)
        progress(f"sensitivity singular values {sv[0]:.3g} .. {sv[-1]:.3g}; kept {int(np.sum(sv > rcond * sv[0]))}")
    best_A, best = A.copy(), r0
    it = 0
    for it in range(1, max_iterations + 1):
        if objective == "lsq":
            dA = -Gpinv @ r
        else:
            dA = _l1_step(G, r, A)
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
    return OptimizerResult(best_A, best, r0, it, sims, time.perf_counter() - t0, hist, G, r0_vec)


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
