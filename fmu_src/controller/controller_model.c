/* controller_model.c - the FiveBarController model: inputs check, reference (table or inputs), pose
 * estimator, Cartesian computed-torque law, torque limit; a line-by-line port of
 * controller/python_controller.py (PythonController.do_step; its module docstring is the specification:
 * step algorithm, initialization decisions, start check, status codes). Layer: model (plugs into the FMI
 * layer through fmi/model.h); estimators.c (+ estimator_ekf.c, estimator_fused.c), laws.c, lqr.c and reference.c are its parts.
 *
 * Timing (design section 7): doStep(t, H) samples the inputs set before it, computes tau_k and holds it over
 * [t, t + H): the outputs after doStep(t, H) are those of time t.
 *
 * Status output: 0 ok; faults 1 non-finite measurement, 2 out-of-range measurement, 3 no consistent assembly,
 * 4 estimator divergence, 5 non-finite torque: zero torque, logged once, latched until reset; the doStep where
 * the fault appears returns Warning (ctrl.warn_on_fault = true, the default) or OK (false: for importers that
 * stop at any Warning, such as fmusim and OMSimulator); 6 waiting for a measurement consistent with the
 * reference start (zero torque, logged once as an event, doStep returns OK: waiting is normal operation, not
 * latched: the initialization is retried at the next step).
 *
 * Outputs after exitInitializationMode (before the first doStep): x_des, y_des the reference at the start
 * time; x_est, y_est the pose of the current measurement when it is consistent with the reference start (else
 * the reference pose), kappa_est there, assembly_mode_est from init.assembly_mode or the same decision as the
 * first step; err their distance; zero torque, velocities and criterion; status 0. The same values are the
 * initial unknowns read in initialization mode, from the parameters and inputs set so far.
 *
 * Initialization decisions (as the Python reference): working modes init.working_mode1/2, or (either 0) the
 * pair whose IGM of the reference pose is nearest the encoders; assembly mode init.assembly_mode, or (0) the
 * DGM branch nearest the reference pose (est.pose_source 0) / sign(kappa(x_meas)) (1). The trajectory's JSON
 * sidecar is not read: the reference decides from the measurements, not from the plan's promise, so the C
 * port needs no JSON parser (the Python reference only cross-checks the sidecar and logs a warning). The one
 * difference this leaves: a malformed sidecar is refused by the Python player (and `fivebar check`), ignored here.
 *
 * Memory: the trajectory table is read at exitInitializationMode into inst->model_data (one allocation pair,
 * the instance owns it, freed by model_free_data); doStep allocates nothing. The FMU state (ModelState) holds
 * values only, among them the resolved path of the table; setFMUstate reloads the table when the restoring
 * instance holds another one (or none: a fresh instance). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "controller/estimators.h"
#include "controller/laws.h"
#include "controller/lqr.h"
#include "controller/reference.h"
#include "core/fivebar.h"
#include "fmi/instance.h"
#include "fmi/model.h"
#include "core/fivebar_model_params.h" /* after model.h: uses the generated F64_* */

#define PI 3.14159265358979323846264338327950288
#define Q_MAX (4.0 * PI) /* rad: an encoder reading beyond two turns is not a five-bar's */
#define DQ_MAX 1.0e3     /* rad/s */
#define DEFAULT_REF_FILE "default_crossing.csv" /* in resources/ */

static const char *const STATUS_TEXT[] = {
    "ok", "non-finite measurement", "out-of-range measurement", "no consistent assembly (DGM circles miss)",
    "estimator divergence", "non-finite torque", "waiting for a measurement consistent with the reference start"};

struct ModelState {
    double f64[MODEL_N_FLOAT64]; /* every Float64 variable, by F64_* index */
    int32_t i32[MODEL_N_INT32];  /* every Int32 variable, by I32_* index */
    int32_t b[MODEL_N_BOOLEAN];  /* every Boolean variable, by BOOL_* index */
    char ref_file[CTRL_PATH_MAX]; /* the parameter ref.file */
    char ref_path[CTRL_PATH_MAX]; /* resolved path of the table this state plays ("" when ref.source = 1) */
    FbParams p;                   /* assembled from the parameters at initialization */
    CtrlEstimator est;
    double xi[2];                 /* integral of the error (anti-windup) */
    int32_t wm[2];                /* working modes decided at the first step */
    int32_t status;               /* latched fault (1..5) or 0 */
    int32_t started;              /* the estimator is initialized */
    int32_t waiting_logged;       /* status 6 was logged */
    int32_t initialized;          /* exitInitializationMode succeeded */
};

size_t model_state_size(void) { return sizeof(ModelState); }

/* What the instance reads from files (inst->model_data): the trajectory table and, for ctrl.law = 4, its gain
 * schedule. Allocated at the first initialization that needs a file, freed with the instance. */
typedef struct {
    CtrlTable *table;
    CtrlGains *gains;
} CtrlFiles;

static CtrlFiles *files_of(FmuInstance *inst) { return (CtrlFiles *)inst->model_data; }

static CtrlTable *table_of(FmuInstance *inst) { return files_of(inst) ? files_of(inst)->table : NULL; }

static CtrlGains *gains_of(FmuInstance *inst) { return files_of(inst) ? files_of(inst)->gains : NULL; }

static void *table_alloc(void *ctx, size_t n, size_t size) { return fmu_calloc((FmuInstance *)ctx, n, size); }

static void table_free(void *ctx, void *ptr) { fmu_free((FmuInstance *)ctx, ptr); }

