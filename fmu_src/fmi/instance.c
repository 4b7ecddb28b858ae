/* instance.c - the instance, state machine, logging and value access shared by the FMI 2
 * and FMI 3 entry points. Layer: generic FMI (knows nothing about robots). */
#include "fmi/instance.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *const FMU_LOG_CATEGORY_NAMES[FMU_N_LOG_CATEGORIES] = {
    "logEvents", "logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};

static void *inst_calloc(const FmuInstance *inst, size_t n, size_t size)
{
    return inst->alloc ? inst->alloc(n, size) : calloc(n, size);
}

static void inst_free(const FmuInstance *inst, void *p)
{
    if (!p) return;
    if (inst->free_fn) inst->free_fn(p);
    else free(p);
}

FmuInstance *fmu_instance_new(int fmi_version, const char *name, FmuCallocFn alloc, FmuFreeFn free_fn,
                              FmuEmitFn emit, FmuGenericFn logger, void *environment, int logging_on)
{
    FmuInstance *inst = alloc ? (FmuInstance *)alloc(1, sizeof(FmuInstance))
                              : (FmuInstance *)calloc(1, sizeof(FmuInstance));
    size_t len;
    if (!inst) return NULL;
    memset(inst, 0, sizeof *inst);
    inst->alloc = alloc;
    inst->free_fn = free_fn;
    inst->fmi_version = fmi_version;
    inst->emit = emit;
    inst->logger = logger;
    inst->environment = environment;
    inst->logging_on = logging_on ? 1 : 0;
    inst->log_categories = (1u << FMU_N_LOG_CATEGORIES) - 1u;
    if (!name) name = "";
    len = strlen(name);
    inst->name = (char *)inst_calloc(inst, len + 1, 1);
    inst->message = (char *)inst_calloc(inst, FMU_MESSAGE_SIZE, 1);
    inst->model = (ModelState *)inst_calloc(inst, 1, model_state_size());
    if (!inst->name || !inst->message || !inst->model) {
        fmu_instance_free(inst);
        return NULL;
    }
    memcpy(inst->name, name, len + 1);
    inst->magic = FMU_INSTANCE_MAGIC;
    fmu_instance_reset(inst);
    return inst;
}

void *fmu_calloc(const FmuInstance *inst, size_t n, size_t size) { return inst_calloc(inst, n, size); }

void fmu_free(const FmuInstance *inst, void *p) { inst_free(inst, p); }

