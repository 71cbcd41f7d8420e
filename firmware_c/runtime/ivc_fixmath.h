/*
 * ivc_fixmath.h - int32 fixed-point primitives of the invctl C runtime.
 *
 * Q-format convention
 * -------------------
 * A value v is stored as an int32_t x together with a compile-time integer
 * f ("fractional bits"):  v = x * 2^-f.  f may be any int (negative f means
 * the LSB is bigger than 1, f > 31 means |v| < 1/2).  Formats are not stored
 * at run time; the generator passes them as integer constants, so after
 * inlining every shift amount below is a compile-time constant.
 *
 * Rounding: every narrowing operation rounds half up (towards +infinity),
 *   result = floor(exact * 2^f_result + 1/2),
 * computed exactly (no double rounding inside one primitive).
 *
 * Saturation: a result outside [INT32_MIN, INT32_MAX] is clamped and the bit
 * IVC_FLAG_SAT is OR-ed into *flags; division by zero ORs IVC_FLAG_DIV0 and
 * IVC_FLAG_SAT and returns INT32_MAX / INT32_MIN / 0 by the sign of the
 * dividend.  flags must not be NULL; the caller clears it once per
 * controller step and reports it.
 *
 * Portability: C99, no floating point, no undefined or implementation-defined
 * behaviour: negative numbers are never shifted (signed <-> unsigned
 * conversions go through the value-preserving helpers below, scaling by
 * powers of two of negatives is done by multiplication or in offset unsigned
 * arithmetic), and all intermediate products are bounded so int64_t cannot
 * overflow.  The Python model codegen/fixedpoint/fxmodel.py replicates every
 * function bit for bit; tests/test_fx_primitives.py checks that.
 */
#ifndef IVC_FIXMATH_H
#define IVC_FIXMATH_H

#include <stdint.h>

#define IVC_FLAG_SAT ((uint32_t)1u)  /* some result was clamped */
#define IVC_FLAG_DIV0 ((uint32_t)2u) /* some division had a zero divisor */

/* uint64 -> int64 by two's complement value, without the
 * implementation-defined conversion of values > INT64_MAX. */
static inline int64_t ivc_u64_to_s64(uint64_t u)
{
    if (u <= (uint64_t)INT64_MAX) {
        return (int64_t)u;
    }
    return -(int64_t)(~u) - 1;
}

/* Clamp to int32, recording saturation. */
static inline int32_t ivc_sat32(int64_t v, uint32_t *flags)
{
    if (v > (int64_t)INT32_MAX) {
        *flags |= IVC_FLAG_SAT;
        return INT32_MAX;
    }
    if (v < (int64_t)INT32_MIN) {
        *flags |= IVC_FLAG_SAT;
        return INT32_MIN;
    }
    return (int32_t)v;
}

/* ivc_sat32 without branches (two min/max selects and a compare), for generated straight-line
 * code: a compiler's jump threading is quadratic in thousands of saturation branches. */
static inline int32_t ivc_sat32_acc(int64_t v, uint32_t *flags)
{
    const int64_t c = (v > (int64_t)INT32_MAX) ? (int64_t)INT32_MAX : v;
    const int64_t d = (c < (int64_t)INT32_MIN) ? (int64_t)INT32_MIN : c;
    *flags |= (uint32_t)(d != v) * IVC_FLAG_SAT;
    return (int32_t)d;
}

/* floor(p / 2^s + 1/2) for s >= 0, exact for every int64 p (s >= 64 gives
 * 0 because |p / 2^64| < 1/2).  Works on p + 2^63 in unsigned arithmetic so
 * no negative value is shifted. */
static inline int64_t ivc_rshr64(int64_t p, int s)
{
    uint64_t u;
    uint64_t q;
    if (s <= 0) {
        return p;
    }
    if (s >= 64) {
        return 0;
    }
    u = (uint64_t)p + ((uint64_t)1 << 63);
    q = u >> s;
    if ((u & (((uint64_t)1 << s) - 1u)) >= ((uint64_t)1 << (s - 1))) {
        q += 1u;
    }
    return ivc_u64_to_s64(q - ((uint64_t)1 << (63 - s)));
}

/* Saturating int32 of p * 2^-s: s > 0 rounds (half up), s < 0 multiplies
 * by 2^-s with saturation (by comparison, never by shifting a negative). */
