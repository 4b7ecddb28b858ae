/* cosim_driver.c - the closed loop of `fivebar bench` without Python: dlopen the plant and controller FMI 2.0
 * co-simulation binaries, wire them as ssp/system.py CONNECTIONS and step them as the project's FMPy master
 * does (ssp/master.py, Gauss-Seidel: controller first, then the plant with the tau_k just computed), so the
 * wall time is the floor that the Python master's calling overhead sits on.
 *
 * usage: cosim_driver <config file>; the config (written by ssp/bench_compare.py) has one item per line:
 *   plant <binary .so> <guid> <resource URI>
 *   controller <binary .so> <guid> <resource URI>
 *   param <P|C> <R|I|B|S> <value reference> <value: the rest of the line>
 *   link <P2C|C2P> <source value reference> <destination value reference>
 *   out <value reference of plant.x> <plant.y> <plant.kappa>
 *   run <t_end [s]> <step [s]> <repeats>
 * Each repeat instantiates both FMUs, sets the parameters, initializes, exchanges the initial outputs and runs
 * round(t_end / step) communication steps. Prints one JSON object: the wall time of each repeat's stepping
 * loop, the median / p10 / p90 of each FMU's doStep over all repeats, and the final pose of the last repeat. */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"

#define MAX_PARAMS 256
#define MAX_LINKS 32
#define MAX_STRING 1024

typedef struct {
    void *lib;
    fmi2Component c;
    char path[MAX_STRING], guid[128], resources[MAX_STRING];
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setupExperiment;
    fmi2EnterInitializationModeTYPE *enterInitializationMode;
    fmi2ExitInitializationModeTYPE *exitInitializationMode;
    fmi2DoStepTYPE *doStep;
    fmi2SetRealTYPE *setReal;
    fmi2SetIntegerTYPE *setInteger;
    fmi2SetBooleanTYPE *setBoolean;
    fmi2SetStringTYPE *setString;
    fmi2GetRealTYPE *getReal;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *freeInstance;
} Fmu;

typedef struct {
    int comp; /* 0 plant, 1 controller */
    char type;
    fmi2ValueReference vr;
    char value[MAX_STRING];
} Param;

typedef struct {
    fmi2ValueReference src[MAX_LINKS], dst[MAX_LINKS];
    size_t n;
    fmi2Real buf[MAX_LINKS];
} Link;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env;
    if (status > fmi2OK) fprintf(stderr, "[%s] %d %s: %s\n", name, (int)status, category, message);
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
static int load_sym(void *lib, const char *name, void *fn, size_t size)
{
    void *sym = dlsym(lib, name);
    if (!sym) {
        fprintf(stderr, "cosim_driver: %s not exported\n", name);
        return 1;
    }
    memcpy(fn, &sym, size);
    return 0;
}

#define LOAD(f, field, name) load_sym((f)->lib, name, &(f)->field, sizeof (f)->field)

static int open_fmu(Fmu *f)
{
    f->lib = dlopen(f->path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) {
        fprintf(stderr, "cosim_driver: %s\n", dlerror());
        return 1;
    }
    return LOAD(f, instantiate, "fmi2Instantiate") | LOAD(f, setupExperiment, "fmi2SetupExperiment")
        | LOAD(f, enterInitializationMode, "fmi2EnterInitializationMode")
        | LOAD(f, exitInitializationMode, "fmi2ExitInitializationMode") | LOAD(f, doStep, "fmi2DoStep")
        | LOAD(f, setReal, "fmi2SetReal") | LOAD(f, setInteger, "fmi2SetInteger")
        | LOAD(f, setBoolean, "fmi2SetBoolean") | LOAD(f, setString, "fmi2SetString")
        | LOAD(f, getReal, "fmi2GetReal") | LOAD(f, terminate, "fmi2Terminate")
        | LOAD(f, freeInstance, "fmi2FreeInstance");
}

static int set_param(Fmu *f, const Param *p)
{
    fmi2Status st;
    if (p->type == 'R') {
        const fmi2Real v = atof(p->value);
        st = f->setReal(f->c, &p->vr, 1, &v);
    } else if (p->type == 'I') {
        const fmi2Integer v = atoi(p->value);
        st = f->setInteger(f->c, &p->vr, 1, &v);
    } else if (p->type == 'B') {
        const fmi2Boolean v = atoi(p->value) != 0;
        st = f->setBoolean(f->c, &p->vr, 1, &v);
    } else {
        const fmi2String v = p->value;
        st = f->setString(f->c, &p->vr, 1, &v);
    }
    if (st > fmi2Warning) fprintf(stderr, "cosim_driver: setting vr %u = %s failed\n", p->vr, p->value);
    return st > fmi2Warning;
}

