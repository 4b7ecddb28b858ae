/* controller_variables.c - the FiveBarController's variables: start values, the setters and getters (an output
 * read in initialization mode is an initial unknown, computed from what has been set so far). Layer: model
 * (fmi/model.h); controller_model.h describes the model. */
#include <string.h>

#include "controller/controller_model.h"

size_t model_state_size(void) { return sizeof(ModelState); }

void ctrl_model_zero_outputs(ModelState *s)
{
    static const int f[] = {F64_tau1, F64_tau2, F64_x_est, F64_y_est, F64_vx_est, F64_vy_est, F64_x_des,
                            F64_y_des, F64_err, F64_kappa_est, F64_criterion};
    size_t k;
    for (k = 0; k < sizeof f / sizeof f[0]; k++) s->f64[f[k]] = 0.0;
    s->i32[I32_assembly_mode_est] = 0;
    s->i32[I32_status] = 0;
    s->i32[I32_cam_used] = 0;
    s->i32[I32_cam_rejected] = 0;
    s->i32[I32_cam_dropped] = 0;
    s->f64[F64_cam_std_est] = 0.0;
    s->b[BOOL_projecting] = 0;
    s->b[BOOL_saturated] = 0;
}

void model_defaults(FmuInstance *inst)
{
    ModelState *s = inst->model;
    int k;
    for (k = 0; k < MODEL_N_VARIABLES; k++) {
        const FmuVariable *v = &MODEL_VARIABLES[k];
        if (v->type == FMU_FLOAT64) s->f64[v->index] = v->start_float64;
        else if (v->type == FMU_INT32) s->i32[v->index] = v->start_int32;
        else if (v->type == FMU_BOOLEAN) s->b[v->index] = v->start_int32;
        else if (v->type == FMU_STRING && v->index == STR_ref_file) {
            const char *src = v->start_string ? v->start_string : "";
            strncpy(s->ref_file, src, CTRL_PATH_MAX - 1);
            s->ref_file[CTRL_PATH_MAX - 1] = '\0';
        }
    }
    s->ref_path[0] = '\0';
    s->initialized = 0;
    ctrl_model_zero_outputs(s);
}

FmuStatus model_set_float64(FmuInstance *inst, const FmuVariable *v, double value)
{
    inst->model->f64[v->index] = value;
    return FMU_OK;
}

FmuStatus model_set_int32(FmuInstance *inst, const FmuVariable *v, int32_t value)
{
    inst->model->i32[v->index] = value;
    return FMU_OK;
}

FmuStatus model_set_boolean(FmuInstance *inst, const FmuVariable *v, int value)
{
    (void)inst;
    inst->model->b[v->index] = value ? 1 : 0; /* the layer lets only parameters through (ctrl.warn_on_fault) */
    return FMU_OK;
}

FmuStatus model_set_string(FmuInstance *inst, const FmuVariable *v, const char *value)
{
    if (strlen(value) >= CTRL_PATH_MAX) {
        fmu_error(inst, "%s = '%.60s...' is longer than %d characters", v->name, value, CTRL_PATH_MAX - 1);
        return FMU_ERROR;
    }
    strcpy(inst->model->ref_file, value);
    return FMU_OK;
}

/* In initialization mode an output (an initial unknown) is computed from what has been set so far. */
static FmuStatus ensure_outputs(FmuInstance *inst, const FmuVariable *v)
{
    return v->causality == FMU_OUTPUT && inst->state == FMU_STATE_INIT ? ctrl_model_prepare(inst) : FMU_OK;
}

FmuStatus model_get_float64(FmuInstance *inst, const FmuVariable *v, double *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->f64[v->index];
    return st;
}

FmuStatus model_get_int32(FmuInstance *inst, const FmuVariable *v, int32_t *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->i32[v->index];
    return st;
}

FmuStatus model_get_boolean(FmuInstance *inst, const FmuVariable *v, int *value)
{
    const FmuStatus st = ensure_outputs(inst, v);
    *value = inst->model->b[v->index];
    return st;
}

FmuStatus model_get_string(FmuInstance *inst, const FmuVariable *v, const char **value)
{
    (void)v;
    *value = inst->model->ref_file;
    return FMU_OK;
}
