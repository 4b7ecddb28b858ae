/* fuzz_fmi.c - drives every FMI 2.0 and 3.0 function of an FMU with valid and invalid calls in random
 * sequences (fixed seed), then runs instantiate/free cycles; built with AddressSanitizer and
 * UndefinedBehaviorSanitizer by tests/test_fmu_sanitizers.py (LeakSanitizer reports leaks at exit).
 * The FMU sources are linked in statically: fmi2.c and fmi3.c together, one model.
 * usage: fuzz_fmi <n_random_calls> <n_cycles> <seed> [<ref.file> [<ctrl.law>]]; prints "calls=<n> cycles=<n>
 * messages=<n>" (ctrl.law 4: the LQR, which also reads the gain schedule beside ref.file).
 * Built with -DFUZZ_CONTROLLER for FiveBarController: the progressing calls set ref.file (argv[4]) after
 * entering initialization and feed encoder readings near the default trajectory's start (sometimes NaN or
 * (0, 0): the run-time faults and the start check), instead of the plant's torques. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"
#include "model_variables.h"

#define SLOTS 3
#define STATES 3

static unsigned long long rng_state;
static unsigned long n_calls, n_messages, n_steps_ok, n_restores_ok;

static unsigned long long next_u64(void)
{
    unsigned long long z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static unsigned pick(unsigned n) { return (unsigned)(next_u64() % n); }

#ifdef FUZZ_CONTROLLER
static const char *fuzz_ref_file = "";
static int fuzz_law = -1; /* ctrl.law set with ref.file when >= 0 */
/* q11, q21 at the default trajectory's start (0.05, 0.125) m, working modes (-1, +1) */
#define STEP_VR0 VR_q11_meas
#define STEP_VR1 VR_q21_meas
static void step_values(double v[2])
{
    const unsigned r = pick(64);
    v[0] = 1.2528347069781338 + 1e-5 * ((double)pick(1000) / 1000.0 - 0.5);
    v[1] = 0.8420248554340922;
    if (r == 0) v[0] = NAN;
    else if (r == 1) v[0] = v[1] = 0.0;
}
#else
#define STEP_VR0 VR_tau1
#define STEP_VR1 VR_tau2
static void step_values(double v[2])
{
    v[0] = 0.2 * ((double)pick(1000) / 1000.0 - 0.5);
    v[1] = 0.1;
}
#endif

/* after entering initialization: what the model needs to initialize (nothing for the plant) */
static void setup2(fmi2Component c)
{
#ifdef FUZZ_CONTROLLER
    const fmi2ValueReference vr = VR_ref_file, vl = VR_ctrl_law;
    const fmi2Integer law = fuzz_law;
    fmi2SetString(c, &vr, 1, &fuzz_ref_file);
    n_calls++;
    if (fuzz_law >= 0) {
        fmi2SetInteger(c, &vl, 1, &law);
        n_calls++;
    }
#else
    (void)c;
#endif
}

static void setup3(fmi3Instance c)
{
#ifdef FUZZ_CONTROLLER
    const fmi3ValueReference vr = VR_ref_file, vl = VR_ctrl_law;
    const fmi3Int32 law = fuzz_law;
    fmi3SetString(c, &vr, 1, &fuzz_ref_file, 1);
    n_calls++;
    if (fuzz_law >= 0) {
        fmi3SetInt32(c, &vl, 1, &law, 1);
        n_calls++;
    }
#else
    (void)c;
#endif
}

static void check_message(const char *category, const char *message)
{
    char buf[4096];
    n_messages++;
    if (!category || !message) { fprintf(stderr, "fuzz: NULL category or message\n"); exit(3); }
    /* touch every byte: ASan catches reads past the end */
    snprintf(buf, sizeof buf, "%s %s", category, message);
    if (strlen(message) >= 1024) { fprintf(stderr, "fuzz: message too long\n"); exit(3); }
}

static void logger2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                    fmi2String message, ...)
{
    (void)env; (void)name; (void)status;
    check_message(category, message);
}

static void logger3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env; (void)status;
    check_message(category, message);
}

