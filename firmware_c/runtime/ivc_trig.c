/* ivc_trig.c - see ivc_trig.h. */
#include "ivc_trig.h"

#define IVC_TRIG_FRAC (30 - IVC_TRIG_K)
#define IVC_QUARTER ((uint32_t)1u << 30)

/* sin(x * 2 pi / 2^32) for 0 <= x <= 2^30, Q30.  The table is monotone
 * non-decreasing (checked by a test), so the interpolation works on
 * non-negative unsigned values and the rounding shift is well defined. */
static int32_t ivc_sin_quarter(uint32_t x)
{
    const uint32_t i = x >> IVC_TRIG_FRAC;
    const uint32_t f = x & ((1u << IVC_TRIG_FRAC) - 1u);
    uint32_t y0;
    uint32_t dy;
    if (f == 0u) {
        return ivc_sin_table[i]; /* also covers x == 2^30 (i == 2^K) */
    }
    y0 = (uint32_t)ivc_sin_table[i];
    dy = (uint32_t)ivc_sin_table[i + 1u] - y0;
    return (int32_t)(y0 + (uint32_t)(((uint64_t)dy * f + ((uint64_t)1 << (IVC_TRIG_FRAC - 1))) >> IVC_TRIG_FRAC));
}

int32_t ivc_sin_ba(uint32_t angle)
{
    const uint32_t r = angle & (IVC_QUARTER - 1u);
    switch (angle >> 30) {
    case 0u:
        return ivc_sin_quarter(r);
    case 1u:
        return ivc_sin_quarter(IVC_QUARTER - r);
    case 2u:
        return -ivc_sin_quarter(r);
    default:
        return -ivc_sin_quarter(IVC_QUARTER - r);
    }
}

int32_t ivc_cos_ba(uint32_t angle)
{
    return ivc_sin_ba(angle + IVC_QUARTER);
}

uint32_t ivc_rad_to_ba(int32_t x, int fx)
{
    uint64_t p;
    if (fx < IVC_RAD_FX_MIN || fx > IVC_RAD_FX_MAX) {
        return 0u;
    }
    /* (uint64_t)(int64_t)x is x mod 2^64, so p is the low half of the exact product. */
    p = (uint64_t)(int64_t)x * ivc_rad_to_ba_k[fx - IVC_RAD_FX_MIN];
    return (uint32_t)((p + ((uint64_t)1 << 31)) >> 32);
}
