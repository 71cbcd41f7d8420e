"""Python models of the C primitives in firmware_c/runtime/ivc_fixmath.h and ivc_trig.c.

Two independent models, each checked against the C code by the tests:

* scalar functions (``mul_q`` ...): Python ints, written from the
  mathematical definition (exact rational rounding), return ``(value, flags)``;
* vectorized functions (``np_mul_q`` ...): numpy int64/uint64 arrays following
  the C algorithm step by step; they OR into a ``flags`` uint32 array in place.
  These are what the bit-exact program evaluator uses.

Conventions (see ivc_fixmath.h): value = x * 2^-f, rounding half up
(floor(exact + 1/2)), saturation to int32 sets FLAG_SAT, zero divisor sets
FLAG_DIV0 | FLAG_SAT.
"""
from __future__ import annotations

import numpy as np

from codegen.fixedpoint.trig_table import RAD_FX_MAX, RAD_FX_MIN, TRIG_K, rad_to_ba_constants, sine_table

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
FLAG_SAT = 1
FLAG_DIV0 = 2

# ---------------------------------------------------------------- scalar model


def floor_div_round(num: int, den: int) -> int:
    """floor(num / den + 1/2) for any nonzero den (exact)."""
    if den < 0:
        num, den = -num, -den
    return (2 * num + den) // (2 * den)


def sat32(v: int) -> tuple[int, int]:
    if v > INT32_MAX:
        return INT32_MAX, FLAG_SAT
    if v < INT32_MIN:
        return INT32_MIN, FLAG_SAT
    return v, 0


def scale_round(p: int, s: int) -> int:
    """floor(p * 2^-s + 1/2), exact for any int s."""
    if s <= 0:
        return p << -s
    return floor_div_round(p, 1 << s)


def narrow(p: int, s: int) -> tuple[int, int]:
    return sat32(scale_round(p, s))


def common_frac(fa: int, fb: int) -> int:
    hi, lo = max(fa, fb), min(fa, fb)
    return lo + 31 if hi - lo > 31 else hi


def rescale_q(x: int, fx: int, fr: int) -> tuple[int, int]:
    return narrow(x, fx - fr)


def add_q(a: int, fa: int, b: int, fb: int, fr: int) -> tuple[int, int]:
    g = common_frac(fa, fb)
    return narrow(scale_round(a, fa - g) + scale_round(b, fb - g), g - fr)


def sub_q(a: int, fa: int, b: int, fb: int, fr: int) -> tuple[int, int]:
    g = common_frac(fa, fb)
    return narrow(scale_round(a, fa - g) - scale_round(b, fb - g), g - fr)


def neg_q(a: int, fa: int, fr: int) -> tuple[int, int]:
    return narrow(-a, fa - fr)


def mul_q(a: int, fa: int, b: int, fb: int, fr: int) -> tuple[int, int]:
    return narrow(a * b, fa + fb - fr)


def div_q(a: int, fa: int, b: int, fb: int, fr: int) -> tuple[int, int]:
    if b == 0:
        return (INT32_MAX if a > 0 else INT32_MIN if a < 0 else 0), FLAG_DIV0 | FLAG_SAT
    s = fr + fb - fa
    if s >= 0:
        return sat32(floor_div_round(a << s, b))
    return sat32(floor_div_round(a, b << -s))


_K_RAD = rad_to_ba_constants()
_TABLE = sine_table(TRIG_K)
_FRAC = 30 - TRIG_K
_QUARTER = 1 << 30


def rad_to_ba(x: int, fx: int) -> int:
    if not RAD_FX_MIN <= fx <= RAD_FX_MAX:
        return 0
    return ((x * _K_RAD[fx - RAD_FX_MIN] + (1 << 31)) >> 32) & 0xFFFFFFFF


def _sin_quarter(x: int) -> int:
    i, f = x >> _FRAC, x & ((1 << _FRAC) - 1)
    if f == 0:
        return _TABLE[i]
    return _TABLE[i] + (((_TABLE[i + 1] - _TABLE[i]) * f + (1 << (_FRAC - 1))) >> _FRAC)


def sin_ba(angle: int) -> int:
    angle &= 0xFFFFFFFF
    quadrant, r = angle >> 30, angle & (_QUARTER - 1)
    y = _sin_quarter(r if quadrant in (0, 2) else _QUARTER - r)
    return y if quadrant < 2 else -y


def cos_ba(angle: int) -> int:
    return sin_ba(angle + _QUARTER)


# ------------------------------------------------------------ vectorized model
# Values are int64 arrays holding int32 values (angles: int64 in [0, 2^32)).

_U = np.uint64


def np_rshr64(p: np.ndarray, s: int) -> np.ndarray:
    """floor(p / 2^s + 1/2) for s >= 0 (int64 p); p >> s is a floor in numpy."""
    if s <= 0:
        return p
    if s >= 64:
        return np.zeros_like(p)
    mask = np.int64((1 << s) - 1)
    return (p >> np.int64(s)) + ((p & mask) >= np.int64(1 << (s - 1)))


def np_sat32(v: np.ndarray, flags: np.ndarray) -> np.ndarray:
    out = (v > INT32_MAX) | (v < INT32_MIN)
    flags |= np.where(out, np.uint32(FLAG_SAT), np.uint32(0))
    return np.clip(v, INT32_MIN, INT32_MAX)