static inline int32_t ivc_narrow64(int64_t p, int s, uint32_t *flags)
{
    int k;
    int64_t lim;
    if (s >= 0) {
        return ivc_sat32(ivc_rshr64(p, s), flags);
    }
    if (p == 0) {
        return 0;
    }
    k = (s < -32) ? 32 : -s;
    if (k >= 32) {
        *flags |= IVC_FLAG_SAT;
        return (p > 0) ? INT32_MAX : INT32_MIN;
    }
    lim = (int64_t)1 << (31 - k); /* |p| * 2^k fits in int32 iff -lim <= p < lim */
    if (p >= lim) {
        *flags |= IVC_FLAG_SAT;
        return INT32_MAX;
    }
    if (p < -lim) {
        *flags |= IVC_FLAG_SAT;
        return INT32_MIN;
    }
    return (int32_t)(p * ((int64_t)1 << k));
}

/* Rounding arithmetic right shift of x by s >= 0 (s < 0: saturating left). */
static inline int32_t ivc_shr_rnd(int32_t x, int s, uint32_t *flags)
{
    return ivc_narrow64((int64_t)x, s, flags);
}

/* Saturating arithmetic left shift of x by s >= 0 (s < 0: rounding right). */
static inline int32_t ivc_shl_sat(int32_t x, int s, uint32_t *flags)
{
    return ivc_narrow64((int64_t)x, (s < -64) ? 64 : -s, flags);
}

/* Convert x from Q fx to Q fr. */
static inline int32_t ivc_rescale_q(int32_t x, int fx, int fr, uint32_t *flags)
{
    return ivc_narrow64((int64_t)x, fx - fr, flags);
}

/* x * 2^sh as int64 for sh <= 31 (exact), sh < 0 rounds half up. */
static inline int64_t ivc_align64(int32_t x, int sh)
{
    if (sh >= 0) {
        return (int64_t)x * ((int64_t)1 << sh);
    }
    return ivc_rshr64((int64_t)x, -sh);
}

/* Common fractional bits for adding Q fa and Q fb in int64: the finer of the
 * two, but at most 31 bits finer than the coarser, so each aligned operand
 * is at most 2^62 in magnitude and the sum cannot overflow int64. */
static inline int ivc_common_frac(int fa, int fb)
{
    const int hi = (fa > fb) ? fa : fb;
    const int lo = (fa > fb) ? fb : fa;
    return (hi - lo > 31) ? lo + 31 : hi;
}

/* a (Q fa) + b (Q fb) -> Q fr, saturating. */
static inline int32_t ivc_add_q(int32_t a, int fa, int32_t b, int fb, int fr, uint32_t *flags)
{
    const int g = ivc_common_frac(fa, fb);
    return ivc_narrow64(ivc_align64(a, g - fa) + ivc_align64(b, g - fb), g - fr, flags);
}

/* a (Q fa) - b (Q fb) -> Q fr, saturating. */
static inline int32_t ivc_sub_q(int32_t a, int fa, int32_t b, int fb, int fr, uint32_t *flags)
{
    const int g = ivc_common_frac(fa, fb);
    return ivc_narrow64(ivc_align64(a, g - fa) - ivc_align64(b, g - fb), g - fr, flags);
}

/* Same-format saturating add/sub (Q f + Q f -> Q f). */
static inline int32_t ivc_add_sat(int32_t a, int32_t b, uint32_t *flags)
{
    return ivc_sat32((int64_t)a + (int64_t)b, flags);
}

static inline int32_t ivc_sub_sat(int32_t a, int32_t b, uint32_t *flags)
{
    return ivc_sat32((int64_t)a - (int64_t)b, flags);
}

/* -a (Q fa) -> Q fr, saturating (-INT32_MIN saturates when fr == fa). */
static inline int32_t ivc_neg_q(int32_t a, int fa, int fr, uint32_t *flags)
{
    return ivc_narrow64(-(int64_t)a, fa - fr, flags);
}

/* a (Q fa) * b (Q fb) -> Q fr: exact int64 product, one rounding. */
static inline int32_t ivc_mul_q(int32_t a, int fa, int32_t b, int fb, int fr, uint32_t *flags)
{
    return ivc_narrow64((int64_t)a * (int64_t)b, fa + fb - fr, flags);
}

/* |x| as uint64 without overflowing on INT32_MIN. */
static inline uint64_t ivc_abs_u64(int32_t x)
{
    return (x < 0) ? (uint64_t)0 - (uint64_t)(int64_t)x : (uint64_t)(int64_t)x;
}

/* a (Q fa) / b (Q fb) -> Q fr:  floor(a * 2^(fr+fb-fa) / b + 1/2), exact,
 * saturating.  Magnitudes are divided in uint64; the half-up tie rule on the
 * signed result means ties round away from zero for positive quotients and
 * towards zero for negative ones. */
