"""Static equilibria of the arm with the controlled point held at a given position."""
from __future__ import annotations

import numpy as np

from codegen.model.arm import ArmModel
from codegen.motion.path import rigid_ik


class StaticsError(RuntimeError):
    pass


def force_jacobians(model: ArmModel, q: np.ndarray, qd: np.ndarray, p: np.ndarray, h: float = 1e-7):
    """``dF/dq`` and ``dF/dqd`` by central differences (the kernel evaluates F in microseconds)."""
    n = model.n
    Kq = np.empty((n, n))
    Cq = np.empty((n, n))
    for k in range(n):
        e = np.zeros(n)
        e[k] = h
        Kq[:, k] = (model.forces(q + e, qd, p) - model.forces(q - e, qd, p)) / (2 * h)
        Cq[:, k] = (model.forces(q, qd + e, p) - model.forces(q, qd - e, p)) / (2 * h)
    return Kq, Cq


def static_equilibrium(model: ArmModel, p: np.ndarray, target: np.ndarray, q_guess: np.ndarray | None = None,
                       elbow_sign: float = 1.0, tol: float = 1e-13, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Configuration ``q`` and holding torques ``u`` with ``F(q, 0) + B u = 0`` and ``y(q) = target``."""
    n = model.n
    if q_guess is None:
        q_guess = np.zeros(n)
        q_guess[:2] = rigid_ik(target, p[0], p[1], elbow_sign)
    q = np.array(q_guess, float)
    u = np.zeros(2)
    B = model.B
    zero = np.zeros(n)
    for _ in range(max_iter):
        F = model.forces(q, zero, p)
        y, J = model.output(q, p)
        r = np.concatenate([F + B @ u, y - target])
        if np.max(np.abs(r[:n])) < tol * max(1.0, np.max(np.abs(F))) and np.max(np.abs(r[n:])) < tol:
            return q, u
        Kq, _ = force_jacobians(model, q, zero, p)
        Jac = np.zeros((n + 2, n + 2))
        Jac[:n, :n] = Kq
        Jac[:n, n:] = B
        Jac[n:, :n] = J
        dz = np.linalg.solve(Jac, -r)
        q += dz[:n]
        u += dz[n:]
        if np.max(np.abs(dz)) < 1e-15:
            return q, u
    raise StaticsError(f"static equilibrium at target {target} did not converge (residual {np.max(np.abs(r)):.3g})")