void fmu_instance_free(FmuInstance *inst)
{
    if (!inst) return;
    if (inst->model) model_free_data(inst);
    inst->magic = 0;
    inst_free(inst, inst->name);
    inst_free(inst, inst->message);
    inst_free(inst, inst->resource_dir);
    inst_free(inst, inst->model);
    inst_free(inst, inst);
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

int fmu_set_resource_location(FmuInstance *inst, const char *location, int is_uri)
{
    const char *src = location ? location : "";
    size_t len, i, j = 0;
    char *dst;
    if (is_uri) {
        if (strncmp(src, "file:///", 8) == 0) src += 7;     /* file:///p -> /p */
        else if (strncmp(src, "file://", 7) == 0) src += 5; /* file://host/p -> //host/p (UNC) */
        else if (strncmp(src, "file:/", 6) == 0) src += 5;  /* file:/p -> /p */
#if defined(_WIN32)
        if (src[0] == '/' && src[1] && src[2] == ':') src += 1; /* /C:/... -> C:/... */
#endif
    }
    len = strlen(src);
    dst = (char *)inst_calloc(inst, len + 2, 1);
    if (!dst) return 0;
    for (i = 0; i < len; i++) {
        if (is_uri && src[i] == '%' && i + 2 < len && hex_digit(src[i + 1]) >= 0 && hex_digit(src[i + 2]) >= 0) {
            dst[j++] = (char)(hex_digit(src[i + 1]) * 16 + hex_digit(src[i + 2]));
            i += 2;
        } else {
            dst[j++] = src[i];
        }
    }
    if (j > 0 && dst[j - 1] != '/' && dst[j - 1] != '\\') dst[j++] = '/';
    dst[j] = '\0';
    inst_free(inst, inst->resource_dir);
    inst->resource_dir = dst;
    return 1;
}

void fmu_instance_reset(FmuInstance *inst)
{
    inst->state = FMU_STATE_INSTANTIATED;
    inst->time = 0.0;
    inst->start_time = 0.0;
    inst->stop_time = 0.0;
    inst->stop_time_defined = 0;
    inst->last_successful_time = 0.0;
    memset(inst->model, 0, model_state_size());
    model_defaults(inst);
}

/* ------------------------------------------------------------------------------------ logging */

static int category_index(FmuLogCategory c)
{
    int i;
    for (i = 0; i < FMU_N_LOG_CATEGORIES; i++)
        if ((unsigned)c == (1u << i)) return i;
    return FMU_N_LOG_CATEGORIES - 1;
}

void fmu_log(FmuInstance *inst, FmuStatus status, FmuLogCategory category, const char *fmt, ...)
{
    va_list ap;
    int n;
    const int always = status >= FMU_DISCARD;
    if (!inst || !inst->emit || !inst->message) return;
    if (!always && !(inst->logging_on && (inst->log_categories & (unsigned)category))) return;
    n = snprintf(inst->message, FMU_MESSAGE_SIZE, "%s: ", inst->fn ? inst->fn : MODEL_IDENTIFIER);
    if (n < 0 || n >= FMU_MESSAGE_SIZE) n = 0;
    va_start(ap, fmt);
    vsnprintf(inst->message + n, (size_t)(FMU_MESSAGE_SIZE - n), fmt, ap);
    va_end(ap);
    inst->emit(inst, status, FMU_LOG_CATEGORY_NAMES[category_index(category)], inst->message);
}

int fmu_set_debug_logging(FmuInstance *inst, int logging_on, size_t n, const char *const categories[])
{
    size_t k;
    unsigned mask = 0;
    int i;
    if (n > 0 && !categories) {
        fmu_error(inst, "categories = NULL with nCategories = %lu", (unsigned long)n);
        return FMU_ERROR;
    }
    for (k = 0; k < n; k++) {
        int found = 0;
        if (!categories[k]) {
            fmu_error(inst, "categories[%lu] = NULL", (unsigned long)k);
            return FMU_ERROR;
        }
        for (i = 0; i < FMU_N_LOG_CATEGORIES; i++)
            if (strcmp(categories[k], FMU_LOG_CATEGORY_NAMES[i]) == 0) { mask |= 1u << i; found = 1; }
        if (!found) {
            fmu_error(inst, "unknown log category '%.200s' (known: logEvents, logStatusWarning, "
                            "logStatusDiscard, logStatusError, logStatusFatal, logAll)", categories[k]);
            return FMU_ERROR;
        }
    }
    if (mask & FMU_LOG_ALL) mask = (1u << FMU_N_LOG_CATEGORIES) - 1u;
    if (logging_on) {
        /* listed categories only; none listed: all */
        inst->logging_on = 1;
        inst->log_categories = n == 0 ? (1u << FMU_N_LOG_CATEGORIES) - 1u : mask;
    } else if (n == 0) {
        inst->logging_on = 0;
    } else {
        inst->log_categories &= ~mask;
    }
    return FMU_OK;
}

/* ------------------------------------------------------------------------------ state machine */

const char *fmu_state_name(FmuMachineState s)
{
    switch (s) {
    case FMU_STATE_INSTANTIATED: return "Instantiated";
    case FMU_STATE_INIT: return "InitializationMode";
    case FMU_STATE_STEP: return "StepMode";
    case FMU_STATE_TERMINATED: return "Terminated";
    case FMU_STATE_ERROR: return "Error";
    case FMU_STATE_FATAL: return "Fatal";
    }
    return "unknown";
}

FmuStatus fmu_begin(FmuInstance *inst, const char *fn, unsigned allowed_states)
{
    inst->fn = fn;
    if (!((unsigned)inst->state & allowed_states)) {
        if (inst->state == FMU_STATE_FATAL) return FMU_FATAL;
        fmu_error(inst, "not allowed in state %s", fmu_state_name(inst->state));
        return FMU_ERROR;
    }
    if (inst->logging_on && (inst->log_categories & FMU_LOG_ALL))
        fmu_log(inst, FMU_OK, FMU_LOG_ALL, "called in state %s", fmu_state_name(inst->state));
    return FMU_OK;
}

FmuStatus fmu_end(FmuInstance *inst, FmuStatus status)
{
    if (status == FMU_FATAL) inst->state = FMU_STATE_FATAL;
    else if (status == FMU_ERROR && inst->state != FMU_STATE_FATAL) inst->state = FMU_STATE_ERROR;
    return status;
}

/* ------------------------------------------------------------------------------ values */

static const char *type_name(FmuType t)
{
    switch (t) {
    case FMU_FLOAT64: return "Float64/Real";
    case FMU_INT32: return "Int32/Integer";
    case FMU_BOOLEAN: return "Boolean";
    case FMU_STRING: return "String";
    }
    return "?";
}

const FmuVariable *fmu_variable(FmuInstance *inst, uint32_t vr, FmuType type)
{
    const FmuVariable *v = NULL;
    /* the table is sorted by value reference and dense from 0 */
    if (vr < MODEL_N_VARIABLES && MODEL_VARIABLES[vr].vr == vr) v = &MODEL_VARIABLES[vr];
    if (!v) {
        fmu_error(inst, "unknown value reference %lu", (unsigned long)vr);
        return NULL;
    }
    if (v->type != type) {
        fmu_error(inst, "value reference %lu (%s) is of type %s, not %s", (unsigned long)vr, v->name,
                  type_name(v->type), type_name(type));
        return NULL;
    }
    return v;
}

FmuStatus fmu_check_settable(FmuInstance *inst, const FmuVariable *v)
{
    const unsigned st = (unsigned)inst->state;
    switch (v->causality) {
    case FMU_OUTPUT:
    case FMU_LOCAL:
    case FMU_CALCULATED_PARAMETER:
    case FMU_INDEPENDENT:
        fmu_error(inst, "%s (value reference %lu) is not an input or parameter and cannot be set", v->name,
                  (unsigned long)v->vr);
        return FMU_ERROR;
    case FMU_PARAMETER:
    case FMU_INPUT:
        break;
    }
    if (v->variability == FMU_CONSTANT) {
        fmu_error(inst, "%s is a constant and cannot be set", v->name);
        return FMU_ERROR;
    }
    if (v->causality == FMU_PARAMETER && v->variability == FMU_FIXED &&
        !(st & (FMU_STATE_INSTANTIATED | FMU_STATE_INIT))) {
        fmu_error(inst, "%s is a fixed parameter: it can only be set before initialization ends", v->name);
        return FMU_ERROR;
    }
    if (!(st & (FMU_STATE_INSTANTIATED | FMU_STATE_INIT | FMU_STATE_STEP))) {
        fmu_error(inst, "%s cannot be set in state %s", v->name, fmu_state_name(inst->state));
        return FMU_ERROR;
    }
    return FMU_OK;
}

FmuStatus fmu_get_float64(FmuInstance *inst, uint32_t vr, double *value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_FLOAT64);
    if (!v) return FMU_ERROR;
    if (v->causality == FMU_INDEPENDENT) { *value = inst->time; return FMU_OK; }
    return model_get_float64(inst, v, value);
}

