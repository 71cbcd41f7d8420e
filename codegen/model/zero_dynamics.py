"""Linearized zero dynamics: the arm's motion with the controlled point held still.

Around a static equilibrium ``q*`` the arm obeys ``M dq'' + C dq' + K dq = B du``
(``K = -dF/dq``, ``C = -dF/dqd``) and holding the output gives ``J dq = 0``. With
``N`` a basis of ``ker J`` and ``L`` one of the left null space of ``B``, the zero
dynamics are ``(L M N) xi'' + (L C N) xi' + (L K N) xi = 0`` — the torques drop out.
For ``lambda = 0`` (rigid endpoint) this is the clamped-joint modal dynamics; near
``lambda = 1`` (true endpoint, non-collocated) it becomes unstable.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space

from codegen.model.arm import ArmModel
from codegen.model.statics import force_jacobians


@dataclass(frozen=True)
class ZeroDynamics:
    eigenvalues: np.ndarray      # sorted by |imag|
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    N: np.ndarray

    @property
    def max_real(self) -> float:
        return float(np.max(self.eigenvalues.real))

    def frequencies_hz(self) -> np.ndarray:
        """Damped frequencies of the oscillatory modes, ascending."""
        w = self.eigenvalues[self.eigenvalues.imag > 1e-9].imag
        return np.sort(w) / (2 * np.pi)

    def damping_ratios(self) -> np.ndarray:
        ev = self.eigenvalues[self.eigenvalues.imag > 1e-9]
        ev = ev[np.argsort(ev.imag)]
        return -ev.real / np.abs(ev)


class UnstableZeroDynamics(ValueError):
    pass


def linearize(model: ArmModel, p: np.ndarray, q_star: np.ndarray) -> ZeroDynamics:
    n = model.n
    Kq, Cq = force_jacobians(model, q_star, np.zeros(n), p)
    M = model.mass(q_star, p)
    _, J = model.output(q_star, p)
    N = null_space(J)
    L = null_space(model.B.T).T
    Mz, Cz, Kz = L @ M @ N, L @ (-Cq) @ N, L @ (-Kq) @ N
    m = Mz.shape[0]
    A = np.zeros((2 * m, 2 * m))
    A[:m, m:] = np.eye(m)
    A[m:, :m] = -np.linalg.solve(Mz, Kz)
    A[m:, m:] = -np.linalg.solve(Mz, Cz)
    ev = np.linalg.eigvals(A)
    ev = ev[np.argsort(np.abs(ev.imag) + 1e-12 * np.abs(ev.real))]
    return ZeroDynamics(ev, Mz, Cz, Kz, N)


def check_stable(lam: float, max_real: float, where: str = "") -> None:
    """Refuse an output choice whose zero dynamics are unstable (clear error naming lambda)."""
    if max_real > 0.0:
        raise UnstableZeroDynamics(
            f"output lambda = {lam:g} gives unstable zero dynamics{where}: largest eigenvalue real part "
            f"{max_real:+.4g} 1/s > 0 (the non-collocated endpoint output); choose a smaller lambda "
            "(model.output_lambda) — lambda = 0, the rigid endpoint, is always stable"
        )
