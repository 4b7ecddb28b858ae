/* fmi2.c - FMI 2.0 co-simulation entry points: argument and call-sequence checks per function,
 * status escalation, logging through the importer's callback. Layer: generic FMI.
 * The model behind it is whichever model file this library is linked with (see model.h). */
#include <math.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi/instance.h"

#define ALL FMU_STATES_ALL
#define NOT_FATAL FMU_STATES_NOT_FATAL
#define GETTABLE FMU_STATES_GET
#define SETTABLE (FMU_STATE_INSTANTIATED | FMU_STATE_INIT | FMU_STATE_STEP)

static int valid(const FmuInstance *inst) { return inst && inst->magic == FMU_INSTANCE_MAGIC; }

#define BEGIN(fn, states)                                                   \
    FmuInstance *inst = (FmuInstance *)c;                                   \
    FmuStatus status_ = FMU_OK;                                             \
    if (!valid(inst)) return fmi2Error;                                     \
    if ((status_ = fmu_begin(inst, fn, states)) != FMU_OK) return (fmi2Status)fmu_end(inst, status_)
#define END(st) return (fmi2Status)fmu_end(inst, (st))

static void emit2(FmuInstance *inst, FmuStatus status, const char *category, const char *message)
{
    fmi2CallbackLogger logger = (fmi2CallbackLogger)inst->logger;
    char *p;
    if (!logger) return;
    /* the FMI 2 logger takes a printf format: keep the message free of conversions */
    for (p = inst->message; *p; p++)
        if (*p == '%') *p = '?';
    logger((fmi2ComponentEnvironment)inst->environment, inst->name, (fmi2Status)status, category, message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    BEGIN("fmi2SetDebugLogging", NOT_FATAL);
    END((FmuStatus)fmu_set_debug_logging(inst, loggingOn, nCategories, categories));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    FmuInstance *inst;
    (void)visible;
    if (!functions) return NULL;
    {
        /* the importer's memory functions, as a pair (calloc/free when either is missing) */
        const int both = functions->allocateMemory && functions->freeMemory;
        inst = fmu_instance_new(2, instanceName, both ? (FmuCallocFn)functions->allocateMemory : NULL,
                                both ? (FmuFreeFn)functions->freeMemory : NULL, emit2,
                                (FmuGenericFn)functions->logger, functions->componentEnvironment, loggingOn);
    }
    if (!inst) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName ? instanceName : "", fmi2Error,
                              "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->fn = "fmi2Instantiate";
    if (!fmu_set_resource_location(inst, fmuResourceLocation, 1)) {
        fmu_error(inst, "out of memory");
    } else if (!instanceName || !instanceName[0]) {
        fmu_error(inst, "instanceName must be a non-empty string");
    } else if (fmuType != fmi2CoSimulation) {
        fmu_error(inst, "fmuType = %d is not supported: %s is a co-simulation FMU only", (int)fmuType,
                  MODEL_IDENTIFIER);
    } else if (!fmuGUID || strcmp(fmuGUID, MODEL_INSTANTIATION_TOKEN) != 0) {
        fmu_error(inst, "fmuGUID = %.100s does not match this binary's %s", fmuGUID ? fmuGUID : "NULL",
                  MODEL_INSTANTIATION_TOKEN);
    } else {
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "instantiated %s", MODEL_IDENTIFIER);
        return (fmi2Component)inst;
    }
    fmu_instance_free(inst);
    return NULL;
}

void fmi2FreeInstance(fmi2Component c)
{
    FmuInstance *inst = (FmuInstance *)c;
    if (!valid(inst)) return;
    inst->fn = "fmi2FreeInstance";
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "freeing instance");
    fmu_instance_free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    BEGIN("fmi2SetupExperiment", FMU_STATE_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance;
    if (!isfinite(startTime)) {
        fmu_error(inst, "startTime = %g is not finite", startTime);
        END(FMU_ERROR);
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        fmu_error(inst, "stopTime = %g must be finite and >= startTime = %g", stopTime, startTime);
        END(FMU_ERROR);
    }
    inst->start_time = startTime;
    inst->time = startTime;
    inst->stop_time_defined = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTimeDefined ? stopTime : 0.0;
    END(FMU_OK);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    BEGIN("fmi2EnterInitializationMode", FMU_STATE_INSTANTIATED);
    END(fmu_enter_initialization(inst, inst->start_time, inst->stop_time_defined, inst->stop_time));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    BEGIN("fmi2ExitInitializationMode", FMU_STATE_INIT);
    END(fmu_exit_initialization(inst));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    BEGIN("fmi2Terminate", FMU_STATE_STEP);
    inst->state = FMU_STATE_TERMINATED;
    END(FMU_OK);
}

fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN("fmi2Reset", NOT_FATAL);
    fmu_instance_reset(inst);
    END(FMU_OK);
}

/* ------------------------------------------------------------------------------ values */

