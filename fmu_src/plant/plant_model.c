/* plant_model.c - the FiveBarPlant model: the five-bar's full-coordinate DAE stepped with fixed RK4
 * substeps and projection, or error-controlled Dormand-Prince 5(4) when solver.tol > 0 (core/fivebar_dynamics.c),
 * encoder quantization and seeded noise, an external pose sensor (sampled, delayed, noisy, with dropouts),
 * initial pose from the IGM. Layer: model (plugs into the FMI layer through fmi/model.h). */
#include <math.h>
#include <string.h>

#include "core/fivebar.h"
#include "fmi/instance.h"
#include "fmi/model.h"
#include "core/fivebar_model_params.h" /* after model.h: uses the generated F64_* */

#define TWO_PI 6.283185307179586476925286766559
#define MAX_SUBSTEPS 10000000.0 /* per communication step: beyond this a step is refused */
#define MIN_TOL 1e-13           /* solver.tol below this (and > 0) cannot be met in double precision */
#define CAM_QUEUE 512            /* external-sensor samples in flight (build_scripts/variables.py CAM_QUEUE) */

/* One external-sensor sample: taken at t (the true pose in the camera's frame plus noise), output from
 * t + cam.latency; t_rep the time the sensor reports for it (t - cam.age_bias - its jitter: cam_age = now - t_rep). */
typedef struct {
    double t, x, y, t_rep;
} CamSample;

struct ModelState {
    double f64[MODEL_N_FLOAT64]; /* every Float64 variable, by F64_* index */
    int32_t i32[MODEL_N_INT32];  /* every Int32 variable, by I32_* index */
    FbParams p;                  /* assembled from the parameters at initialization */
    double q[4], dq[4];          /* full coordinates (q11, p1, q21, p2) and rates */
    uint64_t rng;                /* splitmix64 state of the encoder noise */
    double h_next;               /* Dormand-Prince: the step size carried to the next communication step */
    int32_t initialized;         /* q, dq and the outputs are valid */
    int32_t reserved;
    /* external pose sensor: sample j is taken at cam_t0 + j / cam.rate; taken samples wait in a ring */
    uint64_t cam_rng;            /* splitmix64 state of the sensor's noise and dropouts (seed cam.seed) */
    double cam_t0;               /* start time */
    int64_t cam_j;               /* index of the next sample to take */
    CamSample cam_q[CAM_QUEUE];  /* taken, not yet delivered: cam_q[(cam_head + i) % CAM_QUEUE], i < cam_n */
    int32_t cam_head, cam_n;
    CamSample cam_out;           /* the latest delivered sample */
    int32_t cam_have;            /* cam_out is valid */
    int32_t cam_reserved;
    int64_t cam_overflow;        /* samples dropped because the queue was full (a long communication step) */
    uint64_t cam_jit_rng;        /* splitmix64 state of the timestamp jitter: its own, so the noise and dropout
                                  * draws are those of before whatever cam.age_jitter is */
};

size_t model_state_size(void) { return sizeof(ModelState); }

void model_defaults(FmuInstance *inst)
{
    ModelState *s = inst->model;
    int k;
    for (k = 0; k < MODEL_N_VARIABLES; k++) {
        const FmuVariable *v = &MODEL_VARIABLES[k];
        if (v->type == FMU_FLOAT64) s->f64[v->index] = v->start_float64;
        else if (v->type == FMU_INT32) s->i32[v->index] = v->start_int32;
    }
    s->initialized = 0;
}

/* ------------------------------------------------------------------ noise (deterministic per seed) */

