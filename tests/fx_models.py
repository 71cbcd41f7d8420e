"""Nontrivial sympy test programs: a 2-link rigid arm and an 8x8 SPD solve."""
from __future__ import annotations

import numpy as np
import sympy as sp

from codegen.fixedpoint.builder import ProgramBuilder

Q1, Q2, DQ1, DQ2, T1, T2 = sp.symbols("q1 q2 dq1 dq2 tau1 tau2")


def two_link_arm(builder: ProgramBuilder | None = None):
    """qdd = M(q)^-1 (tau - C(q, dq) dq - g(q)) for a planar 2-link arm (solve_2x2)."""
    b = builder or ProgramBuilder()
    for s in (Q1, Q2, DQ1, DQ2, T1, T2):
        b.add_input(str(s), s)
    m1, m2, l1, lc1, lc2, i1, i2, g = (sp.Rational(3, 2), sp.Rational(1), sp.Rational(1, 2), sp.Rational(1, 4),
                                        sp.Rational(3, 10), sp.Rational(1, 30), sp.Rational(1, 50),
                                        sp.Rational(981, 100))
    a = i1 + i2 + m1 * lc1**2 + m2 * (l1**2 + lc2**2)
    bb = m2 * l1 * lc2
    d = i2 + m2 * lc2**2
    M = sp.Matrix([[a + 2 * bb * sp.cos(Q2), d + bb * sp.cos(Q2)], [d + bb * sp.cos(Q2), d]])
    h = bb * sp.sin(Q2)
    Cdq = sp.Matrix([-h * DQ2 * (2 * DQ1 + DQ2), h * DQ1**2])
    grav = sp.Matrix([(m1 * lc1 + m2 * l1) * g * sp.cos(Q1) + m2 * lc2 * g * sp.cos(Q1 + Q2),
                      m2 * lc2 * g * sp.cos(Q1 + Q2)])
    rhs = sp.Matrix([T1, T2]) - Cdq - grav
    nodes = b.add_exprs({"M": M, "rhs": rhs})
    X = b.solve_2x2(nodes["M"], nodes["rhs"])
    b.add_output("qdd1", X[0][0])
    b.add_output("qdd2", X[1][0])
    b.add_output("M11", nodes["M"][0][0], q=28)

    def reference(s):
        q1, q2, dq1, dq2, t1, t2 = (s[k] for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2"))
        af, bf, df = float(a), float(bb), float(d)
        M11, M12, M22 = af + 2 * bf * np.cos(q2), df + bf * np.cos(q2), df
        hf = bf * np.sin(q2)
        r1 = t1 + hf * dq2 * (2 * dq1 + dq2) - (float((m1 * lc1 + m2 * l1) * g) * np.cos(q1)
                                                 + float(m2 * lc2 * g) * np.cos(q1 + q2))
        r2 = t2 - hf * dq1**2 - float(m2 * lc2 * g) * np.cos(q1 + q2)
        det = M11 * M22 - M12 * M12
        return {"qdd1": (M22 * r1 - M12 * r2) / det, "qdd2": (M11 * r2 - M12 * r1) / det, "M11": M11}

    return b, reference


def arm_samples(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"q1": rng.uniform(-np.pi, np.pi, n), "q2": rng.uniform(-np.pi, np.pi, n),
            "dq1": rng.uniform(-4, 4, n), "dq2": rng.uniform(-4, 4, n),
            "tau1": rng.uniform(-20, 20, n), "tau2": rng.uniform(-8, 8, n)}


ANGLES = sp.symbols("th1:5")
RATES = sp.symbols("w1:5")


def spd8(n: int = 8, m: int = 3, builder: ProgramBuilder | None = None):
    """X = A^-1 B with A = 2 I + V V^T (8 x 8, V 8 x 3 of sin/cos), B 8 x m of expressions."""
    b = builder or ProgramBuilder()
    for s in ANGLES + RATES:
        b.add_input(str(s), s)
    th, w = ANGLES, RATES
    V = sp.Matrix(n, 3, lambda i, j: sp.cos((i + 1) * th[j % 4] + j * th[(i + j) % 4]) * sp.Rational(i + 2, 8))
    A = 2 * sp.eye(n) + V * V.T
    B = sp.Matrix(n, m, lambda i, j: w[(i + j) % 4] * sp.sin(th[i % 4]) + sp.Rational(j + 1, 3) * w[i % 4] ** 2)
    nodes = b.add_exprs({"A": A, "B": B})
    X = b.solve_spd(nodes["A"], nodes["B"])
    for i in range(n):
        for j in range(m):
            b.add_output(f"x{i}_{j}", X[i][j])
    syms = list(th) + list(w)
    fA = sp.lambdify(syms, list(A), "numpy")
    fB = sp.lambdify(syms, list(B), "numpy")

    def reference(s):
        k = len(s["th1"])
        args = [s[str(x)] for x in syms]
        Av = np.array([np.broadcast_to(v, (k,)) for v in fA(*args)]).T.reshape(k, n, n)
        Bv = np.array([np.broadcast_to(v, (k,)) for v in fB(*args)]).T.reshape(k, n, m)
        X = np.linalg.solve(Av, Bv)
        return {f"x{i}_{j}": X[:, i, j] for i in range(n) for j in range(m)}

    return b, reference


def spd_samples(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {str(s): rng.uniform(-np.pi, np.pi, n) for s in ANGLES}
    out.update({str(s): rng.uniform(-3, 3, n) for s in RATES})
    return out