/* Range of the variable table: "leg1.lp = -0.09 must be > 0". */
static FmuStatus check_range(FmuInstance *inst, const FmuVariable *v, double value)
{
    if (!isfinite(value)) {
        if (v->range & FMU_ACCEPT_NONFINITE) return FMU_OK;
        fmu_error(inst, "%s = %g is not finite", v->name, value);
        return FMU_ERROR;
    }
    if ((v->range & FMU_HAS_MIN) && (v->range & FMU_MIN_EXCLUSIVE) && !(value > v->min)) {
        fmu_error(inst, "%s = %g must be > %g", v->name, value, v->min);
        return FMU_ERROR;
    }
    if ((v->range & FMU_HAS_MIN) && !(value >= v->min)) {
        fmu_error(inst, "%s = %g must be >= %g", v->name, value, v->min);
        return FMU_ERROR;
    }
    if ((v->range & FMU_HAS_MAX) && !(value <= v->max)) {
        fmu_error(inst, "%s = %g must be <= %g", v->name, value, v->max);
        return FMU_ERROR;
    }
    return FMU_OK;
}

FmuStatus fmu_set_float64(FmuInstance *inst, uint32_t vr, double value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_FLOAT64);
    if (!v || fmu_check_settable(inst, v) != FMU_OK || check_range(inst, v, value) != FMU_OK) return FMU_ERROR;
    return model_set_float64(inst, v, value);
}