static int exchange(Fmu *src, Fmu *dst, Link *l)
{
    if (src->getReal(src->c, l->src, l->n, l->buf) > fmi2Warning) return 1;
    return dst->setReal(dst->c, l->dst, l->n, l->buf) > fmi2Warning;
}

static double pct(const double *sorted, long n, double q)
{
    long i = (long)(q * (double)(n - 1) + 0.5);
    return sorted[i < 0 ? 0 : (i >= n ? n - 1 : i)];
}

int main(int argc, char **argv)
{
    static Param params[MAX_PARAMS];
    Fmu fmu[2];
    Link p2c, c2p;
    fmi2CallbackFunctions cb;
    fmi2ValueReference vr_out[3] = {0, 0, 0};
    fmi2Real final[3] = {0.0, 0.0, 0.0};
    size_t n_params = 0;
    double t_end = 0.0, step = 0.0, *dt_c, *dt_p, *wall;
    long n = 0, repeats = 1, r, k, total;
    char line[2 * MAX_STRING], kw[32];
    FILE *cfg;
    const int debug = getenv("COSIM_DRIVER_DEBUG") != NULL;
    if (argc != 2) {
        fprintf(stderr, "usage: cosim_driver <config file>\n");
        return 2;
    }
    cfg = fopen(argv[1], "r");
    if (!cfg) {
        fprintf(stderr, "cosim_driver: cannot open %s\n", argv[1]);
        return 2;
    }
    memset(fmu, 0, sizeof fmu);
    memset(&p2c, 0, sizeof p2c);
    memset(&c2p, 0, sizeof c2p);
    while (fgets(line, sizeof line, cfg)) {
        int off = 0;
        line[strcspn(line, "\r\n")] = '\0';
        if (sscanf(line, "%31s%n", kw, &off) != 1) continue;
        if (!strcmp(kw, "plant") || !strcmp(kw, "controller")) {
            Fmu *f = &fmu[kw[0] == 'c'];
            if (sscanf(line + off, "%1023s %127s %1023s", f->path, f->guid, f->resources) != 3) goto bad;
        } else if (!strcmp(kw, "param")) {
            Param *p = &params[n_params];
            char comp, type;
            int voff = 0;
            if (n_params >= MAX_PARAMS) goto bad;
            if (sscanf(line + off, " %c %c %u %n", &comp, &type, &p->vr, &voff) != 3 || !strchr("RIBS", type))
                goto bad;
            p->comp = comp == 'C';
            p->type = type;
            strncpy(p->value, line + off + voff, MAX_STRING - 1);
            n_params++;
        } else if (!strcmp(kw, "link")) {
            char dir[8];
            unsigned a, b;
            Link *l;
            if (sscanf(line + off, "%7s %u %u", dir, &a, &b) != 3) goto bad;
            l = !strcmp(dir, "P2C") ? &p2c : &c2p;
            if (l->n >= MAX_LINKS) goto bad;
            l->src[l->n] = a;
            l->dst[l->n++] = b;
        } else if (!strcmp(kw, "out")) {
            if (sscanf(line + off, "%u %u %u", &vr_out[0], &vr_out[1], &vr_out[2]) != 3) goto bad;
        } else if (!strcmp(kw, "run")) {
            if (sscanf(line + off, "%lf %lf %ld", &t_end, &step, &repeats) != 3) goto bad;
        } else {
            goto bad;
        }
        continue;
    bad:
        fprintf(stderr, "cosim_driver: bad config line: %s\n", line);
        fclose(cfg);
        return 2;
    }
    fclose(cfg);
    if (!(step > 0.0) || !(t_end > 0.0) || repeats < 1 || !fmu[0].path[0] || !fmu[1].path[0]) {
        fprintf(stderr, "cosim_driver: need plant, controller and run lines with t_end > 0, step > 0\n");
        return 2;
    }
    n = (long)floor(t_end / step + 0.5);
    if (open_fmu(&fmu[0]) || open_fmu(&fmu[1])) return 2;
    total = n * repeats;
    dt_c = (double *)malloc((size_t)total * sizeof(double));
    dt_p = (double *)malloc((size_t)total * sizeof(double));
    wall = (double *)malloc((size_t)repeats * sizeof(double));
    if (!dt_c || !dt_p || !wall) return 3;
    memset(&cb, 0, sizeof cb);
    cb.logger = logger;
    cb.allocateMemory = calloc;
    cb.freeMemory = free;
    for (r = 0; r < repeats; r++) {
        Fmu *P = &fmu[0], *C = &fmu[1];
        size_t i;
        double t0;
        int f;
        for (f = 0; f < 2; f++) {
            Fmu *m = &fmu[f];
            m->c = m->instantiate(f ? "controller" : "plant", fmi2CoSimulation, m->guid, m->resources, &cb,
                                  fmi2False, fmi2False);
            if (!m->c) {
                fprintf(stderr, "cosim_driver: fmi2Instantiate of %s failed\n", m->path);
                return 3;
            }
            if (m->setupExperiment(m->c, fmi2False, 0.0, 0.0, fmi2True, (double)n * step) > fmi2Warning) return 3;
            for (i = 0; i < n_params; i++)
                if (params[i].comp == f && set_param(m, &params[i])) return 3;
            if (m->enterInitializationMode(m->c) > fmi2Warning || m->exitInitializationMode(m->c) > fmi2Warning) {
                fprintf(stderr, "cosim_driver: initialization of %s failed\n", m->path);
                return 3;
            }
        }
        /* before the first step the controller sees the plant's initial outputs (as ssp/master.py) */
        if (exchange(P, C, &p2c) || exchange(C, P, &c2p)) return 4;
        t0 = now_s();
        for (k = 0; k < n; k++) {
            const double t = (double)k * step;
            double a = now_s(), b;
            if (C->doStep(C->c, t, step, fmi2True) > fmi2Warning) {
                fprintf(stderr, "cosim_driver: controller doStep at t = %g failed\n", t);
                return 4;
            }
            b = now_s();
            dt_c[r * n + k] = b - a;
            if (exchange(C, P, &c2p)) return 4;
            if (debug && k < 2) {
                size_t j;
                fprintf(stderr, "k=%ld p2c:", k);
                for (j = 0; j < p2c.n; j++) fprintf(stderr, " %.17g", p2c.buf[j]);
                fprintf(stderr, " c2p:");
                for (j = 0; j < c2p.n; j++) fprintf(stderr, " %.17g", c2p.buf[j]);
                fprintf(stderr, "\n");
            }
            a = now_s();
            if (P->doStep(P->c, t, step, fmi2True) > fmi2Warning) {
                fprintf(stderr, "cosim_driver: plant doStep at t = %g failed\n", t);
                return 4;
            }
            dt_p[r * n + k] = now_s() - a;
            if (exchange(P, C, &p2c)) return 4;
        }
        wall[r] = now_s() - t0;
        if (P->getReal(P->c, vr_out, 3, final) > fmi2Warning) return 4;
        for (f = 0; f < 2; f++) {
            fmu[f].terminate(fmu[f].c);
            fmu[f].freeInstance(fmu[f].c);
        }
    }
    qsort(dt_c, (size_t)total, sizeof(double), cmp_double);
    qsort(dt_p, (size_t)total, sizeof(double), cmp_double);
    printf("{\"repeats\": %ld, \"n_steps\": %ld, \"step\": %.17g, \"wall_s\": [", repeats, n, step);
    for (r = 0; r < repeats; r++) printf("%s%.9f", r ? ", " : "", wall[r]);
    printf("], \"controller_step_us\": {\"median\": %.4f, \"p10\": %.4f, \"p90\": %.4f}",
           1e6 * pct(dt_c, total, 0.5), 1e6 * pct(dt_c, total, 0.1), 1e6 * pct(dt_c, total, 0.9));
    printf(", \"plant_step_us\": {\"median\": %.4f, \"p10\": %.4f, \"p90\": %.4f}",
           1e6 * pct(dt_p, total, 0.5), 1e6 * pct(dt_p, total, 0.1), 1e6 * pct(dt_p, total, 0.9));
    printf(", \"final\": {\"x\": %.17g, \"y\": %.17g, \"kappa\": %.17g}}\n", final[0], final[1], final[2]);
    free(dt_c);
    free(dt_p);
    free(wall);
    dlclose(fmu[0].lib);
    dlclose(fmu[1].lib);
    return 0;
}
