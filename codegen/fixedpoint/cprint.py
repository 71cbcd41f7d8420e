"""C printers for a Program: fixed point (ivc_* primitives) and float32.

Both return a PrintedProgram: the body lines of a C function (declarations
of const locals, one per live value, in program order), op counts by kind,
and per-value format notes the generator can put into C comments.  The
function signature is the template's business; the printers only need to
know how to read input i and write output j (``input_expr`` /
``output_stmt``).
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from codegen.fixedpoint.ir import Program
from codegen.fixedpoint.formats import Formats, clamp_bounds


@dataclass
class PrintedProgram:
    lines: list[str]
    op_counts: Counter
    inputs: list[tuple[str, str]] = field(default_factory=list)   # (name, format description)
    outputs: list[tuple[str, str]] = field(default_factory=list)
    format_notes: list[str] = field(default_factory=list)

    def op_count_summary(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in sorted(self.op_counts.items()))


def _var(prog: Program, vid: int) -> str:
    return f"a{vid}" if prog.ops[vid].kind == "angle" else f"t{vid}"


def _default_in(name: str, index: int) -> str:
    return f"in[{index}]"


def _default_out(name: str, index: int, value: str) -> str:
    return f"out[{index}] = {value};"


_I32 = 1 << 31


def _rnd_expr(expr: str, s: int) -> str:
    """floor(expr * 2^-s + 1/2) of an int64 C expression, s in [1, 62], valid when
    -2^63 <= expr < 2^63 - 2^(s-1): (expr + 2^63 + 2^(s-1)) is then in [0, 2^64) as uint64,
    its shift is below 2^63 (a value-preserving int64), minus 2^(63-s) exactly.  No negative
    value is shifted and nothing is implementation-defined (the ivc_rshr64 result)."""
    return (f"((int64_t)(((uint64_t)({expr}) + UINT64_C({(1 << 63) + (1 << (s - 1))})) >> {s}) "
            f"- INT64_C({1 << (63 - s)}))")


def _narrow_expr(expr: str, s: int, bound: int, flags: str) -> str | None:
    """Specialized ivc_narrow64(expr, s, flags) for a constant s, |expr| <= bound; None if the
    generic primitive is needed.  The clamp (ivc_sat32) is left out only when the bound proves
    it cannot trigger for any int32 operands (so the flags are those of the generic code)."""
    if s == 0:
        r, rb = expr, bound
    elif 0 < s <= 62 and bound + (1 << (s - 1)) < (1 << 63):
        r, rb = _rnd_expr(expr, s), (bound + (1 << (s - 1))) >> s
    else:
        return None
    if rb <= _I32 - 1:
        return f"(int32_t){r}"
    return f"ivc_sat32_acc({r}, {flags})"


def _bound(fmt: Formats, prog: Program, vid: int) -> int:
    """Largest |raw| of a value for any inputs: its constant, else the int32 range."""
    c = fmt.info[vid].const_int if prog.ops[vid].kind == "const" else None
    return abs(c) if c is not None else _I32


def _special(prog: Program, fmt: Formats, i: int, args: list[str], qa: list, flags: str) -> str | None:
    """Constant-shift code of one op (the generic ivc_*_q calls take their shifts as arguments,
    which a compiler only folds if it inlines them, and it stops inlining in a large function)."""
    op = prog.ops[i]
    k, q = op.kind, fmt.info[i].q
    b = [_bound(fmt, prog, a) for a in op.args]
    if k == "mul":
        return _narrow_expr(f"(int64_t){args[0]} * {args[1]}", qa[0] + qa[1] - q, b[0] * b[1], flags)
    if k in ("add", "sub"):
        hi, lo = max(qa), min(qa)
        g = lo + 31 if hi - lo > 31 else hi
        sh = [g - qa[0], g - qa[1]]
        if min(sh) < 0:
            return None
        terms = [f"(int64_t){x}" + (f" * INT64_C({1 << h})" if h else "") for x, h in zip(args, sh)]
        sym = "+" if k == "add" else "-"
        return _narrow_expr(f"{terms[0]} {sym} {terms[1]}", g - q, b[0] * (1 << sh[0]) + b[1] * (1 << sh[1]), flags)
    if k == "neg":
        return _narrow_expr(f"-(int64_t){args[0]}", qa[0] - q, b[0], flags)
    if k == "mulp2":
        return _narrow_expr(f"(int64_t){args[0]}", qa[0] - op.param - q, b[0], flags)
    if k == "rescale":
        return _narrow_expr(f"(int64_t){args[0]}", qa[0] - q, b[0], flags)
    return None


def _fixed_rhs(prog: Program, fmt: Formats, i: int, args: list[str], flags: str, specialize: bool,
               input_text: Callable[[], str]) -> tuple[str, str, str]:
    """C type, right-hand side and format note of op ``i`` in fixed point, its operands named ``args``."""
    op = prog.ops[i]
    info = fmt.info[i]
    qa = [fmt.info[a].q for a in op.args]
    k = op.kind
    sp = _special(prog, fmt, i, args, qa, flags) if specialize else None
    if sp is not None:
        rhs = sp
    elif k == "input":
        rhs = input_text()
    elif k == "const":
        rhs = f"{info.const_int}"
    elif k in ("add", "sub", "mul", "div"):
        rhs = f"ivc_{k}_q({args[0]}, {qa[0]}, {args[1]}, {qa[1]}, {info.q}, {flags})"
    elif k == "neg":
        rhs = f"ivc_neg_q({args[0]}, {qa[0]}, {info.q}, {flags})"
    elif k == "mulp2":  # x * 2^k is x reinterpreted in Q(qa - k), then rescaled
        rhs = f"ivc_rescale_q({args[0]}, {qa[0] - op.param}, {info.q}, {flags})"
    elif k == "rescale":
        rhs = f"ivc_rescale_q({args[0]}, {qa[0]}, {info.q}, {flags})"
    elif k == "angle":
        rhs = f"ivc_rad_to_ba({args[0]}, {qa[0]})"
    elif k in ("sin", "cos"):
        rhs = f"ivc_{k}_ba({args[0]})"
    elif k == "clamp":  # same format as the operand: two integer compares, no flag
        lo, hi = (_int32_literal(b) for b in clamp_bounds(op.param, info.q))
        rhs = f"({args[0]} < {lo}) ? {lo} : (({args[0]} > {hi}) ? {hi} : {args[0]})"
    else:
        raise ValueError(k)
    ctype = "uint32_t" if k == "angle" else "int32_t"
    note = info.describe() if k != "const" else f"{float(op.param):.10g} in Q{info.q}"
    return ctype, rhs, note


def print_fixed(prog: Program, fmt: Formats, *, flags: str = "flags",
                input_expr: Callable[[str, int], str] = _default_in,
                output_stmt: Callable[[str, int, str], str] = _default_out,
                comments: bool = True, specialize: bool = True) -> PrintedProgram:
    """Fixed-point body; ``flags`` is the C expression of the ``uint32_t *`` flag accumulator.

    ``specialize``: add/sub/mul/neg/rescale with constant shifts are printed as straight-line
    int64 code (same values and flags as the ivc_*_q primitives, checked bit-exact against the
    Python model), saturation checks dropped where the operands' bounds prove them unneeded."""
    live = prog.live()
    in_index = {vid: j for j, vid in enumerate(prog.inputs.values())}
    lines: list[str] = []
    counts: Counter = Counter()
    notes: list[str] = []
    for i, op in enumerate(prog.ops):
        if not live[i]:
            continue
        v = _var(prog, i)
        args = [_var(prog, a) for a in op.args]
        counts[op.kind] += 1
        ctype, rhs, note = _fixed_rhs(prog, fmt, i, args, flags, specialize,
                                      lambda: input_expr(op.param, in_index[i]))
        line = f"const {ctype} {v} = {rhs};"
        lines.append(f"{line} /* {note} */" if comments else line)
        notes.append(f"{v}: {op.kind} {note}")
    for j, (name, vid) in enumerate(prog.outputs.items()):
        lines.append(output_stmt(name, j, _var(prog, vid)))
    return PrintedProgram(
        lines=lines, op_counts=counts, format_notes=notes,
        inputs=[(n, fmt.info[vid].describe()) for n, vid in prog.inputs.items()],
        outputs=[(n, fmt.info[vid].describe()) for n, vid in prog.outputs.items()],
    )