static void free_table(FmuInstance *inst)
{
    if (!files_of(inst)) return;
    ctrl_table_free(files_of(inst)->table, table_free, inst);
    files_of(inst)->table = NULL;
}

static void free_gains(FmuInstance *inst)
{
    if (!files_of(inst)) return;
    ctrl_gains_free(files_of(inst)->gains, table_free, inst);
    files_of(inst)->gains = NULL;
}

void model_free_data(FmuInstance *inst)
{
    free_table(inst);
    free_gains(inst);
    if (inst->model_data) fmu_free(inst, inst->model_data);
    inst->model_data = NULL;
}

static FmuStatus ensure_files(FmuInstance *inst)
{
    if (inst->model_data) return FMU_OK;
    inst->model_data = fmu_calloc(inst, 1, sizeof(CtrlFiles));
    if (inst->model_data) return FMU_OK;
    fmu_error(inst, "out of memory for the trajectory table");
    return FMU_ERROR;
}

static void zero_outputs(ModelState *s)
{
    static const int f[] = {F64_tau1, F64_tau2, F64_x_est, F64_y_est, F64_vx_est, F64_vy_est, F64_x_des,
                            F64_y_des, F64_err, F64_kappa_est, F64_criterion};
    size_t k;
    for (k = 0; k < sizeof f / sizeof f[0]; k++) s->f64[f[k]] = 0.0;
    s->i32[I32_assembly_mode_est] = 0;
    s->i32[I32_status] = 0;
    s->i32[I32_cam_used] = 0;
    s->i32[I32_cam_rejected] = 0;
    s->i32[I32_cam_dropped] = 0;
    s->f64[F64_cam_std_est] = 0.0;
    s->b[BOOL_projecting] = 0;
    s->b[BOOL_saturated] = 0;
}

void model_defaults(FmuInstance *inst)
{
    ModelState *s = inst->model;
    int k;
    for (k = 0; k < MODEL_N_VARIABLES; k++) {
        const FmuVariable *v = &MODEL_VARIABLES[k];
        if (v->type == FMU_FLOAT64) s->f64[v->index] = v->start_float64;
        else if (v->type == FMU_INT32) s->i32[v->index] = v->start_int32;
        else if (v->type == FMU_BOOLEAN) s->b[v->index] = v->start_int32;
        else if (v->type == FMU_STRING && v->index == STR_ref_file) {
            const char *src = v->start_string ? v->start_string : "";
            strncpy(s->ref_file, src, CTRL_PATH_MAX - 1);
            s->ref_file[CTRL_PATH_MAX - 1] = '\0';
        }
    }
    s->ref_path[0] = '\0';
    s->initialized = 0;
    zero_outputs(s);
}

/* ------------------------------------------------------------------ values */

FmuStatus model_set_float64(FmuInstance *inst, const FmuVariable *v, double value)
{
    inst->model->f64[v->index] = value;
    return FMU_OK;
}

FmuStatus model_set_int32(FmuInstance *inst, const FmuVariable *v, int32_t value)
{
    inst->model->i32[v->index] = value;
    return FMU_OK;
}

FmuStatus model_set_boolean(FmuInstance *inst, const FmuVariable *v, int value)
{
    (void)inst;
    inst->model->b[v->index] = value ? 1 : 0; /* the layer lets only parameters through (ctrl.warn_on_fault) */
    return FMU_OK;
}

FmuStatus model_set_string(FmuInstance *inst, const FmuVariable *v, const char *value)
{
    if (strlen(value) >= CTRL_PATH_MAX) {
        fmu_error(inst, "%s = '%.60s...' is longer than %d characters", v->name, value, CTRL_PATH_MAX - 1);
        return FMU_ERROR;
    }
    strcpy(inst->model->ref_file, value);
    return FMU_OK;
}

static FmuStatus prepare(FmuInstance *inst);

/* In initialization mode an output (an initial unknown) is computed from what has been set so far. */
static FmuStatus ensure_outputs(FmuInstance *inst, const FmuVariable *v)
{
    return v->causality == FMU_OUTPUT && inst->state == FMU_STATE_INIT ? prepare(inst) : FMU_OK;
}

FmuStatus model_get_float64(FmuInstance *inst, const FmuVariable *v, double *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->f64[v->index];
    return st;
}

FmuStatus model_get_int32(FmuInstance *inst, const FmuVariable *v, int32_t *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->i32[v->index];
    return st;
}

FmuStatus model_get_boolean(FmuInstance *inst, const FmuVariable *v, int *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->b[v->index];
    return st;
}

FmuStatus model_get_string(FmuInstance *inst, const FmuVariable *v, const char **value)
{
    (void)v;
    *value = inst->model->ref_file;
    return FMU_OK;
}

/* ------------------------------------------------------------------ initialization */

static void assemble_params(const ModelState *s, FbParams *p)
{
    fb_params_from_f64(s->f64, p);
}

/* Cross-parameter checks (plant.params.validate and PythonController.initialize); the FMI layer has checked
 * each value against its range already. */