static double random_real(void)
{
    static const double special[] = {0.0, -0.0, 1.0, -1.0, 0.09, -0.09, 1e-4, 1e-3, 0.12, 0.3, 1e300, -1e300,
                                     1e-300, 5e-324};
    switch (pick(6)) {
    case 0: return NAN;
    case 1: return pick(2) ? INFINITY : -INFINITY;
    case 2: return special[pick(sizeof special / sizeof special[0])];
    default: return ((double)(next_u64() >> 11) / 9007199254740992.0 - 0.5) * 0.4;
    }
}

static double random_step(void)
{
    static const double h[] = {1e-3, 1e-3, 1e-3, 7e-4, 1e-4, 2.5e-4, 5e-3, 0.0, -1e-3, NAN, INFINITY, 1e300, 1e-12};
    return h[pick(sizeof h / sizeof h[0])];
}

static fmi2ValueReference random_vr(void)
{
    if (pick(10) == 0) return (fmi2ValueReference)(MODEL_N_VARIABLES + pick(1000));
    return (fmi2ValueReference)pick(MODEL_N_VARIABLES);
}

typedef struct {
    void *inst;
    void *states[STATES];
    double t;
    int phase; /* progress towards step mode: 0 instantiated, 1 set up, 2 initialization, 3 step */
} Slot;

static Slot s2[SLOTS], s3[SLOTS];
static const char *CATS[] = {"logEvents", "logStatusError", "logAll", "noSuchCategory"};
static const char *URIS[] = {"file:///tmp/a%20b/", "file://host/share", "file:/x", "%", "%4", "plain", "", NULL};

static fmi2CallbackFunctions callbacks2(void)
{
    fmi2CallbackFunctions cb;
    memset(&cb, 0, sizeof cb);
    cb.logger = logger2;
    cb.allocateMemory = calloc;
    cb.freeMemory = free;
    return cb;
}

static void free_slot2(Slot *s)
{
    int k;
    for (k = 0; k < STATES; k++)
        if (s->states[k]) { fmi2FreeFMUstate(s->inst, &s->states[k]); n_calls++; s->states[k] = NULL; }
    fmi2FreeInstance(s->inst);
    n_calls++;
    memset(s, 0, sizeof *s);
}

static void free_slot3(Slot *s)
{
    int k;
    for (k = 0; k < STATES; k++)
        if (s->states[k]) { fmi3FreeFMUState(s->inst, &s->states[k]); n_calls++; s->states[k] = NULL; }
    fmi3FreeInstance(s->inst);
    n_calls++;
    memset(s, 0, sizeof *s);
}

