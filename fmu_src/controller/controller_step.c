/* controller_step.c - the FiveBarController's step (PythonController.do_step): inputs checked, reference
 * sampled, pose estimated, the law's torque limited and held over [t, t + H); the fault (latched) and waiting
 * (status 6) states. Layer: model (fmi/model.h); controller_model.h describes the model, its timing and status
 * codes. */
#include <math.h>
#include <stdio.h>

#include "controller/controller_model.h"
#include "controller/laws.h"

static const char *const STATUS_TEXT[] = {
    "ok", "non-finite measurement", "out-of-range measurement", "no consistent assembly (DGM circles miss)",
    "estimator divergence", "non-finite torque", "waiting for a measurement consistent with the reference start"};

void ctrl_model_est_log(void *ctx, double t, const char *what, int old_mode, int new_mode, double kappa,
                        const char *why)
{
    fmu_log((FmuInstance *)ctx, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: %s %+d -> %+d (%s%skappa_est = %+.4f)", t, what,
            old_mode, new_mode, why ? why : "", why ? ", " : "", kappa);
}

/* A fault: zero torque, the code latched, logged once (PythonController._fault); that doStep returns Warning,
 * or OK when ctrl.warn_on_fault = false. */
static FmuStatus fault(FmuInstance *inst, double t, int code, const char *msg)
{
    ModelState *s = inst->model;
    FmuStatus ret = FMU_OK;
    if (s->status == CTRL_STATUS_OK) {
        ret = s->b[BOOL_ctrl_warn_on_fault] ? FMU_WARNING : FMU_OK;
        fmu_log(inst, ret, FMU_LOG_WARNING, "t = %.4f s: status %d (%s): %s; torque set to zero", t, code,
                STATUS_TEXT[code], msg);
    }
    s->status = code;
    s->f64[F64_tau1] = s->f64[F64_tau2] = 0.0;
    s->i32[I32_status] = code;
    s->b[BOOL_saturated] = s->b[BOOL_projecting] = 0;
    return ret;
}

/* Status 6: zero torque, logged once as an event, not latched (PythonController._wait); doStep returns OK:
 * waiting for the first consistent measurement is normal operation. */
static FmuStatus waiting(FmuInstance *inst, double t, const char *msg)
{
    ModelState *s = inst->model;
    if (!s->waiting_logged) {
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: status 6 (%s): %s; torque set to zero, retrying "
                "each step", t, STATUS_TEXT[CTRL_STATUS_WAITING], msg);
        s->waiting_logged = 1;
    }
    s->f64[F64_tau1] = s->f64[F64_tau2] = 0.0;
    s->i32[I32_status] = CTRL_STATUS_WAITING;
    s->b[BOOL_saturated] = s->b[BOOL_projecting] = 0;
    return FMU_OK;
}

