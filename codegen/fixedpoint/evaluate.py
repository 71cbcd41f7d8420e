"""Evaluators of a Program over batches of samples (numpy, vectorized).

* eval_float: the float reference (float64 by default) of the exact math;
* eval_int: bit-exact model of the printed fixed-point C, built from the
  vectorized primitive replicas in fxmodel (tests prove C == this).
Values that are no longer read are dropped as the walk goes, so a
2,000-op program over 10,000 samples stays small in memory.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from codegen.fixedpoint import fxmodel as fm
from codegen.fixedpoint.ir import Op, Program

if TYPE_CHECKING:
    from codegen.fixedpoint.formats import Formats


def float_op(op: Op, args: list[np.ndarray], dtype=np.float64):
    """Float semantics of one op (angle is the identity: it stays in radians)."""
    k = op.kind
    if k == "add":
        return args[0] + args[1]
    if k == "sub":
        return args[0] - args[1]
    if k == "neg":
        return -args[0]
    if k == "mul":
        return args[0] * args[1]
    if k == "div":
        with np.errstate(divide="ignore", invalid="ignore"):
            return args[0] / args[1]
    if k == "mulp2":
        return args[0] * dtype(2.0 ** op.param)
    if k in ("angle", "rescale"):
        return args[0]
    if k == "clamp":
        lo, hi = op.param
        return np.clip(args[0], dtype(float(lo)), dtype(float(hi)))
    if k == "sin":
        return np.sin(args[0])
    if k == "cos":
        return np.cos(args[0])
    raise ValueError(k)


def _n_samples(inputs: Mapping[str, np.ndarray]) -> int:
    return len(next(iter(inputs.values()))) if inputs else 1


def eval_float(prog: Program, inputs: Mapping[str, np.ndarray], dtype=np.float64) -> dict[str, np.ndarray]:
    """Outputs of the program in floating point; inputs: name -> float array."""
    n = _n_samples(inputs)
    last = prog.last_use()
    vals: dict[int, np.ndarray] = {}
    for i, op in enumerate(prog.ops):
        if op.kind == "input":
            v = np.asarray(inputs[op.param], dtype=dtype)
        elif op.kind == "const":
            v = np.full(n, dtype(float(op.param)))
        else:
            v = float_op(op, [vals[a] for a in op.args], dtype).astype(dtype, copy=False)
        vals[i] = v
        for a in set(op.args):
            if last[a] == i:
                del vals[a]
    return {name: np.broadcast_to(vals[vid], (n,)).copy() for name, vid in prog.outputs.items()}


def quantize(values: np.ndarray, q: int) -> np.ndarray:
    """round-half-up(values * 2^q), saturated to int32 (float -> fixed, for inputs)."""
    x = np.floor(np.asarray(values, dtype=np.float64) * 2.0 ** q + 0.5)
    return np.clip(x, fm.INT32_MIN, fm.INT32_MAX).astype(np.int64)


def dequantize(values: np.ndarray, q: int) -> np.ndarray:
    return np.asarray(values, dtype=np.float64) * 2.0 ** -q


def quantize_inputs(prog: Program, fmt: "Formats", inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {name: quantize(inputs[name], fmt.q(vid)) for name, vid in prog.inputs.items()}


def eval_int(prog: Program, fmt: "Formats", inputs: Mapping[str, np.ndarray]
             ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Bit-exact fixed-point evaluation.

    inputs: name -> int arrays already in the input's Q format.  Returns
    (outputs name -> int64 array of int32 values in the output's Q format,
    flags uint32 array: OR of IVC_FLAG_* over the whole program per sample).
    """
    n = _n_samples(inputs)
    flags = np.zeros(n, dtype=np.uint32)
    last = prog.last_use()
    vals: dict[int, np.ndarray] = {}
    q = fmt.q
    for i, op in enumerate(prog.ops):
        k, a = op.kind, op.args
        if k == "input":
            v = np.asarray(inputs[op.param], dtype=np.int64)
            if v.min(initial=0) < fm.INT32_MIN or v.max(initial=0) > fm.INT32_MAX:
                raise ValueError(f"input {op.param} outside int32")
        elif k == "const":
            v = np.full(n, fmt.const_int(i), dtype=np.int64)
        elif k == "add":
            v = fm.np_add_q(vals[a[0]], q(a[0]), vals[a[1]], q(a[1]), q(i), flags)
        elif k == "sub":
            v = fm.np_sub_q(vals[a[0]], q(a[0]), vals[a[1]], q(a[1]), q(i), flags)
        elif k == "mul":
            v = fm.np_mul_q(vals[a[0]], q(a[0]), vals[a[1]], q(a[1]), q(i), flags)
        elif k == "div":
            v = fm.np_div_q(vals[a[0]], q(a[0]), vals[a[1]], q(a[1]), q(i), flags)
        elif k == "neg":
            v = fm.np_neg_q(vals[a[0]], q(a[0]), q(i), flags)
        elif k == "mulp2":
            v = fm.np_rescale_q(vals[a[0]], q(a[0]) - op.param, q(i), flags)
        elif k == "rescale":
            v = fm.np_rescale_q(vals[a[0]], q(a[0]), q(i), flags)
        elif k == "clamp":
            from codegen.fixedpoint.formats import clamp_bounds
            lo, hi = clamp_bounds(op.param, q(i))
            v = np.clip(vals[a[0]], lo, hi)
        elif k == "angle":
            v = fm.np_rad_to_ba(vals[a[0]], q(a[0]))
        elif k == "sin":
            v = fm.np_sin_ba(vals[a[0]])
        elif k == "cos":
            v = fm.np_cos_ba(vals[a[0]])
        else:
            raise ValueError(k)
        vals[i] = v
        for arg in set(a):
            if last[arg] == i:
                del vals[arg]
    return {name: np.broadcast_to(vals[vid], (n,)).copy() for name, vid in prog.outputs.items()}, flags
