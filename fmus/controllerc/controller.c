/*
 * The HAVOK-MPC controller of ControllerC, class by class as the Python runtime
 * (models/mpc): SampleClock, SmoothedHistory and WindowHistory, LearningSchedule,
 * DisturbanceEstimate, SurrogateMPC (the solve attempts and the safety layer) and
 * SampledMPC (the controller on the stand). Each function does the same floating-point
 * operations in the same order as its Python counterpart, so the two give the same
 * commands bit for bit. The QP of one step is the casadi-generated mpc_step (via
 * mpc_solver.c); the FMI plumbing is fmi2_layer.c (model.h).
 *
 * F_cmd is finite, in [0, F_cap] and within the rate limit of the last command by
 * construction: the layer refuses parameters that are not finite or out of range, a
 * non-finite candidate command ramps the last one down instead of reaching the clip
 * (fmin/fmax would drop a NaN, Python's min/max keep it: neither may decide), and
 * M1_meas values that are not finite or outside [M1_plausible_min, M1_plausible_max]
 * never enter the memory.
 */
#if defined(__unix__) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 199309L   /* clock_gettime for the solve_time output */
#endif
#include <math.h>
#include <stdio.h>
#include <string.h>

#define MPC_CONTROLLER   /* the surrogate's part of mpc_config.h */
#include "model.h"
#include "mpc_step.h"

#if defined(__unix__) && !defined(EXOCOSIM_NO_TIMER)
#include <time.h>
static double wall_seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
#else
static double wall_seconds(void) { return 0.0; }
#endif

/* as models/mpc/settings.py MpcStatus */
enum { STATUS_OK = 0, STATUS_WARMING_UP = 1, STATUS_SOLVER_FAILED = 2, STATUS_INPUT_NOT_FINITE = 3,
       STATUS_INPUT_IMPLAUSIBLE = 4, STATUS_PHASE_INVALID = 5 };

/* -- SampleClock: the sample instants t0 + k MODEL_DT, counted (a running sum drifts) -- */
#define SAMPLE_TOL 1e-6   /* fraction of a sample period a master's time may fall short of an instant */

typedef struct {
    double t0;
    long long k;          /* index of the next instant */
} SampleClock;

static int clock_due(SampleClock *clk, double t) {
    if (t < clk->t0 + ((double)clk->k - SAMPLE_TOL) * MODEL_DT) return 0;
    clk->k = (long long)floor((t - clk->t0) / MODEL_DT + SAMPLE_TOL) + 1;   /* skips instants a long step passed */
    return 1;
}

/* -- SmoothedHistory: a signal's last HISTORY samples, raw and centred-smoothed, in a ring
   (no memmove per sample) -- */
typedef struct {
    double *raw, *smooth;
    int n, head;          /* samples held (<= HISTORY), index of the newest */
} History;

/* index of the sample `lag` places before the newest (rings hold KEEP samples: the phase-indexed
   memory's length; the sample-count memory uses the newest HISTORY of them) */
static int ring(const History *h, int lag) {
    int i = h->head - lag;
    return i < 0 ? i + KEEP : i;
}

/* Append v; the sample m places back gets its centred average over 2m+1 samples, summed
   oldest first as models/mpc/history.py does. */
static void history_push(History *h, double v, const double *kernel, int m) {
    int i;
    double acc = 0.0;
    h->head = h->head + 1 == KEEP ? 0 : h->head + 1;
    if (h->n < KEEP) h->n++;
    h->raw[h->head] = v;
    h->smooth[h->head] = v;
    if (m > 0 && h->n >= 2 * m + 1) {
        for (i = 0; i <= 2 * m; i++) acc += kernel[i] * h->raw[ring(h, 2 * m - i)];
        h->smooth[ring(h, m)] = acc;
    }
}

/* the sample `lag` places before the newest: raw within the recent window, smoothed before it */
static double at_lag(const History *h, int lag) {
    return (lag < RECENT ? h->raw : h->smooth)[ring(h, lag)];
}

/* binomial weights C(2m, i) / 4^m (exact in double for m <= 16), as binomial_kernel */
static void binomial_kernel(double *kernel, int m) {
    int i;
    double b = 1.0, scale = ldexp(1.0, -2 * m);
    for (i = 0; i <= 2 * m; i++) {
        kernel[i] = b * scale;
        b = b * (double)(2 * m - i) / (double)(i + 1);
    }
}