FmuStatus fmu_get_int32(FmuInstance *inst, uint32_t vr, int32_t *value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_INT32);
    return v ? model_get_int32(inst, v, value) : FMU_ERROR;
}

FmuStatus fmu_set_int32(FmuInstance *inst, uint32_t vr, int32_t value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_INT32);
    if (!v || fmu_check_settable(inst, v) != FMU_OK || check_range(inst, v, (double)value) != FMU_OK)
        return FMU_ERROR;
    return model_set_int32(inst, v, value);
}

FmuStatus fmu_get_boolean(FmuInstance *inst, uint32_t vr, int *value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_BOOLEAN);
    return v ? model_get_boolean(inst, v, value) : FMU_ERROR;
}

FmuStatus fmu_set_boolean(FmuInstance *inst, uint32_t vr, int value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_BOOLEAN);
    if (!v || fmu_check_settable(inst, v) != FMU_OK) return FMU_ERROR;
    return model_set_boolean(inst, v, value);
}

FmuStatus fmu_get_string(FmuInstance *inst, uint32_t vr, const char **value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_STRING);
    return v ? model_get_string(inst, v, value) : FMU_ERROR;
}

FmuStatus fmu_set_string(FmuInstance *inst, uint32_t vr, const char *value)
{
    const FmuVariable *v = fmu_variable(inst, vr, FMU_STRING);
    if (!v || fmu_check_settable(inst, v) != FMU_OK) return FMU_ERROR;
    if (!value) {
        fmu_error(inst, "%s = NULL is not a string", v->name);
        return FMU_ERROR;
    }
    return model_set_string(inst, v, value);
}

/* ------------------------------------------------------------------------------ transitions */

FmuStatus fmu_enter_initialization(FmuInstance *inst, double start_time, int stop_defined, double stop_time)
{
    FmuStatus st;
    if (!isfinite(start_time)) {
        fmu_error(inst, "startTime = %g is not finite", start_time);
        return FMU_ERROR;
    }
    if (stop_defined && !(isfinite(stop_time) && stop_time >= start_time)) {
        fmu_error(inst, "stopTime = %g must be finite and >= startTime = %g", stop_time, start_time);
        return FMU_ERROR;
    }
    inst->start_time = start_time;
    inst->time = start_time;
    inst->last_successful_time = start_time;
    inst->stop_time_defined = stop_defined ? 1 : 0;
    inst->stop_time = stop_defined ? stop_time : 0.0;
    st = model_enter_initialization(inst);
    if (st <= FMU_WARNING) inst->state = FMU_STATE_INIT;
    return st;
}

FmuStatus fmu_exit_initialization(FmuInstance *inst)
{
    const FmuStatus st = model_exit_initialization(inst);
    if (st <= FMU_WARNING) {
        inst->state = FMU_STATE_STEP;
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "initialized at t = %g", inst->time);
    }
    return st;
}

FmuStatus fmu_do_step(FmuInstance *inst, double t, double h)
{
    FmuStatus st;
    const double tol = 1e-9 * (fabs(inst->time) > 1.0 ? fabs(inst->time) : 1.0);
    if (!isfinite(t)) {
        fmu_error(inst, "currentCommunicationPoint = %g is not finite", t);
        return FMU_ERROR;
    }
    if (!(isfinite(h) && h > 0.0)) {
        fmu_error(inst, "communicationStepSize = %g must be finite and > 0", h);
        return FMU_ERROR;
    }
    if (fabs(t - inst->time) > tol) {
        fmu_error(inst, "currentCommunicationPoint = %.17g does not match the FMU's time %.17g", t, inst->time);
        return FMU_ERROR;
    }
    if (inst->stop_time_defined && t + h > inst->stop_time + tol) {
        fmu_error(inst, "step to t = %.17g goes past stopTime = %.17g", t + h, inst->stop_time);
        return FMU_ERROR;
    }
    st = model_do_step(inst, t, h);
    if (st <= FMU_WARNING) {
        inst->time = t + h;
        inst->last_successful_time = inst->time;
    } else if (st == FMU_DISCARD) {
        /* the model kept its state at t: the instance stays in step mode at t, so the master may retry the step
         * (e.g. smaller, canHandleVariableCommunicationStepSize) or restore an earlier FMU state */
        inst->last_successful_time = t;
    }
    return st;
}