/* one random FMI 2 call on slot s */
static void call2(Slot *s)
{
    static fmi2CallbackFunctions cb;
    fmi2ValueReference vr[4];
    fmi2Real r[4];
    fmi2Integer iv[4];
    fmi2Boolean bv[4];
    fmi2String sv[4];
    size_t n = pick(4), k;
    fmi2Component c = s->inst;
    unsigned op = pick(34);
    for (k = 0; k < 4; k++) { vr[k] = random_vr(); r[k] = random_real(); iv[k] = (fmi2Integer)pick(5) - 2; bv[k] = 1; sv[k] = "x"; }
    if (!c && op > 1) op = 0;
    n_calls++;
    switch (op) {
    case 0:
        if (c) { n_calls--; free_slot2(s); break; }
        cb = callbacks2();
        s->inst = fmi2Instantiate(pick(8) ? "fuzz" : (pick(2) ? "" : NULL), pick(8) ? fmi2CoSimulation : fmi2ModelExchange,
                                  pick(8) ? MODEL_INSTANTIATION_TOKEN : "{bad}", URIS[pick(8)], pick(20) ? &cb : NULL,
                                  fmi2False, (fmi2Boolean)pick(2));
        s->t = 0.0;
        break;
    case 1: fmi2SetDebugLogging(c, (fmi2Boolean)pick(2), pick(3), CATS + pick(2)); break;
    case 2: fmi2SetupExperiment(c, fmi2False, 0.0, pick(5) ? 0.0 : random_real(), (fmi2Boolean)pick(2), pick(2) ? 10.0 : random_real()); break;
    case 3: fmi2EnterInitializationMode(c); break;
    case 4: if (fmi2ExitInitializationMode(c) <= fmi2Warning) s->t = 0.0; break;
    case 5: fmi2Terminate(c); break;
    case 6: fmi2Reset(c); s->t = 0.0; s->phase = 0; break;
    case 7: fmi2GetReal(c, vr, n, r); break;
    case 8: fmi2GetInteger(c, vr, n, iv); break;
    case 9: fmi2GetBoolean(c, vr, n, bv); break;
    case 10: fmi2GetString(c, vr, n, sv); break;
    case 11: fmi2SetReal(c, vr, n, r); break;
    case 12: fmi2SetInteger(c, vr, n, iv); break;
    case 13: fmi2SetBoolean(c, vr, n, bv); break;
    case 14: fmi2SetString(c, vr, n, pick(4) ? sv : NULL); break;
    case 15: case 16: case 17: case 18: {
        const double h = random_step();
        const double t = pick(10) ? s->t : random_real();
        if (fmi2DoStep(c, t, h, fmi2True) <= fmi2Warning) { s->t = t + h; n_steps_ok++; }
        break;
    }
    case 19: {
        const int k2 = (int)pick(STATES);
        fmi2GetFMUstate(c, &s->states[k2]);
        break;
    }
    case 20: {
        const int k2 = (int)pick(STATES);
        if (s->states[k2] && fmi2SetFMUstate(c, s->states[k2]) <= fmi2Warning) {
            fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &s->t);
            n_restores_ok++;
        }
        else if (!s->states[k2]) fmi2SetFMUstate(c, NULL);
        break;
    }
    case 21: { const int k2 = (int)pick(STATES); fmi2FreeFMUstate(c, &s->states[k2]); break; }
    case 22: {
        const int k2 = (int)pick(STATES);
        size_t size = 0;
        if (!s->states[k2]) { fmi2SerializedFMUstateSize(c, NULL, NULL); break; }
        if (fmi2SerializedFMUstateSize(c, s->states[k2], &size) == fmi2OK) {
            fmi2Byte *buf = (fmi2Byte *)malloc(size + 1);
            const size_t use = pick(6) ? size : size - 1;
            n_calls += 2;
            if (buf && fmi2SerializeFMUstate(c, s->states[k2], buf, use) == fmi2OK) {
                if (pick(4) == 0) buf[pick((unsigned)size)] ^= (fmi2Byte)(1 + pick(255));
                fmi2DeSerializeFMUstate(c, buf, pick(6) ? size : size + 1, &s->states[(k2 + 1) % STATES]);
            }
            free(buf);
        }
        break;
    }
    case 23: fmi2GetDirectionalDerivative(c, vr, n, vr, n, r, r); break;
    case 24: fmi2EnterEventMode(c); break;
    case 25: { fmi2EventInfo ei; fmi2NewDiscreteStates(c, &ei); break; }
    case 26: fmi2EnterContinuousTimeMode(c); break;
    case 27: { fmi2Boolean a, b; fmi2CompletedIntegratorStep(c, fmi2True, &a, &b); break; }
    case 28: fmi2SetTime(c, 0.0); fmi2SetContinuousStates(c, r, 1); fmi2GetDerivatives(c, r, 1);
        fmi2GetEventIndicators(c, r, 0); fmi2GetContinuousStates(c, r, 1); fmi2GetNominalsOfContinuousStates(c, r, 1);
        n_calls += 5; break;
    case 29: fmi2SetRealInputDerivatives(c, vr, n, iv, r); fmi2GetRealOutputDerivatives(c, vr, n, iv, r); n_calls++; break;
    case 30: fmi2CancelStep(c); break;
    case 31: { fmi2Status st; fmi2Real rv; fmi2Integer ii; fmi2Boolean bb; fmi2String ss;
        fmi2GetStatus(c, fmi2DoStepStatus, &st); fmi2GetRealStatus(c, (fmi2StatusKind)pick(4), &rv);
        fmi2GetIntegerStatus(c, fmi2LastSuccessfulTime, &ii); fmi2GetBooleanStatus(c, (fmi2StatusKind)pick(4), &bb);
        fmi2GetStringStatus(c, fmi2PendingStatus, &ss); fmi2GetRealStatus(c, fmi2LastSuccessfulTime, NULL);
        n_calls += 5; break; }
    case 32: fmi2GetReal(c, NULL, 2, r); fmi2SetReal(c, vr, 2, NULL); n_calls++; break;
    default: fmi2GetTypesPlatform(); fmi2GetVersion(); n_calls++; break;
    }
}

