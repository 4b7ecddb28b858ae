/* cosim_driver.c - the project's C co-simulation engine, a shared library (libfivebar_cosim) that
 * ssp/cengine.py calls through ctypes: dlopen the plant and controller FMI 2.0 co-simulation binaries, set
 * the parameters, wire them as ssp/system.py CONNECTIONS and step them exactly as ssp/master.py does
 * (Gauss-Seidel: controller first, then the plant with the tau_k just computed; Jacobi: both on the values
 * of t_k), recording every requested output at every step into the caller's arrays.
 *
 * Row k of the records holds the plant's outputs at t_k (before step k) and the controller's outputs
 * computed at t_k; `final_p` receives the plant's outputs at t_n. The FMUs' error and warning messages of
 * the last call are collected in the engine's log (fbc_log), so a failure can be reported with the FMU's
 * own words. No global state: everything lives in the FbcEngine the caller holds. */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "tools/cosim_driver.h"

#define FBC_LOG_SIZE 16384
#define FBC_PATH 4096

typedef struct {
    void *lib;
    fmi2Component c;
    char name[32], guid[128], resources[FBC_PATH];
    fmi2InstantiateTYPE *instantiate;
    fmi2SetDebugLoggingTYPE *setDebugLogging;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2DoStepTYPE *doStep;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2SetStringTYPE *setString;
    fmi2GetRealTYPE *getReal;
    fmi2GetIntegerTYPE *getInteger;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *freeInstance;
    fmi2ResetTYPE *reset;
} Fmu;

struct FbcEngine {
    Fmu fmu[2]; /* 0 plant, 1 controller */
    fmi2CallbackFunctions cb;
    char log[FBC_LOG_SIZE];
    size_t log_len;
    long failed_param; /* index into FbcScenario.params of the value an FMU refused in the last run, or -1 */
    int debug;         /* every category on, every message to echo (fbc_set_debug) */
    FbcEchoFn echo;
    void *echo_ctx;
    long plant_retries; /* plant steps retried as two halves in the last run (fbc_plant_retries) */
};

/* ------------------------------------------------------------------ log */

static void log_append(FbcEngine *e, const char *text)
{
    size_t n = strlen(text);
    if (n + 2 > FBC_LOG_SIZE) n = FBC_LOG_SIZE - 2;
    if (e->log_len + n + 2 > FBC_LOG_SIZE) { /* keep the newest messages: drop the oldest */
        const size_t drop = e->log_len + n + 2 - FBC_LOG_SIZE;
        memmove(e->log, e->log + drop, e->log_len - drop);
        e->log_len -= drop;
    }
    memcpy(e->log + e->log_len, text, n);
    e->log_len += n;
    e->log[e->log_len++] = '\n';
    e->log[e->log_len] = '\0';
}

static void log_printf(FbcEngine *e, const char *fmt, ...)
{
    char buf[2 * FBC_PATH];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    log_append(e, buf);
}

static const char *status_name(fmi2Status st)
{
    static const char *const names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};
    return (int)st >= 0 && (int)st <= 5 ? names[st] : "?";
}

/* The FMUs' logger: every message of status Warning or worse goes into the engine's log; in debug every
 * message goes to the echo callback as well. */
static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    FbcEngine *e = (FbcEngine *)env;
    char text[2048], line[2048 + 128];
    va_list ap;
    if (!e || (status < fmi2Warning && !e->debug)) return;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "", ap);
    va_end(ap);
    snprintf(line, sizeof line, "[%s] %s %s: %s", name ? name : "", status_name(status), category ? category : "",
             text);
    if (status >= fmi2Warning) log_append(e, line);
    if (e->debug && e->echo) e->echo(e->echo_ctx, line);
}

/* ------------------------------------------------------------------ loading */

/* memcpy from the object pointer dlsym returns: ISO C has no cast between object and function pointers */
static int load_sym(FbcEngine *e, Fmu *f, const char *name, void *fn, size_t size)
{
    void *sym = dlsym(f->lib, name);
    if (!sym) {
        log_printf(e, "cosim: %s: %s is not exported by the binary", f->name, name);
        return 1;
    }
    memcpy(fn, &sym, size);
    return 0;
}

#define LOAD(f, field, name) load_sym(e, (f), name, &(f)->field, sizeof (f)->field)

