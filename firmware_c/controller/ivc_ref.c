/* Reference generator p, pdot, pddot at the middle of tick k of the move, time (k + 1/2) / IVC_RATE_HZ
 * (the design's sampled law; integer only; the Python model codegen/ctrlgen/reference.py:eval_ref
 * is bit-exact with this code).  Time counts half ticks h = 2 k + 1 (uint64, wraps only for
 * k far beyond the move).
 * Base w_A: one rest-to-rest polynomial per impulse of the base shaper (the plain one: one, at 0), each
 * with s_i = clamp((h s_inc - off_i) / 2^46, 0, 1) in Q30 and g = s_i (1 - s_i): IVC_REF_DEGREE 5, the
 * quintic p_A = sum span_i s_i^3 (6 s_i^2 - 15 s_i + 10), pd_A ~ g^2, pdd_A ~ g (1 - 2 s_i); 7, the septic
 * (jerk continuous at both ends) p_A = sum span_i s_i^4 (35 - 84 s_i + 70 s_i^2 - 20 s_i^3), pd_A ~ g^3,
 * pdd_A ~ g^2 (1 - 2 s_i), each polynomial evaluated on the nearer half (h(s) = 1 - h(1 - s)). p_A is
 * exact at s_i = 1 (the span_i sum to IVC_REF_SPAN), where pd_A = pdd_A = 0 exactly.
 * Harmonics: phase Phi = h * inc (2^48 = one turn), period index Phi >> 48, binary angle
 * (Phi >> 16) mod 2^32; each term vanishes exactly at theta = 0 (period boundaries). */
#include "ivc_internal.h"
#include "ivc_fixmath.h"
#include "ivc_trig.h"

void ivc_ref_eval(uint32_t k, int32_t *p, int32_t *pd, int32_t *pdd, uint32_t *flags)
{
    const int64_t one = (int64_t)1 << 30;
    const uint64_t hk = 2u * (uint64_t)k + 1u;
    const uint64_t x = hk * IVC_REF_S_INC;
    int64_t ap = 0, apd = 0, apdd = 0;
    int i;
    for (i = 0; i < IVC_REF_N_BASE; ++i) {
        const ivc_ref_impulse_t *b = &ivc_ref_base[i];
        const uint64_t xs = (x >= b->s_off) ? x - b->s_off : 0u;
        const uint64_t su = (xs + ((uint64_t)1 << (IVC_REF_S_FRAC - 1))) >> IVC_REF_S_FRAC;
        const int32_t s = (int32_t)((su > (uint64_t)one) ? one : (int64_t)su);
        /* the polynomial on the nearer half, h(s) = 1 - h(1 - s): its bracket's large coefficients then
         * meet a small power of s, so their rounding stays within a few LSB of p instead of 20 near s = 1 */
        const int32_t lo = (s <= (int32_t)(one - s)) ? s : (int32_t)(one - s);
        const int32_t s2 = ivc_mul_q(lo, 30, lo, 30, 30, flags);
        const int32_t g = ivc_mul_q(s, 30, (int32_t)(one - s), 30, 30, flags);
        const int32_t g2 = ivc_mul_q(g, 30, g, 30, 30, flags);
        /* s^n bracket as (2 lo)^n (bracket / 2^n): Horner steps in Q30 that round once each, not powers
         * of a small s rounded in Q30 (whose relative error then meets the bracket's 35 or 10) */
        const int64_t lo2 = 2 * (int64_t)lo;                                 /* Q30, [0, 1] */
        int64_t w;
        int n;
#if IVC_REF_DEGREE == 7
        const int32_t s3 = ivc_mul_q(s2, 30, lo, 30, 30, flags);
        const int64_t poly = 35 * one - 84 * (int64_t)lo + 70 * (int64_t)s2 - 20 * (int64_t)s3;  /* Q30, [8, 35] */
        const int pw = 4;                                                   /* h = s^4 bracket */
        const int32_t dv = ivc_mul_q(g2, 30, g, 30, 30, flags);            /* g^3 */
        const int32_t da = ivc_mul_q(g2, 30, (int32_t)(one - 2 * (int64_t)s), 30, 30, flags);
#else
        const int64_t poly = 6 * (int64_t)s2 - 15 * (int64_t)lo + 10 * one;  /* Q30, [4, 10] */
        const int pw = 3;                                                   /* h = s^3 bracket */
        const int32_t dv = g2;
        const int32_t da = ivc_mul_q(g, 30, (int32_t)(one - 2 * (int64_t)s), 30, 30, flags);
#endif
        w = ivc_rshr64(poly, pw);                                           /* bracket / 2^pw, Q30, < 2^31.2 */
        for (n = 0; n < pw; ++n) {
            w = ivc_rshr64(w * lo2, 30);                                     /* < 2^61.2 */
        }
        const int32_t h = (lo == s) ? (int32_t)w : (int32_t)(one - w);       /* w = h(lo) <= 2^29 */
        ap += ivc_mul_q(b->span, IVC_REF_Q_P, h, 30, IVC_REF_Q_P, flags);
        apd += ivc_mul_q(b->c_pd, IVC_REF_Q_CPD, dv, 30, IVC_REF_Q_PD, flags);
        apdd += ivc_mul_q(b->c_pdd, IVC_REF_Q_CPDD, da, 30, IVC_REF_Q_PDD, flags);
    }
    for (i = 0; i < IVC_REF_N_TERMS; ++i) {
        const ivc_ref_term_t *t = &ivc_ref_terms[i];
        const uint64_t phi = hk * t->inc;
        const uint64_t j = phi >> 48;
        if (j < (uint64_t)t->n_periods) {
            const uint32_t ang = (uint32_t)((phi >> 16) & UINT64_C(0xFFFFFFFF)) * t->mult;
            const int32_t c = ivc_cos_ba(ang);
            const int32_t sn = ivc_sin_ba(ang);
            apdd += ivc_mul_q(t->ta[j], t->qa, c, 30, IVC_REF_Q_PDD, flags);
            apd += ivc_mul_q(t->tv[j], t->qv, sn, 30, IVC_REF_Q_PD, flags);
            ap += ivc_narrow64((int64_t)t->tp[j] * (one - c), t->qp + 30 - IVC_REF_Q_P, flags); /* 1 - cos <= 2: int64 */
        }
    }
    *p = ivc_sat32(ap, flags);
    *pd = ivc_sat32(apd, flags);
    *pdd = ivc_sat32(apdd, flags);
}