static FmuStatus validate(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    double reach[2][2];
    {
        char msg[256];
        if (fb_check_geometry(p, reach, msg, sizeof msg)) {
            fmu_error(inst, "%s", msg);
            return FMU_ERROR;
        }
    }
    if (s->i32[I32_est_pose_source] == 2 && s->i32[I32_est_method] != 1) {
        fmu_error(inst, "est.pose_source = 2 (fused) needs est.method = 1 (the EKF), not %d",
                  (int)s->i32[I32_est_method]);
        return FMU_ERROR;
    }
    if (!ctrl_law_name(s->i32[I32_ctrl_law])) {
        fmu_error(inst, "ctrl.law = %d is no law of this FMU", (int)s->i32[I32_ctrl_law]);
        return FMU_ERROR;
    }
    if (s->i32[I32_ctrl_law] == CTRL_LAW_LQR && s->i32[I32_ref_source] != 0) {
        fmu_error(inst, "ctrl.law = 4 (lqr) needs ref.source = 0: its gain schedule is computed along the "
                        "trajectory table");
        return FMU_ERROR;
    }
    if (!(s->f64[F64_ctrl_eps_sing] < 1.0)) {
        fmu_error(inst, "ctrl.eps_sing = %g must be < 1 (a band in |kappa|)", s->f64[F64_ctrl_eps_sing]);
        return FMU_ERROR;
    }
    if (!(s->f64[F64_ctrl_joint_eps_sing] < 1.0)) {
        fmu_error(inst, "ctrl.joint_eps_sing = %g must be < 1 (a band in |kappa|)", s->f64[F64_ctrl_joint_eps_sing]);
        return FMU_ERROR;
    }
    if (s->f64[F64_est_cam_adapt] > 0.0 && s->f64[F64_est_cam_adapt] < 1.0) {
        /* a running mean over fewer than one sample would overshoot (R_hat += (d - R_hat) / N) */
        fmu_error(inst, "est.cam_adapt = %g must be 0 (off) or >= 1 (samples)", s->f64[F64_est_cam_adapt]);
        return FMU_ERROR;
    }
    return FMU_OK;
}

static int file_readable(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    fclose(f);
    return 1;
}

static int is_absolute(const char *path)
{
    if (path[0] == '/' || path[0] == '\\') return 1;
    return ((path[0] >= 'A' && path[0] <= 'Z') || (path[0] >= 'a' && path[0] <= 'z')) && path[1] == ':';
}

/* ref.file -> the path to read: "" = resources/default_crossing.csv; an absolute path as is; a relative one in
 * resources/ when it is there, else as given (the working directory). */
static FmuStatus resolve_ref_path(FmuInstance *inst, char out[CTRL_PATH_MAX])
{
    const ModelState *s = inst->model;
    const char *name = s->ref_file[0] ? s->ref_file : DEFAULT_REF_FILE;
    const char *res = inst->resource_dir ? inst->resource_dir : "";
    if (s->ref_file[0] && is_absolute(name)) {
        strcpy(out, name);
        return FMU_OK;
    }
    if (res[0]) {
        if (strlen(res) + strlen(name) >= CTRL_PATH_MAX) {
            fmu_error(inst, "ref.file = '%.100s': the path in resources/ is too long", name);
            return FMU_ERROR;
        }
        strcpy(out, res);
        strcat(out, name);
        if (file_readable(out) || !s->ref_file[0]) return FMU_OK;
    } else if (!s->ref_file[0]) {
        fmu_error(inst, "ref.file is empty (the default trajectory in resources/) but the importer gave no "
                        "resource location: set ref.file to a trajectory CSV");
        return FMU_ERROR;
    }
    strcpy(out, name);
    return FMU_OK;
}

/* The table in memory is the file's content now (compared once per initialization). */
static int table_current(FmuInstance *inst)
{
    CtrlTable *tb = table_of(inst);
    uint64_t digest;
    long bytes;
    if (!tb) return 0;
    if (!tb->verified)
        tb->verified = ctrl_file_digest(tb->path, &digest, &bytes) && digest == tb->digest && bytes == tb->bytes;
    return tb->verified;
}

static FmuStatus load_table(FmuInstance *inst, const char *path)
{
    char err[FMU_MESSAGE_SIZE - 64];
    CtrlTable *tb;
    if (ensure_files(inst) != FMU_OK) return FMU_ERROR;
    free_table(inst);
    tb = ctrl_table_load(path, table_alloc, table_free, inst, err, sizeof err);
    if (!tb) {
        fmu_error(inst, "ref.file: %s", err);
        return FMU_ERROR;
    }
    files_of(inst)->table = tb;
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "ref.file: %s: %ld rows, dt = %g s, %g s long", path, (long)tb->n, tb->dt,
            tb->dt * (tb->n - 1));
    return FMU_OK;
}

/* ctrl.law = 4: the gain schedule beside the table, read (again only when its bytes changed) and checked against
 * the table (controller.lqr.check: rows, dt, the trajectory's bytes); an error names the file and the reason. */
static FmuStatus load_gains(FmuInstance *inst)
{
    char path[CTRL_PATH_MAX], err[FMU_MESSAGE_SIZE - 64];
    const CtrlTable *tb = table_of(inst);
    CtrlGains *g = gains_of(inst);
    uint64_t digest;
    long bytes;
    if (!tb) {
        fmu_error(inst, "ctrl.law = 4 (lqr) needs ref.source = 0: its gain schedule is computed along the "
                        "trajectory table");
        return FMU_ERROR;
    }
    if (!ctrl_gains_path(tb->path, path)) {
        fmu_error(inst, "ctrl.law = 4 (lqr): the gain schedule's path beside %.200s is too long", tb->path);
        return FMU_ERROR;
    }
    if (!(g && strcmp(g->path, path) == 0 && ctrl_file_digest(path, &digest, &bytes) && digest == g->digest
          && bytes == g->bytes)) {
        free_gains(inst);
        g = ctrl_gains_load(path, table_alloc, table_free, inst, err, sizeof err);
        if (!g) {
            fmu_error(inst, "ctrl.law = 4 (lqr): %s", err);
            return FMU_ERROR;
        }
        files_of(inst)->gains = g;
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "ctrl.law = 4 (lqr): %s: %ld rows, robot %s", path, (long)g->n,
                g->robot);
    }
    if (ctrl_gains_check(g, tb, err, sizeof err)) {
        fmu_error(inst, "ctrl.law = 4 (lqr): %s", err);
        return FMU_ERROR;
    }
    return FMU_OK;
}

