/* The robust structure (control.structure = "robust"): a joint PID servo on the encoders around the
 * law's feedforward.  Static C; invctl generate copies it into c/ as ivc_ctrl.c.  The state machine
 * and its checks are the supervisor's (ivc_supervisor.h); this file adds the encoder sensors, their
 * plausibility (IMPLAUSIBLE: counts more than IVC_PLAUS_OFF off the path or moving more than
 * IVC_PLAUS_STEP per tick), the law's states and a bumpless ENABLE where the arm is.
 *
 * Every step outside FAULT evaluates the sampled law: MOVE tick k with the reference at the middle
 * of the tick, (k + 1/2) / IVC_RATE_HZ, the encoder counts of this and the previous step (kept in
 * c->enc_prev) and the law's states c->z (integrators and payload estimate), which take the law's
 * z_next unless the command was refused.  init starts them at IVC_Z_START_0/1/2 (bumpless hold, the
 * model's payload); ENABLE keeps them.  FAULT's torque is the hold torque of the ivc_poses entry
 * nearest to the last measured pose.  ivc_ctrl_enable holds where the arm is (ivc_poses; bumpless),
 * and a START held at the end runs the move back, so a sequence of moves is possible. */
#include "ivc_supervisor.h"
#include "ivc_fixmath.h"

static int64_t ivc_abs64(int64_t x)
{
    return (x < 0) ? -x : x;
}

/* L1 distance of two encoder-count pairs */
static int64_t ivc_counts_l1(const int32_t *enc, const int32_t *ref)
{
    return ivc_abs64((int64_t)enc[0] - ref[0]) + ivc_abs64((int64_t)enc[1] - ref[1]);
}

/* the ivc_poses entry nearest to encoder counts enc (L1 distance in counts) */
static int ivc_pose_nearest(const int32_t *enc)
{
    int i;
    int best = 0;
    int64_t dbest = INT64_MAX;
    for (i = 0; i < IVC_POSE_N; ++i) {
        const int64_t d = ivc_counts_l1(enc, ivc_poses[i].enc);
        if (d < dbest) {
            dbest = d;
            best = i;
        }
    }
    return best;
}

static int ivc_pose_within(const int32_t *enc, const int32_t *ref, const int32_t *tol)
{
    return ivc_abs64((int64_t)enc[0] - ref[0]) <= tol[0] && ivc_abs64((int64_t)enc[1] - ref[1]) <= tol[1];
}

/* path coordinate (Q IVC_REF_Q_P) of the pose enc: an end when within tol of it, else the
 * projection on the table segment next to the nearest entry; 1 when farther than tol off that
 * segment (int64 bounds: generate checks each segment's counts and p step) */
static int ivc_pose_locate(const int32_t *enc, const int32_t *tol, int32_t *p)
{
    const int i = ivc_pose_nearest(enc);
    const ivc_pose_t *a;
    const ivc_pose_t *b;
    int64_t num = 0;
    int64_t den = 0;
    int64_t off[2];
    int j;
    if ((i == 0 || i == IVC_POSE_N - 1) && ivc_pose_within(enc, ivc_poses[i].enc, tol)) {
        *p = ivc_poses[i].p;
        return 0;
    }
    if (i == 0) {
        a = &ivc_poses[0];
    } else if (i == IVC_POSE_N - 1) {
        a = &ivc_poses[i - 1];
    } else {
        /* the neighbour nearer to the pose closes the segment */
        a = (ivc_counts_l1(enc, ivc_poses[i - 1].enc) <= ivc_counts_l1(enc, ivc_poses[i + 1].enc)) ? &ivc_poses[i - 1]
                                                                                                : &ivc_poses[i];
    }
    b = a + 1;
    /* the projection in counts / IVC_POSE_DIV (division toward zero) keeps int64 for fine encoders */
    for (j = 0; j < 2; ++j) {
        const int64_t d = ((int64_t)b->enc[j] - a->enc[j]) / IVC_POSE_DIV;
        num += (((int64_t)enc[j] - a->enc[j]) / IVC_POSE_DIV) * d;
        den += d * d;
    }
    num = (num < 0) ? 0 : ((num > den) ? den : num);
    for (j = 0; j < 2; ++j) {
        const int64_t d = (int64_t)b->enc[j] - a->enc[j];
        off[j] = (int64_t)enc[j] - a->enc[j] - (d * num) / den;
    }
    if (ivc_abs64(off[0]) > tol[0] || ivc_abs64(off[1]) > tol[1]) {
        return 1;
    }
    *p = a->p + (int32_t)(((int64_t)(b->p - a->p) * num) / den);
    return 0;
}