/* one random FMI 3 call on slot s */
static void call3(Slot *s)
{
    fmi3ValueReference vr[4];
    fmi3Float64 r[4];
    fmi3Int32 iv[4];
    fmi3Boolean bv[4];
    fmi3String sv[4];
    fmi3Float32 f32[4];
    fmi3UInt64 u64[4];
    size_t n = pick(4), nv, k;
    fmi3Instance c = s->inst;
    unsigned op = pick(36);
    for (k = 0; k < 4; k++) { vr[k] = random_vr(); r[k] = random_real(); iv[k] = (fmi3Int32)pick(5) - 2; bv[k] = 1; sv[k] = "x"; f32[k] = 0; u64[k] = 0; }
    nv = pick(12) ? n : n + 1;
    if (!c && op > 1) op = 0;
    n_calls++;
    switch (op) {
    case 0:
        if (c) { n_calls--; free_slot3(s); break; }
        switch (pick(10)) {
        case 0: s->inst = fmi3InstantiateModelExchange("fuzz", MODEL_INSTANTIATION_TOKEN, NULL, 0, 0, NULL, logger3); break;
        case 1: s->inst = fmi3InstantiateScheduledExecution("fuzz", MODEL_INSTANTIATION_TOKEN, NULL, 0, 0, NULL, logger3, NULL, NULL, NULL); break;
        default:
            s->inst = fmi3InstantiateCoSimulation(pick(8) ? "fuzz" : NULL, pick(8) ? MODEL_INSTANTIATION_TOKEN : "{bad}", URIS[pick(8)],
                                                  fmi3False, (fmi3Boolean)pick(2), pick(10) == 0, fmi3False, NULL, 0, NULL,
                                                  pick(10) ? logger3 : NULL, NULL);
        }
        s->t = 0.0;
        break;
    case 1: fmi3SetDebugLogging(c, (fmi3Boolean)pick(2), pick(3), CATS + pick(2)); break;
    case 2: fmi3EnterInitializationMode(c, fmi3False, 0.0, pick(5) ? 0.0 : random_real(), (fmi3Boolean)pick(2), pick(2) ? 10.0 : random_real()); break;
    case 3: if (fmi3ExitInitializationMode(c) <= fmi3Warning) s->t = 0.0; break;
    case 4: fmi3Terminate(c); break;
    case 5: fmi3Reset(c); s->t = 0.0; s->phase = 1; break;
    case 6: fmi3GetFloat64(c, vr, n, r, nv); break;
    case 7: fmi3GetInt32(c, vr, n, iv, nv); break;
    case 8: fmi3GetBoolean(c, vr, n, bv, nv); break;
    case 9: fmi3GetString(c, vr, n, sv, nv); break;
    case 10: fmi3SetFloat64(c, vr, n, r, nv); break;
    case 11: fmi3SetInt32(c, vr, n, iv, nv); break;
    case 12: fmi3SetBoolean(c, vr, n, bv, nv); fmi3SetString(c, vr, n, sv, nv); n_calls++; break;
    case 13: fmi3GetFloat32(c, vr, n, f32, nv); fmi3SetFloat32(c, vr, n, f32, nv); fmi3GetUInt64(c, vr, n, u64, nv);
        fmi3SetInt64(c, vr, n, (const fmi3Int64 *)u64, nv); n_calls += 3; break;
    case 14: { fmi3Int8 a[4]; fmi3UInt8 b[4]; fmi3Int16 d[4]; fmi3UInt16 e[4]; fmi3UInt32 f[4];
        memset(a, 0, sizeof a); memset(b, 0, sizeof b); memset(d, 0, sizeof d); memset(e, 0, sizeof e); memset(f, 0, sizeof f);
        fmi3GetInt8(c, vr, n, a, nv); fmi3GetUInt8(c, vr, n, b, nv); fmi3GetInt16(c, vr, n, d, nv); fmi3GetUInt16(c, vr, n, e, nv);
        fmi3GetUInt32(c, vr, n, f, nv); fmi3GetInt64(c, vr, n, (fmi3Int64 *)u64, nv); fmi3SetInt8(c, vr, n, a, nv);
        fmi3SetUInt8(c, vr, n, b, nv); fmi3SetInt16(c, vr, n, d, nv); fmi3SetUInt16(c, vr, n, e, nv); fmi3SetUInt32(c, vr, n, f, nv);
        fmi3SetUInt64(c, vr, n, u64, nv); n_calls += 11; break; }
    case 15: { size_t sizes[4] = {0, 0, 0, 0}; fmi3Binary bins[4] = {NULL, NULL, NULL, NULL}; fmi3Clock clk[4] = {0, 0, 0, 0};
        fmi3GetBinary(c, vr, n, sizes, bins, nv); fmi3SetBinary(c, vr, n, sizes, bins, nv); fmi3GetClock(c, vr, n, clk);
        fmi3SetClock(c, vr, n, clk); n_calls += 3; break; }
    case 16: case 17: case 18: case 19: {
        const double h = random_step();
        const double t = pick(10) ? s->t : random_real();
        fmi3Boolean ev, term, early;
        fmi3Float64 last;
        if (pick(30) == 0) { fmi3DoStep(c, t, h, fmi3True, NULL, &term, &early, &last); break; }
        if (fmi3DoStep(c, t, h, fmi3True, &ev, &term, &early, &last) <= fmi3Warning) { s->t = t + h; n_steps_ok++; }
        break;
    }
    case 20: { const int k2 = (int)pick(STATES); fmi3GetFMUState(c, &s->states[k2]); break; }
    case 21: {
        const int k2 = (int)pick(STATES);
        if (fmi3SetFMUState(c, s->states[k2]) <= fmi3Warning) {
            fmi3ValueReference tv = 0;
            n_restores_ok++;
            fmi3GetFloat64(c, &tv, 1, &s->t, 1);
            n_calls++;
        }
        break;
    }
    case 22: { const int k2 = (int)pick(STATES); fmi3FreeFMUState(c, &s->states[k2]); break; }
    case 23: {
        const int k2 = (int)pick(STATES);
        size_t size = 0;
        if (!s->states[k2]) { fmi3SerializedFMUStateSize(c, NULL, NULL); break; }
        if (fmi3SerializedFMUStateSize(c, s->states[k2], &size) == fmi3OK) {
            fmi3Byte *buf = (fmi3Byte *)malloc(size + 1);
            n_calls += 2;
            if (buf && fmi3SerializeFMUState(c, s->states[k2], buf, pick(6) ? size : size - 1) == fmi3OK) {
                if (pick(4) == 0) buf[pick((unsigned)size)] ^= (fmi3Byte)(1 + pick(255));
                fmi3DeserializeFMUState(c, buf, pick(6) ? size : size + 1, &s->states[(k2 + 1) % STATES]);
            }
            free(buf);
        }
        break;
    }
    case 24: { size_t nd; fmi3GetNumberOfVariableDependencies(c, vr[0], &nd); fmi3GetVariableDependencies(c, vr[0], NULL, NULL, NULL, NULL, 0); n_calls++; break; }
    case 25: fmi3GetDirectionalDerivative(c, vr, n, vr, n, r, n, r, n); fmi3GetAdjointDerivative(c, vr, n, vr, n, r, n, r, n); n_calls++; break;
    case 26: fmi3EnterConfigurationMode(c); fmi3ExitConfigurationMode(c); n_calls++; break;
    case 27: { fmi3IntervalQualifier q[4];
        fmi3GetIntervalDecimal(c, vr, n, r, q); fmi3GetIntervalFraction(c, vr, n, u64, u64, q); fmi3GetShiftDecimal(c, vr, n, r);
        fmi3GetShiftFraction(c, vr, n, u64, u64); fmi3SetIntervalDecimal(c, vr, n, r); fmi3SetIntervalFraction(c, vr, n, u64, u64);
        fmi3SetShiftDecimal(c, vr, n, r); fmi3SetShiftFraction(c, vr, n, u64, u64); n_calls += 7; break; }
    case 28: { fmi3Boolean a, b, d, e, f; fmi3Float64 g;
        fmi3EnterEventMode(c); fmi3EvaluateDiscreteStates(c); fmi3UpdateDiscreteStates(c, &a, &b, &d, &e, &f, &g); n_calls += 2; break; }
    case 29: { fmi3Boolean a, b; size_t m;
        fmi3EnterContinuousTimeMode(c); fmi3CompletedIntegratorStep(c, fmi3True, &a, &b); fmi3SetTime(c, 0.0);
        fmi3SetContinuousStates(c, r, 1); fmi3GetContinuousStateDerivatives(c, r, 1); fmi3GetEventIndicators(c, r, 0);
        fmi3GetContinuousStates(c, r, 1); fmi3GetNominalsOfContinuousStates(c, r, 1); fmi3GetNumberOfEventIndicators(c, &m);
        fmi3GetNumberOfContinuousStates(c, &m); n_calls += 9; break; }
    case 30: fmi3EnterStepMode(c); fmi3GetOutputDerivatives(c, vr, n, iv, r, n); fmi3ActivateModelPartition(c, 0, 0.0); n_calls += 2; break;
    case 31: fmi3GetFloat64(c, NULL, 2, r, 2); fmi3SetFloat64(c, vr, 2, NULL, 2); n_calls++; break;
    default: fmi3GetVersion(); break;
    }
}