/* Back to the state after initialization (PythonController.reset). */
static void reset_controller(ModelState *s)
{
    s->status = CTRL_STATUS_OK;
    s->started = 0;
    s->waiting_logged = 0;
    s->xi[0] = s->xi[1] = 0.0;
    s->wm[0] = s->wm[1] = 0;
    memset(&s->est, 0, sizeof s->est);
    zero_outputs(s);
}

FmuStatus model_enter_initialization(FmuInstance *inst)
{
    CtrlTable *tb = table_of(inst);
    inst->model->initialized = 0;
    /* each initialization reads ref.file once, at its first need (prepare); the table of the last one is parsed
     * again only if the file's bytes changed (a campaign resets and re-initializes one instance per run) */
    if (tb) tb->verified = 0;
    return FMU_OK;
}

static void reference(FmuInstance *inst, double t, double x_d[2], double v_d[2], double a_d[2]);
static int check_inputs(const ModelState *s, char *msg, size_t size);

/* The outputs after exitInitializationMode (see the header): the reference at the start time and the first
 * step's decisions on the current inputs, without the first step's side effects (nothing is latched, logged
 * or configured). */
static void initial_outputs(FmuInstance *inst)
{
    static const int CANDS[4][2] = {{1, 1}, {1, -1}, {-1, 1}, {-1, -1}};
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    const double q[2] = {f[F64_q11_meas] - f[F64_encoder_offset1], f[F64_q21_meas] - f[F64_encoder_offset2]};
    int wm[2] = {s->i32[I32_init_working_mode1], s->i32[I32_init_working_mode2]};
    int mode = s->i32[I32_init_assembly_mode], k, leg, have = 0;
    double x_d[2], v_d[2], a_d[2], x0[2], qa[2], best = 0.0;
    char msg[256];
    reference(inst, inst->start_time, x_d, v_d, a_d);
    f[F64_x_des] = x_d[0];
    f[F64_y_des] = x_d[1];
    if (wm[0] == 0 || wm[1] == 0) { /* as the first step: the pair whose IGM of x_d is nearest the encoders */
        int found = -1;
        for (k = 0; k < 4; k++) {
            double d;
            if (fb_igm(p, x_d, CANDS[k], qa, &leg) != FB_OK) continue;
            d = isfinite(q[0]) && isfinite(q[1]) ? fabs(ctrl_wrap(qa[0] - q[0])) + fabs(ctrl_wrap(qa[1] - q[1])) : 0.0;
            if (found < 0 || d < best) { best = d; found = k; }
        }
        wm[0] = found < 0 ? 1 : CANDS[found][0];
        wm[1] = found < 0 ? 1 : CANDS[found][1];
    }
    /* the measured pose when the inputs are valid and near the reference start (the start check) */
    if (check_inputs(s, msg, sizeof msg) == CTRL_STATUS_OK) {
        if (ext) {
            x0[0] = f[F64_x_meas];
            x0[1] = f[F64_y_meas];
            have = 1;
            if (mode == 0 && fb_igm(p, x0, wm, qa, &leg) == FB_OK) mode = fb_kappa(p, qa, x0) >= 0.0 ? 1 : -1;
        } else {
            int m0 = 0;
            for (k = 0; k < 2; k++) {
                const int cand = k == 0 ? 1 : -1;
                double xm[2], d2;
                if (fb_dgm(p, q, cand, xm, NULL) != FB_OK) continue;
                d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
                if (!have || d2 < best || (d2 == best && cand < m0)) { best = d2; m0 = cand; x0[0] = xm[0]; x0[1] = xm[1]; have = 1; }
            }
            if (have && mode == 0) mode = m0;
        }
        if (have && hypot(x0[0] - x_d[0], x0[1] - x_d[1]) > f[F64_est_init_tol]) have = 0;
    }
    if (!have) { /* no consistent measurement yet: the reference pose */
        x0[0] = x_d[0];
        x0[1] = x_d[1];
    }
    f[F64_x_est] = x0[0];
    f[F64_y_est] = x0[1];
    f[F64_err] = hypot(x0[0] - x_d[0], x0[1] - x_d[1]);
    f[F64_kappa_est] = 0.0;
    if (fb_igm(p, x0, wm, qa, &leg) == FB_OK) f[F64_kappa_est] = fb_kappa(p, qa, x0);
    if (mode == 0) mode = f[F64_kappa_est] >= 0.0 ? 1 : -1;
    s->i32[I32_assembly_mode_est] = mode;
}

/* Parameters checked, table read (once per initialization, again only when ref.file changed), controller reset, outputs
 * as after initialization: at exitInitializationMode, and for an output read in initialization mode (the
 * initial unknowns, from the parameters and inputs set so far). */
