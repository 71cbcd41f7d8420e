"""C primitives (ivc_fixmath.h) == scalar exact model == vectorized numpy model."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests import fx_harness
from codegen.common.cbuild import run_sanitized
from codegen.fixedpoint import fxmodel as fm

I32 = st.integers(fm.INT32_MIN, fm.INT32_MAX)
EDGE = [fm.INT32_MIN, fm.INT32_MIN + 1, -(1 << 30) - 1, -(1 << 30), -65537, -65536, -3, -2, -1, 0,
        1, 2, 3, 65535, 65536, (1 << 30), (1 << 30) + 1, fm.INT32_MAX - 1, fm.INT32_MAX]
FORMATS = [-5, 0, 1, 15, 29, 30, 31, 33, 45, 62, 70]
RESULT_FORMATS = [-40, -3, 0, 14, 30, 31, 35, 61, 64, 90]


@pytest.fixture(scope="module")
def c_lib():
    return fx_harness.load_harness()


def _pairs():
    a, b = zip(*itertools.product(EDGE, EDGE))
    return np.array(a, dtype=np.int64), np.array(b, dtype=np.int64)


def _scalar(op, *args):
    return getattr(fm, op)(*args)


def _np(op, a, fa, b, fb, fr):
    flags = np.zeros(len(a), dtype=np.uint32)
    v = getattr(fm, "np_" + op)(a, fa, b, fb, fr, flags)
    return v, flags


@pytest.mark.parametrize("op", fx_harness.OPS2)
def test_binary_ops_edge_grid(c_lib, op):
    """Every edge value pair x a grid of formats: C, numpy and exact model agree."""
    ffi, lib = c_lib
    a, b = _pairs()
    n_checked = 0
    for fa, fb in itertools.product(FORMATS, FORMATS):
        for fr in RESULT_FORMATS + [fa, fb, fa + fb]:
            cv, cf = fx_harness.run_c(ffi, lib, op, a, fa, b, fb, fr)
            nv, nf = _np(op, a, fa, b, fb, fr)
            np.testing.assert_array_equal(cv, nv, err_msg=f"{op} numpy fa={fa} fb={fb} fr={fr}")
            np.testing.assert_array_equal(cf, nf, err_msg=f"{op} numpy flags fa={fa} fb={fb} fr={fr}")
            if fr in (RESULT_FORMATS[1], RESULT_FORMATS[4], fa + fb):  # scalar model is slower
                for i in range(len(a)):
                    sv, sf = _scalar(op, int(a[i]), fa, int(b[i]), fb, fr)
                    assert (cv[i], cf[i]) == (sv, sf), (op, int(a[i]), fa, int(b[i]), fb, fr)
                    n_checked += 1
    assert n_checked > 10000


@pytest.mark.parametrize("op", fx_harness.OPS1)
def test_unary_ops_edge_grid(c_lib, op):
    ffi, lib = c_lib
    a = np.array(EDGE, dtype=np.int64)
    for fa, fr in itertools.product(FORMATS + [-64, 100], RESULT_FORMATS + FORMATS):
        cv, cf = fx_harness.run_c(ffi, lib, op, a, fa, fr)
        flags = np.zeros(len(a), dtype=np.uint32)
        nv = getattr(fm, "np_" + op)(a, fa, fr, flags)
        np.testing.assert_array_equal(cv, nv)
        np.testing.assert_array_equal(cf, flags)
        for i in range(len(a)):
            assert (cv[i], cf[i]) == getattr(fm, op)(int(a[i]), fa, fr)


def test_shifts_and_same_format_add(c_lib):
    ffi, lib = c_lib
    a = np.array(EDGE, dtype=np.int64)
    for s in [-100, -64, -33, -32, -31, -30, -1, 0, 1, 2, 30, 31, 32, 33, 62, 63, 64, 65, 1000]:
        rv, rf = fx_harness.run_c(ffi, lib, "shr_rnd", a, s)
        lv, lf = fx_harness.run_c(ffi, lib, "shl_sat", a, s)
        for i, x in enumerate(EDGE):
            assert (rv[i], rf[i]) == fm.narrow(x, s)
            assert (lv[i], lf[i]) == fm.narrow(x, -s)
    a, b = _pairs()
    av, af = fx_harness.run_c(ffi, lib, "add_sat", a, b)
    sv, sf = fx_harness.run_c(ffi, lib, "sub_sat", a, b)
    for i in range(len(a)):
        assert (av[i], af[i]) == fm.sat32(int(a[i]) + int(b[i]))
        assert (sv[i], sf[i]) == fm.sat32(int(a[i]) - int(b[i]))


def test_rounding_ties_and_known_values(c_lib):
    """Hand-checked cases pin the documented convention (half up, towards +inf)."""
    assert fm.narrow(3, 1) == (2, 0)      # 1.5 -> 2
    assert fm.narrow(-3, 1) == (-1, 0)    # -1.5 -> -1
    assert fm.narrow(-5, 2) == (-1, 0)    # -1.25 -> -1
    assert fm.narrow(-6, 2) == (-1, 0)    # -1.5 -> -1
    assert fm.narrow(-7, 2) == (-2, 0)    # -1.75 -> -2
    assert fm.div_q(1, 0, 2, 0, 0) == (1, 0)     # 0.5 -> 1
    assert fm.div_q(-1, 0, 2, 0, 0) == (0, 0)    # -0.5 -> 0
    assert fm.div_q(-3, 0, 2, 0, 0) == (-1, 0)   # -1.5 -> -1
    assert fm.div_q(5, 0, 0, 0, 0) == (fm.INT32_MAX, 3)
    assert fm.div_q(-5, 0, 0, 0, 0) == (fm.INT32_MIN, 3)
    assert fm.div_q(0, 0, 0, 0, 0) == (0, 3)
    assert fm.neg_q(fm.INT32_MIN, 0, 0) == (fm.INT32_MAX, 1)
    assert fm.mul_q(fm.INT32_MIN, 31, fm.INT32_MIN, 31, 31) == (fm.INT32_MAX, 1)  # (-1)(-1) = 1 saturates in Q31
    ffi, lib = c_lib
    for op, args, want in [("shr_rnd", (np.array([3, -3, -5, -6, -7]), 1), None)]:
        cv, _ = fx_harness.run_c(ffi, lib, op, *args)
        assert list(cv) == [2, -1, -2, -3, -3]
    cv, cf = fx_harness.run_c(ffi, lib, "div_q", np.array([1, -1, -3, 5, -5, 0]), 0,
                              np.array([2, 2, 2, 0, 0, 0]), 0, 0)
    assert list(cv) == [1, 0, -1, fm.INT32_MAX, fm.INT32_MIN, 0]
    assert list(cf) == [0, 0, 0, 3, 3, 3]


FMT = st.integers(-40, 80)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(I32, I32), min_size=1, max_size=64), FMT, FMT, FMT,
       st.sampled_from(fx_harness.OPS2))
def test_binary_ops_random(c_lib, pairs, fa, fb, fr, op):
    ffi, lib = c_lib
    a = np.array([p[0] for p in pairs], dtype=np.int64)
    b = np.array([p[1] for p in pairs], dtype=np.int64)
    cv, cf = fx_harness.run_c(ffi, lib, op, a, fa, b, fb, fr)
    nv, nf = _np(op, a, fa, b, fb, fr)
    np.testing.assert_array_equal(cv, nv)
    np.testing.assert_array_equal(cf, nf)
    for i in range(len(a)):
        assert (cv[i], cf[i]) == _scalar(op, int(a[i]), fa, int(b[i]), fb, fr)


@settings(max_examples=200, deadline=None)
@given(I32, I32, st.integers(-31, 31), st.integers(-31, 31), st.integers(-31, 31))
def test_add_mul_div_are_exactly_rounded(a, b, fa, fb, fr):
    """Where no alignment cap applies the model equals the exact rounded rational result."""
    from fractions import Fraction
    import math

    def exact(v: Fraction) -> tuple[int, int]:
        return fm.sat32(math.floor(v * Fraction(2) ** fr + Fraction(1, 2)))

    va, vb = Fraction(a) / Fraction(2) ** fa, Fraction(b) / Fraction(2) ** fb
    assert fm.mul_q(a, fa, b, fb, fr) == exact(va * vb)
    if abs(fa - fb) <= 31:
        assert fm.add_q(a, fa, b, fb, fr) == exact(va + vb)
        assert fm.sub_q(a, fa, b, fb, fr) == exact(va - vb)
    if b != 0:
        assert fm.div_q(a, fa, b, fb, fr) == exact(va / vb)


def test_ubsan_asan_clean_over_edge_grid():
    """The same edge grid under -fsanitize=undefined,address reports nothing."""
    fx_harness.compile_harness(sanitize=True)
    script = """
