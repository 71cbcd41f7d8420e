"""Eq. (28) with the output PD lowered into the fixed-point IR, with numeric parameters.

u = (J M^-1 B)^-1 (ydd_des - J M^-1 F - Jdot qd),
ydd_des = P' pdd + P'' pd^2 + kd (P' pd - J qd) + kp (P - y).

The design's parameter vector is substituted as exact binary rationals before cse,
so sympy folds every parameter product into one constant (the op count collapses).
M X = [B F] is an unrolled LDL^T (ProgramBuilder.solve_spd), the 2x2 system an
adjugate solve.

Sampled law (the design's digital controller, codegen/csim/closed_loop.c sampled_law): the law
is evaluated once per tick of T = 1/rate at the state predicted to mid-tick,

    q_m = q + (T/2) qd,   qd_m = qd + (qd - qd_prev) / 2,

with the reference at mid-tick (reference.py).  The prediction is the first ops of the same IR
(one representation for the C printers and the Python integer model).  Inputs: measured q, qd,
the previous tick's measured qd (qd_prev, same format as qd) and the reference p, pd, pdd.
"""
from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import sympy as sp

from codegen.fixedpoint.builder import ProgramBuilder
from codegen.fixedpoint.ir import Program
from codegen.model.arm import symbolic_arm
from codegen.common.cache import cached_pickle
from codegen.motion.path import ArcPath

#: part of the cache key of the built IR: bump when the lowering changes
LAW_IR_VERSION = 2


@dataclass
class LawProgram:
    program: Program           # outputs u0, u1 not yet attached (see attach_outputs)
    u_nodes: tuple[int, int]   # value ids of the two torques
    n: int


def _rational(x: float) -> sp.Rational:
    return sp.Rational(float(x))  # exact binary value of the float


def prev_name(qd_name: str) -> str:
    """Input name of the previous tick's measured velocity."""
    return qd_name + "_prev"


def predict_float(q: np.ndarray, qd: np.ndarray, qd_prev: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """float64 mid-tick prediction (the kernel's sampled_law)."""
    return q + (0.5 / rate_hz) * qd, qd + 0.5 * (qd - qd_prev)


def _build(n1: int, n2: int, params: np.ndarray, path: ArcPath, gains: tuple[float, float],
           rate_hz: float) -> LawProgram:
    arm = symbolic_arm(n1, n2)
    n = len(arm.q)
    sub = {s: _rational(v) for s, v in zip(arm.params, params)}
    M = arm.M.xreplace(sub)
    F = arm.F.xreplace(sub)
    y = arm.y.xreplace(sub)
    J = arm.Jy.xreplace(sub)
    dJ = arm.dJy_qd.xreplace(sub)
    M_low = sp.Matrix(n, n, lambda i, j: M[max(i, j), min(i, j)])  # solve_spd reads the lower triangle
    b = ProgramBuilder()
    # measured inputs under their own symbols; the law's q, qd symbols are bound to the prediction
    q_in = [b.add_input(str(s), sp.Dummy(str(s))) for s in arm.q]
    qd_in = [b.add_input(str(s), sp.Dummy(str(s))) for s in arm.qd]
    qdp_in = [b.add_input(prev_name(str(s)), sp.Dummy(prev_name(str(s)))) for s in arm.qd]
    half_t = Fraction(1) / (2 * Fraction(rate_hz))
    for i in range(n):
        b.bind(arm.q[i], q_in[i] + qd_in[i] * half_t)
        b.bind(arm.qd[i], qd_in[i] + (qd_in[i] - qdp_in[i]).mul_pow2(-1))
    p, pd, pdd = sp.symbols("p pd pdd", real=True)
    for s in (p, pd, pdd):
        b.add_input(str(s), s)
    r0, r1, th0, th1 = (_rational(v) for v in path.coefficients())
    r = r0 + r1 * p
    th = th0 + th1 * p
    e = sp.Matrix([sp.cos(th), sp.sin(th)])
    nv = sp.Matrix([-sp.sin(th), sp.cos(th)])
    P = r * e
    dP = r1 * e + r * th1 * nv
    ddP = 2 * r1 * th1 * nv - r * th1**2 * e
    kp, kd = _rational(gains[0]), _rational(gains[1])
    ydot = J * sp.Matrix(arm.qd)
    ydd = dP * pdd + ddP * pd**2 + kd * (dP * pd - ydot) + kp * (P - y)
    nodes = b.add_exprs({"M": M_low, "F": F, "J": J, "dJ": dJ, "ydd": ydd})
    Mn, Fn, Jn, dJn, yddn = (nodes[k] for k in ("M", "F", "J", "dJ", "ydd"))
    Bc = [[1, -1], [0, 1]] + [[0, 0]] * (n - 2)
    rhs = [[Bc[i][0], Bc[i][1], Fn[i][0]] for i in range(n)]
    X = b.solve_spd(Mn, rhs)
    JX = b.matmul(Jn, X)                       # 2 x 3: J M^-1 B | J M^-1 F
    A2 = [[JX[i][0], JX[i][1]] for i in range(2)]
    rhs2 = [[yddn[i][0] - JX[i][2] - dJn[i][0]] for i in range(2)]
    U = b.solve_2x2(A2, rhs2)
    return LawProgram(b.program, (U[0][0].id, U[1][0].id), n)


def build_law(n1: int, n2: int, params: np.ndarray, path: ArcPath, gains: tuple[float, float],
              rate_hz: float) -> LawProgram:
    """The sampled law's IR (cached on disk: sympy cse of the 8-dof model takes a while)."""
    from codegen.model import names
    key = hashlib.sha256(pickle.dumps((LAW_IR_VERSION, names.DERIVATION_VERSION, n1, n2,
                                       [float(v) for v in params], [float(v) for v in path.coefficients()],
                                       [float(g) for g in gains], float(rate_hz)))).hexdigest()[:20]
    return cached_pickle(f"law-ir-{key}.pkl", lambda: _build(n1, n2, params, path, gains, rate_hz))