/* -- WindowHistory: y_0 .. y_k and u_0 .. u_k (u_k = the command applied now); with the
   phase input (PhaseHistory, models/mpc/phase_memory.py) each sample's unwrapped task phase -- */
typedef struct {
    History y, u;
    int m;                                   /* memory_smoothing */
    double kernel[2 * MAX_MEMORY_SMOOTHING + 1];
    int by_phase;                            /* phase_source = input (and the model has a period) */
    double *phi;                             /* ring of the samples' unwrapped phases (cycles), as y's */
    int phi_n, phi_head;
    int valid_n;                             /* samples pushed with a valid phase since one without (<= KEEP) */
    double fraction;                         /* the last finite phase input */
    double *lin_phi, *lin_y, *lin_u;         /* phase_state's scratch: the memory as arrays, oldest first */
} WindowHistory;

static int window_full(const WindowHistory *wh) { return wh->y.n >= HISTORY && wh->u.n >= HISTORY; }

/* x_k (models/sysid/model.py, Window.states) from y_0..y_k and u_0..u_{k-1} */
static void window_state(const WindowHistory *wh, double *x) {
    const History *y = &wh->y, *u = &wh->u;      /* u lag 0 is u_k, the command applied now */
    int j, i = 0;
    if (PERIOD == 0) {
        for (j = 0; j < WIN_Q; j++) x[i++] = at_lag(y, j) - Y_OFFSET;
        for (j = 1; j <= WIN_P; j++) x[i++] = at_lag(u, j) - U_OFFSET;
        return;
    }
    for (j = 0; j < WIN_Q; j++) x[i++] = at_lag(y, j) - at_lag(y, j + PERIOD);
    for (j = 1; j <= WIN_P; j++) x[i++] = at_lag(u, j) - at_lag(u, j + PERIOD);
    for (j = 0; j < PERIOD; j++) x[i++] = at_lag(y, j) - Y_OFFSET;
    for (j = 1; j <= PERIOD; j++) x[i++] = at_lag(u, j) - U_OFFSET;
}

/* -- PhaseHistory (models/mpc/phase_memory.py), the same operations in the same order -- */

/* unwrap_phase: the step modulo 1 in [-0.5, 0.5), never negative; a non-finite fraction holds */
static double unwrap_phase(double previous, double last_fraction, double fraction) {
    double step;
    if (!isfinite(fraction)) return previous;
    step = fraction - last_fraction;
    step -= floor(step + 0.5);
    return previous + (0.0 > step ? 0.0 : step);
}

static void phase_push(WindowHistory *wh, double fraction, int valid) {
    double phi;
    if (!valid) { fraction = NAN; wh->valid_n = 0; }    /* no phase: the state only from the samples since */
    else if (wh->valid_n < KEEP) wh->valid_n++;
    if (wh->phi_n) phi = unwrap_phase(wh->phi[wh->phi_head], wh->fraction, fraction);
    else phi = isfinite(fraction) ? fraction : 0.0;
    if (isfinite(fraction)) wh->fraction = fraction;
    wh->phi_head = wh->phi_head + 1 == KEEP ? 0 : wh->phi_head + 1;
    if (wh->phi_n < KEEP) wh->phi_n++;
    wh->phi[wh->phi_head] = phi;
}

/* interpolate over n samples oldest first (phi non-decreasing; v NULL: the index itself): linear
   between the samples around x, the newest of equal phases, held at the ends. *j carries the
   upper-bound index between calls: the look-ups of one state are monotone, so a walk from the
   last one finds the same index as a binary search (numpy's searchsorted, side right) */
static double lin_interpolate(const double *phi, const double *v, int n, double x, int *j) {
    int k = *j;
    double a, b, span, w, v0, v1;
    while (k > 0 && phi[k - 1] > x) k--;
    while (k < n && phi[k] <= x) k++;
    *j = k;
    k = k < 1 ? 1 : k > n - 1 ? n - 1 : k;
    a = phi[k - 1]; b = phi[k];
    span = b - a;
    w = span > 0.0 ? (x - a) / span : 0.0;
    w = fmin(fmax(w, 0.0), 1.0);
    v0 = v ? v[k - 1] : (double)(k - 1);
    v1 = v ? v[k] : (double)k;
    return v0 + w * (v1 - v0);
}