FmuStatus model_do_step(FmuInstance *inst, double t, double H)
{
    ModelState *s = inst->model;
    double *f = s->f64;
    char msg[256];
    CtrlMeasurement m;
    CtrlEstimate e;
    CtrlLawResult res;
    FbZState z, zr;
    const FbZState *zm;
    double x_d[2], v_d[2], a_d[2], u[2], err[2], Ji[4], tau[2];
    FbTrig zt; /* z's pose, shared by the estimator and the law */
    /* the law's singular band: law 3 has its own (ctrl.joint_eps_sing, laws.singular_band) */
    const double band = ctrl_singular_band(s->i32[I32_ctrl_law], f[F64_ctrl_eps_sing], f[F64_ctrl_joint_eps_sing]);
    /* the controller's time tc: its torque first acts at t + ctrl.actuation_delay (one step in a Jacobi master), so
     * the reference, the gains and the estimate are those of tc, and every reading is d older at tc */
    const double d = f[F64_ctrl_actuation_delay], tc = t + d;
    int code, sat, leg;
    if (!s->initialized || (s->i32[I32_ref_source] == 0 && !ctrl_model_table(inst))) {
        fmu_error(inst, "the controller is not initialized");
        return FMU_ERROR;
    }
    if (s->status != CTRL_STATUS_OK) return fault(inst, t, s->status, "");
    code = ctrl_model_check_inputs(s, msg, sizeof msg);
    if (code) return fault(inst, t, code, msg);
    /* the encoder offsets the controller knows (a calibration's) come off the readings before anything else */
    m.q[0] = f[F64_q11_meas] - f[F64_encoder_offset1];
    m.q[1] = f[F64_q21_meas] - f[F64_encoder_offset2];
    m.dq[0] = f[F64_dq11_meas];
    m.dq[1] = f[F64_dq21_meas];
    m.q_age[0] = f[F64_q11_meas_age] + d;
    m.q_age[1] = f[F64_q21_meas_age] + d;
    m.x_ext[0] = f[F64_x_meas];
    m.x_ext[1] = f[F64_y_meas];
    m.z_cam[0] = f[F64_x_cam];
    m.z_cam[1] = f[F64_y_cam];
    m.cam_valid = s->i32[I32_cam_valid];
    /* a malformed sample stays as it came, for its rejection */
    m.cam_age = isfinite(f[F64_cam_age]) && f[F64_cam_age] >= 0.0 ? f[F64_cam_age] + d : f[F64_cam_age];
    e.note[0] = '\0';
    ctrl_model_reference(inst, tc, d, x_d, v_d, a_d);
    m.x_ref[0] = x_d[0];
    m.x_ref[1] = x_d[1];
    m.has_ref = 1;
    if (!s->started) ctrl_model_start(inst, tc, &m, x_d, v_d, &e);
    else ctrl_est_update(&s->est, &s->p, tc, &m, &e, ctrl_model_est_log, inst);
    if (e.note[0]) fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "%s", e.note);
    if (e.status == CTRL_STATUS_WAITING) return waiting(inst, t, e.message);
    if (e.status) return fault(inst, t, e.status, e.message);
    /* consistent estimated state: qa = IGM(x_est), qa' = J_inv(x_est) v_est (State.from_pose) */
    {
        if (ctrl_est_kinematics(&s->est, &s->p, e.x, z.qa, Ji, &zt, &leg) != FB_OK) {
            snprintf(msg, sizeof msg, "estimate out of the workspace: (%g, %g) out of reach of leg %d", e.x[0], e.x[1],
                     leg);
            return fault(inst, t, CTRL_STATUS_DIVERGED, msg);
        }
    }
    z.x[0] = e.x[0]; z.x[1] = e.x[1];
    z.dx[0] = e.v[0]; z.dx[1] = e.v[1];
    z.dqa[0] = Ji[0] * e.v[0] + Ji[1] * e.v[1];
    z.dqa[1] = Ji[2] * e.v[0] + Ji[3] * e.v[1];
    zm = &z;
    if (s->i32[I32_ctrl_law] == CTRL_LAW_JOINT) {
        /* law 3 (PythonController.do_step): the reference as a state, the joint errors mapped at the model state */
        const int wm[2] = {s->wm[0], s->wm[1]};
        double e_x[2], de_x[2];
        const double zero[2] = {0.0, 0.0};
        double q_now[2];
        if (fb_igm(&s->p, x_d, wm, zr.qa, &leg) != FB_OK || fb_J_inv(&s->p, zr.qa, x_d, Ji) != FB_OK) {
            snprintf(msg, sizeof msg, "reference pose out of reach: (%g, %g) out of reach of leg %d", x_d[0], x_d[1],
                     leg);
            return fault(inst, t, CTRL_STATUS_OUT_OF_RANGE, msg);
        }
        zr.x[0] = x_d[0]; zr.x[1] = x_d[1];
        zr.dx[0] = v_d[0]; zr.dx[1] = v_d[1];
        zr.dqa[0] = Ji[0] * v_d[0] + Ji[1] * v_d[1];
        zr.dqa[1] = Ji[2] * v_d[0] + Ji[3] * v_d[1];
        if (s->i32[I32_ctrl_joint_model] == CTRL_JOINT_MODEL_REFERENCE) zm = &zr;
        ctrl_readings_now(m.q, m.q_age, m.dq, q_now); /* the encoders' errors of tc, each reading brought there */
        if (ctrl_joint_errors(&s->p, &zr, q_now, e.v, zm, band, e_x, de_x) != FB_OK) {
            snprintf(msg, sizeof msg, "B is singular at the model state (%g, %g) (Type 1)", zm->x[0], zm->x[1]);
            return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
        }
        /* the Cartesian outer loop on the mapped errors: u = x_d'' + Kd J^+ e_q' + Kp J^+ e_q + Ki xi */
        ctrl_auxiliary_control(e_x, de_x, a_d, zero, zero, s->xi, f[F64_ctrl_Kp], f[F64_ctrl_Kd], f[F64_ctrl_Ki], u,
                               err);
    } else {
        ctrl_auxiliary_control(x_d, v_d, a_d, e.x, e.v, s->xi, f[F64_ctrl_Kp], f[F64_ctrl_Kd], f[F64_ctrl_Ki], u,
                               err);
    }
    if (s->i32[I32_ctrl_law] == CTRL_LAW_LQR) {
        /* the reference state (qa_d = IGM(x_d), qa_d' = J_inv x_d') and K(t) of the schedule (laws.lqr_torque) */
        double K[CTRL_LQR_COLS];
        const int wm[2] = {s->wm[0], s->wm[1]};
        if (fb_igm(&s->p, x_d, wm, zr.qa, &leg) != FB_OK || fb_J_inv(&s->p, zr.qa, x_d, Ji) != FB_OK) {
            snprintf(msg, sizeof msg, "reference out of the model's reach: (%g, %g) out of reach of leg %d", x_d[0],
                     x_d[1], leg);
            return fault(inst, t, CTRL_STATUS_OUT_OF_RANGE, msg);
        }
        zr.x[0] = x_d[0]; zr.x[1] = x_d[1];
        zr.dx[0] = v_d[0]; zr.dx[1] = v_d[1];
        zr.dqa[0] = Ji[0] * v_d[0] + Ji[1] * v_d[1];
        zr.dqa[1] = Ji[2] * v_d[0] + Ji[3] * v_d[1];
        ctrl_gains_sample(ctrl_model_gains(inst), tc, K);
        code = ctrl_lqr_torque(&s->p, &zr, a_d, e.x, e.v, K, fb_kappa(&s->p, z.qa, z.x), band, &res);
    } else
        code = ctrl_computed_torque(&s->p, s->i32[I32_ctrl_law], zm, zm == &z ? &zt : NULL, u, band, &res);
    if (code != FB_OK) {
        snprintf(msg, sizeof msg, "B is singular at the estimate (%g, %g) (Type 1)", e.x[0], e.x[1]);
        return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
    }
    if (!(isfinite(res.tau[0]) && isfinite(res.tau[1]))) {
        snprintf(msg, sizeof msg, "tau = (%g, %g)", res.tau[0], res.tau[1]);
        return fault(inst, t, CTRL_STATUS_BAD_TORQUE, msg);
    }
    sat = ctrl_saturate(res.tau, f[F64_ctrl_tau_max], tau);
    ctrl_integrate_error(s->xi, err, &res, H, sat);
    ctrl_est_predict(&s->est, &s->p, tau, H);
    f[F64_tau1] = tau[0];
    f[F64_tau2] = tau[1];
    /* the outputs are of time t (a tool plots them against the plant's): the reference of t, the estimate brought
     * back from tc along its velocity (kappa_est, criterion: those of the law's state, tc) */
    if (d != 0.0) {
        ctrl_model_reference(inst, t, 0.0, x_d, v_d, a_d);
        e.x[0] = e.x[0] - d * e.v[0];
        e.x[1] = e.x[1] - d * e.v[1];
    }
    f[F64_x_est] = e.x[0];
    f[F64_y_est] = e.x[1];
    f[F64_vx_est] = e.v[0];
    f[F64_vy_est] = e.v[1];
    f[F64_x_des] = x_d[0];
    f[F64_y_des] = x_d[1];
    f[F64_err] = hypot(x_d[0] - e.x[0], x_d[1] - e.x[1]);
    f[F64_kappa_est] = zm == &z ? res.kappa : fb_kappa(&s->p, z.qa, z.x);
    s->i32[I32_assembly_mode_est] = e.assembly_mode;
    f[F64_criterion] = res.criterion;
    s->b[BOOL_projecting] = res.weight > 0.0;
    s->b[BOOL_saturated] = sat;
    s->i32[I32_status] = CTRL_STATUS_OK;
    s->i32[I32_cam_used] = s->est.cam_used;
    s->i32[I32_cam_rejected] = s->est.cam_rejected;
    s->i32[I32_cam_dropped] = s->est.cam_dropped;
    f[F64_cam_std_est] = s->est.fused ? sqrt(ctrl_est_cam_variance(&s->est)) : 0.0;
    return FMU_OK;
}