static const int32_t ivc_pose_tol[2] = { IVC_POSE_TOL_0, IVC_POSE_TOL_1 };
static const int32_t ivc_plaus_off[2] = { IVC_PLAUS_OFF_0, IVC_PLAUS_OFF_1 };

/* plausibility of a measurement: off the path by more than the law's envelope margin, or moved
 * more than IVC_PLAUS_STEP counts per tick since the previous one (over gap ticks) */
static int ivc_implausible(const ivc_ctrl_t *c, const int32_t *enc, uint32_t gap)
{
    static const int64_t step[2] = { IVC_PLAUS_STEP_0, IVC_PLAUS_STEP_1 };
    int32_t p;
    int j;
    if (ivc_pose_locate(enc, ivc_plaus_off, &p) != 0) {
        return 1;
    }
    for (j = 0; j < 2 && c->have_prev; ++j) {
        if (ivc_abs64((int64_t)enc[j] - c->enc_prev[j]) > step[j] * (int64_t)((gap > 0u) ? gap : 1u)) {
            return 1;
        }
    }
    return 0;
}

void ivc_enter_fault(ivc_ctrl_t *c, uint8_t reason)
{
    /* hold torque of the pose last measured (none yet: the held point's end) */
    const int i = c->have_prev ? ivc_pose_nearest(c->enc_prev) : ((c->p_hold > IVC_REF_SPAN / 2) ? IVC_POSE_N - 1 : 0);
    c->state = IVC_STATE_FAULT;
    c->fault_reason = reason;
    c->safe_u[0] = ivc_poses[i].u_hold[0];
    c->safe_u[1] = ivc_poses[i].u_hold[1];
    c->bumpless = 0u;
}

void ivc_ctrl_init(ivc_ctrl_t *c)
{
    int i;
    ivc_sup_init(c);
    for (i = 0; i < IVC_N_JOINTS; ++i) {
        c->enc_prev[i] = 0;
    }
    c->z[0] = IVC_Z_START_0;
    c->z[1] = IVC_Z_START_1;
    c->z[2] = IVC_Z_START_2;
    c->z[3] = 0;            /* the integrators' remainders: none yet */
    c->z[4] = 0;
    c->bumpless = 0u;
    c->have_prev = 0u;
    c->u_bump[0] = 0;
    c->u_bump[1] = 0;
}

int ivc_ctrl_start(ivc_ctrl_t *c)
{
    if (c->state != IVC_STATE_IDLE && c->state != IVC_STATE_HOLD) {
        return 1;
    }
    if (c->p_hold != 0 && c->p_hold != IVC_REF_SPAN) {
        return 2;
    }
    c->dir = (c->p_hold == IVC_REF_SPAN) ? 1u : 0u;
    c->state = IVC_STATE_MOVE;
    c->k = 0u;
    return 0;
}

int ivc_ctrl_enable(ivc_ctrl_t *c)
{
    int32_t p = 0;
    if (c->state != IVC_STATE_FAULT) {
        return 1;
    }
    if (!c->have_prev) {
        return 2;
    }
    if (ivc_pose_locate(c->enc_prev, ivc_pose_tol, &p) != 0) {
        return 3;
    }
    c->p_hold = p;
    c->state = (p == IVC_REF_SPAN) ? IVC_STATE_HOLD : IVC_STATE_IDLE;
    /* z keeps what the integrators and the payload estimate learned before the fault (FAULT does not
     * run the law): reset, a mismatched payload was re-learned only slowly after the move back */
    c->bumpless = c->have_u;
    c->fault_reason = IVC_FAULT_NONE;
    c->have_tick = 0u;
    c->k = 0u;
    return 0;
}