static FmuStatus prepare(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const CtrlTable *tb;
    FmuStatus st;
    s->initialized = 0;
    assemble_params(s, &s->p);
    st = validate(inst);
    if (st != FMU_OK) return st;
    s->ref_path[0] = '\0';
    if (s->i32[I32_ref_source] == 0) {
        st = resolve_ref_path(inst, s->ref_path);
        tb = table_of(inst);
        if (st == FMU_OK && !(tb && strcmp(tb->path, s->ref_path) == 0 && table_current(inst)))
            st = load_table(inst, s->ref_path);
        if (st == FMU_OK && s->i32[I32_ctrl_law] == CTRL_LAW_LQR) st = load_gains(inst);
        if (st != FMU_OK) {
            s->ref_path[0] = '\0';
            return st;
        }
    }
    reset_controller(s);
    initial_outputs(inst);
    return FMU_OK;
}

FmuStatus model_exit_initialization(FmuInstance *inst)
{
    const FmuStatus st = prepare(inst);
    if (st == FMU_OK) inst->model->initialized = 1;
    return st;
}

FmuStatus model_state_restored(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const CtrlTable *tb = table_of(inst);
    char path[CTRL_PATH_MAX];
    FmuStatus st;
    if (!s->initialized || s->i32[I32_ref_source] != 0) return FMU_OK;
    if (tb && strcmp(tb->path, s->ref_path) == 0)
        return s->i32[I32_ctrl_law] == CTRL_LAW_LQR ? load_gains(inst) : FMU_OK;
    /* a fresh instance, or one that plays another table: read the state's table (not in doStep); a state saved
     * by an instance unzipped elsewhere names that instance's resources/: ref.file is resolved here again */
    if (file_readable(s->ref_path)) st = load_table(inst, s->ref_path);
    else if (resolve_ref_path(inst, path) != FMU_OK) return FMU_ERROR;
    else if (tb && strcmp(tb->path, path) == 0) {
        strcpy(s->ref_path, path);
        st = FMU_OK;
    } else {
        st = load_table(inst, path);
        if (st == FMU_OK) strcpy(s->ref_path, path);
    }
    return st == FMU_OK && s->i32[I32_ctrl_law] == CTRL_LAW_LQR ? load_gains(inst) : st;
}

/* ------------------------------------------------------------------ the step */

static void est_log(void *ctx, double t, const char *what, int old_mode, int new_mode, double kappa, const char *why)
{
    fmu_log((FmuInstance *)ctx, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: %s %+d -> %+d (%s%skappa_est = %+.4f)", t, what,
            old_mode, new_mode, why ? why : "", why ? ", " : "", kappa);
}

/* A fault: zero torque, the code latched, logged once (PythonController._fault); that doStep returns Warning,
 * or OK when ctrl.warn_on_fault = false. */
static FmuStatus fault(FmuInstance *inst, double t, int code, const char *msg)
{
    ModelState *s = inst->model;
    FmuStatus ret = FMU_OK;
    if (s->status == CTRL_STATUS_OK) {
        ret = s->b[BOOL_ctrl_warn_on_fault] ? FMU_WARNING : FMU_OK;
        fmu_log(inst, ret, FMU_LOG_WARNING, "t = %.4f s: status %d (%s): %s; torque set to zero", t, code,
                STATUS_TEXT[code], msg);
    }
    s->status = code;
    s->f64[F64_tau1] = s->f64[F64_tau2] = 0.0;
    s->i32[I32_status] = code;
    s->b[BOOL_saturated] = s->b[BOOL_projecting] = 0;
    return ret;
}

/* Status 6: zero torque, logged once as an event, not latched (PythonController._wait); doStep returns OK:
 * waiting for the first consistent measurement is normal operation. */
static FmuStatus waiting(FmuInstance *inst, double t, const char *msg)
{
    ModelState *s = inst->model;
    if (!s->waiting_logged) {
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: status 6 (%s): %s; torque set to zero, retrying "
                "each step", t, STATUS_TEXT[CTRL_STATUS_WAITING], msg);
        s->waiting_logged = 1;
    }
    s->f64[F64_tau1] = s->f64[F64_tau2] = 0.0;
    s->i32[I32_status] = CTRL_STATUS_WAITING;
    s->b[BOOL_saturated] = s->b[BOOL_projecting] = 0;
    return FMU_OK;
}

