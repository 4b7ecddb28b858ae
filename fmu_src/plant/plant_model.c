/* plant_model.c - the FiveBarPlant model: the five-bar's full-coordinate DAE stepped with fixed RK4
 * substeps and projection, or error-controlled Dormand-Prince 5(4) when solver.tol > 0 (core/fivebar.c), encoder quantization and seeded noise, initial pose from
 * the IGM. Layer: model (plugs into the FMI layer through fmi/model.h). */
#include <math.h>
#include <string.h>

#include "core/fivebar.h"
#include "fmi/instance.h"
#include "fmi/model.h"
#include "core/fivebar_model_params.h" /* after model.h: uses the generated F64_* */

#define TWO_PI 6.283185307179586476925286766559
#define MAX_SUBSTEPS 10000000.0 /* per communication step: beyond this a step is refused */
#define MIN_TOL 1e-13           /* solver.tol below this (and > 0) cannot be met in double precision */

struct ModelState {
    double f64[MODEL_N_FLOAT64]; /* every Float64 variable, by F64_* index */
    int32_t i32[MODEL_N_INT32];  /* every Int32 variable, by I32_* index */
    FbParams p;                  /* assembled from the parameters at initialization */
    double q[4], dq[4];          /* full coordinates (q11, p1, q21, p2) and rates */
    uint64_t rng;                /* splitmix64 state of the encoder noise */
    double h_next;               /* Dormand-Prince: the step size carried to the next communication step */
    int32_t initialized;         /* q, dq and the outputs are valid */
    int32_t reserved;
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
    if (s->f64[F64_encoder_noise_std] > 0.0) gauss_pair(&s->rng, noise);
    fb_end_effector(p, s->q, x);
    fb_end_effector_velocity(p, s->q, s->dq, dx);
    fb_constraint(p, s->q, phi);
    s->f64[F64_q11] = encoder(s, s->q[0], noise[0]);
    s->f64[F64_q21] = encoder(s, s->q[2], noise[1]);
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
    s->f64[F64_energy] = fb_energy(p, s->q, s->dq);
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
    s->rng = (uint64_t)(int64_t)s->i32[I32_seed];
    s->h_next = 0.0;
    update_outputs(s);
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

FmuStatus model_do_step(FmuInstance *inst, double t, double h)
{
    ModelState *s = inst->model;
    const double h_max = s->f64[F64_solver_h_max];
    const double tau[2] = {s->f64[F64_tau1], s->f64[F64_tau2]};
    double q[4], dq[4];
    int st;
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
    st = s->f64[F64_solver_tol] > 0.0
        ? fb_integrate_dp54(&s->p, q, dq, tau, h, h_max, s->f64[F64_solver_tol], &s->h_next, NULL)
        : fb_integrate(&s->p, q, dq, tau, h, h_max);
    if (st != FB_OK) {
        /* the state stays at t: the master may retry with a smaller step or stop */
        fmu_log(inst, FMU_DISCARD, FMU_LOG_DISCARD,
                "integration from t = %g over %g s failed (%s); state kept at t, retry with a smaller step",
                t, h, st == FB_ERR_SINGULAR ? "singular KKT matrix" : "non-finite state");
        return FMU_DISCARD;
    }
    memcpy(s->q, q, sizeof q);
    memcpy(s->dq, dq, sizeof dq);
    update_outputs(s);
    return FMU_OK;
}
