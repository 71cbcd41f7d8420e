"""The Q formats of a program's values: the core type of range analysis, printers and evaluators.

A value ``v`` in Q(31-q).q is the int32 ``round(v * 2^q)``; ``q`` may be negative (coarse
values) or above 31 (tiny ones). Binary angles carry ``q = None`` (uint32, 2^32 = one turn).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from codegen.fixedpoint import fxmodel as fm

Q_MIN, Q_MAX = -30, 62


@dataclass(frozen=True)
class ValueInfo:
    kind: str
    q: int | None             # fractional bits; None for binary angles
    max_abs: float
    min_abs: float
    err_bound: float          # max over samples of the propagated error bound
    const_int: int | None = None

    @property
    def headroom(self) -> float:
        """Representable max / observed max (inf for values that are always 0)."""
        if self.q is None:
            return math.inf
        return math.inf if self.max_abs == 0 else fm.INT32_MAX * 2.0 ** -self.q / self.max_abs

    def describe(self) -> str:
        if self.q is None:
            return "binary angle (uint32, 2^32 = 1 turn)"
        return (f"Q{31 - self.q}.{self.q} max|v|={self.max_abs:.4g} headroom={self.headroom:.3g}x "
                f"err<={self.err_bound:.3g}")


@dataclass
class Formats:
    info: list[ValueInfo]
    headroom: float
    n_samples: int

    def q(self, vid: int) -> int:
        q = self.info[vid].q
        assert q is not None, f"t{vid} is an angle"
        return q

    def const_int(self, vid: int) -> int:
        c = self.info[vid].const_int
        assert c is not None
        return c


def qformat_for(m: float, headroom: float = 1.0) -> int:
    """Finest q such that m * headroom < 2^(31 - q) (q clamped to [Q_MIN, Q_MAX])."""
    m = m * headroom
    if not np.isfinite(m):
        raise ValueError("non-finite range: a sample hit a singularity")
    if m == 0:
        return 30
    _, e = math.frexp(m)
    return max(Q_MIN, min(Q_MAX, 31 - e))


def clamp_bounds(bounds, q: int) -> tuple[int, int]:
    """Integer bounds of a clamp in Q q, rounded inwards (the clamped value never leaves
    [lo, hi]) and kept inside int32; the same numbers for the C printer and the integer model."""
    lo, hi = bounds
    s = Fraction(2) ** q
    lo_i = -((-lo * s).__floor__())   # ceil
    hi_i = (hi * s).__floor__()
    lo_i = max(fm.INT32_MIN, min(fm.INT32_MAX, lo_i))
    hi_i = max(fm.INT32_MIN, min(fm.INT32_MAX, hi_i))
    return int(lo_i), int(hi_i)


def const_format(c) -> tuple[int, int]:
    """Best (q, int) for an exact constant: most fractional bits that fit in int32."""
    if c == 0:
        return 30, 0
    q = qformat_for(abs(float(c)))
    while True:
        v = math.floor(c * 2 ** q + 0.5) if q >= 0 else math.floor(c / 2 ** -q + 0.5)
        if abs(v) <= fm.INT32_MAX or q <= Q_MIN:
            return q, max(fm.INT32_MIN + 1, min(fm.INT32_MAX, v))
        q -= 1