static int open_fmu(FbcEngine *e, Fmu *f, const char *name, const char *path, const char *guid,
                    const char *resources)
{
    strncpy(f->name, name, sizeof f->name - 1);
    strncpy(f->guid, guid ? guid : "", sizeof f->guid - 1);
    strncpy(f->resources, resources ? resources : "", sizeof f->resources - 1);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        log_printf(e, "cosim: %s: cannot load %s: %s", name, path, dlerror());
        return 1;
    }
    return LOAD(f, instantiate, "fmi2Instantiate") | LOAD(f, setDebugLogging, "fmi2SetDebugLogging")
        | LOAD(f, setupExperiment, "fmi2SetupExperiment")
        | LOAD(f, enterInitializationMode, "fmi2EnterInitializationMode")
        | LOAD(f, exitInitializationMode, "fmi2ExitInitializationMode") | LOAD(f, doStep, "fmi2DoStep")
        | LOAD(f, setReal, "fmi2SetReal") | LOAD(f, setInteger, "fmi2SetInteger")
        | LOAD(f, setBoolean, "fmi2SetBoolean") | LOAD(f, setString, "fmi2SetString")
        | LOAD(f, getReal, "fmi2GetReal") | LOAD(f, getInteger, "fmi2GetInteger") | LOAD(f, terminate, "fmi2Terminate")
        | LOAD(f, freeInstance, "fmi2FreeInstance") | LOAD(f, reset, "fmi2Reset");
}

FBC_API const char *fbc_log(const FbcEngine *e) { return e ? e->log : ""; }

FBC_API long fbc_failed_param(const FbcEngine *e) { return e ? e->failed_param : -1; }

FBC_API void fbc_set_debug(FbcEngine *e, int debug, FbcEchoFn echo, void *ctx)
{
    if (!e) return;
    e->debug = debug != 0;
    e->echo = echo;
    e->echo_ctx = ctx;
}

FBC_API void fbc_close(FbcEngine *e)
{
    int f;
    if (!e) return;
    for (f = 0; f < 2; f++) {
        if (e->fmu[f].c) e->fmu[f].freeInstance(e->fmu[f].c);
        if (e->fmu[f].lib) dlclose(e->fmu[f].lib);
    }
    free(e);
}

FBC_API FbcEngine *fbc_open(const char *plant_so, const char *plant_guid, const char *plant_resources,
                            const char *ctrl_so, const char *ctrl_guid, const char *ctrl_resources, char *err,
                            size_t err_size)
{
    FbcEngine *e = (FbcEngine *)calloc(1, sizeof(FbcEngine));
    if (!e) {
        if (err && err_size) snprintf(err, err_size, "cosim: out of memory");
        return NULL;
    }
    if (open_fmu(e, &e->fmu[0], "plant", plant_so, plant_guid, plant_resources)
        || open_fmu(e, &e->fmu[1], "controller", ctrl_so, ctrl_guid, ctrl_resources)) {
        if (err && err_size) snprintf(err, err_size, "%s", e->log);
        fbc_close(e);
        return NULL;
    }
    e->cb.logger = logger;
    e->cb.allocateMemory = calloc;
    e->cb.freeMemory = free;
    e->cb.componentEnvironment = e;
    return e;
}

/* ------------------------------------------------------------------ the ABI, field by field */

