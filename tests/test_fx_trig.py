"""Binary-angle sine/cosine: table regeneration, symmetry, error bound, C == Python."""
from __future__ import annotations

import numpy as np
import pytest

from codegen.fixedpoint import fxmodel as fm
from codegen.fixedpoint import trig_table
from codegen.common.resources import firmware_dir
from codegen.fixedpoint.cverify import runtime_sources
from tests import fx_harness

# Measured (see test_error_bound_full_circle): 2.06e-9 for K = 14.  The
# bound below leaves a little margin over the measurement.
SIN_MAX_ERR = 2.2e-9


@pytest.fixture(scope="module")
def c_lib():
    return fx_harness.load_harness()


def test_table_is_generated_not_checked_in(tmp_path):
    """firmware_c/runtime/ holds no copy of the table that could drift; every build gets the generator's."""
    assert not (firmware_dir("runtime") / "ivc_trig_table.c").exists()
    assert runtime_sources()["ivc_trig_table.c"] == trig_table.table_c_source()
    out = tmp_path / "t.c"
    trig_table.main(["--out", str(out)])
    assert out.read_text() == trig_table.table_c_source()


def test_table_header_matches_generator():
    text = (firmware_dir("runtime") / "ivc_trig.h").read_text()
    assert f"#define IVC_TRIG_K {trig_table.TRIG_K}\n" in text
    assert f"#define IVC_RAD_FX_MIN ({trig_table.RAD_FX_MIN})\n" in text
    assert f"#define IVC_RAD_FX_MAX {trig_table.RAD_FX_MAX}\n" in text


def test_table_endpoints_and_monotone():
    tab = np.array(trig_table.sine_table(), dtype=np.int64)
    assert tab[0] == 0 and tab[-1] == 1 << 30
    assert np.all(np.diff(tab) >= 0)  # ivc_trig.c relies on non-negative differences
    # spot-check against float64 (the generator uses mpmath, so only ties could differ)
    i = np.arange(len(tab))
    ref = np.round(np.sin(np.pi / 2 * i / (len(tab) - 1)) * 2**30)
    assert np.max(np.abs(ref - tab)) <= 1


def _sample_angles(rng: np.random.Generator) -> np.ndarray:
    n = 1 << 14
    seg = 1 << (30 - n.bit_length() + 1)  # interval length in binary-angle units
    around_peak = np.arange((1 << 30) - 4 * seg, (1 << 30) + 4 * seg)  # |sin''| is largest near pi/2
    return np.concatenate([
        rng.integers(0, 1 << 32, 2_000_000, dtype=np.int64),
        around_peak, (around_peak + (1 << 31)) % (1 << 32),
        np.arange(0, 1 << 32, 1 << 16, dtype=np.int64),
        np.array([0, 1, (1 << 30) - 1, 1 << 30, (1 << 31) - 1, 1 << 31, 3 << 30, (1 << 32) - 1]),
    ])


def test_error_bound_full_circle():
    rng = np.random.default_rng(1)
    ang = _sample_angles(rng)
    x = ang * (2 * np.pi / 2**32)
    es = np.max(np.abs(fm.np_sin_ba(ang) / 2**30 - np.sin(x)))
    ec = np.max(np.abs(fm.np_cos_ba(ang) / 2**30 - np.cos(x)))
    print(f"max |sin err| = {es:.3e}, max |cos err| = {ec:.3e} over {len(ang)} angles")
    assert es < SIN_MAX_ERR and ec < SIN_MAX_ERR
    assert max(es, ec) > 1e-9  # the documented figure is a measurement, not a loose bound


def test_exact_symmetries():
    rng = np.random.default_rng(2)
    a = rng.integers(0, 1 << 32, 200_000, dtype=np.int64)
    s = fm.np_sin_ba(a)
    m = 1 << 32
    np.testing.assert_array_equal(fm.np_sin_ba((m - a) % m), -s)
    np.testing.assert_array_equal(fm.np_sin_ba((a + (1 << 31)) % m), -s)
    np.testing.assert_array_equal(fm.np_sin_ba(((1 << 31) - a) % m), s)
    np.testing.assert_array_equal(fm.np_cos_ba(a), fm.np_sin_ba((a + (1 << 30)) % m))
    np.testing.assert_array_equal(fm.np_cos_ba((m - a) % m), fm.np_cos_ba(a))
    assert fm.sin_ba(0) == 0 and fm.sin_ba(1 << 30) == 1 << 30 and fm.sin_ba(3 << 30) == -(1 << 30)
    assert fm.cos_ba(0) == 1 << 30 and fm.cos_ba(1 << 31) == -(1 << 30)


def test_c_equals_python(c_lib):
    ffi, lib = c_lib
    rng = np.random.default_rng(3)
    ang = _sample_angles(rng)[::4]
    cs, _ = fx_harness.run_c(ffi, lib, "sin", ang)
    cc, _ = fx_harness.run_c(ffi, lib, "cos", ang)
    np.testing.assert_array_equal(cs, fm.np_sin_ba(ang))
    np.testing.assert_array_equal(cc, fm.np_cos_ba(ang))
    scalar = np.array([fm.sin_ba(int(v)) for v in ang[:5000]])
    np.testing.assert_array_equal(scalar, cs[:5000])


def test_rad_to_ba(c_lib):
    ffi, lib = c_lib
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.integers(fm.INT32_MIN, fm.INT32_MAX, 50_000, dtype=np.int64),
                        np.array([fm.INT32_MIN, -1, 0, 1, fm.INT32_MAX])])
    for fx in [-3, -2, 0, 13, 28, 29, 30, 31, 40, 62, 63]:
        c, _ = fx_harness.run_c(ffi, lib, "rad", x, fx)
        py = fm.np_rad_to_ba(x, fx)
        np.testing.assert_array_equal(c, py)
        assert all(fm.rad_to_ba(int(v), fx) == int(w) for v, w in zip(x[:300], c[:300]))
        if trig_table.RAD_FX_MIN <= fx <= trig_table.RAD_FX_MAX:
            # exact binary angle, compared modulo one turn, in LSBs (<= 0.75 documented)
            from fractions import Fraction
            import mpmath
            with mpmath.workdps(50):
                two_pi = Fraction(str(mpmath.nstr(2 * mpmath.pi, 45)))
            for v, w in zip(x[-5:].tolist() + x[:200].tolist(), c[-5:].tolist() + c[:200].tolist()):
                exact = Fraction(v) / Fraction(2) ** fx / two_pi * 2**32
                d = (exact - w) % 2**32
                d = min(d, 2**32 - d)
                assert d <= Fraction(3, 4), (v, fx, float(d))
        else:
            assert not c.any()
