/*
 * Closed-loop simulation kernel: fixed-step RK4 of the flexible arm under the
 * input-output linearizing law of eq. (28) with an output-space PD term, or under the robust
 * structure's joint servo (feedforward + joint PID, sampled).
 *
 * Hand-written; it calls the model functions generated from sympy (ivm_*).
 * Double precision: this is the plant and float reference, not the embedded controller.
 * Trajectories of a batch are independent, so they run in parallel (OpenMP), and, where the
 * torque is held over each step, in groups of IVM_LANES on vector lanes (simulate_lanes).  Two
 * shortcuts for the design's batches: references summed here from shared harmonic shapes
 * (ref_at), and runs forked from a base run where they start to differ (ivm_sim_t.fork_*).
 * Each gives the plain path's numbers to the bit (tests/test_kernel_batch.py).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#include "ivm_model.h"
#include "closed_loop.h"

#define N IVM_N
#define NS (2 * IVM_N)
#if IVM_N > IVM_STRAIN_MAXN
#error "more coordinates than the joint block's strain rows hold (IVM_STRAIN_MAXN)"
#endif

/* Cholesky solve of the SPD system A X = R (A n x n, R n x m, in place). Returns 0 if not SPD. */
static int chol_solve(double *A, double *R, int n, int m)
{
    for (int j = 0; j < n; ++j) {
        double d = A[j * n + j];
        for (int k = 0; k < j; ++k) d -= A[j * n + k] * A[j * n + k];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        A[j * n + j] = d;
        for (int i = j + 1; i < n; ++i) {
            double s = A[i * n + j];
            for (int k = 0; k < j; ++k) s -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = s / d;
        }
    }
    for (int c = 0; c < m; ++c) {
        for (int i = 0; i < n; ++i) {
            double s = R[i * m + c];
            for (int k = 0; k < i; ++k) s -= A[i * n + k] * R[k * m + c];
            R[i * m + c] = s / A[i * n + i];
        }
        for (int i = n - 1; i >= 0; --i) {
            double s = R[i * m + c];
            for (int k = i + 1; k < n; ++k) s -= A[k * n + i] * R[k * m + c];
            R[i * m + c] = s / A[i * n + i];
        }
    }
    return 1;
}

/* Polar path P(p) = r(p) e(th(p)), r = path[0] + path[1] p, th = path[2] + path[3] p. */
static void path_eval(const double *path, double p, double *P, double *dP, double *ddP)
{
    const double r = path[0] + path[1] * p, rb = path[1];
    const double th = path[2] + path[3] * p, tb = path[3];
    const double c = cos(th), s = sin(th);
    P[0] = r * c; P[1] = r * s;
    dP[0] = rb * c - r * tb * s; dP[1] = rb * s + r * tb * c;
    ddP[0] = -2.0 * rb * tb * s - r * tb * tb * c;
    ddP[1] = 2.0 * rb * tb * c - r * tb * tb * s;
}

static int law_impl(const double *q, const double *qd, const double *pc, const double *path,
                    const double *ref, const double *gains, double *u, double *qdd)
{
    double M[N * N], R[N * 3], F[N], y[2], J[2 * N], dJ[2];
    double P[2], dP[2], ddP[2];
    ivm_mass_forces(q, qd, pc, M, F);
    ivm_output(q, pc, y, J);
    ivm_output_dJ(q, qd, pc, dJ);
    path_eval(path, ref[0], P, dP, ddP);
    double a[2];
    for (int i = 0; i < 2; ++i) {
        double ydot = 0.0;
        for (int k = 0; k < N; ++k) ydot += J[i * N + k] * qd[k];
        const double yd_dot = dP[i] * ref[1];
        const double yd_ddot = dP[i] * ref[2] + ddP[i] * ref[1] * ref[1];
        a[i] = yd_ddot + gains[1] * (yd_dot - ydot) + gains[0] * (P[i] - y[i]);
    }
    /* columns: B(:,0), B(:,1), F ; B of eq. (20) */
    for (int i = 0; i < N; ++i) {
        R[i * 3 + 0] = (i == 0) ? 1.0 : 0.0;
        R[i * 3 + 1] = (i == 0) ? -1.0 : (i == 1 ? 1.0 : 0.0);
        R[i * 3 + 2] = F[i];
    }
    if (!chol_solve(M, R, N, 3)) return 0;
    double A[4], b[2];
    for (int i = 0; i < 2; ++i) {
        double s0 = 0.0, s1 = 0.0, sf = 0.0;
        for (int k = 0; k < N; ++k) {
            s0 += J[i * N + k] * R[k * 3 + 0];
            s1 += J[i * N + k] * R[k * 3 + 1];
            sf += J[i * N + k] * R[k * 3 + 2];
        }
        A[i * 2 + 0] = s0; A[i * 2 + 1] = s1;
        b[i] = a[i] - sf - dJ[i];
    }
    const double det = A[0] * A[3] - A[1] * A[2];
    if (!(fabs(det) > 0.0)) return 0;
    u[0] = (A[3] * b[0] - A[1] * b[1]) / det;
    u[1] = (-A[2] * b[0] + A[0] * b[1]) / det;
    if (qdd)  /* plant == model: qdd = M^-1 (F + B u) from the same factorization */
        for (int i = 0; i < N; ++i) qdd[i] = R[i * 3 + 2] + R[i * 3 + 0] * u[0] + R[i * 3 + 1] * u[1];
    return 1;
}