def _int32_literal(v: int) -> str:
    """C text of an int32 value (INT32_MIN has no literal of type int)."""
    return "INT32_MIN" if v == -(1 << 31) else str(v)


def float_literal(x: float) -> str:
    """Shortest text that reads back as the same float32, with an f suffix."""
    f = np.float32(x)
    for digits in range(6, 10):
        text = f"{float(f):.{digits}g}"
        if np.float32(float(text)) == f:
            break
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    return text + "f"


def print_float(prog: Program, *, input_expr: Callable[[str, int], str] = _default_in,
                output_stmt: Callable[[str, int, str], str] = _default_out,
                fixed: frozenset[int] = frozenset(), fmt: Formats | None = None,
                raw_input_expr: Callable[[str, int], str] | None = None,
                fixed_output_stmt: Callable[[str, int, str], str] | None = None,
                flags: str = "flags", specialize: bool = True) -> PrintedProgram:
    """float32 body of the same program; sine and cosine through the table (ivc_trigf.h), not libm,
    so the host and the target build compute the same bits.

    ``fixed``: values computed in fixed point as :func:`print_fixed` prints them (formats ``fmt``),
    for what float32's 24-bit mantissa cannot carry: a joint angle near 1 rad to a count of a 2^29
    encoder, an integrator's increments below its own rounding. An input in ``fixed`` is read with
    ``raw_input_expr`` (its int32 as stored); a float value a fixed one reads is rounded into the
    reader's operand format (saturating, IVC_FLAG_SAT); a fixed value a float one reads is converted
    (exact while |raw| < 2^24); a fixed output is written by ``fixed_output_stmt`` in its own format."""
    live = prog.live()
    in_index = {vid: j for j, vid in enumerate(prog.inputs.values())}
    if fixed and fmt is None:
        raise ValueError("print_float: values in fixed point need their formats (fmt)")
    float_use = [False] * len(prog.ops)        # read by a float op or written as a float output
    for i, op in enumerate(prog.ops):
        if live[i] and i not in fixed:
            for a in op.args:
                float_use[a] = True
    for vid in prog.outputs.values():
        float_use[vid] = float_use[vid] or vid not in fixed
    rounded: set[int] = set()                  # float values already rounded for a fixed reader
    lines: list[str] = []
    counts: Counter = Counter()
    sym = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
    for i, op in enumerate(prog.ops):
        if not live[i]:
            continue
        k = op.kind
        counts[k] += 1
        if i in fixed:
            for a in op.args:                  # float operands, rounded into their fixed format
                if a not in fixed and a not in rounded:
                    rounded.add(a)
                    lines.append(f"const int32_t x{a} = ivc_f32_to_fixed(t{a} * {float_literal(2.0 ** fmt.q(a))}, {flags});")
            raw = raw_input_expr or input_expr
            ctype, rhs, note = _fixed_rhs(prog, fmt, i, [f"x{a}" for a in op.args], flags, specialize,
                                          lambda: raw(op.param, in_index[i]))
            lines.append(f"const {ctype} x{i} = {rhs}; /* {note} */")
            if float_use[i]:
                if k == "input":
                    rhs = input_expr(op.param, in_index[i])
                elif k == "const":
                    rhs = float_literal(float(op.param))
                else:
                    rhs = f"(float)x{i} * {float_literal(2.0 ** -fmt.q(i))}"
                lines.append(f"const float t{i} = {rhs};")
            continue
        a = [f"t{x}" for x in op.args]
        if k == "input":
            rhs = input_expr(op.param, in_index[i])
        elif k == "const":
            rhs = float_literal(float(op.param))
        elif k in sym:
            rhs = f"{a[0]} {sym[k]} {a[1]}"
        elif k == "neg":
            rhs = f"-{a[0]}"
        elif k == "mulp2":
            rhs = f"{a[0]} * {float_literal(2.0 ** op.param)}"
        elif k in ("angle", "rescale"):
            rhs = a[0]
        elif k in ("sin", "cos"):
            rhs = f"ivc_{k}f_tab({a[0]})"
        elif k == "clamp":
            lo, hi = (float_literal(float(b)) for b in op.param)
            rhs = f"({a[0]} < {lo}) ? {lo} : (({a[0]} > {hi}) ? {hi} : {a[0]})"
        else:
            raise ValueError(k)
        lines.append(f"const float t{i} = {rhs};")
    for j, (name, vid) in enumerate(prog.outputs.items()):
        if vid in fixed:
            if fixed_output_stmt is None:
                raise ValueError(f"print_float: output {name} is computed in fixed point; give fixed_output_stmt")
            lines.append(fixed_output_stmt(name, j, f"x{vid}"))
        else:
            lines.append(output_stmt(name, j, f"t{vid}"))
    return PrintedProgram(lines=lines, op_counts=counts,
                          inputs=[(n, "float") for n in prog.inputs],
                          outputs=[(n, "float") for n in prog.outputs])
