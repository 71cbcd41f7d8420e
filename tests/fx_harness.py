"""Batched C entry points over the runtime primitives, shared by the tests."""
from __future__ import annotations

from codegen.common.cbuild import compile_module, load_module
from codegen.fixedpoint.cverify import runtime_sources

OPS2 = ("add_q", "sub_q", "mul_q", "div_q")
OPS1 = ("rescale_q", "neg_q")

_C = ['#include "ivc_fixmath.h"', '#include "ivc_trig.h"', '#include "harness.h"']
_H = ["#include <stdint.h>"]
_CDEF = []
for op in OPS2:
    sig = (f"void h_{op}(const int32_t *a, int fa, const int32_t *b, int fb, int fr, int n, "
           f"int32_t *out, uint32_t *flags)")
    _CDEF.append(sig + ";")
    _C.append(sig + " { int i; for (i = 0; i < n; ++i) out[i] = ivc_" + op +
              "(a[i], fa, b[i], fb, fr, &flags[i]); }")
for op in OPS1:
    sig = f"void h_{op}(const int32_t *a, int fa, int fr, int n, int32_t *out, uint32_t *flags)"
    _CDEF.append(sig + ";")
    _C.append(sig + " { int i; for (i = 0; i < n; ++i) out[i] = ivc_" + op + "(a[i], fa, fr, &flags[i]); }")
_extra = [
    ("void h_shr_rnd(const int32_t *a, int s, int n, int32_t *out, uint32_t *flags)",
     "out[i] = ivc_shr_rnd(a[i], s, &flags[i]);"),
    ("void h_shl_sat(const int32_t *a, int s, int n, int32_t *out, uint32_t *flags)",
     "out[i] = ivc_shl_sat(a[i], s, &flags[i]);"),
    ("void h_add_sat(const int32_t *a, const int32_t *b, int n, int32_t *out, uint32_t *flags)",
     "out[i] = ivc_add_sat(a[i], b[i], &flags[i]);"),
    ("void h_sub_sat(const int32_t *a, const int32_t *b, int n, int32_t *out, uint32_t *flags)",
     "out[i] = ivc_sub_sat(a[i], b[i], &flags[i]);"),
    ("void h_sin(const uint32_t *a, int n, int32_t *out)", "out[i] = ivc_sin_ba(a[i]);"),
    ("void h_cos(const uint32_t *a, int n, int32_t *out)", "out[i] = ivc_cos_ba(a[i]);"),
    ("void h_rad(const int32_t *a, int fx, int n, uint32_t *out)", "out[i] = ivc_rad_to_ba(a[i], fx);"),
    ("void h_step_toward(const int32_t *a, const int32_t *b, const int32_t *m, int n, int32_t *out)",
     "out[i] = ivc_step_toward(a[i], b[i], m[i]);"),
    ("void h_torque_check(const int32_t *u, const int32_t *prev, const int32_t *have, const int32_t *lim, "
     "const int32_t *m, int n, int32_t *out)", "out[i] = ivc_torque_check(u[i], prev[i], have[i], lim[i], m[i]);"),
]
for sig, body in _extra:
    _CDEF.append(sig + ";")
    _C.append(sig + " { int i; for (i = 0; i < n; ++i) { " + body + " } }")
CDEF = "\n".join(_CDEF)
_H += [c for c in _CDEF]


def sources() -> dict[str, str]:
    return {
        **runtime_sources(),
        "harness.h": "\n".join(_H) + "\n",
        "harness.c": "\n".join(_C) + "\n",
    }


def compile_harness(sanitize: bool = False):
    return compile_module(sources(), CDEF, sanitize=sanitize,
                          preamble='#include "ivc_fixmath.h"\n#include "ivc_trig.h"\n#include "harness.h"')


def load_harness():
    return load_module(compile_harness())


def run_c(ffi, lib, op: str, *args):
    """Call h_<op> on numpy arrays; returns (values int64, flags) as numpy arrays."""
    import numpy as np

    arrays = [a for a in args if isinstance(a, np.ndarray)]
    n = len(arrays[0])
    out_t = "uint32_t[]" if op == "rad" else "int32_t[]"
    out = ffi.new(out_t, n)
    flags = ffi.new("uint32_t[]", n)
    cargs = []
    keep = []
    for a in args:
        if isinstance(a, np.ndarray):
            dt = np.uint32 if op in ("sin", "cos") else np.int32
            arr = np.ascontiguousarray(a.astype(dt))
            keep.append(arr)
            cargs.append(ffi.cast("uint32_t *" if dt is np.uint32 else "int32_t *", ffi.from_buffer(arr)))
        else:
            cargs.append(a)
    if op in ("sin", "cos"):
        getattr(lib, "h_" + op)(*cargs, n, out)
        return np.frombuffer(ffi.buffer(out), dtype=np.int32).astype(np.int64), None
    if op == "rad":
        getattr(lib, "h_" + op)(*cargs, n, out)
        return np.frombuffer(ffi.buffer(out), dtype=np.uint32).astype(np.int64), None
    getattr(lib, "h_" + op)(*cargs, n, out, flags)
    return (np.frombuffer(ffi.buffer(out), dtype=np.int32).astype(np.int64),
            np.frombuffer(ffi.buffer(flags), dtype=np.uint32).copy())
