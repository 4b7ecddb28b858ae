/* instance.h - the instance every FMI entry point works on: callbacks, name, state machine, logging,
 * the model's state, FMU-state save/restore/serialize. Shared by fmi2.c and fmi3.c.
 * Layer: generic FMI (knows nothing about robots). */
#ifndef FMU_INSTANCE_H
#define FMU_INSTANCE_H

#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include "fmi/model.h"

/* States of the FMI co-simulation state machine (bit flags, so a function lists where it is allowed). */
typedef enum {
    FMU_STATE_INSTANTIATED = 1u << 0,
    FMU_STATE_INIT = 1u << 1,        /* initialization mode */
    FMU_STATE_STEP = 1u << 2,        /* step mode (FMI 2: slaveInitialized, step complete); a discarded doStep
                                      * leaves the instance here, at the step's start, so a master can retry */
    FMU_STATE_TERMINATED = 1u << 3,
    FMU_STATE_ERROR = 1u << 4,
    FMU_STATE_FATAL = 1u << 5
} FmuMachineState;

#define FMU_STATES_ALL 0x3fu
#define FMU_STATES_NOT_FATAL (FMU_STATES_ALL & ~(unsigned)FMU_STATE_FATAL)
#define FMU_STATES_GET (FMU_STATE_INIT | FMU_STATE_STEP | FMU_STATE_TERMINATED | FMU_STATE_ERROR)

/* Log categories (the names declared in the model description). */
typedef enum {
    FMU_LOG_EVENTS = 1u << 0,
    FMU_LOG_WARNING = 1u << 1,
    FMU_LOG_DISCARD = 1u << 2,
    FMU_LOG_ERROR = 1u << 3,
    FMU_LOG_FATAL = 1u << 4,
    FMU_LOG_ALL = 1u << 5 /* every call, with its arguments */
} FmuLogCategory;

#define FMU_N_LOG_CATEGORIES 6
extern const char *const FMU_LOG_CATEGORY_NAMES[FMU_N_LOG_CATEGORIES];

typedef struct FmuInstance FmuInstance;
/* Passes one formatted message to the importer's callback (set by fmi2.c / fmi3.c). */
typedef void (*FmuEmitFn)(FmuInstance *inst, FmuStatus status, const char *category, const char *message);
typedef void *(*FmuCallocFn)(size_t n, size_t size);
typedef void (*FmuFreeFn)(void *p);
typedef void (*FmuGenericFn)(void);

#define FMU_MESSAGE_SIZE 1024
#define FMU_INSTANCE_MAGIC 0x46424d55u /* "FBMU" */

struct FmuInstance {
    uint32_t magic;
    int fmi_version; /* 2 or 3 */
    char *name;
    FmuMachineState state;
    double time;
    double start_time, stop_time;
    int stop_time_defined;
    double last_successful_time;
    /* logging */
    int logging_on;
    unsigned log_categories;
    const char *fn; /* the FMI function being executed, for messages */
    char *message;  /* FMU_MESSAGE_SIZE bytes */
    FmuEmitFn emit;
    FmuGenericFn logger; /* the importer's callback, cast back by fmi2.c / fmi3.c */
    void *environment;
    FmuCallocFn alloc;
    FmuFreeFn free_fn;
    /* resources/ of the unzipped FMU as a file system path ending in a separator ("" when unknown) */
    char *resource_dir;
    /* the model */
    ModelState *model;
    void *model_data; /* owned by the model (model_free_data), not part of FMU states */
};

/* Create with all buffers; NULL when memory runs out. alloc/free_fn may be NULL (calloc/free). */
FmuInstance *fmu_instance_new(int fmi_version, const char *name, FmuCallocFn alloc, FmuFreeFn free_fn,
                              FmuEmitFn emit, FmuGenericFn logger, void *environment, int logging_on);
void fmu_instance_free(FmuInstance *inst);
/* The importer's allocator when it gave one (as a pair), else calloc/free. */
void *fmu_calloc(const FmuInstance *inst, size_t n, size_t size);
void fmu_free(const FmuInstance *inst, void *p);
/* Record the resources location: FMI 3 passes a path, FMI 2 a file:// URI (decoded here). Returns 0 when out
 * of memory. */
int fmu_set_resource_location(FmuInstance *inst, const char *location, int is_uri);
/* Back to the instantiated state with start values (logging settings kept). */
void fmu_instance_reset(FmuInstance *inst);

/* Log one sentence prefixed with the current FMI function's name. Errors, fatals and discards are
 * always passed to the callback; the rest only when logging is on and the category enabled. */
void fmu_log(FmuInstance *inst, FmuStatus status, FmuLogCategory category, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;
#define fmu_error(inst, ...) fmu_log((inst), FMU_ERROR, FMU_LOG_ERROR, __VA_ARGS__)
#define fmu_warning(inst, ...) fmu_log((inst), FMU_WARNING, FMU_LOG_WARNING, __VA_ARGS__)

/* Start of every entry point: remember the function name and check the call is allowed in the
 * current state. Returns FMU_OK, or FMU_ERROR after logging why (the caller then calls fmu_end). */
FmuStatus fmu_begin(FmuInstance *inst, const char *fn, unsigned allowed_states);
/* End of every entry point: status escalation (Error -> error state, Fatal -> fatal state). */
FmuStatus fmu_end(FmuInstance *inst, FmuStatus status);
const char *fmu_state_name(FmuMachineState s);
int fmu_set_debug_logging(FmuInstance *inst, int logging_on, size_t n, const char *const categories[]);

/* Look up a variable by value reference; logs and returns NULL when unknown or of another type. */
const FmuVariable *fmu_variable(FmuInstance *inst, uint32_t vr, FmuType type);
/* Type-checked, mode-checked set and get of one value (the model validates the value itself). */
FmuStatus fmu_check_settable(FmuInstance *inst, const FmuVariable *v);
FmuStatus fmu_get_float64(FmuInstance *inst, uint32_t vr, double *value);
FmuStatus fmu_set_float64(FmuInstance *inst, uint32_t vr, double value);
FmuStatus fmu_get_int32(FmuInstance *inst, uint32_t vr, int32_t *value);
FmuStatus fmu_set_int32(FmuInstance *inst, uint32_t vr, int32_t value);
FmuStatus fmu_get_boolean(FmuInstance *inst, uint32_t vr, int *value);
FmuStatus fmu_set_boolean(FmuInstance *inst, uint32_t vr, int value);
FmuStatus fmu_get_string(FmuInstance *inst, uint32_t vr, const char **value);
FmuStatus fmu_set_string(FmuInstance *inst, uint32_t vr, const char *value);

/* Mode transitions shared by FMI 2 and 3. */
FmuStatus fmu_enter_initialization(FmuInstance *inst, double start_time, int stop_defined, double stop_time);
FmuStatus fmu_exit_initialization(FmuInstance *inst);
FmuStatus fmu_do_step(FmuInstance *inst, double t, double h);

/* FMU state: an opaque block of plain values (no pointers). */
typedef struct FmuSavedState FmuSavedState;
FmuStatus fmu_get_state(FmuInstance *inst, FmuSavedState **state);
FmuStatus fmu_set_state(FmuInstance *inst, const FmuSavedState *state);
FmuStatus fmu_free_state(FmuInstance *inst, FmuSavedState **state);
size_t fmu_serialized_size(void);
FmuStatus fmu_serialize(FmuInstance *inst, const FmuSavedState *state, uint8_t *bytes, size_t size);
FmuStatus fmu_deserialize(FmuInstance *inst, const uint8_t *bytes, size_t size, FmuSavedState **state);

#endif /* FMU_INSTANCE_H */