typedef struct {
    const char *structure, *field;
    long offset, size;
} FbcLayout;
#define FBC_F_(S, m) {#S, #m, (long)offsetof(S, m), (long)sizeof(((S *)0)->m)}
#define FBC_S_(S) {#S, NULL, 0, (long)sizeof(S)}
static const FbcLayout FBC_LAYOUT[] = {
    FBC_S_(FbcParam), FBC_F_(FbcParam, comp), FBC_F_(FbcParam, type), FBC_F_(FbcParam, vr), FBC_F_(FbcParam, real),
    FBC_F_(FbcParam, integer), FBC_F_(FbcParam, string),
    FBC_S_(FbcScenario), FBC_F_(FbcScenario, params), FBC_F_(FbcScenario, n_params), FBC_F_(FbcScenario, p2c_src),
    FBC_F_(FbcScenario, p2c_dst), FBC_F_(FbcScenario, n_p2c), FBC_F_(FbcScenario, c2p_src),
    FBC_F_(FbcScenario, c2p_dst), FBC_F_(FbcScenario, n_c2p), FBC_F_(FbcScenario, out_p), FBC_F_(FbcScenario, out_c),
    FBC_F_(FbcScenario, n_out_p), FBC_F_(FbcScenario, n_out_c), FBC_F_(FbcScenario, t0), FBC_F_(FbcScenario, step),
    FBC_F_(FbcScenario, n_steps), FBC_F_(FbcScenario, jacobi), FBC_F_(FbcScenario, out_pi),
    FBC_F_(FbcScenario, out_ci), FBC_F_(FbcScenario, n_out_pi), FBC_F_(FbcScenario, n_out_ci),
    FBC_F_(FbcScenario, rec_pi), FBC_F_(FbcScenario, rec_ci), FBC_F_(FbcScenario, p2c_isrc),
    FBC_F_(FbcScenario, p2c_idst), FBC_F_(FbcScenario, n_p2ci), FBC_F_(FbcScenario, c2p_isrc),
    FBC_F_(FbcScenario, c2p_idst), FBC_F_(FbcScenario, n_c2pi),
    FBC_S_(FbcBatch), FBC_F_(FbcBatch, vary), FBC_F_(FbcBatch, n_vary), FBC_F_(FbcBatch, n_runs),
    FBC_F_(FbcBatch, values), FBC_F_(FbcBatch, rec_p), FBC_F_(FbcBatch, rec_c), FBC_F_(FbcBatch, final_p),
    FBC_F_(FbcBatch, rec_pi), FBC_F_(FbcBatch, rec_ci), FBC_F_(FbcBatch, status), FBC_F_(FbcBatch, plant_retries),
    FBC_F_(FbcBatch, wall_s)};

FBC_API int fbc_layout(int i, const char **structure, const char **field, long *offset, long *size)
{
    if (i < 0 || i >= (int)(sizeof FBC_LAYOUT / sizeof FBC_LAYOUT[0])) return 0;
    *structure = FBC_LAYOUT[i].structure;
    *field = FBC_LAYOUT[i].field;
    *offset = FBC_LAYOUT[i].offset;
    *size = FBC_LAYOUT[i].size;
    return 1;
}

/* ------------------------------------------------------------------ running */

static int set_param(FbcEngine *e, Fmu *f, const FbcParam *p)
{
    fmi2Status st;
    const fmi2ValueReference vr = p->vr;
    if (p->type == 'R') {
        const fmi2Real v = p->real;
        st = f->setReal(f->c, &vr, 1, &v);
    } else if (p->type == 'I') {
        const fmi2Integer v = p->integer;
        st = f->setInteger(f->c, &vr, 1, &v);
    } else if (p->type == 'B') {
        const fmi2Boolean v = p->integer != 0;
        st = f->setBoolean(f->c, &vr, 1, &v);
    } else if (p->type == 'S') {
        const fmi2String v = p->string ? p->string : "";
        st = f->setString(f->c, &vr, 1, &v);
    } else {
        log_printf(e, "cosim: %s: parameter vr %u has an unknown type '%c'", f->name, vr, p->type);
        return 1;
    }
    if (st > fmi2Warning) {
        log_printf(e, "cosim: %s: setting parameter vr %u failed (%s)", f->name, vr, status_name(st));
        return 1;
    }
    return 0;
}

static int exchange_int(FbcEngine *e, Fmu *src, Fmu *dst, const unsigned *svr, const unsigned *dvr, size_t n,
                        int *buf, int read, int write)
{
    if (n == 0) return 0;
    if (read && src->getInteger(src->c, svr, n, buf) > fmi2Warning) {
        log_printf(e, "cosim: %s: fmi2GetInteger of the connected outputs failed", src->name);
        return 1;
    }
    if (write && dst->setInteger(dst->c, dvr, n, buf) > fmi2Warning) {
        log_printf(e, "cosim: %s: fmi2SetInteger of the connected inputs failed", dst->name);
        return 1;
    }
    return 0;
}

/* The connections from src to dst (plant -> controller when to_ctrl, else controller -> plant): the Reals into
 * buf, the Integers into ibuf (the engine's buffers, allocated once per run). */