static int ivc_bad_sensor(const ivc_sensors_t *s)
{
    int i;
    for (i = 0; i < IVC_N_JOINTS; ++i) {
        if (s->enc[i] == INT32_MIN || s->enc[i] == INT32_MAX) {
            return 1;
        }
    }
    return 0;
}

void ivc_ctrl_step(ivc_ctrl_t *c, const ivc_sensors_t *s, ivc_command_t *out)
{
    uint32_t flags = 0u;
    int32_t u[2] = { 0, 0 };
    int i;
    const uint32_t gap = ivc_sup_gap(c, s->tick);
    uint32_t vgap;
    int32_t z_next[IVC_N_Z];
    int32_t bump_next[IVC_N_JOINTS];
    /* previous step's encoder counts as one tick back (over a gap: scaled); none yet: enc itself */
    int32_t enc_prev[IVC_N_JOINTS];
    /* after ENABLE the watchdog restarts (have_tick = 0) but FAULT's encoder counts still give the
     * velocity, so the bumpless step takes the arm's motion too: the gap since FAULT's last step */
    vgap = c->have_tick ? gap : s->tick - c->last_tick;
    if (c->state != IVC_STATE_FAULT) {
        if (ivc_sup_watchdog_miss(gap)) {
            ivc_enter_fault(c, IVC_FAULT_WATCHDOG);
        } else if (ivc_bad_sensor(s)) {
            ivc_enter_fault(c, IVC_FAULT_BAD_INPUT);
        } else if (ivc_implausible(c, s->enc, vgap)) {
            ivc_enter_fault(c, IVC_FAULT_IMPLAUSIBLE);
        }
    }
    for (i = 0; i < IVC_N_JOINTS; ++i) {
        enc_prev[i] = c->have_prev ? ivc_prev_over_gap(s->enc[i], c->enc_prev[i], (vgap > 0u) ? vgap : 1u) : s->enc[i];
    }
    ivc_sup_advance(c, gap, s->tick);
    if (c->state != IVC_STATE_FAULT) {
        int32_t p;
        int32_t pd;
        int32_t pdd;
        ivc_sup_reference(c, &p, &pd, &pdd, &flags);
        ivc_law_eval(s->enc, enc_prev, c->z, p, pd, pdd, u, z_next, &flags);
        /* bumpless ENABLE: the first step sends FAULT's last torque; the difference to the law, an
         * offset, then decays by 2^-IVC_BUMP_SHIFT per tick (about the servo's time constant) */
        for (i = 0; i < IVC_N_JOINTS; ++i) {
            if (c->bumpless) {
                c->u_bump[i] = ivc_sub_sat(c->u_last[i], u[i], &flags);
            }
            u[i] = ivc_add_sat(u[i], c->u_bump[i], &flags);
            bump_next[i] = ivc_sub_sat(c->u_bump[i], ivc_shr_rnd(c->u_bump[i], IVC_BUMP_SHIFT, &flags), &flags);
            if (bump_next[i] > -(1 << IVC_BUMP_SHIFT) && bump_next[i] < (1 << IVC_BUMP_SHIFT)) {
                bump_next[i] = 0;   /* where the rounded decay would stop: below 2^IVC_BUMP_SHIFT LSB */
            }
        }
        if (ivc_sup_accept(c, u, p, flags) == IVC_FAULT_NONE) {
            for (i = 0; i < IVC_N_Z; ++i) {
                c->z[i] = z_next[i];
            }
            for (i = 0; i < IVC_N_JOINTS; ++i) {
                c->u_bump[i] = bump_next[i];
            }
            c->bumpless = 0u;
        }
    }
    for (i = 0; i < IVC_N_JOINTS; ++i) {
        c->enc_prev[i] = s->enc[i];
    }
    c->have_prev = 1u;
    ivc_sup_finish(c, u, flags, out);
}
