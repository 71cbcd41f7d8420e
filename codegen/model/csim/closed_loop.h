/* Interface of the closed-loop simulation kernel (also used as the cffi cdef). */
#define IVM_MODE_LAW 0
#define IVM_MODE_ZERO_U 1
#define IVM_MODE_FIXED_U 2
#define IVM_MODE_JOINT 3        /* robust structure: feedforward (locked-mode law at the reference) + joint PID, sampled */

/* Joint-servo parameters (IVM_MODE_JOINT), batch x IVM_JC doubles:
 *   [0..1] kp [N m/rad], [2..3] kd [N m s/rad], [4..5] ki [N m/(rad s)], [6..7] integrator bound [N m],
 *   [8..9] integrator start value [N m], [10] encoder LSB [rad] (0: exact), [11] delay [ticks],
 *   [12 .. 12 + 2 * (IVM_JC_DEG + 1)) joint reference polynomials phi_i(p) = sum c_ij p^j (c_i0 first),
 *   [28] payload transfer gain [kg/(N m)^2 per tick] (0: none), [29] payload estimate bound [kg],
 *   [30] index of the payload mass in the parameter vector,
 *   root strain gauges ([sensors] strain): [31..32] strain-rate gains Ks [N m per strain/s] (0: no strain
 *   feedback; u_j += Ks_j ds_j/dt), [33] strain LSB [strain] (0: exact), [34] strain noise RMS [strain],
 *   [35] noise seed, [36 .. 36 + 2 * IVM_STRAIN_MAXN) strain of each gauge per coordinate q (two rows). */
#define IVM_JC_DEG 7
#define IVM_STRAIN_MAXN 32
#define IVM_JC 100              /* 12 + 2 * (IVM_JC_DEG + 1) + 3 + 5 + 2 * IVM_STRAIN_MAXN */
#define IVM_MAX_DELAY 16
#define IVM_MAX_HARM 8          /* harmonics per reference the kernel sums itself (harm_terms) */
#define IVM_HT 17               /* 1 + 2 * IVM_MAX_HARM ints per trajectory in harm_terms */

typedef struct {
    int batch;                   /* number of independent trajectories */
    int n_steps;                 /* RK4 steps */
    double dt;                   /* step [s] */
    int mode;                    /* IVM_MODE_* */
    int ctrl_substeps;           /* IVM_MODE_LAW: 0 = continuous law; > 0 (even) = sampled, held over this many steps */
    int decimate;                /* record every `decimate` steps */
    int n_rec;                   /* records per trajectory */
    const double *x0;            /* batch x 2N initial state */
    const double *plant_params;  /* batch x NP */
    const double *ctrl_params;   /* batch x NP (model inside the law) */
    const double *path;          /* batch x 4: r0, r1, th0, th1 (polar path) */
    const double *gains;         /* batch x 2: kp, kd of the output PD */
    const double *ref;           /* batch x n_steps x 3 x 3: (p, pdot, pddot) at each step's start (right limit), middle, end (left limit) */
    const double *u_fixed;       /* batch x 2, for IVM_MODE_FIXED_U (may be NULL otherwise) */
    const double *joint;         /* batch x IVM_JC, for IVM_MODE_JOINT (may be NULL otherwise) */
    double *out;                 /* batch x n_rec x (2N + 2): state and torque */
    double *x_final;             /* batch x 2N */
    const int *ref_index;        /* batch: the row of `ref` each trajectory reads (NULL: row b), so plants
                                    under one reference share it instead of a copy each */
    /* Harmonic references (harm_terms != NULL): `ref` holds only each reference's quintic (or shaped)
     * part and the kernel adds the harmonics from unit-amplitude shapes shared by the batch, instead
     * of a full row of samples per distinct reference (the sensitivity batch's 65 rows took 320 MB). */
    const int *harm_terms;       /* batch x IVM_HT: count, then (shape, offset into harm_amp) per harmonic,
                                    in summation order */
    const double *harm_amp;      /* every trajectory's amplitudes, one per period */
    const double *harm_shape;    /* n_shapes x n_steps x 3 points x 3: position, rate and acceleration forms of
                                    a unit amplitude (rate before its division by harm_divisor) */
    const int *harm_period;      /* n_shapes x n_steps x 3: the period each point falls in, -1 outside */
    const double *harm_divisor;  /* n_shapes: the rate form's divisor (paper basis: omega), 0: none */
    /* Forked runs (fork_from != NULL; the lane integrator only): run b equals run fork_from[b] (a base,
     * fork_from -1) to the bit until step fork_step[b] and starts there from the base's snapshot. */
    const int *fork_from;        /* batch */
    const int *fork_step;        /* batch: a control tick boundary */
    const int *fork_first;       /* batch: a base's forked runs are fork_deps[fork_first .. + fork_count) */
    const int *fork_count;       /* batch */
    const int *fork_deps;        /* n_forked: by base, then by fork_step */
    const int *fork_order;       /* n_forked: by fork_step (the order the forked runs are grouped in) */
    int n_forked;
    void *snap;                  /* batch x ivm_snap_bytes() */
    int no_lanes;                /* 1: every trajectory on its own (the scalar integrator); 0: groups of up to
                                    IVM_LANES in lock-step on vector lanes where the mode allows (same bits) */
} ivm_sim_t;

int ivm_law(const double *q, const double *qd, const double *pc, const double *path,
            const double *ref, const double *gains, double *u);
int ivm_accel(const double *q, const double *qd, const double *pp, const double *u, double *qdd);
int ivm_joint_ff(const double *jc, const double *pc, const double *ref, double *u, double *phi, double *phid);
void ivm_simulate(const ivm_sim_t *s, int *status);
int ivm_snap_bytes(void);
/* ivm_output (y only) and ivm_points at each of n configurations q (n x IVM_N, row-major):
 * y: n x 2; points: n x 6 (elbow, tip, rigid tip).  The pointwise functions in a loop, so the
 * metrics over a whole trajectory need one call instead of one per sample. */
void ivm_output_many(const double *q, const double *p, int n, double *y);
void ivm_points_many(const double *q, const double *p, int n, double *out);