/* PhaseHistory.state into x; 0 while the history does not hold a whole cycle before the recent window */
static int phase_state(const WindowHistory *wh, double *x) {
    int i, k = 0, j, n = wh->y.n < wh->u.n ? wh->y.n : wh->u.n;
    double *phi = wh->lin_phi, *y = wh->lin_y, *u = wh->lin_u, phi_k, back, nu;
    if (wh->phi_n < n) n = wh->phi_n;
    if (wh->valid_n < n) n = wh->valid_n;
    if (n < HISTORY) return 0;
    for (i = 0; i < n; i++) {               /* the n newest samples as arrays, oldest first: index i is lag n-1-i */
        j = wh->phi_head - (n - 1 - i);
        phi[i] = wh->phi[j < 0 ? j + KEEP : j];
        y[i] = at_lag(&wh->y, n - 1 - i);    /* memory values: raw within the recent window */
        u[i] = at_lag(&wh->u, n - 1 - i);
    }
    if (phi[n - RECENT] - 1.0 < phi[0] - PHASE_TOL) return 0;
    phi_k = phi[n - 1];
    j = n;
    back = lin_interpolate(phi, NULL, n, phi_k - 1.0, &j);
    nu = 1.0 / ((double)(n - 1) - back);
    j = n;
    for (i = 0; i < WIN_Q; i++) x[k++] = y[n - 1 - i] - lin_interpolate(phi, y, n, phi[n - 1 - i] - 1.0, &j);
    j = n;
    for (i = 1; i <= WIN_P; i++) x[k++] = u[n - 1 - i] - lin_interpolate(phi, u, n, phi[n - 1 - i] - 1.0, &j);
    j = n;
    for (i = 0; i < PERIOD; i++) x[k++] = lin_interpolate(phi, y, n, phi_k + (double)(PERIOD - i) * nu - 1.0, &j) - Y_OFFSET;
    j = n;
    for (i = 1; i <= PERIOD; i++) x[k++] = lin_interpolate(phi, u, n, phi_k + (double)(PERIOD - i) * nu - 1.0, &j) - U_OFFSET;
    return 1;
}

/* -- LearningSchedule: the same sums in the same order -- */
typedef struct {
    double ratio;
    int settled, n;
    double sum, last_rms, settled_rms;
} LearningSchedule;

static void schedule_reset(LearningSchedule *s) {
    s->settled = 0;
    s->sum = 0.0; s->n = 0;
    s->last_rms = s->settled_rms = HUGE_VAL;
}

/* account the error e of one MPC sample; 1 while settled */
static int schedule_update(LearningSchedule *s, double e) {
    double rms, bound;
    if (PERIOD == 0 || s->ratio == 0.0) return 0;
    s->sum += e * e;
    s->n++;
    bound = UNSETTLE * s->settled_rms;
    if (s->settled && s->sum > bound * bound * PERIOD) { schedule_reset(s); return 0; }
    if (s->n == PERIOD) {
        rms = sqrt(s->sum / PERIOD);
        if (s->settled) s->settled_rms = fmin(s->settled_rms, rms);
        else if (rms > s->ratio * s->last_rms) { s->settled = 1; s->settled_rms = rms; }
        s->last_rms = rms; s->sum = 0.0; s->n = 0;
    }
    return s->settled;
}

/* -- DisturbanceEstimate -- */
typedef struct {
    double gain, d;
} DisturbanceEstimate;

/* d after the measurement y, predicted y_predicted (NAN: none) at the previous sample */
static double disturbance_update(DisturbanceEstimate *de, double y, double y_predicted) {
    if (de->gain != 0.0 && isfinite(y_predicted)) de->d = de->d + de->gain * ((y - y_predicted) - de->d);
    return de->d;
}

