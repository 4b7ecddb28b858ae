/* fmi3.c - FMI 3.0 co-simulation entry points: argument and call-sequence checks per function,
 * status escalation, logging through the importer's callback. Layer: generic FMI.
 * The model behind it is whichever model file this library is linked with (see model.h). */
#include <math.h>
#include <string.h>

#include "fmi/fmi3_entry.h"

static void emit3(FmuInstance *inst, FmuStatus status, const char *category, const char *message)
{
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)inst->logger;
    if (logger) logger((fmi3InstanceEnvironment)inst->environment, (fmi3Status)status, category, message);
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    BEGIN("fmi3SetDebugLogging", NOT_FATAL);
    END((FmuStatus)fmu_set_debug_logging(inst, loggingOn, nCategories, categories));
}

/* Log one error through a short-lived instance (no instance is returned to the caller). */
static void refuse(const char *fn, fmi3String name, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                   const char *why)
{
    FmuInstance *inst = fmu_instance_new(3, name, NULL, NULL, emit3, (FmuGenericFn)log, env, 0);
    if (!inst) return;
    inst->fn = fn;
    fmu_error(inst, "%s", why);
    fmu_instance_free(inst);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    refuse("fmi3InstantiateModelExchange", instanceName, instanceEnvironment, logMessage,
           "not supported: " MODEL_IDENTIFIER " is a co-simulation FMU only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    refuse("fmi3InstantiateScheduledExecution", instanceName, instanceEnvironment, logMessage,
           "not supported: " MODEL_IDENTIFIER " is a co-simulation FMU only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    FmuInstance *inst;
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    inst = fmu_instance_new(3, instanceName, NULL, NULL, emit3, (FmuGenericFn)logMessage, instanceEnvironment,
                            loggingOn);
    if (!inst) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                                   "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    inst->fn = "fmi3InstantiateCoSimulation";
    if (!fmu_set_resource_location(inst, resourcePath, 0)) {
        fmu_error(inst, "out of memory");
    } else if (!instanceName || !instanceName[0]) {
        fmu_error(inst, "instanceName must be a non-empty string");
    } else if (!instantiationToken || strcmp(instantiationToken, MODEL_INSTANTIATION_TOKEN) != 0) {
        fmu_error(inst, "instantiationToken = %.100s does not match this binary's %s",
                  instantiationToken ? instantiationToken : "NULL", MODEL_INSTANTIATION_TOKEN);
    } else if (eventModeUsed) {
        fmu_error(inst, "eventModeUsed = true, but this FMU has no event mode (hasEventMode = false)");
    } else if (nRequiredIntermediateVariables > 0) {
        fmu_error(inst, "nRequiredIntermediateVariables = %lu, but this FMU provides no intermediate update",
                  (unsigned long)nRequiredIntermediateVariables);
    } else {
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "instantiated %s", MODEL_IDENTIFIER);
        return (fmi3Instance)inst;
    }
    fmu_instance_free(inst);
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    FmuInstance *inst = (FmuInstance *)instance;
    if (!valid(inst)) return;
    inst->fn = "fmi3FreeInstance";
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "freeing instance");
    fmu_instance_free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    BEGIN("fmi3EnterInitializationMode", FMU_STATE_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance;
    END(fmu_enter_initialization(inst, startTime, stopTimeDefined, stopTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    BEGIN("fmi3ExitInitializationMode", FMU_STATE_INIT);
    END(fmu_exit_initialization(inst));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    BEGIN("fmi3Terminate", FMU_STATE_STEP);
    inst->state = FMU_STATE_TERMINATED;
    END(FMU_OK);
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    BEGIN("fmi3Reset", NOT_FATAL);
    fmu_instance_reset(inst);
    END(FMU_OK);
}

/* ------------------------------------------------------------------------------ values */

#define CHECK_ARRAYS(vrs, vals)                                                                      \
    if (nValueReferences > 0 && (!(vrs) || !(vals))) {                                               \
        fmu_error(inst, "valueReferences or values = NULL with nValueReferences = %lu",              \
                  (unsigned long)nValueReferences);                                                  \
        END(FMU_ERROR);                                                                              \
    }                                                                                                \
    if (nValues != nValueReferences) {                                                               \
        fmu_error(inst, "nValues = %lu must equal nValueReferences = %lu (all variables are scalars)", \
                  (unsigned long)nValues, (unsigned long)nValueReferences);                           \
        END(FMU_ERROR);                                                                              \
    }

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3GetFloat64", GETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_get_float64(inst, valueReferences[i], &values[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3SetFloat64", SETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_set_float64(inst, valueReferences[i], values[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3GetInt32", GETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++) {
        int32_t v = 0;
        if ((status_ = fmu_get_int32(inst, valueReferences[i], &v)) > FMU_WARNING) END(status_);
        values[i] = v;
    }
    END(FMU_OK);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3SetInt32", SETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_set_int32(inst, valueReferences[i], values[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3GetBoolean", GETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++) {
        int v = 0;
        if ((status_ = fmu_get_boolean(inst, valueReferences[i], &v)) > FMU_WARNING) END(status_);
        values[i] = v ? fmi3True : fmi3False;
    }
    END(FMU_OK);
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3SetBoolean", SETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_set_boolean(inst, valueReferences[i], values[i] ? 1 : 0)) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, fmi3String values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3GetString", GETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_get_string(inst, valueReferences[i], &values[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const fmi3String values[], size_t nValues)
{
    size_t i;
    BEGIN("fmi3SetString", SETTABLE);
    CHECK_ARRAYS(valueReferences, values);
    for (i = 0; i < nValueReferences; i++)
        if ((status_ = fmu_set_string(inst, valueReferences[i], values[i])) > FMU_WARNING) END(status_);
    END(FMU_OK);
}

/* Types this FMU has no variables of: any value reference is an error that names the variable. */
static FmuStatus no_variables_of(FmuInstance *inst, const fmi3ValueReference vrs[], size_t n, const char *type)
{
    if (n == 0) return FMU_OK;
    if (!vrs) {
        fmu_error(inst, "valueReferences = NULL with nValueReferences = %lu", (unsigned long)n);
        return FMU_ERROR;
    }
    if (vrs[0] < MODEL_N_VARIABLES)
        fmu_error(inst, "value reference %lu (%s) is not of type %s", (unsigned long)vrs[0],
                  MODEL_VARIABLES[vrs[0]].name, type);
    else
        fmu_error(inst, "unknown value reference %lu (this FMU has no %s variables)", (unsigned long)vrs[0], type);
    return FMU_ERROR;
}

#define NO_VARS_GET(Name, CType)                                                                        \
    fmi3Status fmi3Get##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                             size_t nValueReferences, CType values[], size_t nValues)                   \
    {                                                                                                   \
        BEGIN("fmi3Get" #Name, GETTABLE);                                                               \
        (void)values; (void)nValues;                                                                    \
        END(no_variables_of(inst, valueReferences, nValueReferences, #Name));                          \
    }
#define NO_VARS_SET(Name, CType)                                                                        \
    fmi3Status fmi3Set##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                             size_t nValueReferences, const CType values[], size_t nValues)             \
    {                                                                                                   \
        BEGIN("fmi3Set" #Name, SETTABLE);                                                               \
        (void)values; (void)nValues;                                                                    \
        END(no_variables_of(inst, valueReferences, nValueReferences, #Name));                          \
    }

NO_VARS_GET(Float32, fmi3Float32)
NO_VARS_GET(Int8, fmi3Int8)
NO_VARS_GET(UInt8, fmi3UInt8)
NO_VARS_GET(Int16, fmi3Int16)
NO_VARS_GET(UInt16, fmi3UInt16)
NO_VARS_GET(UInt32, fmi3UInt32)
NO_VARS_GET(Int64, fmi3Int64)
NO_VARS_GET(UInt64, fmi3UInt64)
NO_VARS_SET(Float32, fmi3Float32)
NO_VARS_SET(Int8, fmi3Int8)
NO_VARS_SET(UInt8, fmi3UInt8)
NO_VARS_SET(Int16, fmi3Int16)
NO_VARS_SET(UInt16, fmi3UInt16)
NO_VARS_SET(UInt32, fmi3UInt32)
NO_VARS_SET(Int64, fmi3Int64)
NO_VARS_SET(UInt64, fmi3UInt64)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    BEGIN("fmi3GetBinary", GETTABLE);
    (void)valueSizes; (void)values; (void)nValues;
    END(no_variables_of(inst, valueReferences, nValueReferences, "Binary"));
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    BEGIN("fmi3SetBinary", SETTABLE);
    (void)valueSizes; (void)values; (void)nValues;
    END(no_variables_of(inst, valueReferences, nValueReferences, "Binary"));
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    BEGIN("fmi3GetClock", GETTABLE);
    (void)values;
    END(no_variables_of(inst, valueReferences, nValueReferences, "Clock"));
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    BEGIN("fmi3SetClock", SETTABLE);
    (void)values;
    END(no_variables_of(inst, valueReferences, nValueReferences, "Clock"));
}

/* ------------------------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    BEGIN("fmi3GetFMUState", NOT_FATAL);
    END(fmu_get_state(inst, (FmuSavedState **)FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    BEGIN("fmi3SetFMUState", NOT_FATAL);
    END(fmu_set_state(inst, (const FmuSavedState *)FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    BEGIN("fmi3FreeFMUState", NOT_FATAL);
    END(fmu_free_state(inst, (FmuSavedState **)FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    BEGIN("fmi3SerializedFMUStateSize", NOT_FATAL);
    (void)FMUState;
    if (!size) {
        fmu_error(inst, "size = NULL");
        END(FMU_ERROR);
    }
    *size = fmu_serialized_size();
    END(FMU_OK);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    BEGIN("fmi3SerializeFMUState", NOT_FATAL);
    END(fmu_serialize(inst, (const FmuSavedState *)FMUState, (uint8_t *)serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    BEGIN("fmi3DeserializeFMUState", NOT_FATAL);
    END(fmu_deserialize(inst, (const uint8_t *)serializedState, size, (FmuSavedState **)FMUState));
}

/* ------------------------------------------------------------------------------ stepping */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    BEGIN("fmi3DoStep", FMU_STATE_STEP);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        fmu_error(inst, "eventHandlingNeeded, terminateSimulation, earlyReturn and lastSuccessfulTime must not "
                        "be NULL");
        END(FMU_ERROR);
    }
    status_ = fmu_do_step(inst, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *earlyReturn = fmi3False;
    *terminateSimulation = fmi3False; /* after a Discard the instance stays at t: the importer may retry */
    *lastSuccessfulTime = inst->last_successful_time;
    END(status_);
}
