/* variable.h - the variable descriptor the generated table (model_variables.c) is made of.
 * Layer: generic FMI (knows nothing about robots). */
#ifndef FMU_VARIABLE_H
#define FMU_VARIABLE_H

#include <stddef.h>
#include <stdint.h>

typedef enum { FMU_FLOAT64 = 0, FMU_INT32 = 1, FMU_BOOLEAN = 2, FMU_STRING = 3 } FmuType;

typedef enum {
    FMU_PARAMETER = 0, FMU_CALCULATED_PARAMETER = 1, FMU_INPUT = 2, FMU_OUTPUT = 3, FMU_LOCAL = 4,
    FMU_INDEPENDENT = 5
} FmuCausality;

typedef enum { FMU_CONSTANT = 0, FMU_FIXED = 1, FMU_TUNABLE = 2, FMU_DISCRETE = 3, FMU_CONTINUOUS = 4 } FmuVariability;

typedef struct {
    uint32_t vr;              /* value reference */
    FmuType type;
    FmuCausality causality;
    FmuVariability variability;
    uint32_t index;           /* position in the model's array of values of this type */
    const char *name;
    double start_float64;     /* start value (FMU_FLOAT64) */
    int32_t start_int32;      /* start value (FMU_INT32, FMU_BOOLEAN) */
    unsigned range;           /* FMU_HAS_MIN | FMU_HAS_MAX | FMU_MIN_EXCLUSIVE | FMU_ACCEPT_NONFINITE */
    double min, max;          /* checked by the FMI layer on every set */
    const char *start_string; /* start value (FMU_STRING), else NULL */
} FmuVariable;

#define FMU_HAS_MIN 1u
#define FMU_HAS_MAX 2u
#define FMU_MIN_EXCLUSIVE 4u
/* NaN and +-Inf are accepted and left to the model (a controller's measurement inputs: a broken sensor is a
 * run-time fault with zero torque, not an FMI error that stops the master with the last torque applied). */
#define FMU_ACCEPT_NONFINITE 8u

#endif /* FMU_VARIABLE_H */