/* -- SurrogateMPC: one command per call, the solve attempts and the safety layer -- */
typedef struct {
    double weights[N_W];         /* the QP's parameter vector w (W_* of mpc_config.h) */
    double r_move, r_period, r_move_settled, r_period_settled, F_cap, warmup_gain;
    int max_attempts;
    double u_last;
    double z[NZ], z_out[NZ];     /* warm start (the previous solution) and the new one */
    double z_cold[NZ];           /* the cold start: zeros */
    double u_next;               /* the QP's command for the next sample: baseline + correction */
    double violation;            /* the largest constraint violation of the QP's solution (N, N*m) */
    double saturated;            /* -1 (+1): the whole plan on the force's lower (upper) bounds */
    int first;                   /* the attempt tried first (FIRST_ATTEMPT) */
    double active[N_MOVES];      /* the previous solution's active bounds: -1 lower, +1 upper, 0 none */
    double active_out[N_MOVES];  /* the new solution's */
    double lam_start[N_MOVES];   /* the initial active set of the attempt being tried */
    double y_next;               /* the surrogate's prediction of the next sample's torque (NAN: none) */
    double solve_time;
    int status;
    double *x;                   /* the window state */
    const casadi_real **arg;     /* mpc_step's work */
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
} SurrogateMPC;

static void surrogate_reset(SurrogateMPC *m) {
    m->u_last = 0.0;
    memset(m->z, 0, sizeof m->z);
    memset(m->active, 0, sizeof m->active);
    m->first = 0;
    m->status = STATUS_WARMING_UP;
    m->solve_time = 0.0;
    m->y_next = NAN;
}

static void surrogate_set_settled(SurrogateMPC *m, int settled) {
    m->weights[W_r_move] = settled ? m->r_move_settled : m->r_move;
    m->weights[W_r_period] = settled ? m->r_period_settled : m->r_period;
}

/* a step without a solve: the next solve starts with no correction, no active set, and the
   next disturbance estimate from no prediction */
static void surrogate_forget_solution(SurrogateMPC *m) {
    int i;
    m->y_next = NAN;
    for (i = 0; i < NZ; i++) m->z[i] = 0.0;
    for (i = 0; i < N_MOVES; i++) m->active[i] = 0.0;
    m->first = 0;
}

static double surrogate_ramp_down(SurrogateMPC *m, int status) {
    m->status = status;
    m->u_last = fmax(0.0, m->u_last - m->weights[W_du_max]);
    surrogate_forget_solution(m);
    return m->u_last;
}

/* the safety layer: u clipped to [0, F_cap] and the rate limit from the last one; a
   non-finite u is no command: the last one ramps down (u_last is always one that passed here) */
static double surrogate_apply(SurrogateMPC *m, double u) {
    double du = m->weights[W_du_max];
    if (!isfinite(u)) return surrogate_ramp_down(m, STATUS_SOLVER_FAILED);
    u = fmax(fmax(u, m->u_last - du), 0.0);
    m->u_last = fmin(fmin(u, m->u_last + du), m->F_cap);
    return m->u_last;
}

/* until the window is full: integral feedback on the newest block mean y */
static double surrogate_warm_up(SurrogateMPC *m, double y, double r) {
    m->status = STATUS_WARMING_UP;
    surrogate_forget_solution(m);
    return surrogate_apply(m, m->u_last + WARMUP_DIRECTION * m->warmup_gain * MODEL_DT * (y - r));
}

/* the command for the next sample from the window state in m->x; phase: of the newest
   sample (a phase-segmented surrogate) */
