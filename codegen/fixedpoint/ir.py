"""Straight-line SSA intermediate representation over scalar values.

A Program is a list of Ops; op i defines value i.  Kinds:

  input(name)         external value (its Q format is chosen by range analysis or fixed)
  const(Fraction)     exact rational constant (quantized per node by the backends)
  add(a, b) sub(a, b) neg(a) mul(a, b) div(a, b)
  mulp2(a; k)         a * 2^k, exact (only a change of Q format)
  angle(a)            radians -> binary angle (uint32, 2^32 = one turn)
  sin(t) cos(t)       of an angle value, result Q30 in fixed point
  rescale(a)          identity whose format can be forced (outputs with a fixed Q)
  clamp(a; lo, hi)    min(max(a, lo), hi) with constant bounds (Fractions, lo < hi); the result
                      keeps a's format and never sets a flag (bounds rounded inwards to that format)

Ops are hash-consed (an identical op returns the existing value) and cheap
algebraic identities are applied on construction (x*1, x+0, x*0, const
folding, x*2^k -> mulp2, x/c -> x*(1/c)), so a builder can write matrix
code naively without emitting dead or duplicate work.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from numbers import Rational, Real
from typing import Any, Union

KINDS = ("input", "const", "add", "sub", "neg", "mul", "div", "mulp2", "angle", "sin", "cos", "rescale", "clamp")
_COMMUTATIVE = {"add", "mul"}


@dataclass(frozen=True)
class Op:
    kind: str
    args: tuple[int, ...] = ()
    param: Any = None  # input: name; const: Fraction; mulp2: int k; clamp: (lo, hi) Fractions


@dataclass
class Program:
    ops: list[Op] = field(default_factory=list)
    inputs: dict[str, int] = field(default_factory=dict)
    outputs: dict[str, int] = field(default_factory=dict)
    forced_q: dict[int, int] = field(default_factory=dict)  # value id -> fixed fractional bits
    _index: dict[Op, int] = field(default_factory=dict, repr=False)

    # -- construction -------------------------------------------------
    def emit(self, kind: str, args: tuple[int, ...] = (), param: Any = None) -> int:
        assert kind in KINDS, kind
        if kind in _COMMUTATIVE:
            args = tuple(sorted(args))
        op = Op(kind, args, param)
        if kind != "rescale":  # each forced rescale is its own value
            hit = self._index.get(op)
            if hit is not None:
                return hit
        self.ops.append(op)
        vid = len(self.ops) - 1
        self._index[op] = vid
        return vid

    def node(self, vid: int) -> "Node":
        return Node(self, vid)

    def const(self, value: Any) -> "Node":
        return Node(self, self.emit("const", (), to_fraction(value)))

    def input(self, name: str, q: int | None = None) -> "Node":
        if name in self.inputs:
            raise ValueError(f"duplicate input {name!r}")
        vid = self.emit("input", (), name)
        self.inputs[name] = vid
        if q is not None:
            self.forced_q[vid] = q
        return Node(self, vid)

    def output(self, name: str, node: "Node", q: int | None = None) -> None:
        if name in self.outputs:
            raise ValueError(f"duplicate output {name!r}")
        vid = node.id
        if q is not None:
            vid = self.emit("rescale", (vid,))
            self.forced_q[vid] = q
        self.outputs[name] = vid

    # -- queries ------------------------------------------------------
    def const_value(self, vid: int) -> Fraction | None:
        op = self.ops[vid]
        return op.param if op.kind == "const" else None

    def last_use(self) -> list[int]:
        """Index of the last op reading each value (outputs live to the end)."""
        last = list(range(len(self.ops)))
        for i, op in enumerate(self.ops):
            for a in op.args:
                last[a] = i
        for vid in self.outputs.values():
            last[vid] = len(self.ops)
        return last

    def live(self) -> list[bool]:
        """Values that an output depends on (dead code is not printed)."""
        alive = [False] * len(self.ops)
        for vid in self.outputs.values():
            alive[vid] = True
        for i in range(len(self.ops) - 1, -1, -1):
            if alive[i]:
                for a in self.ops[i].args:
                    alive[a] = True
        return alive


def to_fraction(value: Any) -> Fraction:
    if isinstance(value, Fraction):
        return value
    if isinstance(value, bool):
        return Fraction(int(value))
    if isinstance(value, (int, Rational)):
        return Fraction(value)
    try:  # sympy numbers without importing sympy here
        import sympy

        if isinstance(value, sympy.Basic):
            v = sympy.nsimplify(value) if not value.is_Rational else value
            if v.is_Rational:
                return Fraction(int(v.p), int(v.q))
            return Fraction(float(value))
    except ImportError:  # pragma: no cover
        pass
    if isinstance(value, Real):
        return Fraction(float(value))
    raise TypeError(f"cannot use {value!r} as a constant")


def _pow2_exponent(c: Fraction) -> int | None:
    if c <= 0:
        return None
    n, d = c.numerator, c.denominator
    if d == 1 and n & (n - 1) == 0:
        return n.bit_length() - 1
    if n == 1 and d & (d - 1) == 0:
        return -(d.bit_length() - 1)
    return None


Operand = Union["Node", int, float, Fraction]


class Node:
    """Handle to a value of a Program; arithmetic builds (and simplifies) ops."""

    __slots__ = ("prog", "id")

    def __init__(self, prog: Program, vid: int):
        self.prog = prog
        self.id = vid

    def __repr__(self) -> str:
        return f"Node(t{self.id}: {self.prog.ops[self.id].kind})"

    # -- helpers ------------------------------------------------------
    def _lift(self, other: Operand) -> "Node":
        if isinstance(other, Node):
            if other.prog is not self.prog:
                raise ValueError("nodes from different programs")
            return other
        return self.prog.const(other)

    @property
    def const_value(self) -> Fraction | None:
        return self.prog.const_value(self.id)

    @property
    def kind(self) -> str:
        return self.prog.ops[self.id].kind

    def _mk(self, kind: str, *args: "Node", param: Any = None) -> "Node":
        return Node(self.prog, self.prog.emit(kind, tuple(a.id for a in args), param))

    # -- arithmetic ---------------------------------------------------
    def __add__(self, other: Operand) -> "Node":
        o = self._lift(other)
        a, b = self.const_value, o.const_value
        if a is not None and b is not None:
            return self.prog.const(a + b)
        if a == 0:
            return o
        if b == 0:
            return self
        if o.kind == "neg":
            return self - Node(self.prog, self.prog.ops[o.id].args[0])
        if self.kind == "neg":
            return o - Node(self.prog, self.prog.ops[self.id].args[0])
        return self._mk("add", self, o)

    __radd__ = __add__

    def __sub__(self, other: Operand) -> "Node":
        o = self._lift(other)
        a, b = self.const_value, o.const_value
        if a is not None and b is not None:
            return self.prog.const(a - b)
        if b == 0:
            return self
        if a == 0:
            return -o
        if o.id == self.id:
            return self.prog.const(0)
        if o.kind == "neg":
            return self + Node(self.prog, self.prog.ops[o.id].args[0])
        return self._mk("sub", self, o)

    def __rsub__(self, other: Operand) -> "Node":
        return self._lift(other) - self

    def __neg__(self) -> "Node":
        a = self.const_value
        if a is not None:
            return self.prog.const(-a)
        if self.kind == "neg":
            return Node(self.prog, self.prog.ops[self.id].args[0])
        return self._mk("neg", self)

    def __mul__(self, other: Operand) -> "Node":
        o = self._lift(other)
        a, b = self.const_value, o.const_value
        if a is not None and b is not None:
            return self.prog.const(a * b)
        if a is not None:
            return o._scale(a)
        if b is not None:
            return self._scale(b)
        return self._mk("mul", self, o)

    __rmul__ = __mul__

    def _scale(self, c: Fraction) -> "Node":
        if c == 0:
            return self.prog.const(0)
        if c == 1:
            return self
        if c < 0:
            return -(self._scale(-c))
        k = _pow2_exponent(c)
        if k is not None:
            return self.mul_pow2(k)
        return self._mk("mul", self, self.prog.const(c))

    def mul_pow2(self, k: int) -> "Node":
        """self * 2^k, exact (a Q-format change)."""
        if k == 0:
            return self
        op = self.prog.ops[self.id]
        if op.kind == "mulp2":
            return Node(self.prog, op.args[0]).mul_pow2(op.param + k)
        return self._mk("mulp2", self, param=k)

    def __truediv__(self, other: Operand) -> "Node":
        o = self._lift(other)
        a, b = self.const_value, o.const_value
        if b is not None:
            if b == 0:
                raise ZeroDivisionError("division by the constant 0")
            return self * (1 / b)
        if a == 0:
            return self.prog.const(0)
        return self._mk("div", self, o)

    def __rtruediv__(self, other: Operand) -> "Node":
        return self._lift(other) / self

    def square(self) -> "Node":
        return self * self

    def __pow__(self, n: int) -> "Node":
        if not isinstance(n, int):
            raise TypeError("only integer powers")
        if n < 0:
            return 1 / (self ** (-n))
        result: Node = self.prog.const(1)
        base: Node = self
        while n:  # binary exponentiation: x^5 = x * (x^2)^2
            if n & 1:
                result = result * base
            n >>= 1
            if n:
                base = base * base
        return result

    def clamp(self, lo: Operand, hi: Operand) -> "Node":
        """min(max(self, lo), hi) for constant bounds lo < hi (an intended saturation: no flag)."""
        lo_f, hi_f = to_fraction(lo), to_fraction(hi)
        if not lo_f < hi_f:
            raise ValueError(f"clamp bounds must satisfy lo < hi, got [{lo_f}, {hi_f}]")
        c = self.const_value
        if c is not None:
            return self.prog.const(min(max(c, lo_f), hi_f))
        return self._mk("clamp", self, param=(lo_f, hi_f))

    def angle(self) -> "Node":
        if self.kind == "angle":
            return self
        return self._mk("angle", self)

    def sin(self) -> "Node":
        return self._mk("sin", self.angle())

    def cos(self) -> "Node":
        return self._mk("cos", self.angle())