import itertools, sys

import numpy as np
from tests import fx_harness
from codegen.common.cbuild import load_module
ffi, lib = load_module(fx_harness.compile_harness(sanitize=True))
from tests.test_fx_primitives import EDGE, FORMATS, RESULT_FORMATS
a, b = zip(*itertools.product(EDGE, EDGE))
a = np.array(a); b = np.array(b)
n = 0
for op in fx_harness.OPS2:
    for fa, fb in itertools.product(FORMATS, FORMATS):
        for fr in RESULT_FORMATS + [fa, fb, fa + fb]:
            fx_harness.run_c(ffi, lib, op, a, fa, b, fb, fr); n += 1
for op in fx_harness.OPS1:
    for fa, fr in itertools.product(FORMATS, RESULT_FORMATS):
        fx_harness.run_c(ffi, lib, op, a, fa, fr); n += 1
for s in range(-70, 70):
    fx_harness.run_c(ffi, lib, 'shr_rnd', a, s); fx_harness.run_c(ffi, lib, 'shl_sat', a, s)
fx_harness.run_c(ffi, lib, 'add_sat', a, b); fx_harness.run_c(ffi, lib, 'sub_sat', a, b)
ang = np.concatenate([np.arange(0, 2**32, 2**32 // 4096), np.array([2**32 - 1, 2**30, 2**31, 3 * 2**30])])
fx_harness.run_c(ffi, lib, 'sin', ang); fx_harness.run_c(ffi, lib, 'cos', ang)
for fx in range(-5, 66):
    fx_harness.run_c(ffi, lib, 'rad', a, fx)
print('calls', n)
"""
    import os
    res = run_sanitized(script, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert "calls" in res.stdout


def _i32(ffi, a):
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.int64).astype(np.int32))
    return arr, ffi.cast("int32_t *", ffi.from_buffer(arr))


@pytest.mark.parametrize("seed", range(4))
def test_torque_limit_helpers_match_their_python_twins(c_lib, seed):
    """ivc_step_toward (FAULT's ramp) and ivc_torque_check (TORQUE_LIMIT / TORQUE_RATE) against
    codegen.ctrlgen.verify's twins, on random int32 torques with the rails and near-limit values."""
    from codegen.ctrlgen.verify import step_toward, torque_check
    ffi, clib = c_lib
    rng = np.random.default_rng(seed)
    n = 4000
    rails = np.array([-2**31, -2**31 + 1, -1, 0, 1, 2**31 - 2, 2**31 - 1])
    a = np.where(rng.random(n) < 0.1, rng.choice(rails, n), rng.integers(-2**31, 2**31, n))
    b = np.where(rng.random(n) < 0.3, a + rng.integers(-1000, 1000, n), rng.integers(-2**31, 2**31, n))
    b = np.clip(b, -2**31, 2**31 - 1)
    m = np.where(rng.random(n) < 0.1, 2**31 - 1, rng.integers(1, 2**20, n))
    lim = rng.integers(1, 2**31 - 1, n)
    have = rng.integers(0, 2, n)
    keep = [_i32(ffi, v) for v in (a, b, m, lim, have)]
    (a32, pa), (b32, pb), (m32, pm), (l32, pl), (h32, ph) = keep
    out = ffi.new("int32_t[]", n)
    clib.h_step_toward(pa, pb, pm, n, out)
    want = [step_toward(int(x), int(y), int(z)) for x, y, z in zip(a32, b32, m32)]
    assert list(out) == want
    assert all(abs(w - int(x)) <= int(z) for w, x, z in zip(want, a32, m32))     # never more than one step
    clib.h_torque_check(pa, pb, ph, pl, pm, n, out)
    want = [torque_check(int(u), int(p), bool(h), int(li), int(z)) for u, p, h, li, z in zip(a32, b32, h32, l32, m32)]
    assert list(out) == want and {0, 1, 2} <= set(want)