static double surrogate_step(SurrogateMPC *m, double r, double d, int phase) {
    double t0;
    int i, j, n, flag, finite = 1;
    m->arg[0] = m->x; m->arg[1] = &r; m->arg[2] = &m->u_last; m->arg[3] = m->weights;
    m->res[0] = m->z_out; m->res[1] = &m->u_next; m->res[2] = &m->violation; m->res[3] = &m->saturated;
    m->res[4] = m->active_out; m->res[5] = &m->y_next;
    m->arg[6] = m->lam_start; m->arg[7] = &d;
#if PHASED
    /* the phase's prediction (SurrogateMPC.phase_inputs): its row of each table */
    for (j = 0; j < N_PHASE_TABLES; j++) m->arg[8 + j] = PHASE_TABLE[j] + (size_t)phase * PHASE_ROW[j];
#else
    (void)phase;
#endif
    t0 = wall_seconds();
    /* the solves of SOLVE_ATTEMPTS until one succeeds, in attempt_order(first), at most max_attempts */
    for (n = 0, flag = 1; flag && n < m->max_attempts; n++) {
        i = n == 0 ? m->first : (n - 1 < m->first ? n - 1 : n);
        m->arg[4] = ATTEMPT_WARM[i] ? m->z : m->z_cold;
        m->arg[5] = &ATTEMPT_ROW_SCALE[2 * i];
        for (j = 0; j < N_MOVES; j++) m->lam_start[j] = ATTEMPT_WARM[i] ? m->active[j] : ATTEMPT_LAM_BOUNDS[i];
        flag = mpc_step(m->arg, m->res, m->iw, m->w, 0) || !(m->violation <= FEASIBILITY_TOL);
    }
    m->solve_time = wall_seconds() - t0;
    for (i = 0; i < NZ; i++) finite = finite && isfinite(m->z_out[i]);
    finite = finite && isfinite(m->u_next);
    if (flag || !finite) return surrogate_ramp_down(m, STATUS_SOLVER_FAILED);
    memcpy(m->z, m->z_out, sizeof m->z);
    memcpy(m->active, m->active_out, sizeof m->active);
    m->first = m->saturated < -0.5 ? FIRST_ATTEMPT_SATURATED_LOW : m->saturated > 0.5 ? FIRST_ATTEMPT_SATURATED_HIGH : 0;
    m->status = STATUS_OK;
    return surrogate_apply(m, m->u_next);
}

/* -- SampledMPC: the controller on the stand -- */
struct Controller {
    SurrogateMPC mpc;
    WindowHistory history;
    LearningSchedule schedule;
    DisturbanceEstimate disturbance;
    SampleClock clock;
    double sum;                  /* the sample period's good values */
    int count;
    int rejected;                /* why a fast sample of this period was rejected (a status; 0: none was) */
    double last_good;            /* the memory's newest sample (the last measured one, or held) */
    int held;                    /* sample periods in a row without a good value (at most HOLD_SAMPLES + 1) */
    int flag;                    /* the rejection status of the last sample instant (0: none) */
    double lo, hi;               /* the plausible range */
    int started;                 /* the MPC's state existed at a sample instant (it could run) */
    double command;
};

static void sampled_step(Controller *c, double t, double y, double r, double task_phase, int phase_valid) {
    double mean, u, d;
    int reference, ready, lost, phase = 0;
    if (!isfinite(y)) c->rejected = STATUS_INPUT_NOT_FINITE;     /* rejected values never enter the mean */
    else if (y >= c->lo && y <= c->hi) { c->sum += y; c->count++; }
    else if (!c->rejected) c->rejected = STATUS_INPUT_IMPLAUSIBLE;
    if (!clock_due(&c->clock, t)) return;                         /* between samples: hold the command */
    if (c->count) { mean = c->sum / c->count; c->held = 0; }
    else { mean = c->last_good; if (c->held <= HOLD_SAMPLES) c->held++; }
    reference = !isfinite(r) ? STATUS_INPUT_NOT_FINITE : (r >= c->lo && r <= c->hi) ? STATUS_OK
                : STATUS_INPUT_IMPLAUSIBLE;
    c->flag = c->rejected == STATUS_INPUT_NOT_FINITE || reference == STATUS_INPUT_NOT_FINITE ? STATUS_INPUT_NOT_FINITE
              : c->rejected ? c->rejected : reference;
    c->sum = 0.0; c->count = 0; c->rejected = 0;
    c->last_good = mean;
    history_push(&c->history.y, mean, c->history.kernel, c->history.m);
    lost = c->history.by_phase && !phase_valid;      /* the phase flagged not valid: no phase */
    if (c->history.by_phase) phase_push(&c->history, task_phase, !lost);
#if PHASED
    {   /* the phase of this sample counted as in the training data (SampledMPC._segment_phase) */
        long long k = c->history.by_phase
            ? llround(c->history.phi[c->history.phi_head] * PERIOD - PHASE_ORIGIN / MODEL_DT) % PERIOD
            : llround((t - PHASE_ORIGIN) / MODEL_DT) % PERIOD;
        phase = (int)(k < 0 ? k + PERIOD : k);
    }
#endif
    ready = !(reference || c->held > HOLD_SAMPLES)
            && (c->history.by_phase ? phase_state(&c->history, c->mpc.x) : window_full(&c->history));
    c->started = c->started || ready;
    if (reference || c->held > HOLD_SAMPLES) {        /* no reference, or no measurement for too long */
        u = surrogate_ramp_down(&c->mpc, c->flag);
    } else if (lost && c->started) {                  /* the memory cannot be indexed: no support */
        u = surrogate_ramp_down(&c->mpc, STATUS_PHASE_INVALID);
    } else if (!ready) {
        u = surrogate_warm_up(&c->mpc, mean, r);
    } else {
        if (c->held) {   /* a held sample is no measurement: neither learnt from nor estimated on */
            d = c->disturbance.d;
        } else {
            surrogate_set_settled(&c->mpc, schedule_update(&c->schedule, mean - r));
            d = disturbance_update(&c->disturbance, mean, c->mpc.y_next);
        }
        if (!c->history.by_phase) window_state(&c->history, c->mpc.x);
        u = surrogate_step(&c->mpc, r, d, phase);
    }
    history_push(&c->history.u, u, c->history.kernel, c->history.m);
    c->command = u;
}

