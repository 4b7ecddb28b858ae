/* fmu_replay.c - step one FMI 2.0 co-simulation binary through a recorded input sequence and print its real
 * outputs after every step, so the same FMU's Linux and Windows binaries (the latter under Wine) can be compared
 * on the same inputs (tests/test_fmu_windows.py). One source for both platforms: dlopen or LoadLibrary.
 *
 *   fmu_replay BINARY GUID RESOURCES_URI STEP N IN_VRS OUT_VRS INPUTS [VR=VALUE ...]
 *
 * IN_VRS, OUT_VRS: comma-separated value references of Real inputs and outputs; INPUTS: a text file of N rows of
 * len(IN_VRS) numbers, row k set before step k (from t = k STEP); VR=VALUE: Real parameters set before
 * initialization. Prints N rows of the outputs after each step ("%.17g"); the FMU's messages go to stderr.
 * Exit status 0, or 1 with the reason on stderr. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

typedef void (*AnyFn)(void);
#if defined(_WIN32)
#include <windows.h>
static void *open_binary(const char *path) { return (void *)LoadLibraryA(path); }
static AnyFn symbol(void *lib, const char *name) { return (AnyFn)GetProcAddress((HMODULE)lib, name); }
#else
#include <dlfcn.h>
static void *open_binary(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static AnyFn symbol(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    AnyFn f;
    memcpy(&f, &p, sizeof f); /* POSIX guarantees the round trip; ISO C has no object-to-function cast */
    return f;
}
#endif

#define MAX_VRS 64

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s] %d %s: ", instance ? instance : "?", (int)status, category ? category : "");
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static size_t parse_vrs(const char *text, fmi2ValueReference *out)
{
    size_t n = 0;
    const char *p = text;
    while (*p && n < MAX_VRS) {
        char *end;
        unsigned long v = strtoul(p, &end, 10);
        if (end == p) break;
        out[n++] = (fmi2ValueReference)v;
        p = *end == ',' ? end + 1 : end;
    }
    return n;
}

static int fail(const char *what)
{
    fprintf(stderr, "fmu_replay: %s\n", what);
    return 1;
}

#define LOAD(type, var, name)                                                                               \
    type *var = (type *)symbol(lib, name);                                                                  \
    if (!var) return fail("the binary does not export " name)

int main(int argc, char **argv)
{
    fmi2ValueReference in_vr[MAX_VRS], out_vr[MAX_VRS];
    fmi2Real in_val[MAX_VRS], out_val[MAX_VRS];
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    size_t n_in, n_out, i;
    double step;
    long n, k;
    FILE *inputs;
    void *lib;
    fmi2Component c;
    int a;
    if (argc < 9) return fail("usage: fmu_replay BINARY GUID RESOURCES_URI STEP N IN_VRS OUT_VRS INPUTS [VR=VALUE ...]");
    lib = open_binary(argv[1]);
    if (!lib) return fail("cannot load the binary");
    step = atof(argv[4]);
    n = atol(argv[5]);
    n_in = parse_vrs(argv[6], in_vr);
    n_out = parse_vrs(argv[7], out_vr);
    if (!(step > 0.0) || n <= 0 || n_out == 0) return fail("STEP > 0, N > 0 and at least one output");
    inputs = fopen(argv[8], "r");
    if (!inputs) return fail("cannot open INPUTS");
    {
        LOAD(fmi2InstantiateTYPE, f_Instantiate, "fmi2Instantiate");
        LOAD(fmi2SetupExperimentTYPE, f_SetupExperiment, "fmi2SetupExperiment");
        LOAD(fmi2EnterInitializationModeTYPE, f_EnterInitializationMode, "fmi2EnterInitializationMode");
        LOAD(fmi2ExitInitializationModeTYPE, f_ExitInitializationMode, "fmi2ExitInitializationMode");
        LOAD(fmi2SetRealTYPE, f_SetReal, "fmi2SetReal");
        LOAD(fmi2GetRealTYPE, f_GetReal, "fmi2GetReal");
        LOAD(fmi2DoStepTYPE, f_DoStep, "fmi2DoStep");
        LOAD(fmi2TerminateTYPE, f_Terminate, "fmi2Terminate");
        LOAD(fmi2FreeInstanceTYPE, f_FreeInstance, "fmi2FreeInstance");
        c = f_Instantiate("replay", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
        if (!c) return fail("fmi2Instantiate failed");
        for (a = 9; a < argc; a++) {
            fmi2ValueReference vr;
            fmi2Real v;
            char *eq = strchr(argv[a], '=');
            if (!eq) return fail("a parameter is VR=VALUE");
            vr = (fmi2ValueReference)strtoul(argv[a], NULL, 10);
            v = atof(eq + 1);
            if (f_SetReal(c, &vr, 1, &v) > fmi2Warning) return fail("fmi2SetReal of a parameter failed");
        }
        if (f_SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning ||
            f_EnterInitializationMode(c) > fmi2Warning || f_ExitInitializationMode(c) > fmi2Warning)
            return fail("initialization failed");
        for (k = 0; k < n; k++) {
            for (i = 0; i < n_in; i++)
                if (fscanf(inputs, "%lf", &in_val[i]) != 1) return fail("INPUTS has fewer than N rows");
            if (n_in && f_SetReal(c, in_vr, n_in, in_val) > fmi2Warning) return fail("fmi2SetReal failed");
            if (f_DoStep(c, k * step, step, fmi2True) > fmi2Warning) return fail("fmi2DoStep failed");
            if (f_GetReal(c, out_vr, n_out, out_val) > fmi2Warning) return fail("fmi2GetReal failed");
            for (i = 0; i < n_out; i++) printf(i + 1 < n_out ? "%.17g " : "%.17g\n", out_val[i]);
        }
        f_Terminate(c);
        f_FreeInstance(c);
    }
    fclose(inputs);
    return 0;
}
