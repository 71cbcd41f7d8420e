"""ProgramBuilder: sympy expressions and matrix macros -> IR.

Typical use::

    b = ProgramBuilder()
    q1 = b.add_input("q1", sympy_q1)            # Q chosen by range analysis
    M = b.add_exprs({"M": M_sym})["M"]          # list of lists of Nodes (sympy.cse first)
    X = b.solve_spd(M, B)                       # unrolled LDL^T, scalar IR ops
    b.add_output("u0", X[0][0], q=20)
    prog = b.program
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction
from typing import Any

import sympy

from codegen.fixedpoint.ir import Node, Operand, Program, to_fraction

Matrix = list[list[Node]]


class ProgramBuilder:
    def __init__(self) -> None:
        self.program = Program()
        self._env: dict[sympy.Symbol, Node] = {}
        self._cse_counter = 0

    # -- leaves -------------------------------------------------------
    def add_input(self, name: str, symbol: sympy.Symbol | None = None, q: int | None = None) -> Node:
        """Declare an input; ``symbol`` (default Symbol(name)) then refers to it in expressions."""
        node = self.program.input(name, q)
        self._env[symbol if symbol is not None else sympy.Symbol(name)] = node
        return node

    def const(self, value: Any) -> Node:
        return self.program.const(value)

    def bind(self, symbol: sympy.Symbol, node: Node) -> None:
        """Let ``symbol`` stand for an already built node in later expressions."""
        self._env[symbol] = node

    # -- sympy conversion ---------------------------------------------
    def expr(self, e: Any) -> Node:
        """Convert one sympy expression (no cse; use add_exprs for sets)."""
        return self._convert(sympy.sympify(e), {})

    def add_exprs(self, exprs: Mapping[str, Any]) -> dict[str, Node | Matrix]:
        """Convert a set of expressions / matrices after a joint sympy.cse.

        Returns name -> Node for scalars and name -> list of lists of Nodes
        for sympy matrices.
        """
        flat: list[sympy.Expr] = []
        shapes: dict[str, tuple[int, int] | None] = {}
        for name, e in exprs.items():
            if isinstance(e, sympy.MatrixBase):
                shapes[name] = e.shape
                flat.extend(e[i, j] for i in range(e.rows) for j in range(e.cols))
            else:
                shapes[name] = None
                flat.append(sympy.sympify(e))
        prefix = f"_ivc_cse{self._cse_counter}_"
        self._cse_counter += 1
        repl, reduced = sympy.cse(flat, symbols=sympy.numbered_symbols(prefix), order="canonical")
        local: dict[sympy.Symbol, Node] = {}
        memo: dict[sympy.Basic, Node] = {}
        for sym, sub in repl:
            local[sym] = self._convert(sub, memo, local)
        nodes = [self._convert(r, memo, local) for r in reduced]
        out: dict[str, Node | Matrix] = {}
        pos = 0
        for name, shape in shapes.items():
            if shape is None:
                out[name] = nodes[pos]
                pos += 1
            else:
                r, c = shape
                out[name] = [nodes[pos + i * c: pos + (i + 1) * c] for i in range(r)]
                pos += r * c
        return out

    def _convert(self, e: sympy.Basic, memo: dict, local: Mapping | None = None) -> Node:
        hit = memo.get(e)
        if hit is not None:
            return hit
        node = self._convert_uncached(e, memo, local or {})
        memo[e] = node
        return node

    def _convert_uncached(self, e: sympy.Basic, memo: dict, local: Mapping) -> Node:
        conv = lambda x: self._convert(x, memo, local)  # noqa: E731
        if e.is_Symbol:
            if e in local:
                return local[e]
            if e in self._env:
                return self._env[e]
            raise KeyError(f"symbol {e} is not an input (add_input) nor bound (bind)")
        if e.is_Number or e.is_NumberSymbol:
            return self.const(to_fraction(e))
        if e.is_Add:
            acc: Node | None = None
            for term in e.args:  # sympy's canonical order: deterministic output
                coeff, _ = term.as_coeff_Mul()
                if coeff < 0:
                    t = conv(-term)
                    acc = -t if acc is None else acc - t
                else:
                    t = conv(term)
                    acc = t if acc is None else acc + t
            assert acc is not None
            return acc
        if e.is_Mul:
            coeff, rest = e.as_coeff_Mul()
            num: Node | None = None
            den: Node | None = None
            for f in sympy.Mul.make_args(rest):
                base, expo = f.as_base_exp()
                if expo.is_Integer and int(expo) < 0:
                    d = conv(base) ** (-int(expo))
                    den = d if den is None else den * d
                else:
                    n = conv(f)
                    num = n if num is None else num * n
            result = num if num is not None else self.const(1)
            if den is not None:
                result = result / den
            return result * to_fraction(coeff)
        if e.is_Pow:
            base, expo = e.args
            if expo.is_Integer:
                return conv(base) ** int(expo)
            raise NotImplementedError(f"non-integer power {e} (no sqrt op yet)")
        if isinstance(e, sympy.sin):
            return conv(e.args[0]).sin()
        if isinstance(e, sympy.cos):
            return conv(e.args[0]).cos()
        raise NotImplementedError(f"unsupported sympy node {type(e).__name__}: {e}")

    # -- outputs ------------------------------------------------------
    def add_output(self, name: str, node: Operand, q: int | None = None) -> None:
        """Mark a value as output; ``q`` forces its Q format (otherwise chosen by range)."""
        if not isinstance(node, Node):
            node = self.const(node)
        self.program.output(name, node, q)

    # -- matrix macros (all unrolled into scalar ops) -----------------
    def lift(self, M: Sequence[Sequence[Operand]]) -> Matrix:
        return [[x if isinstance(x, Node) else self.const(x) for x in row] for row in M]

    def matmul(self, A: Sequence[Sequence[Operand]], B: Sequence[Sequence[Operand]]) -> Matrix:
        A, B = self.lift(A), self.lift(B)
        if len(A[0]) != len(B):
            raise ValueError("shape mismatch")
        out: Matrix = []
        for i in range(len(A)):
            row = []
            for j in range(len(B[0])):
                acc: Node = self.const(0)
                for k in range(len(B)):
                    acc = acc + A[i][k] * B[k][j]  # zero constants fold away
                row.append(acc)
            out.append(row)
        return out

    def solve_spd(self, A: Sequence[Sequence[Operand]], B: Sequence[Sequence[Operand]]) -> Matrix:
        """X = A^-1 B for symmetric positive definite A (n x n), B (n x m), by LDL^T.

        Only the lower triangle of A is read.  Emits n reciprocals 1/d_j
        (the only divisions), then multiplications: E_ij = L_ij d_j is kept
        so each factor entry costs one product per inner term.
        """
        A, B = self.lift(A), self.lift(B)
        n = len(A)
        if any(len(r) != n for r in A) or len(B) != n:
            raise ValueError("A must be n x n and B must have n rows")
        m = len(B[0])
        L: dict[tuple[int, int], Node] = {}
        E: dict[tuple[int, int], Node] = {}
        inv_d: list[Node] = []
        for j in range(n):
            dj = A[j][j]
            for k in range(j):
                dj = dj - L[j, k] * E[j, k]
            inv_d.append(1 / dj)
            for i in range(j + 1, n):
                e = A[i][j]
                for k in range(j):
                    e = e - L[i, k] * E[j, k]
                E[i, j] = e
                L[i, j] = e * inv_d[j]
        X: Matrix = [[self.const(0)] * m for _ in range(n)]
        for c in range(m):
            y: list[Node] = []
            for i in range(n):  # forward: L y = b (unit diagonal)
                acc = B[i][c]
                for k in range(i):
                    acc = acc - L[i, k] * y[k]
                y.append(acc)
            x: list[Node | None] = [None] * n
            for i in range(n - 1, -1, -1):  # back: L^T x = D^-1 y
                acc = y[i] * inv_d[i]
                for k in range(i + 1, n):
                    acc = acc - L[k, i] * x[k]  # type: ignore[operator]
                x[i] = acc
            for i in range(n):
                X[i][c] = x[i]  # type: ignore[assignment]
        return X

    def inv_2x2(self, A: Sequence[Sequence[Operand]]) -> Matrix:
        """Explicit inverse via one reciprocal of the determinant."""
        (a, b), (c, d) = self.lift(A)
        r = 1 / (a * d - b * c)
        return [[d * r, -(b * r)], [-(c * r), a * r]]

    def solve_2x2(self, A: Sequence[Sequence[Operand]], B: Sequence[Sequence[Operand]]) -> Matrix:
        """X = A^-1 B for a general 2 x 2 A: adjugate times B, then one reciprocal of det."""
        (a, b), (c, d) = self.lift(A)
        B = self.lift(B)
        r = 1 / (a * d - b * c)
        return [[(d * B[0][j] - b * B[1][j]) * r for j in range(len(B[0]))],
                [(a * B[1][j] - c * B[0][j]) * r for j in range(len(B[0]))]]


def fraction(value: Any) -> Fraction:
    return to_fraction(value)
