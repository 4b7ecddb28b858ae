/* controller_start.c - the FiveBarController's start-up (PythonController._start and the outputs after
 * initialization): working modes, assembly mode, the start check against the reference start (status 6),
 * the estimator configured and initialized. Layer: model; controller_model.h describes the model and its
 * initialization decisions. */
#include <math.h>
#include <stdio.h>

#include "controller/controller_model.h"
#include "controller/laws.h"

/* The pose-source names of controller/pose_sources.py (tests/test_pose_sources.py checks them). */
static const char *ctrl_pose_source_name(int method, int pose_source)
{
    static const char *const NAMES[2][3] = {{"dgm", "external-fd", "?"}, {"ekf", "external", "fused"}};
    return method >= 0 && method <= 1 && pose_source >= 0 && pose_source <= 2 ? NAMES[method][pose_source] : "?";
}

/* The first step (PythonController._start): working modes, assembly mode, start check, estimator. */
void ctrl_model_start(FmuInstance *inst, double t, const CtrlMeasurement *m, const double x_d[2], const double v_d[2],
                      CtrlEstimate *out)
{
    static const int CANDS[4][2] = {{1, 1}, {1, -1}, {-1, 1}, {-1, -1}};
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    const double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    int wm[2] = {s->i32[I32_init_working_mode1], s->i32[I32_init_working_mode2]};
    int mode = s->i32[I32_init_assembly_mode], k, leg;
    const char *why_wm = "from init.working_mode1/2", *why_mode = "from init.assembly_mode";
    double x0[2] = {0.0, 0.0}, kappa;
    int have_x0 = 0;
    out->status = CTRL_STATUS_OK;
    out->message[0] = '\0';
    if (wm[0] == 0 || wm[1] == 0) {
        /* the pair whose IGM of the reference pose is nearest the encoders (ties: first listed) */
        double best = 0.0;
        int found = -1;
        for (k = 0; k < 4; k++) {
            double qa[2], dist;
            if (fb_igm(p, x_d, CANDS[k], qa, &leg) != FB_OK) continue;
            dist = fabs(ctrl_wrap(qa[0] - m->q[0])) + fabs(ctrl_wrap(qa[1] - m->q[1]));
            if (found < 0 || dist < best) {
                best = dist;
                found = k;
            }
        }
        if (found < 0) {
            snprintf(out->message, sizeof out->message,
                     "reference pose (%g, %g) is out of reach in every working mode", x_d[0], x_d[1]);
            out->status = CTRL_STATUS_OUT_OF_RANGE;
            return;
        }
        wm[0] = CANDS[found][0];
        wm[1] = CANDS[found][1];
        why_wm = "IGM of the first reference pose nearest the encoders";
    }
    s->wm[0] = wm[0];
    s->wm[1] = wm[1];
    if (mode == 0) {
        if (ext) {
            double qa[2];
            if (fb_igm(p, m->x_ext, wm, qa, &leg) != FB_OK) {
                snprintf(out->message, sizeof out->message, "external pose (%g, %g) out of reach of leg %d",
                         m->x_ext[0], m->x_ext[1], leg);
                out->status = CTRL_STATUS_OUT_OF_RANGE;
                return;
            }
            kappa = fb_kappa(p, qa, m->x_ext);
            mode = kappa >= 0.0 ? 1 : -1;
            why_mode = "sign(kappa) of the external pose";
        } else {
            /* the DGM branch nearest the reference pose (ties: -1, as min() over (distance, mode)); 1 if none */
            double best = 0.0, xm[2];
            int found = 0;
            for (k = 0; k < 2; k++) {
                const int cand = k == 0 ? 1 : -1;
                double d2;
                if (fb_dgm(p, m->q, cand, xm, NULL) != FB_OK) continue;
                d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
                if (!found || d2 < best || (d2 == best && cand < mode)) {
                    best = d2;
                    mode = cand;
                    found = 1;
                }
            }
            if (!found) mode = 1;
            why_mode = "DGM branch nearest the first reference pose";
        }
    }
    /* start check (status 6, not latched): the initial pose must be near the reference pose */
    if (ext) {
        x0[0] = m->x_ext[0];
        x0[1] = m->x_ext[1];
        have_x0 = 1;
    } else {
        double best = 0.0, xm[2];
        for (k = 0; k < 2; k++) {
            double d2;
            if (fb_dgm(p, m->q, k == 0 ? 1 : -1, xm, NULL) != FB_OK) continue;
            d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
            if (!have_x0 || d2 < best) {
                best = d2;
                x0[0] = xm[0];
                x0[1] = xm[1];
                have_x0 = 1;
            }
        }
    }
    if (have_x0) {
        const double dist = hypot(x0[0] - x_d[0], x0[1] - x_d[1]);
        if (dist > f[F64_est_init_tol]) {
            snprintf(out->message, sizeof out->message,
                     "initial pose (%g, %g) is %g m from the reference pose (%g, %g) (est.init_tol = %g m)", x0[0],
                     x0[1], dist, x_d[0], x_d[1], f[F64_est_init_tol]);
            out->status = CTRL_STATUS_WAITING;
            return;
        }
    }
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: working modes (%d, %d) (%s)", t, wm[0], wm[1], why_wm);
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: initial assembly mode %+d (%s)", t, mode, why_mode);
    ctrl_est_configure(&s->est, s->i32[I32_est_method], s->i32[I32_est_pose_source], wm, f[F64_est_eps],
                       f[F64_est_fc], f[F64_est_hysteresis], (double)s->i32[I32_encoder_counts_per_rev],
                       f[F64_encoder_noise_std], f[F64_est_accel_std], f[F64_est_pose_std], f[F64_est_model_std],
                       f[F64_est_cam_std], f[F64_est_cam_gate]);
    {
        const double offset[2] = {f[F64_est_cam_offset_x], f[F64_est_cam_offset_y]};
        ctrl_est_configure_camera(&s->est, offset, f[F64_est_cam_rotation], f[F64_est_cam_max_age],
                                  f[F64_est_cam_adapt]);
    }
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "t = %.4f s: estimator %s, law %s", t,
            /* the pose-source names of controller/pose_sources.py (tests/test_pose_sources.py checks them) */
            ctrl_pose_source_name(s->i32[I32_est_method], s->i32[I32_est_pose_source]),
            ctrl_law_name(s->i32[I32_ctrl_law]));
    s->started = 1;
    ctrl_est_initialize(&s->est, p, t, m, v_d, mode, out, ctrl_model_est_log, inst);
}

