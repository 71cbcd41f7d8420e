/* Verification hooks (host only, not part of the firmware build): the reference generator on a
 * batch of ticks, and one control step of many independent controllers.  Static C; invctl
 * generate copies it into c/. */
#include "ivc_internal.h"
#include "ivc_hooks.h"

void ivc_hook_ref_batch(const uint32_t *k, int32_t *out, uint32_t *flags, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        flags[i] = 0u;
        ivc_ref_eval(k[i], out + 3L * i, out + 3L * i + 1, out + 3L * i + 2, &flags[i]);
    }
}

/* ivc_ctrl_step of n controllers on their own sensors: verify's closed loop steps one controller
 * per plant of its mismatch grid each tick, and one call instead of n keeps that loop's
 * per-tick overhead off the plants' count.  The same function, so the same commands. */
void ivc_hook_step_many(ivc_ctrl_t *c, const ivc_sensors_t *s, ivc_command_t *out, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        ivc_ctrl_step(&c[i], &s[i], &out[i]);
    }
}
