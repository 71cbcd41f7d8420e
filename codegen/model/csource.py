"""Print the symbolic arm model as double-precision C functions (the simulator's kernel).

Common subexpressions are eliminated in Python (sympy.cse) so the printed C is a
flat list of assignments. The controller's fixed-point C is generated elsewhere;
this kernel only makes simulation fast (thousands of model evaluations per move).
"""
from __future__ import annotations

import re

import sympy as sp
from sympy.printing.c import C99CodePrinter

from codegen.model.derive import SymbolicArm

PREFIX = "ivm_"


class _Printer(C99CodePrinter):
    """C99 printer that writes integer powers as products (no pow() in the kernel)."""

    def _print_Pow(self, expr):  # noqa: N802 (sympy naming)
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < int(exp) <= 4:
            b = self.parenthesize(base, 100)
            return "*".join([b] * int(exp))
        if exp.is_Integer and int(exp) == -1:
            return f"(1.0/{self.parenthesize(base, 100)})"
        return super()._print_Pow(expr)


class _LanePrinter(_Printer):
    """The same C, over lane vectors (``ivm_vd``, IVM_LANES doubles): arithmetic is lane-wise IEEE,
    so each lane gets the bits of the scalar function; sin/cos go through per-lane libm calls."""

    _LANE_FUNCS = {"sin": "ivm_vsin", "cos": "ivm_vcos"}

    def _print_Function(self, expr):  # noqa: N802 (sympy naming)
        name = type(expr).__name__
        if name not in self._LANE_FUNCS:
            raise NotImplementedError(f"no lane version of {name}() in the simulator kernel")
        return f"{self._LANE_FUNCS[name]}({', '.join(self.doprint(a) for a in expr.args)})"

    _print_sin = _print_cos = _print_Function


def _cse(outputs: list[tuple[str, list[sp.Expr]]], optimizations: str | None):
    exprs = [sp.sympify(e) for _, es in outputs for e in es]
    return sp.cse(exprs, symbols=sp.numbered_symbols("t"), optimizations=optimizations)


def _print_function(name: str, args: list[tuple[str, list[sp.Symbol]]], outputs: list[tuple[str, list[sp.Expr]]],
                    repl, reduced, lanes: bool = False) -> str:
    """One C function from a CSE result: scalar doubles, or (``lanes``) a static lane-vector twin."""
    printer = _LanePrinter() if lanes else _Printer()
    ty, qual, suffix = ("ivm_vd", "static ", "_v") if lanes else ("double", "", "")
    used: set[sp.Symbol] = set()
    for e in list(reduced) + [e for _, e in repl]:
        used |= e.free_symbols
    sig = ", ".join([f"const {ty} *{a}" for a, _ in args] + [f"{ty} *{o}" for o, _ in outputs])
    lines = [f"{qual}void {PREFIX}{name}{suffix}({sig})", "{"]
    for a, syms in args:
        live = [(i, s) for i, s in enumerate(syms) if s in used]
        if not live:
            lines.append(f"    (void){a};")
        for i, s in live:
            lines.append(f"    const {ty} {s} = {a}[{i}];")
    for s, e in repl:
        lines.append(f"    const {ty} {s} = {printer.doprint(e)};")
    k = 0
    for o, es in outputs:
        for i in range(len(es)):
            lines.append(f"    {o}[{i}] = {printer.doprint(reduced[k])};")
            k += 1
    lines.append("}")
    text = "\n".join(lines)
    if lanes:       # a call the lane printer does not know (sqrt from a Pow, say) would not compile
        calls = set(re.findall(r"\b([A-Za-z_]\w*)\(", text)) - {f"{PREFIX}{name}{suffix}", *_LanePrinter._LANE_FUNCS.values()}
        if calls:
            raise NotImplementedError(f"no lane version of {sorted(calls)} in the simulator kernel")
    return text


