/* fmi3_entry.h - what every FMI 3.0 entry point file shares (private to fmi/): the instance check and the
 * BEGIN/END pair that runs the call-sequence check, the status escalation and the logging of each call. */
#ifndef FMI3_ENTRY_H
#define FMI3_ENTRY_H

#include "fmi3Functions.h"
#include "fmi/instance.h"

#define NOT_FATAL FMU_STATES_NOT_FATAL
#define GETTABLE FMU_STATES_GET
#define SETTABLE (FMU_STATE_INSTANTIATED | FMU_STATE_INIT | FMU_STATE_STEP)

static inline int valid(const FmuInstance *inst) { return inst && inst->magic == FMU_INSTANCE_MAGIC; }

#define BEGIN(fn, states)                                                   \
    FmuInstance *inst = (FmuInstance *)instance;                            \
    FmuStatus status_ = FMU_OK;                                             \
    if (!valid(inst)) return fmi3Error;                                     \
    if ((status_ = fmu_begin(inst, fn, states)) != FMU_OK) return (fmi3Status)fmu_end(inst, status_)
#define END(st) return (fmi3Status)fmu_end(inst, (st))

#endif