int ivm_law(const double *q, const double *qd, const double *pc, const double *path,
            const double *ref, const double *gains, double *u)
{
    return law_impl(q, qd, pc, path, ref, gains, u, 0);
}

int ivm_accel(const double *q, const double *qd, const double *pp, const double *u, double *qdd)
{
    double M[N * N], F[N];
    ivm_mass_forces(q, qd, pp, M, F);
    F[0] += u[0] - u[1];
    F[1] += u[1];
    if (!chol_solve(M, F, N, 1)) return 0;
    memcpy(qdd, F, sizeof F);
    return 1;
}

/* Robust structure, feedforward: the linearizing law of the locked-mode model (modal coordinates
 * and rates held at zero) at the joint reference.  The reference polynomials give the *joint*
 * angles th = (phi1, phi2 - phi1), the coordinates each motor and its encoder see (collocated);
 * phi = (th1, th1 + th2).  B_a u = M_aa phidd - F_a.  Returns th and thd of the reference. */
/* The joint reference th(p) of the servo block's polynomials and its first two time derivatives
 * at the parameter reference (p, pdot, pddot) */
static void joint_reference(const double *jc, const double *ref, double *th, double *thd, double *thdd)
{
    const double p = ref[0], pd = ref[1], pdd = ref[2];
    for (int j = 0; j < 2; ++j) {
        const double *c = jc + 12 + j * (IVM_JC_DEG + 1);
        double f = 0.0, d1 = 0.0, d2 = 0.0;
        for (int k = IVM_JC_DEG; k >= 0; --k) {     /* Horner for the value and both derivatives */
            d2 = d2 * p + 2.0 * d1;
            d1 = d1 * p + f;
            f = f * p + c[k];
        }
        th[j] = f;
        thd[j] = d1 * pd;
        thdd[j] = d2 * pd * pd + d1 * pdd;
    }
}

int ivm_joint_ff(const double *jc, const double *pc, const double *ref, double *u, double *th, double *thd)
{
    double q[N], qd[N], M[N * N], F[N], thdd[2];
    for (int i = 0; i < N; ++i) { q[i] = 0.0; qd[i] = 0.0; }
    joint_reference(jc, ref, th, thd, thdd);
    q[0] = th[0]; q[1] = th[0] + th[1];
    qd[0] = thd[0]; qd[1] = thd[0] + thd[1];
    const double a0 = thdd[0], a1 = thdd[0] + thdd[1];
    ivm_mass_forces(q, qd, pc, M, F);
    const double r0 = M[0] * a0 + M[1] * a1 - F[0];
    const double r1 = M[N] * a0 + M[N + 1] * a1 - F[1];
    u[1] = r1;                 /* B_a = [[1, -1], [0, 1]] */
    u[0] = r0 + r1;
    return isfinite(u[0]) && isfinite(u[1]);
}

/* Robust structure, one control tick: joint encoders (rounded to the LSB), velocity by backward
 * difference, joint angle predicted to mid-tick, PID about the joint reference at mid-tick,
 * integrator clamped (anti-windup), then the payload transfer: the integrator's component along
 * the payload regressor Y = du_ff/dm_p moves into the payload estimate m (the torque of this
 * tick is unchanged), so that part of the held torque follows the pose as the arm moves instead
 * of lagging behind it as a constant integrator would. */
typedef struct {
    double th_prev[2];
    double s_prev[2];           /* strain gauges at the previous tick */
    double z[2];
    double m;                   /* payload mass estimate, relative to the model's [kg] */
    int started;
    uint64_t rng;               /* strain noise (splitmix64), seeded from jc[35] */
} joint_state_t;