def _function(name: str, args: list[tuple[str, list[sp.Symbol]]], outputs: list[tuple[str, list[sp.Expr]]],
              optimizations: str | None = "basic") -> str:
    repl, reduced = _cse(outputs, optimizations)
    return _print_function(name, args, outputs, repl, reduced)


#: lane vectors of the simulator: GCC's vector extension (the kernel is machine-generated and
#: compiled by gcc only); IVM_LANES trajectories advance in lock-step, one per lane
LANE_PRELUDE = """#ifndef IVM_LANES
#define IVM_LANES 4
#endif
typedef double ivm_vd __attribute__((vector_size(8 * IVM_LANES)));
static inline ivm_vd ivm_vsin(ivm_vd x)
{
    ivm_vd r;
    for (int l = 0; l < IVM_LANES; ++l) r[l] = sin(x[l]);
    return r;
}
static inline ivm_vd ivm_vcos(ivm_vd x)
{
    ivm_vd r;
    for (int l = 0; l < IVM_LANES; ++l) r[l] = cos(x[l]);
    return r;
}
"""


def model_c_source(arm: SymbolicArm) -> tuple[str, str]:
    """Return ``(c_source, cdef)`` of the model kernel."""
    q, qd, p = arm.q, arm.qd, arm.params
    n = len(q)
    # the simulator's hot path: M and F in one function, CSE'd together.  optimizations=None:
    # "basic" saves 7 % of the operations here but takes 16 s instead of 1 s (cold cache).
    mf_args = [("q", q), ("qd", qd), ("p", p)]
    mf_out = [("M", list(arm.M)), ("F", list(arm.F_kernel))]
    repl, reduced = _cse(mf_out, optimizations=None)
    mass_forces = _print_function("mass_forces", mf_args, mf_out, repl, reduced)
    # the batch integrator's lane twin: the same CSE, so every lane's bits equal the scalar call's
    mass_forces_v = _print_function("mass_forces", mf_args, mf_out, repl, reduced, lanes=True)
    funcs = [
        _function("mass", [("q", q), ("p", p)], [("M", list(arm.M))]),
        mass_forces,
        mass_forces_v,
        # F alone (off the hot path): the same numbers as mass_forces' F
        f"void {PREFIX}forces(const double *q, const double *qd, const double *p, double *F)\n"
        f"{{\n    double M[{n * n}];\n    {PREFIX}mass_forces(q, qd, p, M, F);\n}}",
        _function("output", [("q", q), ("p", p)], [("y", list(arm.y)), ("J", list(arm.Jy))]),
        _function("output_dJ", [("q", q), ("qd", qd), ("p", p)], [("out", list(arm.dJy_qd))]),
        _function(
            "points", [("q", q), ("p", p)],
            [("out", list(arm.elbow) + list(arm.tip) + list(arm.rigid_tip))],
        ),
        _function("potential", [("q", q), ("p", p)], [("out", [arm.V])]),
    ]
    header = (
        "/* Generated by invctl from the symbolic flexible-arm model. Do not edit. */\n"
        "#include <math.h>\n"
        f"#define IVM_N {n}\n#define IVM_NP {len(p)}\n"
        + LANE_PRELUDE
    )
    cdef = "\n".join(
        [
            f"void {PREFIX}mass(const double *q, const double *p, double *M);",
            f"void {PREFIX}forces(const double *q, const double *qd, const double *p, double *F);",
            f"void {PREFIX}mass_forces(const double *q, const double *qd, const double *p, double *M, double *F);",
            f"void {PREFIX}output(const double *q, const double *p, double *y, double *J);",
            f"void {PREFIX}output_dJ(const double *q, const double *qd, const double *p, double *out);",
            f"void {PREFIX}points(const double *q, const double *p, double *out);",
            f"void {PREFIX}potential(const double *q, const double *p, double *out);",
        ]
    )
    return header + "\n\n".join(funcs) + "\n", cdef