#define CHECK_ARRAYS(a, b)                                                          \
    if (nvr > 0 && (!(a) || !(b))) {                                                \
        fmu_error(inst, "vr or value = NULL with nvr = %lu", (unsigned long)nvr);   \
        END(FMU_ERROR);                                                             \
    }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    size_t i;
    BEGIN("fmi2GetReal", GETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_get_float64(inst, vr[i], &value[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    BEGIN("fmi2GetInteger", GETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++) {
        int32_t v = 0;
        if ((status_ = fmu_get_int32(inst, vr[i], &v)) > FMU_WARNING) END(status_);
        value[i] = (fmi2Integer)v;
    }
    END(FMU_OK);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    size_t i;
    BEGIN("fmi2GetBoolean", GETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++) {
        int v = 0;
        if ((status_ = fmu_get_boolean(inst, vr[i], &v)) > FMU_WARNING) END(status_);
        value[i] = v ? fmi2True : fmi2False;
    }
    END(FMU_OK);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    size_t i;
    BEGIN("fmi2GetString", GETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_get_string(inst, vr[i], &value[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    size_t i;
    BEGIN("fmi2SetReal", SETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_set_float64(inst, vr[i], value[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    size_t i;
    BEGIN("fmi2SetInteger", SETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_set_int32(inst, vr[i], (int32_t)value[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    size_t i;
    BEGIN("fmi2SetBoolean", SETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_set_boolean(inst, vr[i], value[i] != fmi2False)) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    size_t i;
    BEGIN("fmi2SetString", SETTABLE);
    CHECK_ARRAYS(vr, value);
    for (i = 0; i < nvr; i++)
        if ((status_ = fmu_set_string(inst, vr[i], value[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

/* ------------------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN("fmi2GetFMUstate", NOT_FATAL);
    END(fmu_get_state(inst, (FmuSavedState **)FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    BEGIN("fmi2SetFMUstate", NOT_FATAL);
    END(fmu_set_state(inst, (const FmuSavedState *)FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN("fmi2FreeFMUstate", NOT_FATAL);
    END(fmu_free_state(inst, (FmuSavedState **)FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    BEGIN("fmi2SerializedFMUstateSize", NOT_FATAL);
    (void)FMUstate;
    if (!size) {
        fmu_error(inst, "size = NULL");
        END(FMU_ERROR);
    }
    *size = fmu_serialized_size();
    END(FMU_OK);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    BEGIN("fmi2SerializeFMUstate", NOT_FATAL);
    END(fmu_serialize(inst, (const FmuSavedState *)FMUstate, (uint8_t *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    BEGIN("fmi2DeSerializeFMUstate", NOT_FATAL);
    END(fmu_deserialize(inst, (const uint8_t *)serializedState, size, (FmuSavedState **)FMUstate));
}

/* ------------------------------------------------------------------------------ not provided */

#define NOT_PROVIDED(fn, why)                         \
    BEGIN(fn, NOT_FATAL);                             \
    fmu_error(inst, "not supported: %s", why);        \
    END(FMU_ERROR)

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    NOT_PROVIDED("fmi2GetDirectionalDerivative", "providesDirectionalDerivative = false");
}

#define ME_ONLY(fn) NOT_PROVIDED(fn, "Model Exchange function, and this FMU is co-simulation only")

fmi2Status fmi2EnterEventMode(fmi2Component c) { ME_ONLY("fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *fmi2eventInfo)
{
    (void)fmi2eventInfo;
    ME_ONLY("fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { ME_ONLY("fmi2EnterContinuousTimeMode"); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    ME_ONLY("fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    ME_ONLY("fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x; (void)nx;
    ME_ONLY("fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives; (void)nx;
    ME_ONLY("fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators; (void)ni;
    ME_ONLY("fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x; (void)nx;
    ME_ONLY("fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal; (void)nx;
    ME_ONLY("fmi2GetNominalsOfContinuousStates");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    NOT_PROVIDED("fmi2SetRealInputDerivatives", "canInterpolateInputs = false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    NOT_PROVIDED("fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    NOT_PROVIDED("fmi2CancelStep", "canRunAsynchronuously = false: fmi2DoStep never returns fmi2Pending");
}

/* ------------------------------------------------------------------------------ stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentCommunicationPoint)
{
    BEGIN("fmi2DoStep", FMU_STATE_STEP);
    (void)noSetFMUStatePriorToCurrentCommunicationPoint;
    END(fmu_do_step(inst, currentCommunicationPoint, communicationStepSize));
}

/* Status queries: fmi2Discard where the status is not available (FMI 2.0, section 4.2.3). */
#define STATUS_BEGIN(fname)                                                    \
    FmuInstance *inst = (FmuInstance *)c;                                   \
    if (!valid(inst)) return fmi2Error;                                     \
    inst->fn = fname;                                                       \
    if (!value) {                                                           \
        fmu_error(inst, "value = NULL");                                    \
        return (fmi2Status)fmu_end(inst, FMU_ERROR);                        \
    }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    STATUS_BEGIN("fmi2GetStatus");
    (void)s;
    *value = fmi2OK;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    STATUS_BEGIN("fmi2GetRealStatus");
    if (s == fmi2LastSuccessfulTime && (inst->state & GETTABLE)) {
        *value = inst->last_successful_time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    STATUS_BEGIN("fmi2GetIntegerStatus");
    (void)s;
    *value = 0;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    STATUS_BEGIN("fmi2GetBooleanStatus");
    if (s == fmi2Terminated && (inst->state & GETTABLE)) {
        *value = fmi2False; /* the FMU never asks to end the simulation: a Discard may be retried */
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    STATUS_BEGIN("fmi2GetStringStatus");
    (void)s;
    *value = "";
    return fmi2Discard;
}