static uint64_t splitmix64(uint64_t *state)
{
    uint64_t z = (*state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

/* Two independent N(0, 1) samples (Box-Muller). */
static void gauss_pair(uint64_t *state, double out[2])
{
    const double u1 = ((double)(splitmix64(state) >> 11) + 1.0) * (1.0 / 9007199254740992.0); /* (0, 1] */
    const double u2 = (double)(splitmix64(state) >> 11) * (1.0 / 9007199254740992.0);         /* [0, 1) */
    const double r = sqrt(-2.0 * log(u1));
    out[0] = r * cos(TWO_PI * u2);
    out[1] = r * sin(TWO_PI * u2);
}

/* ------------------------------------------------------------------ outputs */

static double encoder(const ModelState *s, double q, double noise)
{
    const int32_t counts = s->i32[I32_encoder_counts_per_rev];
    double out = q;
    if (counts > 0) {
        const double delta = TWO_PI / (double)counts;
        out = delta * floor(q / delta + 0.5);
    }
    return out + s->f64[F64_encoder_noise_std] * noise;
}

/* Outputs at a communication point; draws the encoder noise of this point from the instance's generator. */
static void update_outputs(ModelState *s)
{
    const FbParams *p = &s->p;
    double noise[2] = {0.0, 0.0}, x[2], dx[2], phi[2];
    FbTrig t; /* the pose's sines and cosines, once for every output */
    if (s->f64[F64_encoder_noise_std] > 0.0) gauss_pair(&s->rng, noise);
    fb_trig_q(s->q, &t);
    fb_end_effector_trig(p, &t, x);
    fb_end_effector_velocity_trig(p, &t, s->dq, dx);
    fb_constraint_trig(p, &t, phi);
    /* a constant offset per joint (the encoder's zero off the kinematic zero: reading minus true angle) */
    s->f64[F64_q11] = encoder(s, s->q[0] + s->f64[F64_encoder_offset1], noise[0]);
    s->f64[F64_q21] = encoder(s, s->q[2] + s->f64[F64_encoder_offset2], noise[1]);
    s->f64[F64_dq11] = s->dq[0];
    s->f64[F64_dq21] = s->dq[2];
    s->f64[F64_x] = x[0];
    s->f64[F64_y] = x[1];
    s->f64[F64_vx] = dx[0];
    s->f64[F64_vy] = dx[1];
    s->f64[F64_p1] = s->q[1];
    s->f64[F64_p2] = s->q[3];
    s->f64[F64_kappa] = sin(s->q[3] - s->q[1]);
    s->i32[I32_assembly_mode] = (s->f64[F64_kappa] > 0.0) - (s->f64[F64_kappa] < 0.0);
    s->f64[F64_constraint_error] = hypot(phi[0], phi[1]);
    s->f64[F64_energy] = fb_energy_trig(p, &t, s->dq);
}

/* ------------------------------------------------------------------ external pose sensor */

static double cam_sample_time(const ModelState *s, int64_t j)
{
    return s->cam_t0 + (double)j / s->f64[F64_cam_rate];
}

/* Take sample cam_j of the pose of q at time t: noise and the dropout draw (always both, so the
 * sequence of draws does not depend on the dropout probability), queued unless dropped; 1 when the queue was
 * full (the initialization check bounds latency x rate; a communication step longer than the queue's free
 * part still fills it) and the sample is lost. */
static int cam_take(ModelState *s, const double q[4], double t)
{
    double x[2], n[2], jit[2];
    double u;
    gauss_pair(&s->cam_rng, n);
    gauss_pair(&s->cam_jit_rng, jit);
    u = (double)(splitmix64(&s->cam_rng) >> 11) * (1.0 / 9007199254740992.0); /* [0, 1) */
    s->cam_j++;
    if (u < s->f64[F64_cam_dropout]) return 0;
    fb_end_effector(&s->p, q, x);
    if (s->cam_n >= CAM_QUEUE) {
        s->cam_overflow++;
        return 1;
    }
    {
        CamSample *c = &s->cam_q[(s->cam_head + s->cam_n) % CAM_QUEUE];
        /* the pose in the camera's frame: R(-cam.rotation) (x - offset) */
        const double th = s->f64[F64_cam_rotation], ct = cos(th), st = sin(th);
        const double dx = x[0] - s->f64[F64_cam_offset_x], dy = x[1] - s->f64[F64_cam_offset_y];
        c->t = t;
        c->x = ct * dx + st * dy + s->f64[F64_cam_noise_std] * n[0];
        c->y = -st * dx + ct * dy + s->f64[F64_cam_noise_std] * n[1];
        c->t_rep = t - s->f64[F64_cam_age_bias] - s->f64[F64_cam_age_jitter] * jit[0];
        s->cam_n++;
    }
    return 0;
}

/* 1, 10, 100, ...: the counts at which a lost sample is reported (the log stays short over a long run) */
static int is_power_of_ten(int64_t n)
{
    while (n >= 10 && n % 10 == 0) n /= 10;
    return n == 1;
}

/* Deliver every queued sample whose latency has passed by time t, then write the outputs of time t. */
static void cam_outputs(ModelState *s, double t)
{
    const double eps = 1e-9 / s->f64[F64_cam_rate];
    while (s->cam_n > 0 && s->cam_q[s->cam_head].t + s->f64[F64_cam_latency] <= t + eps) {
        s->cam_out = s->cam_q[s->cam_head];
        memset(&s->cam_q[s->cam_head], 0, sizeof(CamSample)); /* a free slot is all zero (doStep's Discard) */
        s->cam_have = 1;
        s->cam_head = (s->cam_head + 1) % CAM_QUEUE;
        s->cam_n--;
    }
    s->f64[F64_x_cam] = s->cam_have ? s->cam_out.x : 0.0;
    s->f64[F64_y_cam] = s->cam_have ? s->cam_out.y : 0.0;
    s->f64[F64_cam_age] = s->cam_have ? t - s->cam_out.t_rep : 0.0; /* what the sensor reports */
    s->i32[I32_cam_valid] = s->cam_have;
}

static void cam_start(ModelState *s, double t0)
{
    s->cam_rng = (uint64_t)(int64_t)s->i32[I32_cam_seed] ^ 0xCA3E5A3E5ull; /* not the encoders' sequence */
    s->cam_jit_rng = (uint64_t)(int64_t)s->i32[I32_cam_seed] ^ 0x7135E7A3Bull;
    s->cam_t0 = t0;
    s->cam_j = 0;
    s->cam_head = s->cam_n = 0;
    memset(s->cam_q, 0, sizeof s->cam_q);
    s->cam_have = 0;
    s->cam_overflow = 0;
    memset(&s->cam_out, 0, sizeof s->cam_out);
    if (s->i32[I32_cam_enabled]) (void)cam_take(s, s->q, t0);
    cam_outputs(s, t0);
}

/* ------------------------------------------------------------------ initialization */

static void assemble_params(const ModelState *s, FbParams *p)
{
    fb_params_from_f64(s->f64, p);
}

/* Cross-parameter checks (plant.params.validate) and the initial state; logs and returns FMU_ERROR on the
 * first value that cannot work. */
static FmuStatus compute_initial_state(FmuInstance *inst)
{
    ModelState *s = inst->model;
    FbParams *p = &s->p;
    const double x0[2] = {s->f64[F64_init_x], s->f64[F64_init_y]};
    const double v0[2] = {s->f64[F64_init_vx], s->f64[F64_init_vy]};
    const int wm[2] = {s->i32[I32_init_working_mode1], s->i32[I32_init_working_mode2]};
    double qa[2], pa[2], Ji[4], t1[2], ddq[4], reach[2][2];
    const double tau0[2] = {0.0, 0.0};
    int i, leg, st, cfg;
    s->initialized = 0;
    assemble_params(s, p);
    {
        char msg[256];
        if (fb_check_geometry(p, reach, msg, sizeof msg)) {
            fmu_error(inst, "%s", msg);
            return FMU_ERROR;
        }
    }
    if (s->f64[F64_solver_tol] > 0.0 && s->f64[F64_solver_tol] < MIN_TOL) {
        fmu_error(inst, "solver.tol = %g must be 0 (fixed-step RK4) or >= %g (Dormand-Prince 5(4))",
                  s->f64[F64_solver_tol], MIN_TOL);
        return FMU_ERROR;
    }
    for (i = 0; i < 2; i++)
        if (wm[i] != 1 && wm[i] != -1) {
            fmu_error(inst, "init.working_mode%d = %d must be +1 or -1", i + 1, (int)wm[i]);
            return FMU_ERROR;
        }
    st = fb_igm(p, x0, wm, qa, &leg);
    if (st == FB_ERR_ON_BASE) {
        fmu_error(inst, "init.x = %g, init.y = %g is on base joint A%d1: unreachable", x0[0], x0[1], leg);
        return FMU_ERROR;
    }
    if (st != FB_OK) {
        const double bx = leg == 1 ? -0.5 * p->d : 0.5 * p->d;
        fmu_error(inst, "init.x = %g, init.y = %g is out of reach of leg %d (%g m from A%d1, reach [%g, %g] m)",
                  x0[0], x0[1], leg, hypot(x0[0] - bx, x0[1]), leg, reach[leg - 1][0], reach[leg - 1][1]);
        return FMU_ERROR;
    }
    cfg = fb_classify(p, qa, x0);
    if (cfg == FB_DEGENERATE) {
        fmu_error(inst, "init.x = %g, init.y = %g puts the elbows on top of each other (degenerate pose)", x0[0], x0[1]);
        return FMU_ERROR;
    }
    if (cfg == FB_TYPE1) {
        double sm[2];
        fb_leg_type1_measures(p, qa, x0, sm);
        fmu_error(inst, "init.x = %g, init.y = %g is at a Type 1 singularity (sin(p_i - q_i1) = %g, %g; "
                        "|.| must be >= %g)", x0[0], x0[1], sm[0], sm[1], FB_TYPE1_TOL);
        return FMU_ERROR;
    }
    if (cfg == FB_TYPE2) {
        fmu_error(inst, "init.x = %g, init.y = %g is at a Type 2 singularity (kappa = %g; |kappa| must be >= %g)",
                  x0[0], x0[1], fb_kappa(p, qa, x0), FB_TYPE2_TOL);
        return FMU_ERROR;
    }
    fb_passive_angles(p, qa, x0, pa);
    if (fb_J_inv(p, qa, x0, Ji) != FB_OK) {
        fmu_error(inst, "init.x = %g, init.y = %g: J_inv is singular", x0[0], x0[1]);
        return FMU_ERROR;
    }
    s->q[0] = qa[0]; s->q[1] = pa[0]; s->q[2] = qa[1]; s->q[3] = pa[1];
    /* qa' = J_inv x'; p_i' = n(p_i).(x' - lp n(q_i1) q_i1') / ld */
    s->dq[0] = Ji[0] * v0[0] + Ji[1] * v0[1];
    s->dq[2] = Ji[2] * v0[0] + Ji[3] * v0[1];
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        const double a = qa[i], b = pa[i], da = s->dq[2 * i];
        t1[0] = v0[0] + L->lp * sin(a) * da;
        t1[1] = v0[1] - L->lp * cos(a) * da;
        s->dq[2 * i + 1] = (-sin(b) * t1[0] + cos(b) * t1[1]) / L->ld;
    }
    if (fb_forward_dynamics(p, s->q, s->dq, tau0, 1, ddq, NULL) != FB_OK) {
        fmu_error(inst, "the mass matrix with these inertias is singular at init.x = %g, init.y = %g", x0[0], x0[1]);
        return FMU_ERROR;
    }
    if (s->i32[I32_cam_enabled] && s->f64[F64_cam_latency] * s->f64[F64_cam_rate] >= CAM_QUEUE - 2) {
        fmu_error(inst, "cam.latency = %g s at cam.rate = %g Hz keeps %g samples in flight (at most %d)",
                  s->f64[F64_cam_latency], s->f64[F64_cam_rate], s->f64[F64_cam_latency] * s->f64[F64_cam_rate],
                  CAM_QUEUE - 2);
        return FMU_ERROR;
    }
    s->rng = (uint64_t)(int64_t)s->i32[I32_seed];
    s->h_next = 0.0;
    update_outputs(s);
    cam_start(s, inst->start_time);
    s->initialized = 1;
    return FMU_OK;
}

FmuStatus model_enter_initialization(FmuInstance *inst)
{
    inst->model->initialized = 0;
    return FMU_OK;
}

FmuStatus model_exit_initialization(FmuInstance *inst)
{
    return compute_initial_state(inst);
}

/* ------------------------------------------------------------------ values */

FmuStatus model_set_float64(FmuInstance *inst, const FmuVariable *v, double value)
{
    ModelState *s = inst->model;
    s->f64[v->index] = value;
    if (v->causality == FMU_PARAMETER) s->initialized = 0;
    return FMU_OK;
}

FmuStatus model_set_int32(FmuInstance *inst, const FmuVariable *v, int32_t value)
{
    ModelState *s = inst->model;
    if ((v->vr == VR_init_working_mode1 || v->vr == VR_init_working_mode2) && value != 1 && value != -1) {
        fmu_error(inst, "%s = %d must be +1 or -1", v->name, (int)value);
        return FMU_ERROR;
    }
    s->i32[v->index] = value;
    if (v->causality == FMU_PARAMETER) s->initialized = 0;
    return FMU_OK;
}

FmuStatus model_set_boolean(FmuInstance *inst, const FmuVariable *v, int value)
{
    (void)value;
    fmu_error(inst, "%s is not a Boolean", v->name);
    return FMU_ERROR;
}

FmuStatus model_set_string(FmuInstance *inst, const FmuVariable *v, const char *value)
{
    (void)value;
    fmu_error(inst, "%s is not a String", v->name);
    return FMU_ERROR;
}

/* In initialization mode the outputs (initial unknowns) are computed from the parameters set so far. */
static FmuStatus ensure_outputs(FmuInstance *inst, const FmuVariable *v)
{
    if (v->causality != FMU_OUTPUT || inst->model->initialized) return FMU_OK;
    if (inst->state == FMU_STATE_INIT) return compute_initial_state(inst);
    fmu_error(inst, "%s is not available: the FMU has no valid state", v->name);
    return FMU_ERROR;
}

FmuStatus model_get_float64(FmuInstance *inst, const FmuVariable *v, double *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    if (st != FMU_OK) return st;
    *value = inst->model->f64[v->index];
    return FMU_OK;
}

FmuStatus model_get_int32(FmuInstance *inst, const FmuVariable *v, int32_t *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    if (st != FMU_OK) return st;
    *value = inst->model->i32[v->index];
    return FMU_OK;
}

FmuStatus model_get_boolean(FmuInstance *inst, const FmuVariable *v, int *value)
{
    (void)value;
    fmu_error(inst, "%s is not a Boolean", v->name);
    return FMU_ERROR;
}

FmuStatus model_get_string(FmuInstance *inst, const FmuVariable *v, const char **value)
{
    (void)value;
    fmu_error(inst, "%s is not a String", v->name);
    return FMU_ERROR;
}

/* ------------------------------------------------------------------ stepping */

/* The plant keeps everything in its ModelState. */
void model_free_data(FmuInstance *inst) { (void)inst; }

FmuStatus model_state_restored(FmuInstance *inst)
{
    (void)inst;
    return FMU_OK;
}

/* Over `span` from (q, dq): fixed RK4 substeps, or Dormand-Prince 5(4) when solver.tol > 0. */
static int integrate(ModelState *s, double q[4], double dq[4], const double tau[2], double span, double h_max)
{
    return s->f64[F64_solver_tol] > 0.0
        ? fb_integrate_dp54(&s->p, q, dq, tau, span, h_max, s->f64[F64_solver_tol], &s->h_next, NULL)
        : fb_integrate(&s->p, q, dq, tau, span, h_max);
}

FmuStatus model_do_step(FmuInstance *inst, double t, double h)
{
    ModelState *s = inst->model;
    const double h_max = s->f64[F64_solver_h_max];
    const double tau[2] = {s->f64[F64_tau1], s->f64[F64_tau2]};
    double q[4], dq[4], h_next0;
    int st, lost = 0;
    if (!s->initialized) {
        fmu_error(inst, "no valid state to step from");
        return FMU_ERROR;
    }
    if (h / h_max > MAX_SUBSTEPS) {
        fmu_error(inst, "communicationStepSize = %g would need more than %g internal steps of solver.h_max = %g", h,
                  MAX_SUBSTEPS, h_max);
        return FMU_ERROR;
    }
    memcpy(q, s->q, sizeof q);
    memcpy(dq, s->dq, sizeof dq);
    h_next0 = s->h_next; /* a piece integrated before a later one fails has moved it: restored on Discard */
    if (s->i32[I32_cam_enabled]) {
        /* integrate piecewise to each sample time inside the step (none when the samples fall on the
         * communication points, so the sensor does not change the trajectory's numerics there) */
        const double eps = 1e-9 * h;
        const uint64_t rng0 = s->cam_rng, jit0 = s->cam_jit_rng;
        const int64_t j0 = s->cam_j;
        const int32_t n0 = s->cam_n; /* samples are only appended: restoring cam_n forgets the new ones */
        const int64_t lost0 = s->cam_overflow;
        double done = 0.0, ts;       /* offsets from t: a sample at the step's end integrates exactly h */
        st = FB_OK;
        while ((ts = cam_sample_time(s, s->cam_j)) - t <= h + eps) {
            const double to = ts - t >= h - eps ? h : ts - t;
            if (to > done + eps) {
                st = integrate(s, q, dq, tau, to - done, h_max);
                if (st != FB_OK) break;
                done = to;
            }
            (void)cam_take(s, q, ts);
        }
        if (st == FB_OK && h > done + eps) st = integrate(s, q, dq, tau, h - done, h_max);
        if (st != FB_OK) { /* the sensor back at t too: a retried step draws the same samples */
            int32_t i;
            for (i = n0; i < s->cam_n; i++) /* the slots it filled, free again (zero): byte for byte t's state */
                memset(&s->cam_q[(s->cam_head + i) % CAM_QUEUE], 0, sizeof(CamSample));
            s->cam_rng = rng0;
            s->cam_jit_rng = jit0;
            s->cam_j = j0;
            s->cam_n = n0;
            s->cam_overflow = lost0;
        } else if (s->cam_overflow > lost0) {
            int64_t k;
            lost = 1;
            for (k = lost0 + 1; k <= s->cam_overflow; k++)
                if (is_power_of_ten(k)) {
                    fmu_warning(inst, "t = %g: external-sensor queue full (%d samples in flight): %lld sample%s "
                                "lost so far (a communication step of %g s at cam.rate = %g Hz and cam.latency = %g s)",
                                t, CAM_QUEUE, (long long)k, k == 1 ? "" : "s", h, s->f64[F64_cam_rate],
                                s->f64[F64_cam_latency]);
                    break;
                }
        }
    } else {
        st = integrate(s, q, dq, tau, h, h_max);
    }
    if (st != FB_OK) {
        /* the state stays at t: the master may retry with a smaller step or stop */
        s->h_next = h_next0;
        fmu_log(inst, FMU_DISCARD, FMU_LOG_DISCARD,
                "integration from t = %g over %g s failed (%s); state kept at t, retry with a smaller step",
                t, h, st == FB_ERR_SINGULAR ? "singular KKT matrix"
                      : st == FB_ERR_MIN_STEP ? "Dormand-Prince step below 1e-12 s: solver.tol cannot be met"
                                              : "non-finite state");
        return FMU_DISCARD;
    }
    memcpy(s->q, q, sizeof q);
    memcpy(s->dq, dq, sizeof dq);
    update_outputs(s);
    cam_outputs(s, t + h);
    return lost ? FMU_WARNING : FMU_OK;
}
