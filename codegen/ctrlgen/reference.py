"""Integer reference generator: p, pdot, pddot at the middle of tick k, bit-exact between C and this model.

Mid-tick (the design's sampled law): the value for tick k is the reference at time (k + 1/2) T,
T = 1/rate, so every time base below counts half ticks, h = 2 k + 1 (uint64).

Base w_A: a sum of rest-to-rest polynomials, one per impulse i of the base shaper ([harmonics] base;
the plain one is one impulse at 0 of weight 1): s_i = clamp((h * s_inc - off_i) / 2^46, 0, 1) in Q30 from
a Q46 increment per half tick, s_i = min(2^30, (max(0, h * s_inc - off_i) + 2^15) >> 16), off_i = the
impulse's time in half ticks times s_inc; with g = s (1 - s), T_q the polynomial's duration:
  quintic (IVC_REF_DEGREE 5): p_A += span_i s^3 (6 s^2 - 15 s + 10), pd_A += (30 span_i / T_q) g^2,
      pdd_A += (60 span_i / T_q^2) g (1 - 2 s);
  septic (IVC_REF_DEGREE 7): p_A += span_i s^4 (35 - 84 s + 70 s^2 - 20 s^3), pd_A += (140 span_i / T_q) g^3,
      pdd_A += (420 span_i / T_q^2) g^2 (1 - 2 s);
each polynomial evaluated on the nearer half, lo = min(s, 1 - s), h(s) = 1 - h(1 - s) (both are
odd-symmetric about s = 1/2), as (2 lo)^n (bracket / 2^n) by n Horner steps in Q30 (int64, each product
below 2^61.2) that round once each. Powers of a small s rounded in Q30, times the bracket's 35 or 10,
left p off by up to 22 of its LSB near both ends of the move (rms 6.6e-9 rad on the preset's septic);
these leave 3.6-4.3 LSB at worst (tests/test_shaped_base.py). The span_i
are the impulse weights times span, rounded, the last taking the rest, so they sum to span_int exactly;
at s_i = 1 every product is exact, so p_A == span_int and pd_A == pdd_A == 0 in integers once
(k + 1/2) T >= T_move (every impulse's polynomial over).

Harmonics w_I: a phase accumulator per harmonic, Phi(k) = h * inc with inc = round(k_h f_N / (2 rate)
* 2^48) per half tick (2^48 = one turn): the period index is Phi >> 48, the binary angle (Phi >> 16) mod 2^32.
Each period j has three pre-scaled amplitude tables (closed forms of the 'paper' basis with
phase +-pi/2, or the 'smooth' basis), so per tick
    pdd += TA[j] cos(m theta),  pd += TV[j] sin(m theta),  p += TP[j] (1 - cos(m theta)),
values that are zero exactly at theta = 0, so every pulse leaves p and pd unchanged at its
period's end; a harmonic is off (adds exactly 0) once its period index reaches its count.

After the move (HOLD, tick k >= IVC_MOVE_TICKS) the state machine uses (span_int, 0, 0) directly;
eval_ref(IVC_MOVE_TICKS) returns the same values (checked at generation).

Harmonic periods need not be an integer number of ticks: the phase is evaluated at each tick
(no re-timing, the design's frequencies and optimized amplitudes are kept); the phase error is
below 2^-49 turn per half tick (< 2^-32 turn over 2^16 half ticks, about one binary-angle LSB).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from codegen.fixedpoint import fxmodel as fm
from codegen.fixedpoint.formats import const_format, qformat_for
from codegen.motion.trajectory import BASE_POLYNOMIALS, PAPER, Reference

from codegen.ctrlgen.spec import GenerateError

PHASE_BITS = 48          # 2^48 = one turn in the accumulator
S_FRAC = 16              # extra fraction bits of the quintic's s increment
MAX_TICKS = 1 << 15      # keeps (2 k + 1) * inc < 2^63


@dataclass(frozen=True)
class Term:
    """One cosine/sine component of one harmonic: multiple m of the base phase and its tables."""

    harmonic: int
    n_periods: int
    inc: int                  # phase increment per half tick, 2^48 = one turn
    mult: int                 # 1 or 2 (smooth basis has theta and 2 theta)
    qa: int
    qv: int
    qp: int
    ta: tuple[int, ...]       # pddot amplitude per period, Q qa
    tv: tuple[int, ...]       # pdot amplitude per period, Q qv
    tp: tuple[int, ...]       # p amplitude per period, Q qp


@dataclass(frozen=True)
class Impulse:
    """One polynomial of the base w_A: where it starts and its share of span and of the rate constants."""

    s_off: int                # its start, in the Q(30 + S_FRAC) units of h * s_inc (uint64)
    span: int                 # Q q_p; the impulses' spans sum to RefTables.span exactly
    c_pd: int                 # rate_factors[0] span_i / T_q, Q q_cpd (Quintic.rate_factors)
    c_pdd: int                # rate_factors[1] span_i / T_q^2, Q q_cpdd


@dataclass(frozen=True)
class RefTables:
    rate_hz: float
    move_ticks: int
    s_inc: int                # Q(30 + S_FRAC) increment of s per half tick
    q_p: int
    q_pd: int
    q_pdd: int
    span: int                 # Q q_p
    q_cpd: int                # c_pd's format
    q_cpdd: int               # c_pdd's format
    base: tuple[Impulse, ...]
    terms: tuple[Term, ...]
    degree: int = 5           # w_A's polynomial: 5 quintic, 7 septic (IVC_REF_DEGREE)

    @property
    def polynomial(self) -> str:
        return BASE_POLYNOMIALS[self.degree].name

    @property
    def rate_factors(self) -> tuple[int, int]:
        return BASE_POLYNOMIALS[self.degree].rate_factors

    def describe(self) -> list[str]:
        fd, fdd = self.rate_factors
        out = [f"p: Q{31 - self.q_p}.{self.q_p} rad, pd: Q{31 - self.q_pd}.{self.q_pd} rad/s, "
               f"pdd: Q{31 - self.q_pdd}.{self.q_pdd} rad/s^2",
               f"span = {self.span} (Q{self.q_p}); s increment {self.s_inc} (Q{30 + S_FRAC}) per half tick; "
               f"base w_A: {len(self.base)} {self.polynomial}(s), {fd} span_i/T_q in Q{self.q_cpd}, "
               f"{fdd} span_i/T_q^2 in Q{self.q_cpdd}",
               "values at mid-tick: time (k + 1/2) / rate, half-tick count h = 2 k + 1"]
        for i, b in enumerate(self.base):
            out.append(f"base {self.polynomial} {i}: starts at h * s_inc = {b.s_off}, span {b.span}, "
                       f"{fd} span/T_q = {b.c_pd}, {fdd} span/T_q^2 = {b.c_pdd}")
        for t in self.terms:
            out.append(f"harmonic {t.harmonic} x{t.mult}: {t.n_periods} periods, phase inc {t.inc}/2^48 turn per half tick, "
                       f"tables Q{t.qa} (pdd) Q{t.qv} (pd) Q{t.qp} (p)")
        return out


def _table(values: np.ndarray) -> tuple[int, tuple[int, ...]]:
    m = float(np.max(np.abs(values))) if len(values) else 0.0
    q = const_format(m)[0] if m > 0 else 30
    ints = tuple(int(math.floor(v * 2.0 ** q + 0.5)) for v in values)
    assert all(fm.INT32_MIN < v <= fm.INT32_MAX for v in ints)
    return q, ints


def build_tables(ref: Reference, rate_hz: float, headroom: float = 2.0) -> RefTables:
    T = ref.quintic.duration
    span = ref.quintic.span
    n_t = T * rate_hz
    move_ticks = int(math.ceil(ref.duration * rate_hz - 1e-9))
    if move_ticks >= MAX_TICKS:
        raise GenerateError(f"move of {move_ticks} ticks exceeds {MAX_TICKS} (lower --rate-hz)")
    terms = []
    for hi, h in enumerate(ref.harmonics):
        w = h.omega
        a = np.asarray(h.amplitudes, float)
        if h.basis == PAPER:
            s = math.sin(h.phase)
            if abs(math.cos(h.phase)) > 1e-12:
                raise GenerateError(f"harmonic {hi}: paper basis with phase {h.phase} rad is not invariant "
                                    "(only +-pi/2 returns p to the quintic at each period's end)")
            comps = [(1, s * a, s * a / w, s * a / w**2)]
        else:
            comps = [(1, a, a / w, a / w**2), (2, -a, -a / (2 * w), -a / (4 * w**2))]
        inc = int(round(h.k * h.f_n / (2 * rate_hz) * 2.0**PHASE_BITS))
        if not 0 < inc < 2**PHASE_BITS // 4:
            raise GenerateError(f"harmonic {hi} ({h.k * h.f_n:.4g} Hz) is not below half the rate {rate_hz} Hz")
        # the last period must be over by the middle of the first HOLD tick
        if ((2 * move_ticks + 1) * inc) >> PHASE_BITS < len(a):
            raise GenerateError(f"harmonic {hi}: its last period does not end by tick {move_ticks}")
        for m, A, V, P in comps:
            qa, ta = _table(A)
            qv, tv = _table(V)
            qp, tp = _table(P)
            terms.append(Term(hi, len(a), inc, m, qa, qv, qp, ta, tv, tp))
    # output formats from the float reference over the move, with headroom
    t = (np.arange(move_ticks + 1) + 0.5) / rate_hz
    p, pd, pdd = ref.eval(t)
    q_p = qformat_for(max(float(np.max(np.abs(p))), span), headroom)
    q_pd = qformat_for(float(np.max(np.abs(pd))), headroom)
    q_pdd = qformat_for(float(np.max(np.abs(pdd))), headroom)
    degree = ref.quintic.degree
    if degree not in BASE_POLYNOMIALS:
        raise GenerateError(f"w_A of degree {degree}: the C reference has the quintic and the septic only")
    fd, fdd = ref.quintic.rate_factors
    q_cpd = const_format(fd * span / T)[0]
    q_cpdd = const_format(fdd * span / T**2)[0]
    s_inc = int(round(2.0 ** (30 + S_FRAC) / (2 * n_t)))
    span_int = int(math.floor(span * 2.0**q_p + 0.5))
    weights, times = (ref.shaper.amplitudes, ref.shaper.times) if ref.shaper is not None else ((1.0,), (0.0,))
    base, rest = [], span_int
    for i, (a, ti) in enumerate(zip(weights, times)):
        sp = rest if i == len(weights) - 1 else int(math.floor(a * span_int + 0.5))
        rest -= sp
        base.append(Impulse(int(round(ti * 2 * rate_hz * s_inc)), sp, int(math.floor(a * fd * span / T * 2.0**q_cpd + 0.5)),
                            int(math.floor(a * fdd * span / T**2 * 2.0**q_cpdd + 0.5))))
    return RefTables(rate_hz, move_ticks, s_inc, q_p, q_pd, q_pdd, span_int, q_cpd, q_cpdd, tuple(base), tuple(terms),
                     degree)


def eval_ref(tab: RefTables, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(p, pd, pdd, flags) at the middle of ticks k (uint32 values), bit-exact model of ivc_ref_eval."""
    k = np.asarray(k, dtype=np.int64)
    hk = np.uint64(2) * k.astype(np.uint64) + np.uint64(1)   # half ticks, wraps like the C uint64
    n = len(k)
    flags = np.zeros(n, dtype=np.uint32)
    one = np.int64(1 << 30)
    x = hk * np.uint64(tab.s_inc)
    p = np.zeros(n, np.int64)
    pd = np.zeros(n, np.int64)
    pdd = np.zeros(n, np.int64)
    for b in tab.base:
        off = np.uint64(b.s_off)
        xs = np.where(x >= off, x - off, np.uint64(0))
        s = np.minimum((xs + np.uint64(1 << (S_FRAC - 1))) >> np.uint64(S_FRAC), np.uint64(one)).astype(np.int64)
        lo = np.minimum(s, one - s)                                 # the nearer half: h(s) = 1 - h(1 - s)
        s2 = fm.np_mul_q(lo, 30, lo, 30, 30, flags)
        g = fm.np_mul_q(s, 30, one - s, 30, 30, flags)              # s (1 - s)
        g2 = fm.np_mul_q(g, 30, g, 30, 30, flags)
        lo2 = 2 * lo                                                # Q30, [0, 1]
        if tab.degree == 7:
            s3 = fm.np_mul_q(s2, 30, lo, 30, 30, flags)
            poly = 35 * one - 84 * lo + 70 * s2 - 20 * s3               # Q30 in int64, in [8, 35]
            dv = fm.np_mul_q(g2, 30, g, 30, 30, flags)                       # g^3
            da = fm.np_mul_q(g2, 30, one - 2 * s, 30, 30, flags)             # g^2 (1 - 2 s)
            steps = 4                                                        # h = s^4 bracket
        else:
            poly = 6 * s2 - 15 * lo + 10 * one                          # Q30 in int64, in [4, 10]
            dv = g2
            da = fm.np_mul_q(g, 30, one - 2 * s, 30, 30, flags)
            steps = 3                                                        # h = s^3 bracket
        w = fm.np_rshr64(poly, steps)                               # bracket / 2^n
        for _ in range(steps):                                      # (2 lo)^n (bracket / 2^n), Q30
            w = fm.np_rshr64(w * lo2, 30)
        h = np.where(lo == s, w, one - w)
        p = p + fm.np_mul_q(np.full(n, b.span, np.int64), tab.q_p, h, 30, tab.q_p, flags)
        pd = pd + fm.np_mul_q(np.full(n, b.c_pd, np.int64), tab.q_cpd, dv, 30, tab.q_pd, flags)
        pdd = pdd + fm.np_mul_q(np.full(n, b.c_pdd, np.int64), tab.q_cpdd, da, 30, tab.q_pdd, flags)
    for t in tab.terms:
        phi = hk * np.uint64(t.inc)
        j = (phi >> np.uint64(PHASE_BITS)).astype(np.int64)
        ang = ((phi >> np.uint64(PHASE_BITS - 32)) & np.uint64(0xFFFFFFFF)).astype(np.int64)
        ang = (ang * t.mult) & np.int64(0xFFFFFFFF)
        on = j < t.n_periods
        jj = np.where(on, j, 0)
        ta = np.where(on, np.asarray(t.ta, np.int64)[jj], 0)
        tv = np.where(on, np.asarray(t.tv, np.int64)[jj], 0)
        tp = np.where(on, np.asarray(t.tp, np.int64)[jj], 0)
        c = fm.np_cos_ba(ang)
        sn = fm.np_sin_ba(ang)
        pdd = pdd + fm.np_mul_q(ta, t.qa, c, 30, tab.q_pdd, flags)
        pd = pd + fm.np_mul_q(tv, t.qv, sn, 30, tab.q_pd, flags)
        p = p + fm.np_narrow64(tp * (one - c), t.qp + 30 - tab.q_p, flags)  # 1 - cos <= 2
    p = fm.np_sat32(p, flags)
    pd = fm.np_sat32(pd, flags)
    pdd = fm.np_sat32(pdd, flags)
    return p, pd, pdd, flags