/* The next valid call towards (and in) step mode, so random sequences reach deep states; reset on error. */
static void progress2(Slot *s)
{
    static fmi2CallbackFunctions cb;
    fmi2Status st = fmi2OK;
    n_calls++;
    if (!s->inst) {
        cb = callbacks2();
        s->inst = fmi2Instantiate("fuzz", fmi2CoSimulation, MODEL_INSTANTIATION_TOKEN, "", &cb, 0, 0);
        s->phase = 0;
        s->t = 0.0;
        return;
    }
    switch (s->phase) {
    case 0: st = fmi2SetupExperiment(s->inst, 0, 0.0, 0.0, 0, 0.0); break;
    case 1: st = fmi2EnterInitializationMode(s->inst); setup2(s->inst); break;
    case 2: st = fmi2ExitInitializationMode(s->inst); s->t = 0.0; break;
    default: {
        const fmi2ValueReference vr[2] = {STEP_VR0, STEP_VR1};
        fmi2Real tau[2];
        step_values(tau);
        fmi2SetReal(s->inst, vr, 2, tau);
        n_calls++;
        st = fmi2DoStep(s->inst, s->t, 1e-3, 1);
        if (st == fmi2OK) { s->t += 1e-3; n_steps_ok++; }
        if (st == fmi2OK && pick(8) == 0) { fmi2GetFMUstate(s->inst, &s->states[pick(STATES)]); n_calls++; }
        if (st == fmi2OK && pick(8) == 0) {
            void *saved = s->states[pick(STATES)];
            n_calls++;
            if (saved && fmi2SetFMUstate(s->inst, saved) == fmi2OK) {
                fmi2GetRealStatus(s->inst, fmi2LastSuccessfulTime, &s->t);
                n_restores_ok++;
                s->phase = 3;
                return; /* the restored state may be any phase: let random calls sort it out */
            }
        }
    }
    }
    if (st > fmi2Warning) { fmi2Reset(s->inst); n_calls++; s->phase = 0; s->t = 0.0; }
    else if (s->phase < 3) s->phase++;
}

