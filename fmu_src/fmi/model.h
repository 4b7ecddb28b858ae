/* model.h - how a model plugs into the generic FMI layer.
 *
 * Each FMU is one shared library built from the FMI layer (fmi2.c or fmi3.c + instance.c), the core
 * and exactly one model file that implements these functions; the generated model_variables.h/.c
 * (from build_scripts/variables.py) give the variable table, the value references and the
 * instantiation token. The model defines struct ModelState: plain values only (no pointers), so the
 * FMI layer saves, restores and serializes it by copying bytes. */
#ifndef FMU_MODEL_H
#define FMU_MODEL_H

#include <stddef.h>
#include <stdint.h>

#include "fmi/variable.h"
#include "model_variables.h"

struct FmuInstance;
typedef struct ModelState ModelState;

typedef enum { FMU_OK = 0, FMU_WARNING = 1, FMU_DISCARD = 2, FMU_ERROR = 3, FMU_FATAL = 4 } FmuStatus;

/* sizeof(ModelState): the FMI layer allocates it at instantiation and copies it for FMU states. */
size_t model_state_size(void);
/* Start values and an empty physical state (instantiation and reset). */
void model_defaults(struct FmuInstance *inst);
/* Setters validate the value (the layer has checked type, causality, variability and mode) and
 * return FMU_ERROR with a logged message naming variable and value when it is not acceptable. */
FmuStatus model_set_float64(struct FmuInstance *inst, const FmuVariable *v, double value);
FmuStatus model_set_int32(struct FmuInstance *inst, const FmuVariable *v, int32_t value);
FmuStatus model_set_boolean(struct FmuInstance *inst, const FmuVariable *v, int value);
FmuStatus model_set_string(struct FmuInstance *inst, const FmuVariable *v, const char *value);
FmuStatus model_get_float64(struct FmuInstance *inst, const FmuVariable *v, double *value);
FmuStatus model_get_int32(struct FmuInstance *inst, const FmuVariable *v, int32_t *value);
FmuStatus model_get_boolean(struct FmuInstance *inst, const FmuVariable *v, int *value);
FmuStatus model_get_string(struct FmuInstance *inst, const FmuVariable *v, const char **value);
FmuStatus model_enter_initialization(struct FmuInstance *inst);
/* Validate all parameters together and compute the initial state. */
FmuStatus model_exit_initialization(struct FmuInstance *inst);
/* Advance from t to t + h. On failure return FMU_DISCARD (state left at t) or FMU_ERROR. */
FmuStatus model_do_step(struct FmuInstance *inst, double t, double h);
/* Data a model allocates outside its ModelState (e.g. a table read at exitInitializationMode): the model keeps
 * it in inst->model_data (allocate with fmu_calloc, never in doStep) and frees it here; called when the
 * instance is freed. It is not part of FMU states. */
void model_free_data(struct FmuInstance *inst);
/* Called after an FMU state was copied into inst->model (fmi2SetFMUstate / fmi3SetFMUState), so a model can
 * rebuild its model_data from the restored parameters (e.g. in a fresh instance). */
FmuStatus model_state_restored(struct FmuInstance *inst);

#endif /* FMU_MODEL_H */
