/* controller_init.c - the FiveBarController's initialization: the parameters checked together, the files read,
 * the controller reset, the outputs after initialization (controller_start.c). Layer: model (fmi/model.h);
 * controller_model.h describes the model. */
#include <string.h>

#include "controller/controller_model.h"
#include "controller/laws.h"
#include "core/fivebar_model_params.h" /* after model.h: uses the generated F64_* */

static void assemble_params(const ModelState *s, FbParams *p)
{
    fb_params_from_f64(s->f64, p);
}

/* Cross-parameter checks (plant.params.validate and PythonController.initialize); the FMI layer has checked
 * each value against its range already. */
static FmuStatus validate(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    double reach[2][2];
    {
        char msg[256];
        if (fb_check_geometry(p, reach, msg, sizeof msg)) {
            fmu_error(inst, "%s", msg);
            return FMU_ERROR;
        }
    }
    if (s->i32[I32_est_pose_source] == 2 && s->i32[I32_est_method] != 1) {
        fmu_error(inst, "est.pose_source = 2 (fused) needs est.method = 1 (the EKF), not %d",
                  (int)s->i32[I32_est_method]);
        return FMU_ERROR;
    }
    if (!ctrl_law_name(s->i32[I32_ctrl_law])) {
        fmu_error(inst, "ctrl.law = %d is no law of this FMU", (int)s->i32[I32_ctrl_law]);
        return FMU_ERROR;
    }
    if (s->i32[I32_ctrl_law] == CTRL_LAW_LQR && s->i32[I32_ref_source] != 0) {
        fmu_error(inst, "ctrl.law = 4 (lqr) needs ref.source = 0: its gain schedule is computed along the "
                        "trajectory table");
        return FMU_ERROR;
    }
    if (!(s->f64[F64_ctrl_eps_sing] < 1.0)) {
        fmu_error(inst, "ctrl.eps_sing = %g must be < 1 (a band in |kappa|)", s->f64[F64_ctrl_eps_sing]);
        return FMU_ERROR;
    }
    if (!(s->f64[F64_ctrl_joint_eps_sing] < 1.0)) {
        fmu_error(inst, "ctrl.joint_eps_sing = %g must be < 1 (a band in |kappa|)", s->f64[F64_ctrl_joint_eps_sing]);
        return FMU_ERROR;
    }
    if (s->f64[F64_ctrl_actuation_delay] > 0.0 && s->i32[I32_est_pose_source] == 1) {
        fmu_error(inst, "ctrl.actuation_delay > 0 needs the encoders (est.pose_source 0 or 2): the external pose "
                        "input has no age to bring forward");
        return FMU_ERROR;
    }
    if (s->f64[F64_est_cam_adapt] > 0.0 && s->f64[F64_est_cam_adapt] < 1.0) {
        /* a running mean over fewer than one sample would overshoot (R_hat += (d - R_hat) / N) */
        fmu_error(inst, "est.cam_adapt = %g must be 0 (off) or >= 1 (samples)", s->f64[F64_est_cam_adapt]);
        return FMU_ERROR;
    }
    return FMU_OK;
}

/* Back to the state after initialization (PythonController.reset). */
static void reset_controller(ModelState *s)
{
    s->status = CTRL_STATUS_OK;
    s->started = 0;
    s->waiting_logged = 0;
    s->xi[0] = s->xi[1] = 0.0;
    s->wm[0] = s->wm[1] = 0;
    memset(&s->est, 0, sizeof s->est);
    ctrl_model_zero_outputs(s);
}

FmuStatus model_enter_initialization(FmuInstance *inst)
{
    CtrlTable *tb = ctrl_model_table(inst);
    inst->model->initialized = 0;
    /* each initialization reads ref.file once, at its first need (prepare); the table of the last one is parsed
     * again only if the file's bytes changed (a campaign resets and re-initializes one instance per run) */
    if (tb) tb->verified = 0;
    return FMU_OK;
}

/* Parameters checked, table read (once per initialization, again only when ref.file changed), controller reset, outputs
 * as after initialization: at exitInitializationMode, and for an output read in initialization mode (the
 * initial unknowns, from the parameters and inputs set so far). */
FmuStatus ctrl_model_prepare(FmuInstance *inst)
{
    ModelState *s = inst->model;
    FmuStatus st;
    s->initialized = 0;
    assemble_params(s, &s->p);
    st = validate(inst);
    if (st != FMU_OK) return st;
    s->ref_path[0] = '\0';
    if (s->i32[I32_ref_source] == 0) {
        st = ctrl_model_read_files(inst);
        if (st != FMU_OK) return st;
    }
    reset_controller(s);
    ctrl_model_initial_outputs(inst);
    return FMU_OK;
}

FmuStatus model_exit_initialization(FmuInstance *inst)
{
    const FmuStatus st = ctrl_model_prepare(inst);
    if (st == FMU_OK) inst->model->initialized = 1;
    return st;
}