static void progress3(Slot *s)
{
    fmi3Status st = fmi3OK;
    n_calls++;
    if (!s->inst) {
        s->inst = fmi3InstantiateCoSimulation("fuzz", MODEL_INSTANTIATION_TOKEN, NULL, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
        s->phase = 1;
        s->t = 0.0;
        return;
    }
    switch (s->phase) {
    case 0: case 1: st = fmi3EnterInitializationMode(s->inst, 0, 0.0, 0.0, 0, 0.0); setup3(s->inst); s->phase = 1; break;
    case 2: st = fmi3ExitInitializationMode(s->inst); s->t = 0.0; break;
    default: {
        const fmi3ValueReference vr[2] = {STEP_VR0, STEP_VR1};
        fmi3Float64 tau[2];
        fmi3Boolean a, b, e;
        fmi3Float64 last;
        step_values(tau);
        fmi3SetFloat64(s->inst, vr, 2, tau, 2);
        n_calls++;
        st = fmi3DoStep(s->inst, s->t, pick(3) ? 1e-3 : 7e-4, 1, &a, &b, &e, &last);
        if (st == fmi3OK) { s->t = last; n_steps_ok++; }
        if (st == fmi3OK && pick(8) == 0) { fmi3GetFMUState(s->inst, &s->states[pick(STATES)]); n_calls++; }
    }
    }
    if (st > fmi3Warning) { fmi3Reset(s->inst); n_calls++; s->phase = 1; s->t = 0.0; }
    else if (s->phase < 3) s->phase++;
}

/* instantiate, initialize, step, save/serialize a state, free: must leak nothing */
static void cycles(long n)
{
    long i;
    for (i = 0; i < n; i++) {
        fmi2CallbackFunctions cb = callbacks2();
        fmi2Component c = fmi2Instantiate("cycle", fmi2CoSimulation, MODEL_INSTANTIATION_TOKEN, "", &cb, 0, 0);
        fmi3Instance d = fmi3InstantiateCoSimulation("cycle", MODEL_INSTANTIATION_TOKEN, NULL, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
        fmi2FMUstate st = NULL;
        fmi3FMUState st3 = NULL;
        fmi3Boolean a, b, e;
        fmi3Float64 last;
        if (!c || !d) { fprintf(stderr, "fuzz: instantiation failed in cycle %ld\n", i); exit(3); }
        fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0);
        fmi2EnterInitializationMode(c);
        setup2(c);
        fmi2ExitInitializationMode(c);
        fmi2DoStep(c, 0.0, 1e-3, 1);
        fmi2GetFMUstate(c, &st);
        fmi2FreeFMUstate(c, &st);
        fmi2FreeInstance(c);
        fmi3EnterInitializationMode(d, 0, 0.0, 0.0, 0, 0.0);
        setup3(d);
        fmi3ExitInitializationMode(d);
        fmi3DoStep(d, 0.0, 1e-3, 1, &a, &b, &e, &last);
        fmi3GetFMUState(d, &st3);
        fmi3FreeFMUState(d, &st3);
        fmi3FreeInstance(d);
        n_calls += 18;
    }
}

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 10000, ncyc = argc > 2 ? atol(argv[2]) : 1000, i;
    int k;
    rng_state = argc > 3 ? strtoull(argv[3], NULL, 10) : 1;
#ifdef FUZZ_CONTROLLER
    if (argc > 4) fuzz_ref_file = argv[4];
    if (argc > 5) fuzz_law = atoi(argv[5]);
#endif
    for (i = 0; n_calls < (unsigned long)n; i++) {
        const unsigned slot = pick(SLOTS);
        const int deep = pick(3) != 0; /* 2 in 3 calls make progress, 1 in 3 is random */
        if (pick(2)) { if (deep) progress2(&s2[slot]); else call2(&s2[slot]); }
        else { if (deep) progress3(&s3[slot]); else call3(&s3[slot]); }
    }
    for (k = 0; k < SLOTS; k++) {
        if (s2[k].inst) free_slot2(&s2[k]);
        if (s3[k].inst) free_slot3(&s3[k]);
    }
    cycles(ncyc);
    printf("calls=%lu cycles=%ld messages=%lu steps_ok=%lu restores_ok=%lu\n", n_calls, ncyc, n_messages, n_steps_ok,
           n_restores_ok);
    return 0;
}