static inline int32_t ivc_div_q(int32_t a, int fa, int32_t b, int fb, int fr, uint32_t *flags)
{
    const int s = fr + fb - fa;
    const int neg = (a < 0) != (b < 0);
    const uint64_t A = ivc_abs_u64(a);
    const uint64_t B = ivc_abs_u64(b);
    uint64_t q;
    uint64_t r;
    uint64_t d;
    if (b == 0) {
        *flags |= IVC_FLAG_DIV0 | IVC_FLAG_SAT;
        return (a > 0) ? INT32_MAX : ((a < 0) ? INT32_MIN : 0);
    }
    if (A == 0u) {
        return 0;
    }
    d = B;
    if (s >= 0 && s <= 32) {
        const uint64_t m = A << s; /* A <= 2^31 so m <= 2^63 */
        q = m / B;
        r = m % B;
    } else if (s > 32 && s <= 62) {
        /* Two-stage long division: A * 2^32 first, then the remaining
         * t = s - 32 bits on the remainder (r1 < 2^31, so r1 << t < 2^61). */
        const int t = s - 32;
        const uint64_t m1 = A << 32;
        const uint64_t q1 = m1 / B;
        const uint64_t m2 = (m1 % B) << t;
        if (q1 >= ((uint64_t)1 << (32 - t))) {
            q = (uint64_t)1 << 32; /* |quotient| >= 2^32: saturates below */
            r = 0u;
        } else {
            q = (q1 << t) + m2 / B;
            r = m2 % B;
        }
    } else if (s > 62) {
        q = (uint64_t)1 << 32; /* A >= 1, B <= 2^31: |quotient| >= 2^32 */
        r = 0u;
    } else {
        const int k = -s;
        if (k > 32) {
            return 0; /* |a / (b 2^k)| <= 2^31 / 2^33 < 1/2 */
        }
        d = B << k; /* B <= 2^31, k <= 32 */
        q = A / d;
        r = A % d;
    }
    /* r / d compared with 1/2 as r vs d - r, which cannot overflow. */
    if (neg ? (r > d - r) : (r >= d - r)) {
        q += 1u;
    }
    if (neg) {
        if (q > ((uint64_t)1 << 31)) {
            *flags |= IVC_FLAG_SAT;
            return INT32_MIN;
        }
        return (q == ((uint64_t)1 << 31)) ? INT32_MIN : -(int32_t)q;
    }
    if (q > (uint64_t)INT32_MAX) {
        *flags |= IVC_FLAG_SAT;
        return INT32_MAX;
    }
    return (int32_t)q;
}

/* The previous sample a one-tick backward difference needs, when `gap` >= 1 ticks passed since
 * `prev` was measured: now - round((now - prev) / gap), halves away from zero, saturated to int32.
 * The controller's lost-tick tolerance; codegen.ctrlgen.verify.prev_over_gap is its Python twin. */
static inline int32_t ivc_prev_over_gap(int32_t now, int32_t prev, uint32_t gap)
{
    const int64_t d = (int64_t)now - (int64_t)prev;
    const int64_t g = (int64_t)gap;
    const int64_t q = (d >= 0) ? (d + g / 2) / g : -((-d + g / 2) / g);
    const int64_t r = (int64_t)now - q;
    return (r > INT32_MAX) ? INT32_MAX : (r < INT32_MIN) ? INT32_MIN : (int32_t)r;
}

/* One tick of FAULT's ramp: from `from` toward `to` by at most `max_step` (>= 1), so the safe
 * torque is reached without a jump.  codegen.ctrlgen.verify.step_toward is its Python twin. */
static inline int32_t ivc_step_toward(int32_t from, int32_t to, int32_t max_step)
{
    const int64_t d = (int64_t)to - (int64_t)from;
    if (d > (int64_t)max_step) {
        return (int32_t)((int64_t)from + max_step);
    }
    if (d < -(int64_t)max_step) {
        return (int32_t)((int64_t)from - max_step);
    }
    return to;
}

/* Which torque limit a command breaks: 0 none, 1 |u| > lim, 2 a step |u - u_prev| > max_step
 * (only when have_prev).  codegen.ctrlgen.verify.torque_check is its Python twin. */
static inline int ivc_torque_check(int32_t u, int32_t u_prev, int have_prev, int32_t lim, int32_t max_step)
{
    const int64_t d = (int64_t)u - (int64_t)u_prev;
    if ((int64_t)u > (int64_t)lim || (int64_t)u < -(int64_t)lim) {
        return 1;
    }
    if (have_prev && (d > (int64_t)max_step || d < -(int64_t)max_step)) {
        return 2;
    }
    return 0;
}

#endif /* IVC_FIXMATH_H */
