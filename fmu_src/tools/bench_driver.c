/* bench_driver.c - the C side of `fivebar bench`: dlopen an FMI 2.0 co-simulation binary, run doStep
 * calls of a fixed size and print the median and mean wall time of one call as JSON.
 * usage: bench_driver <FMU .so> <guid> <step [s]> <n_steps> [h_max [s]]
 * FIVEBAR_BENCH_VRS="vr_in1,vr_in2,vr_hmax": the two inputs set before each step (the plant's torques) and
 * solver.h_max (set when h_max > 0). For the controller: FIVEBAR_BENCH_INPUTS names a text file of rows
 * "in1 in2" (the encoder readings; step k uses row k mod rows) and FIVEBAR_BENCH_RESOURCES the file:// URI of
 * the unzipped FMU's resources/ (its default trajectory). FIVEBAR_BENCH_SET="vr=value,vr=value": more Real
 * parameters set before initialization (the plant's solver.tol); FIVEBAR_BENCH_SET_INT the same for Integer
 * parameters (the controller's est.pose_source). */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    fprintf(stderr, "[%s] %d %s: %s\n", name, (int)status, category, message);
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* memcpy from the object pointer dlsym returns: ISO C has no cast between object and function pointers */
#define LOAD(name)                                                                    \
    name##TYPE *name = NULL;                                                          \
    {                                                                                 \
        void *sym_ = dlsym(lib, #name);                                               \
        if (!sym_) { fprintf(stderr, "bench_driver: %s not exported\n", #name); return 2; } \
        memcpy(&name, &sym_, sizeof name);                                            \
    }

/* FIVEBAR_BENCH_SET / _SET_INT: "vr=value,..." set before initialization (integer: an Integer variable, the value
 * integral); 0, or the driver's exit code (2: unreadable text, 3: a value the FMU refused). */
static int apply_sets(fmi2SetRealTYPE *fmi2SetReal, fmi2SetIntegerTYPE *fmi2SetInteger, fmi2Component c,
                      const char *name, const char *s, int integer)
{
    unsigned vr;
    double v;
    int used = 0;
    while (sscanf(s, "%u=%lf%n", &vr, &v, &used) == 2) {
        const fmi2Integer iv = (fmi2Integer)v;
        const fmi2Status st = !integer ? fmi2SetReal(c, &vr, 1, &v)
                              : (double)iv == v ? fmi2SetInteger(c, &vr, 1, &iv) : fmi2Error;
        if (st != fmi2OK) {
            fprintf(stderr, "bench_driver: %s: vr %u = %g refused\n", name, vr, v);
            return 3;
        }
        s += used;
        if (*s != ',') break;
        s++;
    }
    if (*s) {
        fprintf(stderr, "bench_driver: %s: cannot read '%s' (vr=value,...)\n", name, s);
        return 2;
    }
    return 0;
}

int main(int argc, char **argv)
{
    void *lib;
    fmi2CallbackFunctions cb;
    fmi2Component c;
    double step, *dt, t = 0.0, sum = 0.0, h_max = 0.0;
    long n, k;
    fmi2ValueReference vr_tau[2] = {0, 0}, vr_hmax = 0;
    const char *vr_env, *in_env = getenv("FIVEBAR_BENCH_INPUTS"), *res_env = getenv("FIVEBAR_BENCH_RESOURCES");
    const char *set_env = getenv("FIVEBAR_BENCH_SET");
    const char *set_int_env = getenv("FIVEBAR_BENCH_SET_INT");
    double *in_rows = NULL;
    long n_in = 0;
    int rc;
    if (argc < 5) {
        fprintf(stderr, "usage: bench_driver <FMU .so> <guid> <step> <n_steps> [h_max]\n");
        return 2;
    }
    step = atof(argv[3]);
    n = atol(argv[4]);
    if (argc > 5) h_max = atof(argv[5]);
    /* value references of tau1, tau2, solver.h_max: "vr_tau1,vr_tau2,vr_hmax" in FIVEBAR_BENCH_VRS */
    vr_env = getenv("FIVEBAR_BENCH_VRS");
    if (!vr_env || sscanf(vr_env, "%u,%u,%u", &vr_tau[0], &vr_tau[1], &vr_hmax) != 3) {
        fprintf(stderr, "bench_driver: set FIVEBAR_BENCH_VRS=vr_tau1,vr_tau2,vr_hmax\n");
        return 2;
    }
    if (n < 1 || !(step > 0.0)) return 2;
    if (in_env && in_env[0]) {
        FILE *f = fopen(in_env, "r");
        double a, b;
        long cap = 0;
        if (!f) { fprintf(stderr, "bench_driver: cannot read %s\n", in_env); return 2; }
        while (fscanf(f, "%lf %lf", &a, &b) == 2) {
            if (n_in == cap) {
                double *grown;
                cap = cap ? 2 * cap : 1024;
                grown = (double *)realloc(in_rows, (size_t)cap * 2 * sizeof(double));
                if (!grown) { fclose(f); free(in_rows); return 3; }
                in_rows = grown;
            }
            in_rows[2 * n_in] = a;
            in_rows[2 * n_in + 1] = b;
            n_in++;
        }
        fclose(f);
        if (n_in == 0) { fprintf(stderr, "bench_driver: no rows in %s\n", in_env); free(in_rows); return 2; }
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "bench_driver: %s\n", dlerror());
        return 2;
    }
    {
        LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
        LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep) LOAD(fmi2SetReal) LOAD(fmi2SetInteger) LOAD(fmi2Terminate)
        LOAD(fmi2FreeInstance)
        memset(&cb, 0, sizeof cb);
        cb.logger = logger;
        cb.allocateMemory = calloc;
        cb.freeMemory = free;
        c = fmi2Instantiate("bench", fmi2CoSimulation, argv[2], res_env ? res_env : "", &cb, fmi2False, fmi2False);
        if (!c) return 3;
        if (h_max > 0.0 && fmi2SetReal(c, &vr_hmax, 1, &h_max) != fmi2OK) return 3;
        rc = set_env ? apply_sets(fmi2SetReal, fmi2SetInteger, c, "FIVEBAR_BENCH_SET", set_env, 0) : 0;
        if (!rc && set_int_env) rc = apply_sets(fmi2SetReal, fmi2SetInteger, c, "FIVEBAR_BENCH_SET_INT", set_int_env, 1);
        if (rc) return rc;
        if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK) return 3;
        if (fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK) return 3;
        dt = (double *)malloc((size_t)n * sizeof(double));
        if (!dt) return 3;
        for (k = 0; k < n; k++) {
            double tau[2] = {0.02 * sin(6.283185307179586 * t), -0.02 * cos(6.283185307179586 * t)};
            double t0;
            if (n_in > 0) {
                tau[0] = in_rows[2 * (k % n_in)];
                tau[1] = in_rows[2 * (k % n_in) + 1];
            }
            fmi2SetReal(c, vr_tau, 2, tau);
            t0 = now_s();
            if (fmi2DoStep(c, t, step, fmi2True) > fmi2Warning) return 4;
            dt[k] = now_s() - t0;
            sum += dt[k];
            t += step;
        }
        fmi2Terminate(c);
        fmi2FreeInstance(c);
    }
    qsort(dt, (size_t)n, sizeof(double), cmp_double);
    printf("{\"median_us\": %.4f, \"mean_us\": %.4f, \"min_us\": %.4f, \"n_steps\": %ld, \"step\": %g}\n",
           1e6 * dt[n / 2], 1e6 * sum / (double)n, 1e6 * dt[0], n, step);
    free(dt);
    free(in_rows);
    dlclose(lib);
    return 0;
}