/* -- model.h -------------------------------------------------------------------------- */
#if PHASED
/* The per-phase tables (megabytes) are paged in lazily: a first access in a step costs a page
   fault. Read one value per page of each at instantiation, so that no step waits for one
   (a real-time target would also lock them in memory). */
static void prefault_tables(void) {
    volatile double sink = 0.0;
    size_t i, k;
    for (i = 0; i < N_PHASE_TABLES; i++)
        for (k = 0; k < PHASE_ROW[i] * PERIOD; k += 512) sink += PHASE_TABLE[i][k];
    (void)sink;
}
#endif

static void *alloc(AllocateFn allocate, size_t n, size_t size) { return allocate(n ? n : 1, size); }

Controller *controller_new(AllocateFn allocate, FreeFn free_memory) {
    Controller *c = (Controller *)allocate(1, sizeof(Controller));
    SurrogateMPC *m;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    if (!c) return NULL;
    memset(c, 0, sizeof *c);
    m = &c->mpc;
    mpc_step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    c->history.y.raw = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.y.smooth = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.u.raw = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.u.smooth = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.phi = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.lin_phi = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.lin_y = (double *)alloc(allocate, KEEP, sizeof(double));
    c->history.lin_u = (double *)alloc(allocate, KEEP, sizeof(double));
    m->x = (double *)alloc(allocate, NX, sizeof(double));
    m->arg = (const casadi_real **)alloc(allocate, (size_t)sz_arg, sizeof(casadi_real *));
    m->res = (casadi_real **)alloc(allocate, (size_t)sz_res, sizeof(casadi_real *));
    m->iw = (casadi_int *)alloc(allocate, (size_t)sz_iw, sizeof(casadi_int));
    m->w = (casadi_real *)alloc(allocate, (size_t)sz_w, sizeof(casadi_real));
    if (!c->history.y.raw || !c->history.y.smooth || !c->history.u.raw || !c->history.u.smooth || !c->history.phi ||
        !c->history.lin_phi || !c->history.lin_y || !c->history.lin_u || !m->x ||
        !m->arg || !m->res || !m->iw || !m->w) {
        controller_free(c, free_memory);
        return NULL;
    }
#if PHASED
    prefault_tables();
#endif
    return c;
}

void controller_free(Controller *c, FreeFn free_memory) {
    if (!c) return;
    free_memory(c->history.y.raw); free_memory(c->history.y.smooth);
    free_memory(c->history.u.raw); free_memory(c->history.u.smooth); free_memory(c->history.phi);
    free_memory(c->history.lin_phi); free_memory(c->history.lin_y); free_memory(c->history.lin_u);
    free_memory(c->mpc.x); free_memory((void *)c->mpc.arg); free_memory(c->mpc.res);
    free_memory(c->mpc.iw); free_memory(c->mpc.w);
    free_memory(c);
}

