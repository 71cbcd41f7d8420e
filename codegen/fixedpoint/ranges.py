"""Range analysis and Q-format assignment.

One float64 pass over samples of the inputs computes, for every value,
max|v|, min|v| and a per-sample bound of the fixed-point error (propagated
from input quantization, constant quantization and each op's rounding, given
the formats already chosen for its operands).  The value's Q format is then
the finest that holds (max|v + err|) * headroom:

    q = 31 - e  where 2^(e-1) <= m < 2^e,   m = max(|v| + err) * headroom

so headroom 2.0 = one spare integer bit.  Without the error term a value that
is mathematically zero but built by cancellation (float max ~1e-17) would get
62 fractional bits and saturate on the fixed-point rounding noise; for the
same reason results are never given more fractional bits than their operands
can carry (add/sub: the common alignment, mul: qa + qb, neg/mulp2/rescale:
the operand's).
"""
from __future__ import annotations

import math
from fractions import Fraction
from collections.abc import Mapping

import numpy as np

from codegen.fixedpoint import fxmodel as fm
from codegen.fixedpoint.evaluate import float_op
from codegen.fixedpoint.formats import Q_MAX, Q_MIN, Formats, ValueInfo, const_format, qformat_for
from codegen.fixedpoint.ir import Program
from codegen.fixedpoint.trig_table import RAD_FX_MAX, RAD_FX_MIN, TRIG_Q

SIN_TABLE_ERR = 2.2e-9                       # measured 2.06e-9, tests/test_fx_trig.py
ANGLE_ERR = 0.75 * 2 * math.pi / 2.0 ** 32   # ivc_rad_to_ba, radians


def analyze(prog: Program, samples: Mapping[str, np.ndarray], headroom: float = 2.0) -> Formats:
    """Assign a Q format to every value from samples of the inputs (float arrays)."""
    n = len(next(iter(samples.values())))
    last = prog.last_use()
    vals: dict[int, np.ndarray] = {}
    errs: dict[int, np.ndarray] = {}
    info: list[ValueInfo] = []

    def half_lsb(q: int) -> float:
        return 2.0 ** (-q - 1)

    for i, op in enumerate(prog.ops):
        k, a = op.kind, op.args
        qa = [info[x].q for x in a]
        forced = prog.forced_q.get(i)
        const_int = None
        if k == "input":
            v = np.asarray(samples[op.param], dtype=np.float64)
            q = forced if forced is not None else qformat_for(float(np.max(np.abs(v))), headroom)
            e = np.full(n, half_lsb(q))
        elif k == "const":
            q, const_int = const_format(op.param)
            v = np.full(n, float(op.param))
            e = np.full(n, abs(float(op.param - Fraction(const_int) * Fraction(2) ** -q)))
        else:
            args = [vals[x] for x in a]
            aerr = [errs[x] for x in a]
            v = float_op(op, args)
            if k == "angle":
                q = None
                if not RAD_FX_MIN <= qa[0] <= RAD_FX_MAX:
                    raise ValueError(f"t{i}: angle argument format Q{qa[0]} outside ivc_rad_to_ba range")
                e = aerr[0] + ANGLE_ERR
            elif k in ("sin", "cos"):
                q = TRIG_Q
                e = aerr[0] + SIN_TABLE_ERR
            else:
                # error before this op's own rounding, and the finest useful format
                if k in ("add", "sub"):
                    g = fm.common_frac(qa[0], qa[1])
                    e0 = aerr[0] + aerr[1] + (half_lsb(g) if max(qa) > g else 0.0)
                    cap = g
                elif k == "neg" or k == "rescale":
                    e0, cap = aerr[0], qa[0]
                elif k == "clamp":   # 1-Lipschitz: the error does not grow; the format is the operand's
                    e0, cap = aerr[0], qa[0]
                    forced = qa[0]
                elif k == "mulp2":
                    e0, cap = aerr[0] * 2.0 ** op.param, qa[0] - op.param
                elif k == "mul":
                    e0 = np.abs(args[0]) * aerr[1] + np.abs(args[1]) * aerr[0] + aerr[0] * aerr[1]
                    cap = qa[0] + qa[1]
                elif k == "div":
                    margin = np.abs(args[1]) - aerr[1]
                    with np.errstate(divide="ignore", invalid="ignore"):
                        e0 = np.where(margin > 0, (aerr[0] + np.abs(v) * aerr[1]) / margin, np.inf)
                    cap = Q_MAX
                else:
                    raise ValueError(k)
                if forced is not None:
                    q = forced
                else:
                    bound = np.abs(v) + e0
                    m = float(np.max(bound[np.isfinite(bound)], initial=0.0))
                    q = min(qformat_for(m, headroom), max(cap, Q_MIN))
                # the op rounds iff its exact result has more fractional bits than q
                # (division always may; cap is exactly that bit count otherwise)
                e = e0 + (half_lsb(q) if k == "div" or cap > q else 0.0)
        vals[i], errs[i] = v, np.broadcast_to(e, (n,))
        av = np.abs(v)
        info.append(ValueInfo(kind=k, q=q, max_abs=float(np.max(av)), min_abs=float(np.min(av)),
                              err_bound=float(np.max(errs[i])), const_int=const_int))
        for x in set(a):
            if last[x] == i:
                del vals[x], errs[x]
    return Formats(info=info, headroom=headroom, n_samples=n)