static int exchange(FbcEngine *e, const FbcScenario *s, int to_ctrl, double *buf, int *ibuf, int read, int write)
{
    Fmu *src = &e->fmu[to_ctrl ? 0 : 1], *dst = &e->fmu[to_ctrl ? 1 : 0];
    const unsigned *svr = to_ctrl ? s->p2c_src : s->c2p_src, *dvr = to_ctrl ? s->p2c_dst : s->c2p_dst;
    const size_t n = to_ctrl ? s->n_p2c : s->n_c2p;
    if (exchange_int(e, src, dst, to_ctrl ? s->p2c_isrc : s->c2p_isrc, to_ctrl ? s->p2c_idst : s->c2p_idst,
                     to_ctrl ? s->n_p2ci : s->n_c2pi, ibuf, read, write))
        return 1;
    if (n == 0) return 0;
    if (read && src->getReal(src->c, svr, n, buf) > fmi2Warning) {
        log_printf(e, "cosim: %s: fmi2GetReal of the connected outputs failed", src->name);
        return 1;
    }
    if (write && dst->setReal(dst->c, dvr, n, buf) > fmi2Warning) {
        log_printf(e, "cosim: %s: fmi2SetReal of the connected inputs failed", dst->name);
        return 1;
    }
    return 0;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int instantiate(FbcEngine *e, Fmu *m, const FbcScenario *s, int comp)
{
    static const fmi2String categories[] = {"logStatusWarning"};
    size_t i;
    /* the instance of the last run, reset (fmi2Reset: the state after fmi2Instantiate), or a new one */
    if (!m->c)
        m->c = m->instantiate(m->name, fmi2CoSimulation, m->guid, m->resources, &e->cb, fmi2False,
                              e->debug ? fmi2True : fmi2False);
    if (!m->c) {
        log_printf(e, "cosim: %s: fmi2Instantiate failed", m->name);
        return 1;
    }
    /* errors and discards are always reported; warnings once their category is on (ignored if unknown); in
     * debug every category (nCategories = 0: all, FMI 2.0.4 section 2.1.5) */
    if (e->debug) m->setDebugLogging(m->c, fmi2True, 0, NULL);
    else m->setDebugLogging(m->c, fmi2True, 1, categories);
    if (m->setupExperiment(m->c, fmi2False, 0.0, s->t0, fmi2True, s->t0 + (double)s->n_steps * s->step)
        > fmi2Warning) {
        log_printf(e, "cosim: %s: fmi2SetupExperiment failed", m->name);
        return 1;
    }
    for (i = 0; i < s->n_params; i++)
        if (s->params[i].comp == comp && set_param(e, m, &s->params[i])) {
            e->failed_param = (long)i;
            return 1;
        }
    /* the last line names the call (ssp/cengine.py reports it as the FMPy master does, with the FMU's reason) */
    if (m->enterInitializationMode(m->c) > fmi2Warning) {
        log_printf(e, "cosim: %s: enterInitializationMode failed", m->name);
        return 1;
    }
    if (m->exitInitializationMode(m->c) > fmi2Warning) {
        log_printf(e, "cosim: %s: exitInitializationMode failed", m->name);
        return 1;
    }
    return 0;
}

/* One plant step with the inputs already set. A step the plant discards (it keeps its state at t, as the plant
 * FMU documents) is redone as two halves with the same inputs (the controller's torque is held over the whole
 * communication step either way), down to step / 2^FBC_MAX_HALVINGS: 0 done, 1 an error, 2 still discarded. */
static int plant_step(FbcEngine *e, Fmu *P, double t, double h, int depth)
{
    const fmi2Status st = P->doStep(P->c, t, h, fmi2True);
    int r;
    if (st <= fmi2Warning) return 0;
    if (st != fmi2Discard) {
        log_printf(e, "cosim: plant: doStep at t = %g failed (%s)", t, status_name(st));
        return 1;
    }
    if (depth >= FBC_MAX_HALVINGS) {
        log_printf(e, "cosim: plant: doStep at t = %.9g over %g s discarded after %d halvings of the step", t, h,
                   depth);
        return 2;
    }
    e->plant_retries++;
    r = plant_step(e, P, t, 0.5 * h, depth + 1);
    return r ? r : plant_step(e, P, t + 0.5 * h, 0.5 * h, depth + 1);
}

FBC_API long fbc_plant_retries(const FbcEngine *e) { return e ? e->plant_retries : 0; }

FBC_API int fbc_run(FbcEngine *e, const FbcScenario *s, double *rec_p, double *rec_c, double *final_p,
                    double *step_s, double *wall_s)
{
    Fmu *P, *C;
    double *buf_pc = NULL, *buf_cp = NULL, t0;
    int *ibuf_pc = NULL, *ibuf_cp = NULL;
    long k = 0, rows_p = 0, rows_c = 0; /* rows of rec_p and rec_c written */
    int f, rc = 1;
    if (!e) return 1;
    e->log_len = 0;
    e->log[0] = '\0';
    e->failed_param = -1;
    e->plant_retries = 0;
    P = &e->fmu[0];
    C = &e->fmu[1];
    if (!s || !(s->step > 0.0) || s->n_steps < 1 || !rec_p || !rec_c || !final_p || !isfinite(s->t0)) {
        log_printf(e, "cosim: need step > 0, n_steps >= 1 and the record arrays");
        return 1;
    }
    buf_pc = (double *)calloc(s->n_p2c + 1, sizeof(double));
    buf_cp = (double *)calloc(s->n_c2p + 1, sizeof(double));
    ibuf_pc = (int *)calloc(s->n_p2ci + 1, sizeof(int));
    ibuf_cp = (int *)calloc(s->n_c2pi + 1, sizeof(int));
    if (!buf_pc || !buf_cp || !ibuf_pc || !ibuf_cp) {
        log_printf(e, "cosim: out of memory");
        goto done;
    }
    for (f = 0; f < 2; f++)
        if (instantiate(e, &e->fmu[f], s, f)) goto done;
    /* before the first step the controller sees the plant's initial outputs (as ssp/master.py) */
    if (exchange(e, s, 1, buf_pc, ibuf_pc, 1, 1)
        || exchange(e, s, 0, buf_cp, ibuf_cp, 1, 1))
        goto done;
    t0 = now_s();
    for (k = 0; k < s->n_steps; k++) {
        const double t = s->t0 + (double)k * s->step;
        double a = 0.0, b = 0.0;
        fmi2Status st;
        if (P->getReal(P->c, s->out_p, s->n_out_p, rec_p + (size_t)k * s->n_out_p) > fmi2Warning) {
            log_printf(e, "cosim: plant: fmi2GetReal of the outputs at t = %g failed", t);
            goto done;
        }
        rows_p = k + 1;
        if (s->n_out_pi > 0 && (!s->rec_pi || P->getInteger(P->c, s->out_pi, s->n_out_pi,
                                                            s->rec_pi + (size_t)k * s->n_out_pi) > fmi2Warning)) {
            log_printf(e, "cosim: plant: fmi2GetInteger of the outputs at t = %g failed", t);
            goto done;
        }
        if (step_s) a = now_s();
        st = C->doStep(C->c, t, s->step, fmi2True);
        if (step_s) step_s[2 * k] = now_s() - a;
        if (st > fmi2Warning) {
            log_printf(e, "cosim: controller: doStep at t = %g failed (%s)", t, status_name(st));
            goto done;
        }
        if (C->getReal(C->c, s->out_c, s->n_out_c, rec_c + (size_t)k * s->n_out_c) > fmi2Warning) {
            log_printf(e, "cosim: controller: fmi2GetReal of the outputs at t = %g failed", t);
            goto done;
        }
        rows_c = k + 1;
        if (s->n_out_ci > 0 && (!s->rec_ci || C->getInteger(C->c, s->out_ci, s->n_out_ci,
                                                            s->rec_ci + (size_t)k * s->n_out_ci) > fmi2Warning)) {
            log_printf(e, "cosim: controller: fmi2GetInteger of the outputs at t = %g failed", t);
            goto done;
        }
        if (!s->jacobi && exchange(e, s, 0, buf_cp, ibuf_cp, 1, 1)) goto done;
        if (step_s) b = now_s();
        f = plant_step(e, P, t, s->step, 0);
        if (step_s) step_s[2 * k + 1] = now_s() - b;
        if (f) {
            rc = f;
            goto done;
        }
        if (s->jacobi) { /* both read on the values of t_k + step, then both written */
            if (exchange(e, s, 0, buf_cp, ibuf_cp, 1, 0)
                || exchange(e, s, 1, buf_pc, ibuf_pc, 1, 0)
                || exchange(e, s, 0, buf_cp, ibuf_cp, 0, 1)
                || exchange(e, s, 1, buf_pc, ibuf_pc, 0, 1))
                goto done;
        } else if (exchange(e, s, 1, buf_pc, ibuf_pc, 1, 1)) {
            goto done;
        }
    }
    if (wall_s) *wall_s = now_s() - t0;
    if (P->getReal(P->c, s->out_p, s->n_out_p, final_p) > fmi2Warning) {
        log_printf(e, "cosim: plant: fmi2GetReal of the final outputs failed");
        goto done;
    }
    rc = 0;
done:
    if (rc != 0 && s && s->n_steps >= 1 && rec_p && rec_c) { /* a failed run's Reals: NaN from its failure on */
        size_t i;
        for (i = (size_t)rows_p * s->n_out_p; i < (size_t)s->n_steps * s->n_out_p; i++) rec_p[i] = NAN;
        for (i = (size_t)rows_c * s->n_out_c; i < (size_t)s->n_steps * s->n_out_c; i++) rec_c[i] = NAN;
    }
    for (f = 0; f < 2; f++) {
        Fmu *m = &e->fmu[f];
        if (m->c) {
            /* after an error FMI 2 allows only fmi2FreeInstance; after a Discard fmi2Terminate too, then
             * fmi2Reset: the next run starts from the state after instantiation without paying for it again (the
             * controller keeps its parsed trajectory while the file is unchanged) */
            if ((rc == 0 || rc == 2) && m->terminate(m->c) <= fmi2Warning && m->reset(m->c) <= fmi2Warning)
                continue;
            m->freeInstance(m->c);
            m->c = NULL;
        }
    }
    free(buf_pc);
    free(buf_cp);
    free(ibuf_pc);
    free(ibuf_cp);
    return rc;
}

FBC_API long fbc_run_batch(FbcEngine *e, const FbcScenario *s, const FbcBatch *b)
{
    FbcScenario one;
    FbcParam *params;
    size_t j;
    long r;
    if (!e) return -1;
    if (!s || !b || b->n_runs < 0 || (b->n_vary && (!b->vary || !b->values)) || !b->rec_p || !b->rec_c
        || !b->final_p || !b->status || !b->plant_retries || !b->wall_s || (s->n_out_pi && !b->rec_pi)
        || (s->n_out_ci && !b->rec_ci) || s->n_steps < 1) {
        e->log_len = 0;
        log_printf(e, "cosim: fbc_run_batch needs the scenario, n_runs >= 0, the varying parameters' values and "
                      "every result array");
        return -1;
    }
    for (j = 0; j < b->n_vary; j++)
        if (b->vary[j].type != 'R' && b->vary[j].type != 'I' && b->vary[j].type != 'B') {
            e->log_len = 0;
            log_printf(e, "cosim: fbc_run_batch: varying parameter %zu (vr %u) is of type '%c'; only R, I and B "
                          "vary per run", j, b->vary[j].vr, b->vary[j].type);
            return -1;
        }
    /* the scenario's parameters, then the varying ones: set in this order, so a varying one overrides its base */
    params = (FbcParam *)malloc((s->n_params + b->n_vary + 1) * sizeof(FbcParam));
    if (!params) {
        e->log_len = 0;
        log_printf(e, "cosim: out of memory");
        return -1;
    }
    if (s->n_params) memcpy(params, s->params, s->n_params * sizeof(FbcParam));
    memcpy(params + s->n_params, b->vary, b->n_vary * sizeof(FbcParam));
    one = *s;
    one.params = params;
    one.n_params = s->n_params + b->n_vary;
    for (r = 0; r < b->n_runs; r++) {
        const size_t n = (size_t)s->n_steps;
        const double start = now_s();
        for (j = 0; j < b->n_vary; j++) {
            const double v = b->values[(size_t)r * b->n_vary + j];
            FbcParam *p = &params[s->n_params + j];
            if (p->type == 'R') p->real = v;
            else p->integer = p->type == 'B' ? v != 0.0 : (int)lround(v);
        }
        one.rec_pi = s->n_out_pi ? b->rec_pi + (size_t)r * n * s->n_out_pi : NULL;
        one.rec_ci = s->n_out_ci ? b->rec_ci + (size_t)r * n * s->n_out_ci : NULL;
        b->status[r] = fbc_run(e, &one, b->rec_p + (size_t)r * n * s->n_out_p, b->rec_c + (size_t)r * n * s->n_out_c,
                               b->final_p + (size_t)r * s->n_out_p, NULL, NULL);
        b->plant_retries[r] = e->plant_retries;
        b->wall_s[r] = now_s() - start;
        if (b->status[r] != 0) {
            r++;
            break;
        }
    }
    free(params);
    return r;
}