void controller_reset(Controller *c, double t0, Variables *v) {
    c->clock.t0 = t0; c->clock.k = 0;
    c->sum = 0.0; c->count = 0; c->rejected = 0; c->last_good = 0.0;
    c->held = HOLD_SAMPLES;   /* no good value yet: the first period without one ramps */
    c->flag = STATUS_OK;
    c->started = 0;
    c->history.y.n = 0; c->history.y.head = KEEP - 1; c->history.u.n = 0; c->history.u.head = KEEP - 1;
    c->history.phi_n = 0; c->history.phi_head = KEEP - 1; c->history.fraction = 0.0;
    c->history.valid_n = 0;
    surrogate_reset(&c->mpc);
    schedule_reset(&c->schedule);
    c->disturbance.d = 0.0;
    c->command = 0.0;
    v->real[VR_F_cmd] = 0.0; v->real[VR_solve_time] = 0.0; v->integer[VR_status] = STATUS_WARMING_UP;
    v->integer[VR_settled] = 0;
}

const char *controller_configure(Controller *c, const Variables *v, char *msg, size_t size) {
    const char *what = NULL;
    SurrogateMPC *m = &c->mpc;
    if (!(fabs(v->real[VR_sample_period] - MODEL_DT) <= 1e-9)) what = "sample_period";
    else if (!(fabs(v->real[VR_horizon] - GEN_HORIZON) <= 1e-9)) what = "horizon";
    else if (v->integer[VR_n_moves] != N_MOVES) what = "n_moves";
    else if (v->integer[VR_soft_points] != GEN_SOFT_POINTS) what = "soft_points";
    else if (v->integer[VR_blocking] != GEN_BLOCKING) what = "blocking";
    if (what) {
        snprintf(msg, size, "ControllerC was generated for sample_period %g s, horizon %g s, n_moves %d, "
                 "soft_points %d, blocking %d; %s differs: rebuild it with build_fmus.py", MODEL_DT, GEN_HORIZON,
                 N_MOVES, GEN_SOFT_POINTS, GEN_BLOCKING, what);
        return msg;
    }
    if (v->integer[VR_memory_smoothing] > RECENT) {   /* WindowHistory: within the recent window */
        snprintf(msg, size, "ControllerC: memory_smoothing %d exceeds the model's recent window of %d samples",
                 v->integer[VR_memory_smoothing], RECENT);
        return msg;
    }
    /* SampledMPC and SurrogateMPC take their settings */
    m->weights[W_q_track] = v->real[VR_q_track];
    m->weights[W_F_cap] = v->real[VR_F_cap];
    m->weights[W_du_max] = v->real[VR_rate_limit] * MODEL_DT;
    m->weights[W_y_min] = v->real[VR_M1_min];
    m->weights[W_y_max] = v->real[VR_M1_max];
    m->weights[W_w_slack] = W_SLACK;
    m->weights[W_w_slack_l1] = W_SLACK_L1;
    m->r_move = v->real[VR_r_move]; m->r_period = v->real[VR_r_period];
    m->r_move_settled = v->real[VR_r_move_settled]; m->r_period_settled = v->real[VR_r_period_settled];
    m->F_cap = v->real[VR_F_cap];
    m->warmup_gain = v->real[VR_warmup_gain];
    m->max_attempts = v->integer[VR_max_attempts];
    surrogate_set_settled(m, 0);   /* fast learning to begin with */
    c->history.m = v->integer[VR_memory_smoothing];
    c->history.by_phase = v->integer[VR_phase_source] == 1 && PERIOD > 0;   /* no period: no phase */
    binomial_kernel(c->history.kernel, c->history.m);
    c->schedule.ratio = v->real[VR_settle_ratio];
    c->disturbance.gain = v->real[VR_disturbance_gain];
    c->lo = v->real[VR_M1_plausible_min];
    c->hi = v->real[VR_M1_plausible_max];
    return NULL;
}

void controller_step(Controller *c, double t, Variables *v) {
    sampled_step(c, t, v->real[VR_M1_meas], v->real[VR_M1_ref], v->real[VR_phase], v->integer[VR_phase_valid] != 0);
    v->real[VR_F_cmd] = c->command;
    v->real[VR_solve_time] = c->mpc.solve_time;
    v->integer[VR_status] = c->flag ? c->flag : c->mpc.status;   /* a rejection takes precedence */
    v->integer[VR_settled] = c->schedule.settled;
}