static int check_inputs(const ModelState *s, char *msg, size_t size)
{
    static const int names_q[] = {F64_q11_meas, F64_q21_meas, F64_dq11_meas, F64_dq21_meas};
    static const char *const qn[] = {"q11_meas", "q21_meas", "dq11_meas", "dq21_meas"};
    static const int names_x[] = {F64_x_meas, F64_y_meas};
    static const char *const xn[] = {"x_meas", "y_meas"};
    static const int names_r[] = {F64_x_ref, F64_y_ref, F64_vx_ref, F64_vy_ref, F64_ax_ref, F64_ay_ref};
    static const char *const rn[] = {"x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref"};
    const double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    int k;
    for (k = 0; k < 4; k++)
        if (!isfinite(f[names_q[k]])) {
            snprintf(msg, size, "input %s = %g", qn[k], f[names_q[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; ext && k < 2; k++)
        if (!isfinite(f[names_x[k]])) {
            snprintf(msg, size, "input %s = %g", xn[k], f[names_x[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; s->i32[I32_ref_source] == 1 && k < 6; k++)
        if (!isfinite(f[names_r[k]])) {
            snprintf(msg, size, "input %s = %g", rn[k], f[names_r[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; k < 2; k++)
        if (fabs(f[names_q[k]]) > Q_MAX) {
            snprintf(msg, size, "input %s = %g rad beyond +-%g", qn[k], f[names_q[k]], Q_MAX);
            return CTRL_STATUS_OUT_OF_RANGE;
        }
    for (k = 2; k < 4; k++)
        if (fabs(f[names_q[k]]) > DQ_MAX) {
            snprintf(msg, size, "input %s = %g rad/s beyond +-%g", qn[k], f[names_q[k]], DQ_MAX);
            return CTRL_STATUS_OUT_OF_RANGE;
        }
    if (ext) {
        double a11[2], a21[2];
        const double *base[2];
        fb_base_points(&s->p, a11, a21);
        base[0] = a11;
        base[1] = a21;
        for (k = 0; k < 2; k++) {
            const FbLeg *L = &s->p.leg[k];
            const double rho = hypot(f[F64_x_meas] - base[k][0], f[F64_y_meas] - base[k][1]);
            if (!(fabs(L->lp - L->ld) <= rho && rho <= L->lp + L->ld)) {
                snprintf(msg, size, "external pose (x_meas, y_meas) = (%g, %g) out of reach of leg %d",
                         f[F64_x_meas], f[F64_y_meas], k + 1);
                return CTRL_STATUS_OUT_OF_RANGE;
            }
        }
    }
    return CTRL_STATUS_OK;
}

static void reference(FmuInstance *inst, double t, double x_d[2], double v_d[2], double a_d[2])
{
    const ModelState *s = inst->model;
    const double *f = s->f64;
    if (s->i32[I32_ref_source] == 0) {
        ctrl_table_sample(table_of(inst), t, x_d, v_d, a_d);
        return;
    }
    x_d[0] = f[F64_x_ref]; x_d[1] = f[F64_y_ref];
    v_d[0] = f[F64_vx_ref]; v_d[1] = f[F64_vy_ref];
    a_d[0] = f[F64_ax_ref]; a_d[1] = f[F64_ay_ref];
}

/* The pose-source names of controller/pose_sources.py (tests/test_pose_sources.py checks them). */
static const char *ctrl_pose_source_name(int method, int pose_source)
{
    static const char *const NAMES[2][3] = {{"dgm", "external-fd", "?"}, {"ekf", "external", "fused"}};
    return method >= 0 && method <= 1 && pose_source >= 0 && pose_source <= 2 ? NAMES[method][pose_source] : "?";
}

/* The first step (PythonController._start): working modes, assembly mode, start check, estimator. */
static void start(FmuInstance *inst, double t, const CtrlMeasurement *m, const double x_d[2], const double v_d[2],
                  CtrlEstimate *out)
{
    static const int CANDS[4][2] = {{1, 1}, {1, -1}, {-1, 1}, {-1, -1}};
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    const double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    int wm[2] = {s->i32[I32_init_working_mode1], s->i32[I32_init_working_mode2]};
    int mode = s->i32[I32_init_assembly_mode], k, leg;
    const char *why_wm = "from init.working_mode1/2", *why_mode = "from init.assembly_mode";
    double x0[2] = {0.0, 0.0}, kappa;
    int have_x0 = 0;
    out->status = CTRL_STATUS_OK;
    out->message[0] = '\0';
    if (wm[0] == 0 || wm[1] == 0) {
        /* the pair whose IGM of the reference pose is nearest the encoders (ties: first listed) */
        double best = 0.0;
        int found = -1;
        for (k = 0; k < 4; k++) {
            double qa[2], dist;
            if (fb_igm(p, x_d, CANDS[k], qa, &leg) != FB_OK) continue;
            dist = fabs(ctrl_wrap(qa[0] - m->q[0])) + fabs(ctrl_wrap(qa[1] - m->q[1]));
            if (found < 0 || dist < best) {
                best = dist;
                found = k;
            }
        }
        if (found < 0) {
            snprintf(out->message, sizeof out->message,
                     "reference pose (%g, %g) is out of reach in every working mode", x_d[0], x_d[1]);
            out->status = CTRL_STATUS_OUT_OF_RANGE;
            return;
        }
        wm[0] = CANDS[found][0];
        wm[1] = CANDS[found][1];
        why_wm = "IGM of the first reference pose nearest the encoders";
    }
    s->wm[0] = wm[0];
    s->wm[1] = wm[1];
    if (mode == 0) {
        if (ext) {
            double qa[2];
            if (fb_igm(p, m->x_ext, wm, qa, &leg) != FB_OK) {
                snprintf(out->message, sizeof out->message, "external pose (%g, %g) out of reach of leg %d",
                         m->x_ext[0], m->x_ext[1], leg);
                out->status = CTRL_STATUS_OUT_OF_RANGE;
                return;
            }
            kappa = fb_kappa(p, qa, m->x_ext);
            mode = kappa >= 0.0 ? 1 : -1;
            why_mode = "sign(kappa) of the external pose";
        } else {
            /* the DGM branch nearest the reference pose (ties: -1, as min() over (distance, mode)); 1 if none */
            double best = 0.0, xm[2];
            int found = 0;
            for (k = 0; k < 2; k++) {
                const int cand = k == 0 ? 1 : -1;
                double d2;
                if (fb_dgm(p, m->q, cand, xm, NULL) != FB_OK) continue;
                d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
                if (!found || d2 < best || (d2 == best && cand < mode)) {
                    best = d2;
                    mode = cand;
                    found = 1;
                }
            }
            if (!found) mode = 1;
            why_mode = "DGM branch nearest the first reference pose";
        }
    }
    /* start check (status 6, not latched): the initial pose must be near the reference pose */
    if (ext) {
        x0[0] = m->x_ext[0];
        x0[1] = m->x_ext[1];
        have_x0 = 1;
    } else {
        double best = 0.0, xm[2];
        for (k = 0; k < 2; k++) {
            double d2;
            if (fb_dgm(p, m->q, k == 0 ? 1 : -1, xm, NULL) != FB_OK) continue;
            d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
            if (!have_x0 || d2 < best) {
                best = d2;
                x0[0] = xm[0];
                x0[1] = xm[1];
                have_x0 = 1;
            }
        }
    }
    if (have_x0) {
        const double dist = hypot(x0[0] - x_d[0], x0[1] - x_d[1]);
        if (dist > f[F64_est_init_tol]) {
            snprintf(out->message, sizeof out->message,
                     "initial pose (%g, %g) is %g m from the reference pose (%g, %g) (est.init_tol = %g m)", x0[0],
                     x0[1], dist, x_d[0], x_d[1], f[F64_est_init_tol]);
            out->status = CTRL_STATUS_WAITING;
            return;
        }
    }
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: working modes (%d, %d) (%s)", t, wm[0], wm[1], why_wm);
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: initial assembly mode %+d (%s)", t, mode, why_mode);
    ctrl_est_configure(&s->est, s->i32[I32_est_method], s->i32[I32_est_pose_source], wm, f[F64_est_eps],
                       f[F64_est_fc], f[F64_est_hysteresis], (double)s->i32[I32_encoder_counts_per_rev],
                       f[F64_encoder_noise_std], f[F64_est_accel_std], f[F64_est_pose_std], f[F64_est_model_std],
                       f[F64_est_cam_std], f[F64_est_cam_gate]);
    {
        const double offset[2] = {f[F64_est_cam_offset_x], f[F64_est_cam_offset_y]};
        ctrl_est_configure_camera(&s->est, offset, f[F64_est_cam_rotation], f[F64_est_cam_max_age],
                                  f[F64_est_cam_adapt]);
    }
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: estimator %s, law %s", t,
            /* the pose-source names of controller/pose_sources.py (tests/test_pose_sources.py checks them) */
            ctrl_pose_source_name(s->i32[I32_est_method], s->i32[I32_est_pose_source]),
            ctrl_law_name(s->i32[I32_ctrl_law]));
    s->started = 1;
    ctrl_est_initialize(&s->est, p, t, m, v_d, mode, out, est_log, inst);
}

FmuStatus model_do_step(FmuInstance *inst, double t, double H)
{
    ModelState *s = inst->model;
    double *f = s->f64;
    char msg[256];
    CtrlMeasurement m;
    CtrlEstimate e;
    CtrlLawResult res;
    FbZState z, zr;
    const FbZState *zm;
    double x_d[2], v_d[2], a_d[2], u[2], err[2], Ji[4], tau[2];
    /* the law's singular band: law 3 has its own (ctrl.joint_eps_sing, laws.singular_band) */
    const double band = ctrl_singular_band(s->i32[I32_ctrl_law], f[F64_ctrl_eps_sing], f[F64_ctrl_joint_eps_sing]);
    int code, sat, leg;
    if (!s->initialized || (s->i32[I32_ref_source] == 0 && !table_of(inst))) {
        fmu_error(inst, "the controller is not initialized");
        return FMU_ERROR;
    }
    if (s->status != CTRL_STATUS_OK) return fault(inst, t, s->status, "");
    code = check_inputs(s, msg, sizeof msg);
    if (code) return fault(inst, t, code, msg);
    /* the encoder offsets the controller knows (a calibration's) come off the readings before anything else */
    m.q[0] = f[F64_q11_meas] - f[F64_encoder_offset1];
    m.q[1] = f[F64_q21_meas] - f[F64_encoder_offset2];
    m.x_ext[0] = f[F64_x_meas];
    m.x_ext[1] = f[F64_y_meas];
    m.z_cam[0] = f[F64_x_cam];
    m.z_cam[1] = f[F64_y_cam];
    m.cam_valid = s->i32[I32_cam_valid];
    m.cam_age = f[F64_cam_age];
    e.note[0] = '\0';
    reference(inst, t, x_d, v_d, a_d);
    m.x_ref[0] = x_d[0];
    m.x_ref[1] = x_d[1];
    m.has_ref = 1;
    if (!s->started) start(inst, t, &m, x_d, v_d, &e);
    else ctrl_est_update(&s->est, &s->p, t, &m, &e, est_log, inst);
    if (e.note[0]) fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "%s", e.note);
    if (e.status == CTRL_STATUS_WAITING) return waiting(inst, t, e.message);
    if (e.status) return fault(inst, t, e.status, e.message);
    /* consistent estimated state: qa = IGM(x_est), qa' = J_inv(x_est) v_est (State.from_pose) */
    {
        const int wm[2] = {s->wm[0], s->wm[1]};
        if (fb_igm(&s->p, e.x, wm, z.qa, &leg) != FB_OK || fb_J_inv(&s->p, z.qa, e.x, Ji) != FB_OK) {
            snprintf(msg, sizeof msg, "estimate out of the workspace: (%g, %g) out of reach of leg %d", e.x[0], e.x[1],
                     leg);
            return fault(inst, t, CTRL_STATUS_DIVERGED, msg);
        }
    }
    z.x[0] = e.x[0]; z.x[1] = e.x[1];
    z.dx[0] = e.v[0]; z.dx[1] = e.v[1];
    z.dqa[0] = Ji[0] * e.v[0] + Ji[1] * e.v[1];
    z.dqa[1] = Ji[2] * e.v[0] + Ji[3] * e.v[1];
    zm = &z;
    if (s->i32[I32_ctrl_law] == CTRL_LAW_JOINT) {
        /* law 3 (PythonController.do_step): the reference as a state, the joint errors mapped at the model state */
        const int wm[2] = {s->wm[0], s->wm[1]};
        double e_x[2], de_x[2];
        const double zero[2] = {0.0, 0.0};
        if (fb_igm(&s->p, x_d, wm, zr.qa, &leg) != FB_OK || fb_J_inv(&s->p, zr.qa, x_d, Ji) != FB_OK) {
            snprintf(msg, sizeof msg, "reference pose out of reach: (%g, %g) out of reach of leg %d", x_d[0], x_d[1],
                     leg);
            return fault(inst, t, CTRL_STATUS_OUT_OF_RANGE, msg);
        }
        zr.x[0] = x_d[0]; zr.x[1] = x_d[1];
        zr.dx[0] = v_d[0]; zr.dx[1] = v_d[1];
        zr.dqa[0] = Ji[0] * v_d[0] + Ji[1] * v_d[1];
        zr.dqa[1] = Ji[2] * v_d[0] + Ji[3] * v_d[1];
        if (s->i32[I32_ctrl_joint_model] == CTRL_JOINT_MODEL_REFERENCE) zm = &zr;
        if (ctrl_joint_errors(&s->p, &zr, m.q, e.v, zm, band, e_x, de_x) != FB_OK) {
            snprintf(msg, sizeof msg, "B is singular at the model state (%g, %g) (Type 1)", zm->x[0], zm->x[1]);
            return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
        }
        /* the Cartesian outer loop on the mapped errors: u = x_d'' + Kd J^+ e_q' + Kp J^+ e_q + Ki xi */
        ctrl_auxiliary_control(e_x, de_x, a_d, zero, zero, s->xi, f[F64_ctrl_Kp], f[F64_ctrl_Kd], f[F64_ctrl_Ki], u,
                               err);
    } else {
        ctrl_auxiliary_control(x_d, v_d, a_d, e.x, e.v, s->xi, f[F64_ctrl_Kp], f[F64_ctrl_Kd], f[F64_ctrl_Ki], u,
                               err);
    }
    if (s->i32[I32_ctrl_law] == CTRL_LAW_LQR) {
        /* the reference state (qa_d = IGM(x_d), qa_d' = J_inv x_d') and K(t) of the schedule (laws.lqr_torque) */
        double K[CTRL_LQR_COLS];
        const int wm[2] = {s->wm[0], s->wm[1]};
        if (fb_igm(&s->p, x_d, wm, zr.qa, &leg) != FB_OK || fb_J_inv(&s->p, zr.qa, x_d, Ji) != FB_OK) {
            snprintf(msg, sizeof msg, "reference out of the model's reach: (%g, %g) out of reach of leg %d", x_d[0],
                     x_d[1], leg);
            return fault(inst, t, CTRL_STATUS_OUT_OF_RANGE, msg);
        }
        zr.x[0] = x_d[0]; zr.x[1] = x_d[1];
        zr.dx[0] = v_d[0]; zr.dx[1] = v_d[1];
        zr.dqa[0] = Ji[0] * v_d[0] + Ji[1] * v_d[1];
        zr.dqa[1] = Ji[2] * v_d[0] + Ji[3] * v_d[1];
        ctrl_gains_sample(gains_of(inst), t, K);
        code = ctrl_lqr_torque(&s->p, &zr, a_d, e.x, e.v, K, fb_kappa(&s->p, z.qa, z.x), band, &res);
    } else
        code = ctrl_computed_torque(&s->p, s->i32[I32_ctrl_law], zm, u, band, &res);
    if (code != FB_OK) {
        snprintf(msg, sizeof msg, "B is singular at the estimate (%g, %g) (Type 1)", e.x[0], e.x[1]);
        return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
    }
    if (!(isfinite(res.tau[0]) && isfinite(res.tau[1]))) {
        snprintf(msg, sizeof msg, "tau = (%g, %g)", res.tau[0], res.tau[1]);
        return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
    }
    sat = ctrl_saturate(res.tau, f[F64_ctrl_tau_max], tau);
    ctrl_integrate_error(s->xi, err, &res, H, sat);
    ctrl_est_predict(&s->est, &s->p, tau, H);
    f[F64_tau1] = tau[0];
    f[F64_tau2] = tau[1];
    f[F64_x_est] = e.x[0];
    f[F64_y_est] = e.x[1];
    f[F64_vx_est] = e.v[0];
    f[F64_vy_est] = e.v[1];
    f[F64_x_des] = x_d[0];
    f[F64_y_des] = x_d[1];
    f[F64_err] = hypot(x_d[0] - e.x[0], x_d[1] - e.x[1]);
    f[F64_kappa_est] = zm == &z ? res.kappa : fb_kappa(&s->p, z.qa, z.x);
    s->i32[I32_assembly_mode_est] = e.assembly_mode;
    f[F64_criterion] = res.criterion;
    s->b[BOOL_projecting] = res.weight > 0.0;
    s->b[BOOL_saturated] = sat;
    s->i32[I32_status] = CTRL_STATUS_OK;
    s->i32[I32_cam_used] = s->est.cam_used;
    s->i32[I32_cam_rejected] = s->est.cam_rejected;
    s->i32[I32_cam_dropped] = s->est.cam_dropped;
    f[F64_cam_std_est] = s->est.fused ? sqrt(ctrl_est_cam_variance(&s->est)) : 0.0;
    return FMU_OK;
}