def np_narrow64(p: np.ndarray, s: int, flags: np.ndarray) -> np.ndarray:
    if s >= 0:
        return np_sat32(np_rshr64(p, s), flags)
    k = min(-s, 32)
    if k >= 32:
        flags |= np.where(p != 0, np.uint32(FLAG_SAT), np.uint32(0))
        return np.where(p > 0, INT32_MAX, np.where(p < 0, INT32_MIN, 0)).astype(np.int64)
    lim = 1 << (31 - k)
    hi, lo = p >= lim, p < -lim
    flags |= np.where(hi | lo, np.uint32(FLAG_SAT), np.uint32(0))
    inner = np.clip(p, -lim, lim - 1) * np.int64(1 << k)
    return np.where(hi, INT32_MAX, np.where(lo, INT32_MIN, inner))


def np_align64(x: np.ndarray, sh: int) -> np.ndarray:
    if sh >= 0:
        return x * np.int64(1 << sh)
    return np_rshr64(x, -sh)


def np_rescale_q(x, fx: int, fr: int, flags):
    return np_narrow64(x, fx - fr, flags)


def np_add_q(a, fa: int, b, fb: int, fr: int, flags):
    g = common_frac(fa, fb)
    return np_narrow64(np_align64(a, g - fa) + np_align64(b, g - fb), g - fr, flags)


def np_sub_q(a, fa: int, b, fb: int, fr: int, flags):
    g = common_frac(fa, fb)
    return np_narrow64(np_align64(a, g - fa) - np_align64(b, g - fb), g - fr, flags)


def np_neg_q(a, fa: int, fr: int, flags):
    return np_narrow64(-a, fa - fr, flags)


def np_mul_q(a, fa: int, b, fb: int, fr: int, flags):
    return np_narrow64(a * b, fa + fb - fr, flags)


def np_div_q(a, fa: int, b, fb: int, fr: int, flags):
    """Same algorithm as ivc_div_q: magnitudes divided in uint64."""
    s = fr + fb - fa
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    neg = (a < 0) != (b < 0)
    A = np.abs(a).astype(_U)
    B = np.abs(b).astype(_U)
    B1 = np.where(B == 0, _U(1), B)  # keeps numpy from warning; b == 0 is overridden below
    d = B1
    if 0 <= s <= 32:
        m = A << _U(s)
        q, r = m // B1, m % B1
    elif 32 < s <= 62:
        t = s - 32
        m1 = A << _U(32)
        q1 = m1 // B1
        m2 = (m1 % B1) << _U(t)
        big = q1 >= _U(1 << (32 - t))
        q = np.where(big, _U(1 << 32), (q1 << _U(t)) + m2 // B1)
        r = np.where(big, _U(0), m2 % B1)
    elif s > 62:
        q = np.full_like(A, _U(1 << 32))
        r = np.zeros_like(A)
    else:
        k = -s
        if k > 32:
            q = np.zeros_like(A)
            r = np.zeros_like(A)
            d = np.ones_like(A) * _U(4)  # r=0 < d-r: no increment
        else:
            d = B1 << _U(k)
            q, r = A // d, A % d
    inc = np.where(neg, r > d - r, r >= d - r)
    q = q + inc.astype(_U)
    if s < -32:
        q = np.zeros_like(A)
    q = np.where(A == 0, _U(0), q)
    sat_neg = neg & (q > _U(1 << 31))
    sat_pos = ~neg & (q > _U(INT32_MAX))
    qi = np.minimum(q, _U(1 << 32)).astype(np.int64)
    val = np.where(neg, np.where(sat_neg, INT32_MIN, -qi), np.where(sat_pos, INT32_MAX, qi))
    zero = b == 0
    val = np.where(zero, np.where(a > 0, INT32_MAX, np.where(a < 0, INT32_MIN, 0)), val)
    flags |= np.where(sat_neg | sat_pos, np.uint32(FLAG_SAT), np.uint32(0))
    flags |= np.where(zero, np.uint32(FLAG_SAT | FLAG_DIV0), np.uint32(0))
    return val.astype(np.int64)


_NP_TABLE = np.array(_TABLE, dtype=np.int64)
_NP_K_RAD = np.array(_K_RAD, dtype=_U)


def np_rad_to_ba(x, fx: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.int64)
    if not RAD_FX_MIN <= fx <= RAD_FX_MAX:
        return np.zeros_like(x)
    p = x.astype(_U) * _NP_K_RAD[fx - RAD_FX_MIN]  # modular uint64, like C
    return ((p + _U(1 << 31)) >> _U(32)).astype(np.int64) & np.int64(0xFFFFFFFF)


def np_sin_ba(angle) -> np.ndarray:
    angle = np.asarray(angle, dtype=np.int64) & np.int64(0xFFFFFFFF)
    quadrant = angle >> np.int64(30)
    r = angle & np.int64(_QUARTER - 1)
    x = np.where((quadrant & 1) == 1, _QUARTER - r, r)
    i = x >> np.int64(_FRAC)
    f = x & np.int64((1 << _FRAC) - 1)
    j = np.minimum(i + 1, len(_NP_TABLE) - 1)
    y0 = _NP_TABLE[i]
    y = y0 + (((_NP_TABLE[j] - y0) * f + np.int64(1 << (_FRAC - 1))) >> np.int64(_FRAC))
    return np.where(quadrant >= 2, -y, y)


def np_cos_ba(angle) -> np.ndarray:
    return np_sin_ba(np.asarray(angle, dtype=np.int64) + _QUARTER)
