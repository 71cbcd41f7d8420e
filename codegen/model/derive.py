"""Symbolic equations of motion of the planar two-link flexible arm (paper eq. 20-22).

Lagrange's equations with the assumed-modes method. Every link is a uniform
Euler-Bernoulli beam clamped in its joint frame; positions along a link are linear
in the basis ``{1, xi, X_1(xi), ..., X_n(xi)}``, so the kinetic and gravitational
energies integrate in closed form with the modal integrals of :mod:`beam_modes`
(evaluated once per mode count). No symbolic integration is done.

Geometry (gravity along -y, angles from the +x axis):

* link 1 frame angle ``a1 = phi1``; deflection ``w1(s) = L1 sum X_i(s/L1) d1i``;
* elbow point ``E = L1 e(a1) + d1 n(a1)``, ``d1 = sum Phi_1i d1i``, ``Phi_1i = L1 X_i(1)``;
* link 2 frame angle ``a2 = phi2 + theta1``, ``theta1 = sum Psi_1i d1i``, ``Psi_1i = X_i'(1)``;
  the elbow actuator turns link 2 relative to link 1's tip frame by ``phi2 - phi1``,
  which gives the input matrix ``B`` of eq. (20) with zero modal rows;
* endpoint ``R = E + L2 e(a2) + d2 n(a2)``.

The controlled point is ``y = R_rigid(phi) + lam * (R - R_rigid)`` with
``R_rigid = L1 e(phi1) + L2 e(phi2)`` (what the joint encoders see).
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from codegen.model.beam_modes import modal_integrals

from codegen.model.names import DERIVATION_VERSION, SCALAR_PARAMS, coord_names, param_names  # noqa: F401


@dataclass
class SymbolicArm:
    """The derived expressions; all are sympy objects in ``q``, ``qd`` and ``params``."""

    n1: int
    n2: int
    q: list[sp.Symbol]
    qd: list[sp.Symbol]
    params: list[sp.Symbol]
    M: sp.Matrix           # n x n mass matrix
    F: sp.Matrix           # n x 1: Coriolis/centrifugal, gravity, elastic, damping (expanded)
    F_kernel: list         # the same F, Coriolis terms in Christoffel form (see _christoffel_forces)
    B: sp.Matrix           # n x 2 input matrix of eq. (20)
    V: sp.Expr             # potential energy (gravity + elastic)
    y: sp.Matrix           # 2 x 1 controlled point
    Jy: sp.Matrix          # 2 x n  d y / d q
    dJy_qd: sp.Matrix      # 2 x 1  (d/dt Jy) qd
    tip: sp.Matrix         # 2 x 1 true endpoint
    rigid_tip: sp.Matrix   # 2 x 1 rigid endpoint R_rigid(phi)
    elbow: sp.Matrix       # 2 x 1 elbow point


def _e(a: sp.Expr) -> sp.Matrix:
    return sp.Matrix([sp.cos(a), sp.sin(a)])


def _n(a: sp.Expr) -> sp.Matrix:
    return sp.Matrix([-sp.sin(a), sp.cos(a)])


def _beam_mass_matrix(mass, c0, cxi, cx, q, ints, frame0) -> sp.Matrix:
    """``m * int J^T J dxi`` for a point ``r = c0 + xi*cxi + sum X_i*cx[i]``.

    ``frame0`` rotates the Jacobians into link 1's frame (``phi1 = 0``): the mass
    matrix is invariant under a rigid rotation of the whole arm, and in that frame
    sympy's products collapse to functions of the relative angle (far fewer ops).
    """
    j0 = c0.jacobian(q).subs(frame0) if c0 is not None else sp.zeros(2, len(q))
    jxi = cxi.jacobian(q).subs(frame0)
    jx = [c.jacobian(q).subs(frame0) for c in cx]
    out = j0.T * j0 + sp.Rational(1, 2) * (j0.T * jxi + jxi.T * j0) + sp.Rational(1, 3) * jxi.T * jxi
    n = len(cx)
    for i in range(n):
        out += ints.int1[i] * (j0.T * jx[i] + jx[i].T * j0)
        out += ints.intxi[i] * (jxi.T * jx[i] + jx[i].T * jxi)
        # shapes are orthonormal: int X_i X_j = delta_ij (checked in beam_modes tests)
        out += jx[i].T * jx[i]
    return mass * out


def _beam_gravity(mass, g, c0, cxi, cx, ints) -> sp.Expr:
    v = sp.Rational(1, 2) * cxi[1]
    if c0 is not None:
        v += c0[1]
    for i, c in enumerate(cx):
        v += ints.int1[i] * c[1]
    return mass * g * v


def _christoffel_forces(dM: list[sp.Matrix], qd: list[sp.Symbol]) -> list[sp.Expr]:
    """Coriolis/centrifugal forces ``-sum_{j<=k} w_jk Gamma_ijk qd_j qd_k`` (w = 1 on the diagonal, 2 off it).

    ``Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2`` from the mass matrix's derivatives
    ``dM[k] = dM/dq_k``.  The same function as the expanded Coriolis part of ``F``, left factored:
    printed together with ``M`` (the simulator's mass_forces) its coefficients share the mass
    matrix's subexpressions, where the expanded sum of products cannot (3+3 modes: about 4,400
    operations for M and F together after CSE against 6,700 for the two functions as printed before).
    """
    n = len(qd)
    out = []
    for i in range(n):
        terms = []
        for j in range(n):
            for k in range(j, n):
                g = dM[k][i, j] + dM[j][i, k] - dM[i][j, k]
                if g != 0:
                    terms.append(sp.Rational(-1 if j == k else -2, 2) * g * qd[j] * qd[k])
        out.append(sp.Add(*terms))
    return out


def derive(n1: int = 3, n2: int = 3) -> SymbolicArm:
    """Derive the model for ``n1`` and ``n2`` assumed modes (takes a few seconds; cached by callers)."""
    if n1 < 1 or n2 < 1:
        raise ValueError("each link needs at least one assumed mode")
    names = coord_names(n1, n2)
    q = list(sp.symbols(" ".join(names), real=True))
    qd = list(sp.symbols(" ".join(n + "_dot" for n in names), real=True))
    pnames = param_names(n1, n2)
    params = list(sp.symbols(" ".join(pnames), real=True))
    P = dict(zip(pnames, params))
    L1, L2, m1, m2 = P["L1"], P["L2"], P["m1"], P["m2"]
    EI1, EI2, m_a, J_a, J_b, J_r = P["EI1"], P["EI2"], P["m_a"], P["J_a"], P["J_b"], P["J_r"]
    m_p, J_p, g, lam = P["m_p"], P["J_p"], P["g"], P["lam"]

    phi1, phi2 = q[0], q[1]
    d1 = q[2 : 2 + n1]
    d2 = q[2 + n1 :]
    i1 = modal_integrals(n1)
    i2 = modal_integrals(n2)

    defl1 = L1 * sum(i1.tip[i] * d1[i] for i in range(n1))
    theta1 = sum(i1.tip_slope[i] * d1[i] for i in range(n1))
    defl2 = L2 * sum(i2.tip[i] * d2[i] for i in range(n2))
    theta2 = sum(i2.tip_slope[i] * d2[i] for i in range(n2))
    a1 = phi1
    a2 = phi2 + theta1

    elbow = L1 * _e(a1) + defl1 * _n(a1)
    tip = elbow + L2 * _e(a2) + defl2 * _n(a2)
    rigid_tip = L1 * _e(phi1) + L2 * _e(phi2)

    qm = sp.Matrix(q)
    qdm = sp.Matrix(qd)
    # evaluate with phi1 = 0 and phi2 standing for phi2 - phi1 (see _beam_mass_matrix)
    frame0 = {phi1: 0}
    M = _beam_mass_matrix(m1, None, L1 * _e(a1), [L1 * d1[i] * _n(a1) for i in range(n1)], qm, i1, frame0)
    M += _beam_mass_matrix(m2, elbow, L2 * _e(a2), [L2 * d2[i] * _n(a2) for i in range(n2)], qm, i2, frame0)
    je = elbow.jacobian(qm).subs(frame0)
    jt = tip.jacobian(qm).subs(frame0)
    M += m_a * je.T * je + m_p * jt.T * jt
    # rotational inertias: base rotor (phi1), elbow actuator body (link 2 frame), elbow rotor
    # (geared: turns with the joint's relative angle phi2 - phi1), payload (tip frame)
    w_b = sp.Matrix([phi1]).jacobian(qm)
    w_r = sp.Matrix([phi2 - phi1]).jacobian(qm)
    w_a = sp.Matrix([a2]).jacobian(qm)
    w_p = sp.Matrix([a2 + theta2]).jacobian(qm)
    M += J_b * w_b.T * w_b + J_r * w_r.T * w_r + J_a * w_a.T * w_a + J_p * w_p.T * w_p
    M = M.applyfunc(lambda e: sp.expand(e.subs(phi2, phi2 - phi1, simultaneous=True)))

    V = _beam_gravity(m1, g, None, L1 * _e(a1), [L1 * d1[i] * _n(a1) for i in range(n1)], i1)
    V += _beam_gravity(m2, g, elbow, L2 * _e(a2), [L2 * d2[i] * _n(a2) for i in range(n2)], i2)
    V += m_a * g * elbow[1] + m_p * g * tip[1]
    # elastic energy: int EI w''^2 ds = (EI/L) beta^4 delta^2 per mode
    V += sp.Rational(1, 2) * sum(EI1 / L1 * i1.beta[i] ** 4 * d1[i] ** 2 for i in range(n1))
    V += sp.Rational(1, 2) * sum(EI2 / L2 * i2.beta[i] ** 4 * d2[i] ** 2 for i in range(n2))

    # Coriolis/centrifugal: F_i = 1/2 qd^T dM/dq_i qd - sum_k d(M qd)_i/dq_k qd_k
    n = len(q)
    dM = [M.diff(qi) for qi in q]
    Fc = sp.zeros(n, 1)
    for i in range(n):
        Fc[i] = sp.Rational(1, 2) * (qdm.T * dM[i] * qdm)[0] - sum(
            (dM[k] * qdm)[i] * qd[k] for k in range(n)
        )
    damping = [0, 0] + [P[f"c1_{i + 1}"] * qd[2 + i] for i in range(n1)] + [
        P[f"c2_{i + 1}"] * qd[2 + n1 + i] for i in range(n2)
    ]
    gradV = sp.Matrix([V]).jacobian(qm).T
    F = sp.Matrix([sp.expand(Fc[i]) - gradV[i] - damping[i] for i in range(n)])
    Fc_christoffel = _christoffel_forces(dM, qd)
    F_kernel = [Fc_christoffel[i] - gradV[i] - damping[i] for i in range(n)]

    B = sp.zeros(n, 2)
    B[0, 0], B[0, 1], B[1, 1] = 1, -1, 1

    y = rigid_tip + lam * (tip - rigid_tip)
    Jy = y.jacobian(qm)
    dJy_qd = (Jy * qdm).jacobian(qm) * qdm
    return SymbolicArm(
        n1=n1, n2=n2, q=q, qd=qd, params=params, M=M, F=F, F_kernel=F_kernel, B=B, V=V, y=y, Jy=Jy,
        dJy_qd=dJy_qd, tip=tip, rigid_tip=rigid_tip, elbow=elbow,
    )
