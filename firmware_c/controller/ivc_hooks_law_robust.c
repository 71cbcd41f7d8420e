/* Verification hook of the robust law (host only, not part of the firmware build): the law on a batch
 * of arbitrary inputs.  Static C; invctl generate copies it into c/ as ivc_hooks_law.c. */
#include "ivc_internal.h"
#include "ivc_hooks.h"

void ivc_hook_law_batch(const int32_t *x, int32_t *u, uint32_t *flags, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        const int32_t *r = x + (long)i * 12;  /* enc[2], enc_prev[2], z[5], p, pd, pdd */
        flags[i] = 0u;                        /* u: u0, u1, z0_next .. z4_next per row */
        ivc_law_eval(r, r + 2, r + 4, r[9], r[10], r[11], u + 7L * i, u + 7L * i + 2, &flags[i]);
    }
}