/* The outputs after exitInitializationMode (see the header): the reference at the start time and the first
 * step's decisions on the current inputs, without the first step's side effects (nothing is latched, logged
 * or configured). */
void ctrl_model_initial_outputs(FmuInstance *inst)
{
    static const int CANDS[4][2] = {{1, 1}, {1, -1}, {-1, 1}, {-1, -1}};
    ModelState *s = inst->model;
    const FbParams *p = &s->p;
    double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    const double q[2] = {f[F64_q11_meas] - f[F64_encoder_offset1], f[F64_q21_meas] - f[F64_encoder_offset2]};
    int wm[2] = {s->i32[I32_init_working_mode1], s->i32[I32_init_working_mode2]};
    int mode = s->i32[I32_init_assembly_mode], k, leg, have = 0;
    double x_d[2], v_d[2], a_d[2], x0[2], qa[2], best = 0.0;
    char msg[256];
    ctrl_model_reference(inst, inst->start_time, 0.0, x_d, v_d, a_d);
    f[F64_x_des] = x_d[0];
    f[F64_y_des] = x_d[1];
    if (wm[0] == 0 || wm[1] == 0) { /* as the first step: the pair whose IGM of x_d is nearest the encoders */
        int found = -1;
        for (k = 0; k < 4; k++) {
            double d;
            if (fb_igm(p, x_d, CANDS[k], qa, &leg) != FB_OK) continue;
            d = isfinite(q[0]) && isfinite(q[1]) ? fabs(ctrl_wrap(qa[0] - q[0])) + fabs(ctrl_wrap(qa[1] - q[1])) : 0.0;
            if (found < 0 || d < best) { best = d; found = k; }
        }
        wm[0] = found < 0 ? 1 : CANDS[found][0];
        wm[1] = found < 0 ? 1 : CANDS[found][1];
    }
    /* the measured pose when the inputs are valid and near the reference start (the start check) */
    if (ctrl_model_check_inputs(s, msg, sizeof msg) == CTRL_STATUS_OK) {
        if (ext) {
            x0[0] = f[F64_x_meas];
            x0[1] = f[F64_y_meas];
            have = 1;
            if (mode == 0 && fb_igm(p, x0, wm, qa, &leg) == FB_OK) mode = fb_kappa(p, qa, x0) >= 0.0 ? 1 : -1;
        } else {
            int m0 = 0;
            for (k = 0; k < 2; k++) {
                const int cand = k == 0 ? 1 : -1;
                double xm[2], d2;
                if (fb_dgm(p, q, cand, xm, NULL) != FB_OK) continue;
                d2 = (xm[0] - x_d[0]) * (xm[0] - x_d[0]) + (xm[1] - x_d[1]) * (xm[1] - x_d[1]);
                if (!have || d2 < best || (d2 == best && cand < m0)) { best = d2; m0 = cand; x0[0] = xm[0]; x0[1] = xm[1]; have = 1; }
            }
            if (have && mode == 0) mode = m0;
        }
        if (have && hypot(x0[0] - x_d[0], x0[1] - x_d[1]) > f[F64_est_init_tol]) have = 0;
    }
    if (!have) { /* no consistent measurement yet: the reference pose */
        x0[0] = x_d[0];
        x0[1] = x_d[1];
    }
    f[F64_x_est] = x0[0];
    f[F64_y_est] = x0[1];
    f[F64_err] = hypot(x0[0] - x_d[0], x0[1] - x_d[1]);
    f[F64_kappa_est] = 0.0;
    if (fb_igm(p, x0, wm, qa, &leg) == FB_OK) f[F64_kappa_est] = fb_kappa(p, qa, x0);
    if (mode == 0) mode = f[F64_kappa_est] >= 0.0 ? 1 : -1;
    s->i32[I32_assembly_mode_est] = mode;
}
