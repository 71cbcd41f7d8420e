"""codegen.common.cbuild: cached cffi builds, sanitizer child runs, Cortex-M4 cross builds."""
from __future__ import annotations

import os

import pytest

from codegen.common import cbuild
from codegen.fixedpoint.cverify import runtime_sources

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

OVERFLOW_SRC = {
    "ovf.h": "#include <stdint.h>\nint32_t ovf_add(int32_t a, int32_t b);\nint32_t ok_add(int32_t a, int32_t b);\n",
    "ovf.c": ('#include "ovf.h"\n'
              "int32_t ovf_add(int32_t a, int32_t b) { return a + b; }\n"
              "int32_t ok_add(int32_t a, int32_t b) { return (int32_t)(((int64_t)a + b) / 2); }\n"),
}
OVERFLOW_CDEF = "int32_t ovf_add(int32_t a, int32_t b);\nint32_t ok_add(int32_t a, int32_t b);"

_CHILD = """
from codegen.common.cbuild import build_module
import tests.test_fx_cbuild as t
ffi, lib = build_module(t.OVERFLOW_SRC, t.OVERFLOW_CDEF, sanitize=True)
print(lib.{fn}(2147483647, 1))
"""


def test_build_is_cached_and_works(tmp_path, monkeypatch):
    monkeypatch.setenv("INVCTL_CACHE_DIR", str(tmp_path))
    first = cbuild.compile_module(OVERFLOW_SRC, OVERFLOW_CDEF)
    mtime = first.path.stat().st_mtime_ns
    again = cbuild.compile_module(OVERFLOW_SRC, OVERFLOW_CDEF)
    assert again.path == first.path and again.path.stat().st_mtime_ns == mtime
    assert first.name.startswith("_ivc_")
    other = cbuild.compile_module(OVERFLOW_SRC, OVERFLOW_CDEF, extra_cflags=["-O1"])
    assert other.name != first.name
    ffi, lib = cbuild.load_module(first)
    assert lib.ok_add(3, 5) == 4


def test_cdef_rejects_preprocessor():
    with pytest.raises(ValueError):
        cbuild.compile_module(OVERFLOW_SRC, "#include <stdint.h>\n" + OVERFLOW_CDEF)


def test_strict_flags_reject_warnings():
    src = {"w.h": "int w(int a);\n", "w.c": '#include "w.h"\nint w(int a) { int unused; return a; }\n'}
    with pytest.raises(cbuild.BuildError, match="unused"):
        cbuild.compile_module(src, "int w(int a);")


def test_sanitized_module_refuses_plain_process():
    built = cbuild.compile_module(OVERFLOW_SRC, OVERFLOW_CDEF, sanitize=True)
    if "libasan" not in os.environ.get("LD_PRELOAD", ""):
        with pytest.raises(RuntimeError, match="run_sanitized"):
            cbuild.load_module(built)


def test_sanitizer_catches_signed_overflow():
    """INT32_MAX + 1 in signed arithmetic is caught (needs -fno-wrapv after CPython's -fwrapv)."""
    with pytest.raises(cbuild.SanitizerError, match="runtime error"):
        cbuild.run_sanitized(_CHILD.format(fn="ovf_add"), cwd=ROOT)


def test_sanitizer_passes_clean_code():
    res = cbuild.run_sanitized(_CHILD.format(fn="ok_add"), cwd=ROOT)
    assert res.stdout.strip() == "1073741824"


def test_sanitizer_catches_out_of_bounds():
    src = {"oob.h": "int oob(int i);\n",
           "oob.c": '#include <stdlib.h>\n#include "oob.h"\n'
                    "int oob(int i) { int *p = malloc(4 * sizeof *p); int v; p[0] = 1; v = p[i]; free(p); return v; }\n"}
    script = ("from codegen.common.cbuild import build_module\n"
              f"ffi, lib = build_module({src!r}, 'int oob(int i);', sanitize=True)\n"
              "print(lib.oob(0)); print(lib.oob(6))\n")
    with pytest.raises(cbuild.SanitizerError, match="AddressSanitizer|runtime error"):
        cbuild.run_sanitized(script, cwd=ROOT)


def test_cortex_m4_runtime_has_no_float():
    build = cbuild.cross_compile_cortex_m4(runtime_sources())
    cbuild.check_no_float(build)
    assert build.text > 0
    # the table is const, so it lands in .text/.rodata, not in RAM
    assert build.data == 0 and build.bss == 0
    assert build.text >= 4 * ((1 << 14) + 1)


def test_cortex_m4_float_is_detected():
    src = {"f.c": "float scale(int x) { return (float)x * 0.5f; }\ndouble sq(double x) { return x * x; }\n"}
    build = cbuild.cross_compile_cortex_m4(src)
    assert any(s.startswith("__aeabi_") for s in build.undefined_symbols)
    with pytest.raises(cbuild.BuildError, match="floating-point"):
        cbuild.check_no_float(build)


def test_float_symbol_patterns():
    assert cbuild.float_symbols(["__aeabi_uldivmod", "__aeabi_ldivmod", "__aeabi_llsl", "memcpy",
                                 "__aeabi_idiv", "ivc_sin_table"]) == []
    assert cbuild.float_symbols(["__aeabi_fadd", "__aeabi_d2iz", "__aeabi_i2f", "__aeabi_ul2d",
                                 "__aeabi_cfcmple", "__addsf3", "__floatsidf", "sinf", "cos"]) == [
        "__aeabi_fadd", "__aeabi_d2iz", "__aeabi_i2f", "__aeabi_ul2d", "__aeabi_cfcmple", "__addsf3",
        "__floatsidf", "sinf", "cos"]
