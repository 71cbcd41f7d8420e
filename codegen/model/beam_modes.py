"""Clamped-free (cantilever) Euler-Bernoulli mode shapes and their modal integrals.

Shapes are the classical ``X_i(xi) = cosh(b xi) - cos(b xi) - s_i (sinh(b xi) - sin(b xi))``
on ``xi = s/L`` in [0, 1], normalized so that ``int_0^1 X_i^2 dxi = 1`` (then
``X_i(1) = 2 (-1)^(i+1)``). The deflection of a link is ``w(s) = L * sum X_i(s/L) delta_i``
with dimensionless modal coordinates ``delta_i``; so the paper's tip coefficients are
``Phi_i = L X_i(1)`` (metres) and ``Psi_i = X_i'(1)`` (slope per unit delta).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


#: the first roots as :func:`_beta_roots` finds them, to the bit (tests/test_model.py compares):
#: importing scipy.optimize for them cost every design 0.13 s
BETA_TABLE = tuple(float.fromhex(h) for h in (
    "0x1.e006d1fbb6e39p+0", "0x1.2c6bfd372454bp+2", "0x1.f6b4588acf920p+2", "0x1.5fdb783e4407bp+3",
    "0x1.c463aef732dd7p+3", "0x1.1475cc8e1c46ap+4", "0x1.46b9c348305acp+4", "0x1.78fdb9eff69a1p+4"))


def cantilever_beta(n_modes: int) -> np.ndarray:
    """Roots ``beta_i L`` of ``1 + cos(b) cosh(b) = 0`` (1.8751, 4.6941, 7.8548, ...)."""
    if n_modes < 1:
        raise ValueError(f"n_modes must be >= 1, got {n_modes}")
    if n_modes <= len(BETA_TABLE):
        return np.array(BETA_TABLE[:n_modes])
    return _beta_roots(n_modes)


def _beta_roots(n_modes: int) -> np.ndarray:
    """The roots by Brent's method, bracketed about (2 i + 1) pi / 2."""

    def f(b: float) -> float:
        # divided by cosh to stay well scaled for large b
        return 1.0 / np.cosh(b) + np.cos(b)

    from scipy import optimize    # here, not at import: the HIL plant process loads no scipy.optimize

    roots = []
    for i in range(n_modes):
        guess = (2 * i + 1) * np.pi / 2
        roots.append(optimize.brentq(f, guess - 1.0 if i == 0 else guess - 0.5, guess + 0.5, xtol=1e-15))
    return np.array(roots)


def _sigma(b: float) -> float:
    return (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))


def shape(i: int, xi: np.ndarray, derivative: int = 0) -> np.ndarray:
    """Mode ``i`` (0-based) or its derivative with respect to ``xi``."""
    b = float(cantilever_beta(i + 1)[i])
    s = _sigma(b)
    bx = b * np.asarray(xi, dtype=float)
    if derivative == 0:
        v = np.cosh(bx) - np.cos(bx) - s * (np.sinh(bx) - np.sin(bx))
    elif derivative == 1:
        v = b * (np.sinh(bx) + np.sin(bx) - s * (np.cosh(bx) - np.cos(bx)))
    elif derivative == 2:
        v = b**2 * (np.cosh(bx) + np.cos(bx) - s * (np.sinh(bx) + np.sin(bx)))
    else:
        raise ValueError("derivative must be 0, 1 or 2")
    return v


@dataclass(frozen=True)
class ModalIntegrals:
    """Dimensionless integrals of the shapes over xi in [0, 1] (uniform beam).

    ``int1[i] = int X_i``, ``intxi[i] = int xi X_i``, ``mass[i, j] = int X_i X_j`` (identity),
    ``stiff[i, j] = int X_i'' X_j''`` (diag beta^4), ``tip[i] = X_i(1)``, ``tip_slope[i] = X_i'(1)``.
    """

    beta: tuple[float, ...]
    int1: tuple[float, ...]
    intxi: tuple[float, ...]
    mass: tuple[tuple[float, ...], ...]
    stiff: tuple[tuple[float, ...], ...]
    tip: tuple[float, ...]
    tip_slope: tuple[float, ...]


@lru_cache(maxsize=None)
def modal_integrals(n_modes: int) -> ModalIntegrals:
    """Integrals evaluated once per mode count with 200-point Gauss-Legendre quadrature."""
    beta = cantilever_beta(n_modes)
    xg, wg = np.polynomial.legendre.leggauss(200)
    xi = 0.5 * (xg + 1.0)
    w = 0.5 * wg
    X = np.array([shape(i, xi) for i in range(n_modes)])
    X2 = np.array([shape(i, xi, 2) for i in range(n_modes)])
    one = tuple(float(v) for v in X @ w)
    xiint = tuple(float(v) for v in X @ (w * xi))
    mass = X @ (w[:, None] * X.T)
    stiff = X2 @ (w[:, None] * X2.T)
    # exact: X_i(1) = 2 (-1)^i for the normalized shapes; the formula cancels badly at xi = 1
    tip = tuple(2.0 * (-1.0) ** i for i in range(n_modes))
    slope = tuple(float(shape(i, 1.0, 1)) for i in range(n_modes))
    return ModalIntegrals(
        beta=tuple(float(b) for b in beta),
        int1=one,
        intxi=xiint,
        mass=tuple(tuple(float(v) for v in row) for row in mass),
        stiff=tuple(tuple(float(v) for v in row) for row in stiff),
        tip=tip,
        tip_slope=slope,
    )