static double uniform01(uint64_t *st)
{
    uint64_t z = (*st += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    z ^= z >> 31;
    return ((double)(z >> 11) + 0.5) * (1.0 / 9007199254740992.0);   /* (0, 1) */
}

/* root strain of each gauge: exact, plus Gaussian noise (Box-Muller), rounded to the LSB */
static void strain_measure(const double *jc, const double *x, uint64_t *rng, double *s)
{
    const double lsb = jc[33], sigma = jc[34];
    for (int j = 0; j < 2; ++j) {
        const double *row = jc + 36 + j * IVM_STRAIN_MAXN;
        double v = 0.0;
        for (int i = 0; i < N; ++i) v += row[i] * x[i];
        if (sigma > 0.0) {
            const double u1 = uniform01(rng), u2 = uniform01(rng);
            v += sigma * sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
        }
        s[j] = (lsb > 0.0) ? lsb * floor(v / lsb + 0.5) : v;
    }
}

/* The joint feedforward of a tick (u_ff, the joint reference th, thd) and, with the payload
 * transfer on (jc[28] > 0), its payload regressor Y = du_ff/dm_p: u_ff is affine in the payload
 * mass, so one more evaluation at m_p + 1 gives Y exactly. */
static int joint_ff_tick(const double *jc, const double *pc, const double *rm, double *uff, double *thr,
                         double *thdr, double *Y)
{
    if (!ivm_joint_ff(jc, pc, rm, uff, thr, thdr)) return 0;
    Y[0] = Y[1] = 0.0;
    if (jc[28] > 0.0) {
        double pc1[IVM_NP], u1[2], th1[2], thd1[2];
        memcpy(pc1, pc, sizeof pc1);
        pc1[(int)jc[30]] += 1.0;
        if (!ivm_joint_ff(jc, pc1, rm, u1, th1, thd1)) return 0;
        Y[0] = u1[0] - uff[0];
        Y[1] = u1[1] - uff[1];
    }
    return 1;
}

/* The rest of the tick, given its feedforward: sensing, PID, payload transfer. */
static int joint_pid(const double *jc, const double *x, double rate, joint_state_t *js, const double *uff,
                     const double *thr, const double *thdr, const double *Y, double *u)
{
    double thm[2], v[2], sd[2] = {0.0, 0.0};
    const double lsb = jc[10];
    const double th[2] = {x[0], x[1] - x[0]};
    const int strain = (jc[31] != 0.0 || jc[32] != 0.0);
    for (int j = 0; j < 2; ++j) {
        const double meas = (lsb > 0.0) ? lsb * floor(th[j] / lsb + 0.5) : th[j];
        if (!js->started) js->th_prev[j] = meas;
        v[j] = (meas - js->th_prev[j]) * rate;
        thm[j] = meas + 0.5 * v[j] / rate;
        js->th_prev[j] = meas;
    }
    if (strain) {
        double s[2];
        strain_measure(jc, x, &js->rng, s);
        for (int j = 0; j < 2; ++j) {
            if (!js->started) js->s_prev[j] = s[j];
            sd[j] = (s[j] - js->s_prev[j]) * rate;      /* backward-difference strain rate */
            js->s_prev[j] = s[j];
        }
    }
    js->started = 1;
    for (int j = 0; j < 2; ++j) {
        const double e = thr[j] - thm[j], ev = thdr[j] - v[j];
        double z = js->z[j] + jc[4 + j] / rate * e;
        const double zmax = jc[6 + j];
        if (z > zmax) z = zmax;
        if (z < -zmax) z = -zmax;
        js->z[j] = z;
        u[j] = uff[j] + jc[j] * e + jc[2 + j] * ev + z + jc[31 + j] * sd[j];
    }
    if (jc[28] > 0.0) {
        for (int j = 0; j < 2; ++j) u[j] += js->m * Y[j];
        double m = js->m + jc[28] * (Y[0] * js->z[0] + Y[1] * js->z[1]);
        if (m > jc[29]) m = jc[29];
        if (m < -jc[29]) m = -jc[29];
        for (int j = 0; j < 2; ++j) js->z[j] -= (m - js->m) * Y[j];
        js->m = m;
    }
    return isfinite(u[0]) && isfinite(u[1]);
}

static int joint_law(const double *jc, const double *pc, const double *x, const double *rm, double rate,
                     joint_state_t *js, double *u)
{
    double uff[2], thr[2], thdr[2], Y[2];
    /* the feedforward reads no measurement, so computing it first changes no number */
    if (!joint_ff_tick(jc, pc, rm, uff, thr, thdr, Y)) return 0;
    return joint_pid(jc, x, rate, js, uff, thr, thdr, Y, u);
}

/* derivative of the closed-loop state; u_out receives the torque used */
static int rhs(const double *x, const double *pp, const double *pc, const double *path,
               const double *ref, const double *gains, int mode, const double *u_fixed,
               double *dx, double *u_out)
{
    double u[2] = {0.0, 0.0};
    if (mode == IVM_MODE_LAW && memcmp(pp, pc, IVM_NP * sizeof(double)) == 0) {
        if (!law_impl(x, x + N, pc, path, ref, gains, u, dx + N)) return 0;
        memcpy(dx, x + N, N * sizeof(double));
        if (u_out) { u_out[0] = u[0]; u_out[1] = u[1]; }
        return 1;
    }
    if (mode == IVM_MODE_LAW) {
        if (!ivm_law(x, x + N, pc, path, ref, gains, u)) return 0;
    } else if (mode == IVM_MODE_FIXED_U) {
        u[0] = u_fixed[0]; u[1] = u_fixed[1];
    }
    memcpy(dx, x + N, N * sizeof(double));
    if (!ivm_accel(x, x + N, pp, u, dx + N)) return 0;
    if (u_out) { u_out[0] = u[0]; u_out[1] = u[1]; }
    return 1;
}

/* The servo's state at rest from its block: integrator start values, noise seed, and the command
 * delay in ticks (0: the block's delay is out of range). */
static int servo_start(const double *jc, joint_state_t *js, int *delay)
{
    js->z[0] = jc[8]; js->z[1] = jc[9];
    js->started = 0;
    js->rng = (uint64_t)jc[35];
    *delay = (int)jc[11];
    return *delay >= 0 && *delay <= IVM_MAX_DELAY;
}

/* The command computed at `tick` reaches the plant `delay` ticks later (FIFO); before the first
 * command arrives the plant holds the first one (the controller was holding at rest). */
static void delay_command(double (*fifo)[2], int delay, int tick, const double *un, double *u_hold)
{
    const int d1 = delay + 1;
    if (tick == 0)
        for (int d = 0; d < d1; ++d) { fifo[d][0] = un[0]; fifo[d][1] = un[1]; }
    fifo[(tick + delay) % d1][0] = un[0];
    fifo[(tick + delay) % d1][1] = un[1];
    u_hold[0] = fifo[tick % d1][0];
    u_hold[1] = fifo[tick % d1][1];
}

/* The reference (p, pdot, pddot) of trajectory b at point pt (0: step k's start, right limit;
 * 1: middle; 2: end, left limit).  Without harmonic terms, `row` (its row of s->ref) holds it.
 * With them, `row` holds the quintic (or shaped) part and the harmonics are summed here from
 * their unit-amplitude shapes, in the order and with the operations of Reference.eval
 * (codegen/motion/trajectory.py), so the numbers are the ones a full row would hold. */
static void ref_at(const ivm_sim_t *s, int b, const double *row, int k, int pt, double *r)
{
    const double *a = row + (size_t)k * 9 + (size_t)pt * 3;
    if (!s->harm_terms) { r[0] = a[0]; r[1] = a[1]; r[2] = a[2]; return; }
    const int *tm = s->harm_terms + (size_t)b * IVM_HT;
    double d0 = 0.0, d1 = 0.0, d2 = 0.0;
    for (int h = 0; h < tm[0]; ++h) {
        const int sh = tm[1 + 2 * h], off = tm[2 + 2 * h];
        const size_t i = ((size_t)sh * (size_t)s->n_steps + (size_t)k) * 3 + (size_t)pt;
        const int j = s->harm_period[i];
        const double A = (j >= 0) ? s->harm_amp[off + j] : 0.0;
        const double *us = s->harm_shape + i * 3;
        const double div = s->harm_divisor[sh];
        d0 += A * us[0];
        d1 += (div != 0.0) ? A * us[1] / div : A * us[1];
        d2 += A * us[2];
    }
    r[0] = a[0] + d0; r[1] = a[1] + d1; r[2] = a[2] + d2;
}

/* the reference at step kk's start; past the last step, the last step's end */
static void ref_step(const ivm_sim_t *s, int b, const double *row, int kk, double *r)
{
    if (kk < s->n_steps) ref_at(s, b, row, kk, 0, r);
    else ref_at(s, b, row, s->n_steps - 1, 2, r);
}

/* The reference at the middle of the control tick that starts at step k: step k + cs/2's start
 * (cs even) or step k + cs/2's middle (cs odd: one RK4 step per tick, the robust design's
 * sensitivity runs); past the last step, the last step's end */
static void ref_mid_tick(const ivm_sim_t *s, int b, const double *row, int k, double *r)
{
    const int cs = s->ctrl_substeps, kk = k + cs / 2;
    if (cs % 2 == 0 || kk >= s->n_steps) ref_step(s, b, row, kk, r);
    else ref_at(s, b, row, kk, 1, r);
}

/* Sampled controller: the law evaluated once per control tick of `cs` steps and held (ZOH).
 * The torque held over [t_k, t_k + T) is the law at the state predicted to the middle of the
 * tick, q + T/2 qd and qd + T/2 qdd with qdd the backward difference of the measured
 * velocities, and the reference there: to first order the tick's average, so the half-tick
 * lag of a plain sample-and-hold does not become a tracking error. */
static int sampled_law(const ivm_sim_t *s, const double *x, const double *qd_prev, const double *pc,
                       const double *path, const double *rm, const double *gains, double *u)
{
    const int cs = s->ctrl_substeps;
    const double T = cs * s->dt, half = 0.5 * T;
    double qm[NS];
    for (int i = 0; i < N; ++i) {
        qm[i] = x[i] + half * x[N + i];
        qm[N + i] = x[N + i] + 0.5 * (x[N + i] - qd_prev[i]);   /* + T/2 * (qd - qd_prev) / T */
    }
    return ivm_law(qm, qm + N, pc, path, rm, gains, u);
}

static int simulate_one(const ivm_sim_t *s, int b)
{
    double x[NS], k1[NS], k2[NS], k3[NS], k4[NS], xt[NS], u[2], u_hold[2] = {0.0, 0.0}, qd_prev[N];
    const double *pp = s->plant_params + (size_t)b * IVM_NP;
    const double *pc = s->ctrl_params + (size_t)b * IVM_NP;
    const double *path = s->path + (size_t)b * 4;
    const double *gains = s->gains + (size_t)b * 2;
    const double *ref = s->ref + (size_t)(s->ref_index ? s->ref_index[b] : b) * (size_t)s->n_steps * 9;
    const double *uf = s->u_fixed ? s->u_fixed + (size_t)b * 2 : 0;
    const double *jc = s->joint ? s->joint + (size_t)b * IVM_JC : 0;
    const int joint = (s->mode == IVM_MODE_JOINT);
    joint_state_t js = {{0.0, 0.0}, {0.0, 0.0}, {0.0, 0.0}, 0.0, 0, 0};
    double fifo[IVM_MAX_DELAY + 1][2];
    int delay = 0;
    double *out = s->out + (size_t)b * (size_t)s->n_rec * (NS + 2);
    const double h = s->dt;
    const int sampled = ((s->mode == IVM_MODE_LAW || joint) && s->ctrl_substeps > 0);
    const int mode = sampled ? IVM_MODE_FIXED_U : s->mode;
    if (joint && (!jc || !sampled)) return -1;
    if (sampled) uf = u_hold;
    if (joint && !servo_start(jc, &js, &delay)) return -1;
    memcpy(x, s->x0 + (size_t)b * NS, sizeof x);
    memcpy(qd_prev, x + N, sizeof qd_prev);
    int rec = 0;
    /* the continuous law reads the reference at every RK4 stage; the other modes only per tick */
    const int stages_ref = (s->mode == IVM_MODE_LAW && !sampled);
    double r0[3] = {0.0, 0.0, 0.0}, rm[3] = {0.0, 0.0, 0.0}, r1[3] = {0.0, 0.0, 0.0};
    for (int k = 0; k <= s->n_steps; ++k) {
        /* per step: reference at its start (right limit), middle and end (left limit) */
        if (stages_ref) {
            if (k < s->n_steps) ref_at(s, b, ref, k, 0, r0);
            else ref_at(s, b, ref, k - 1, 2, r0);
        }
        if (joint && k % s->ctrl_substeps == 0) {
            double rmid[3], un[2];
            ref_mid_tick(s, b, ref, k, rmid);
            if (!joint_law(jc, pc, x, rmid, 1.0 / (s->ctrl_substeps * s->dt), &js, un)) return -(k + 1);
            delay_command(fifo, delay, k / s->ctrl_substeps, un, u_hold);
        } else if (sampled && k % s->ctrl_substeps == 0) {
            double rmid[3];
            ref_mid_tick(s, b, ref, k, rmid);
            if (!sampled_law(s, x, qd_prev, pc, path, rmid, gains, u_hold)) return -(k + 1);
            memcpy(qd_prev, x + N, sizeof qd_prev);
        }
        if (k % s->decimate == 0 && rec < s->n_rec) {
            /* torque at the recorded instant (law evaluated at this state) */
            if (!rhs(x, pp, pc, path, r0, gains, mode, uf, k1, u)) return -(k + 1);
            double *o = out + (size_t)rec * (NS + 2);
            memcpy(o, x, sizeof x);
            o[NS] = u[0]; o[NS + 1] = u[1];
            ++rec;
        }
        if (k == s->n_steps) break;
        if (stages_ref) {      /* k < n_steps here */
            ref_at(s, b, ref, k, 1, rm);
            ref_at(s, b, ref, k, 2, r1);
        }
        if (!rhs(x, pp, pc, path, r0, gains, mode, uf, k1, 0)) return -(k + 1);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + 0.5 * h * k1[i];
        if (!rhs(xt, pp, pc, path, rm, gains, mode, uf, k2, 0)) return -(k + 1);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + 0.5 * h * k2[i];
        if (!rhs(xt, pp, pc, path, rm, gains, mode, uf, k3, 0)) return -(k + 1);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + h * k3[i];
        if (!rhs(xt, pp, pc, path, r1, gains, mode, uf, k4, 0)) return -(k + 1);
        for (int i = 0; i < NS; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        for (int i = 0; i < NS; ++i) if (!isfinite(x[i])) return -(k + 1);
    }
    memcpy(s->x_final + (size_t)b * NS, x, sizeof x);
    return rec;
}

/* ---- lane integrator: up to IVM_LANES trajectories of a batch in lock-step, one per vector lane ----
 * The plant's dynamics (mass matrix, forces, Cholesky solve, RK4) run on lane vectors; each
 * controller tick runs per lane with the scalar code above.  Lane arithmetic is IEEE per lane and
 * the expressions are the scalar ones, so every lane's numbers are the scalar integrator's to the
 * bit (tests/test_kernel_batch.py compares them).  Used where the torque is held over a step:
 * sampled controllers, and fixed or zero torque. */
#define LN IVM_LANES

static void chol_solve_v(ivm_vd *A, ivm_vd *R, int n, int m, int *ok)
{
    for (int j = 0; j < n; ++j) {
        ivm_vd d = A[j * n + j];
        for (int k = 0; k < j; ++k) d -= A[j * n + k] * A[j * n + k];
        for (int l = 0; l < LN; ++l) {
            if (!(d[l] > 0.0)) ok[l] = 0;      /* that lane fails, as the scalar solve would */
            d[l] = sqrt(d[l]);
        }
        A[j * n + j] = d;
        for (int i = j + 1; i < n; ++i) {
            ivm_vd s = A[i * n + j];
            for (int k = 0; k < j; ++k) s -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = s / d;
        }
    }
    for (int c = 0; c < m; ++c) {
        for (int i = 0; i < n; ++i) {
            ivm_vd s = R[i * m + c];
            for (int k = 0; k < i; ++k) s -= A[i * n + k] * R[k * m + c];
            R[i * m + c] = s / A[i * n + i];
        }
        for (int i = n - 1; i >= 0; --i) {
            ivm_vd s = R[i * m + c];
            for (int k = i + 1; k < n; ++k) s -= A[k * n + i] * R[k * m + c];
            R[i * m + c] = s / A[i * n + i];
        }
    }
}

/* dx = (qd, M^-1 (F + B u)) of every lane: rhs() in IVM_MODE_FIXED_U */
static void rhs_v(const ivm_vd *x, const ivm_vd *pp, const ivm_vd *u, ivm_vd *dx, int *ok)
{
    ivm_vd M[N * N], F[N];
    ivm_mass_forces_v(x, x + N, pp, M, F);
    F[0] += u[0] - u[1];
    F[1] += u[1];
    chol_solve_v(M, F, N, 1, ok);
    for (int i = 0; i < N; ++i) { dx[i] = x[N + i]; dx[N + i] = F[i]; }
}

/* What a lane's controller carries from tick to tick (all a forked run takes over besides the plant state) */
typedef struct {
    joint_state_t js;
    double fifo[IVM_MAX_DELAY + 1][2];
    double u_hold[2], qd_prev[N];
} ctl_state_t;

typedef struct {
    int b;                        /* trajectory index in the batch */
    int alive;                    /* 0: failed (status set) or a padding lane */
    const double *pc, *path, *gains, *ref, *jc;
    ctl_state_t c;
    int delay;
    double *out;
    int pending;                  /* a forked run not started yet: it joins at step `start` */
    int start;
    int cur, end;                 /* a base run: its forked runs fork_deps[cur..end) still to snapshot */
} lane_t;

/* A forked run's start: everything of its base's lane at the top of step fork_step (before that
 * step's controller tick), where the two runs are still the same to the bit. */
typedef struct {
    double x[NS];
    ctl_state_t c;
} snap_t;

int ivm_snap_bytes(void)
{
    return (int)sizeof(snap_t);
}

static int records_before(const ivm_sim_t *s, int k)
{
    const int r = (k + s->decimate - 1) / s->decimate;
    return r < s->n_rec ? r : s->n_rec;
}

/* joint_ff_tick of every lane, the locked-mode model's mass matrix and forces on the lanes:
 * ivm_joint_ff's arithmetic, expression by expression, so each lane's numbers are its own */
static void joint_ff_lanes(const lane_t *ln, const double *const *rm, double (*uff)[2], double (*thr)[2],
                           double (*thdr)[2], double (*Y)[2], int *ok)
{
    ivm_vd q[N], qd[N], pcv[IVM_NP], M[N * N], F[N];
    double a0[LN], a1[LN];
    int transfer = 0;
    memset(q, 0, sizeof q);     /* the modal coordinates and rates stay zero (locked modes) */
    memset(qd, 0, sizeof qd);
    for (int l = 0; l < LN; ++l) {
        const double *jc = ln[l].jc;
        ok[l] = 1;
        for (int i = 0; i < IVM_NP; ++i) pcv[i][l] = ln[l].pc[i];
        if (!jc) { a0[l] = a1[l] = 0.0; continue; }    /* a lane failed at set-up: any numbers do */
        double thdd[2];
        joint_reference(jc, rm[l], thr[l], thdr[l], thdd);
        q[0][l] = thr[l][0]; q[1][l] = thr[l][0] + thr[l][1];
        qd[0][l] = thdr[l][0]; qd[1][l] = thdr[l][0] + thdr[l][1];
        a0[l] = thdd[0]; a1[l] = thdd[0] + thdd[1];
        transfer |= (jc[28] > 0.0);
    }
    for (int pass = 0; pass < 1 + transfer; ++pass) {
        if (pass == 1)       /* the payload regressor: every transferring lane's model at m_p + 1 */
            for (int l = 0; l < LN; ++l)
                if (ln[l].jc && ln[l].jc[28] > 0.0) pcv[(int)ln[l].jc[30]][l] += 1.0;
        ivm_mass_forces_v(q, qd, pcv, M, F);
        for (int l = 0; l < LN; ++l) {
            const double r0 = M[0][l] * a0[l] + M[1][l] * a1[l] - F[0][l];
            const double r1 = M[N][l] * a0[l] + M[N + 1][l] * a1[l] - F[1][l];
            const double u0 = r0 + r1, u1 = r1;
            ok[l] &= isfinite(u0) && isfinite(u1);
            if (pass == 0) {
                uff[l][0] = u0; uff[l][1] = u1;
                Y[l][0] = Y[l][1] = 0.0;
            } else if (ln[l].jc && ln[l].jc[28] > 0.0) {
                Y[l][0] = u0 - uff[l][0];
                Y[l][1] = u1 - uff[l][1];
            }
        }
    }
}

static void lane_fail(lane_t *ln, int *status, int code)
{
    if (ln->alive) { status[ln->b] = code; ln->alive = 0; }
}

/* The lanes run idx[0..nl); with `forked` they are forked runs (fork_from >= 0), each joining the
 * lock-step at its fork_step from its base's snapshot (the group starts at the earliest). */
static void simulate_lanes(const ivm_sim_t *s, const int *idx, int nl, int forked, int *status)
{
    ivm_vd x[NS], k1[NS], k2[NS], k3[NS], k4[NS], xt[NS], pp[IVM_NP], u[2];
    lane_t ln[LN];
    int ok[LN];
    const double h = s->dt;
    const int joint = (s->mode == IVM_MODE_JOINT);
    const int sampled = ((s->mode == IVM_MODE_LAW || joint) && s->ctrl_substeps > 0);
    for (int l = 0; l < LN; ++l) {
        const int b = idx[l < nl ? l : 0];        /* padding lanes integrate a copy of the first */
        lane_t *L = &ln[l];
        memset(L, 0, sizeof *L);
        L->b = b;
        L->alive = (l < nl) && !forked;
        L->pending = (l < nl) && forked;
        L->start = forked ? s->fork_step[b] : 0;
        L->cur = (s->fork_first && !forked) ? s->fork_first[b] : 0;
        L->end = (s->fork_first && !forked && l < nl) ? s->fork_first[b] + s->fork_count[b] : 0;
        L->pc = s->ctrl_params + (size_t)b * IVM_NP;
        L->path = s->path + (size_t)b * 4;
        L->gains = s->gains + (size_t)b * 2;
        L->ref = s->ref + (size_t)(s->ref_index ? s->ref_index[b] : b) * (size_t)s->n_steps * 9;
        L->jc = s->joint ? s->joint + (size_t)b * IVM_JC : 0;
        L->out = s->out + (size_t)b * (size_t)s->n_rec * (NS + 2);
        if (s->mode == IVM_MODE_FIXED_U) { L->c.u_hold[0] = s->u_fixed[(size_t)b * 2]; L->c.u_hold[1] = s->u_fixed[(size_t)b * 2 + 1]; }
        if (joint) {
            if (!L->jc) { L->pending = 0; L->alive = 1; lane_fail(L, status, -1); continue; }
            if (!servo_start(L->jc, &L->c.js, &L->delay)) { L->pending = 0; L->alive = 1; lane_fail(L, status, -1); continue; }
        }
        const double *pb = s->plant_params + (size_t)b * IVM_NP, *xb = s->x0 + (size_t)b * NS;
        for (int i = 0; i < IVM_NP; ++i) pp[i][l] = pb[i];
        for (int i = 0; i < NS; ++i) x[i][l] = xb[i];
        for (int i = 0; i < N; ++i) L->c.qd_prev[i] = xb[N + i];
    }
    int k0 = s->n_steps;
    for (int l = 0; l < LN; ++l) if (ln[l].pending && ln[l].start < k0) k0 = ln[l].start;
    if (!forked) k0 = 0;
    int rec = records_before(s, k0);
    snap_t *snaps = (snap_t *)s->snap;
    for (int k = k0; k <= s->n_steps; ++k) {
        int any = 0;
        for (int l = 0; l < LN; ++l) {
            lane_t *L = &ln[l];
            /* a base: snapshots for the runs that fork here */
            while (L->alive && L->cur < L->end && s->fork_step[s->fork_deps[L->cur]] == k) {
                snap_t *sn = &snaps[s->fork_deps[L->cur]];
                for (int i = 0; i < NS; ++i) sn->x[i] = x[i][l];
                sn->c = L->c;
                ++L->cur;
            }
            /* a forked run joins: its base's state and records so far, or, if the base failed before
             * this step, the base's outcome (the two runs were the same until here) */
            if (L->pending && L->start == k) {
                const int base = s->fork_from[L->b];
                const double *bo = s->out + (size_t)base * (size_t)s->n_rec * (NS + 2);
                const int sb = status[base];
                L->pending = 0;
                if (sb < 0 && -sb - 1 < k) {
                    memcpy(L->out, bo, (size_t)s->n_rec * (NS + 2) * sizeof(double));
                    status[L->b] = sb;
                    continue;
                }
                memcpy(L->out, bo, (size_t)records_before(s, k) * (NS + 2) * sizeof(double));
                const snap_t *sn = &snaps[L->b];
                for (int i = 0; i < NS; ++i) x[i][l] = sn->x[i];
                L->c = sn->c;
                L->alive = 1;
            }
        }
        if (sampled && k % s->ctrl_substeps == 0) {
            double uff[LN][2], thr[LN][2], thdr[LN][2], Y[LN][2];
            int ffok[LN];
            const double rate = 1.0 / (s->ctrl_substeps * s->dt);
            if (joint) {     /* the feedforward of every lane at once, at the reference of mid-tick */
                double rbuf[LN][3];
                const double *rmid[LN];
                for (int l = 0; l < LN; ++l) {
                    ref_mid_tick(s, ln[l].b, ln[l].ref, k, rbuf[l]);
                    rmid[l] = rbuf[l];
                }
                joint_ff_lanes(ln, rmid, uff, thr, thdr, Y, ffok);
            }
            for (int l = 0; l < LN; ++l) {
                lane_t *L = &ln[l];
                if (!L->alive) continue;
                double xl[NS];
                for (int i = 0; i < NS; ++i) xl[i] = x[i][l];
                if (joint) {     /* as in simulate_one */
                    double un[2];
                    if (!ffok[l] || !joint_pid(L->jc, xl, rate, &L->c.js, uff[l], thr[l], thdr[l], Y[l], un)) {
                        lane_fail(L, status, -(k + 1));
                        continue;
                    }
                    delay_command(L->c.fifo, L->delay, k / s->ctrl_substeps, un, L->c.u_hold);
                } else {
                    double rmid[3];
                    ref_mid_tick(s, L->b, L->ref, k, rmid);
                    if (!sampled_law(s, xl, L->c.qd_prev, L->pc, L->path, rmid, L->gains, L->c.u_hold)) {
                        lane_fail(L, status, -(k + 1));
                        continue;
                    }
                    memcpy(L->c.qd_prev, xl + N, sizeof L->c.qd_prev);
                }
            }
        }
        for (int l = 0; l < LN; ++l) { u[0][l] = ln[l].c.u_hold[0]; u[1][l] = ln[l].c.u_hold[1]; ok[l] = 1; }
        int have_k1 = 0;
        if (k % s->decimate == 0 && rec < s->n_rec) {
            rhs_v(x, pp, u, k1, ok);     /* the scalar code evaluates rhs here too: same failure step */
            have_k1 = 1;
            for (int l = 0; l < LN; ++l) {
                lane_t *L = &ln[l];
                if (!ok[l]) lane_fail(L, status, -(k + 1));
                if (!L->alive) continue;
                double *o = L->out + (size_t)rec * (NS + 2);
                for (int i = 0; i < NS; ++i) o[i] = x[i][l];
                o[NS] = L->c.u_hold[0]; o[NS + 1] = L->c.u_hold[1];
            }
            ++rec;
        }
        if (k == s->n_steps) break;
        if (!have_k1) rhs_v(x, pp, u, k1, ok);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + 0.5 * h * k1[i];
        rhs_v(xt, pp, u, k2, ok);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + 0.5 * h * k2[i];
        rhs_v(xt, pp, u, k3, ok);
        for (int i = 0; i < NS; ++i) xt[i] = x[i] + h * k3[i];
        rhs_v(xt, pp, u, k4, ok);
        for (int i = 0; i < NS; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        for (int l = 0; l < LN; ++l) {
            if (!ln[l].alive) continue;
            int fin = ok[l];
            for (int i = 0; i < NS && fin; ++i) fin = isfinite(x[i][l]);
            if (!fin) lane_fail(&ln[l], status, -(k + 1));
        }
        for (int l = 0; l < LN; ++l) any |= ln[l].alive | ln[l].pending;
        if (!any) return;
    }
    for (int l = 0; l < LN; ++l) {
        if (!ln[l].alive) continue;
        double *xf = s->x_final + (size_t)ln[l].b * NS;
        for (int i = 0; i < NS; ++i) xf[i] = x[i][l];
        status[ln[l].b] = rec;
    }
}

/* modes whose plant runs under a torque held over each step (the lane integrator's domain) */
static int lanes_apply(const ivm_sim_t *s)
{
    if (s->no_lanes || s->batch < 2) return 0;
    if (s->mode == IVM_MODE_ZERO_U || s->mode == IVM_MODE_FIXED_U) return 1;
    return (s->mode == IVM_MODE_LAW || s->mode == IVM_MODE_JOINT) && s->ctrl_substeps > 0;
}

void ivm_simulate(const ivm_sim_t *s, int *status)
{
    int b;
    if (s->batch == 1) {
        /* no OpenMP region for one trajectory: inside User-Mode Linux the region costs the HIL
         * plant's one-tick step about 80 us, the step itself under 20 us
         * (benchmarks/bench_hil_tick.py: a batch of one against a batch of two) */
        status[0] = simulate_one(s, 0);
        return;
    }
    if (lanes_apply(s) && s->fork_from) {
        /* forked runs (the optimizer's sensitivity batches: runs equal to a base run until their
         * perturbed period begins): the bases first, saving a snapshot where each forked run
         * leaves them, then the forked runs from there, in groups of neighbouring start steps
         * (fork_order); a lane of a group waits until its own start */
        int nb = 0;
        for (b = 0; b < s->batch; ++b) nb += (s->fork_from[b] < 0);
        const int gb = (nb + LN - 1) / LN, gf = (s->n_forked + LN - 1) / LN;
        int g;
#pragma omp parallel for schedule(dynamic)
        for (g = 0; g < gb; ++g) {
            int idx[LN], n = 0;
            for (int i = 0, seen = 0; i < s->batch && n < LN; ++i)
                if (s->fork_from[i] < 0 && seen++ >= g * LN) idx[n++] = i;
            simulate_lanes(s, idx, n, 0, status);
        }
#pragma omp parallel for schedule(dynamic)
        for (g = 0; g < gf; ++g) {
            const int lo = g * LN, n = (s->n_forked - lo < LN) ? s->n_forked - lo : LN;
            simulate_lanes(s, s->fork_order + lo, n, 1, status);
        }
        return;
    }
    if (lanes_apply(s)) {
        /* groups of at most IVM_LANES, as many as the threads at least (a batch of two on two cores
         * runs as two single trajectories, faster than one half-empty group) */
        int threads = 1;
#ifdef _OPENMP
        threads = omp_get_max_threads();
#endif
        int groups = (s->batch + LN - 1) / LN;
        if (groups < threads) groups = (threads < s->batch) ? threads : s->batch;
        int g;
#pragma omp parallel for schedule(dynamic)
        for (g = 0; g < groups; ++g) {
            const int lo = (int)((long)s->batch * g / groups), hi = (int)((long)s->batch * (g + 1) / groups);
            int idx[LN];
            for (int i = lo; i < hi; ++i) idx[i - lo] = i;
            if (hi - lo == 1) status[lo] = simulate_one(s, lo);
            else if (hi > lo) simulate_lanes(s, idx, hi - lo, 0, status);
        }
        return;
    }
#pragma omp parallel for schedule(dynamic)
    for (b = 0; b < s->batch; ++b) status[b] = simulate_one(s, b);
}

void ivm_output_many(const double *q, const double *p, int n, double *y)
{
    double J[2 * N];
    for (int i = 0; i < n; ++i) ivm_output(q + (size_t)i * N, p, y + 2 * (size_t)i, J);
}

void ivm_points_many(const double *q, const double *p, int n, double *out)
{
    for (int i = 0; i < n; ++i) ivm_points(q + (size_t)i * N, p, out + 6 * (size_t)i);
}
