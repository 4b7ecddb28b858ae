/* controller_inputs.c - what the FiveBarController's step reads: its inputs checked (non-finite: status 1,
 * out of range: status 2, among them a joint reading's age q11_meas_age, q21_meas_age outside [0,
 * CTRL_MEAS_AGE_MAX]; as PythonController._check_inputs) and the reference sampled (the table or the
 * *_ref inputs). Layer: model; controller_model.h describes the model. */
#include <math.h>
#include <stdio.h>

#include "controller/controller_model.h"

#define PI 3.14159265358979323846264338327950288
#define Q_MAX (4.0 * PI) /* rad: an encoder reading beyond two turns is not a five-bar's */
#define DQ_MAX 1.0e3     /* rad/s */

int ctrl_model_check_inputs(const ModelState *s, char *msg, size_t size)
{
    static const int names_q[] = {F64_q11_meas, F64_q21_meas, F64_dq11_meas, F64_dq21_meas};
    static const char *const qn[] = {"q11_meas", "q21_meas", "dq11_meas", "dq21_meas"};
    static const int names_x[] = {F64_x_meas, F64_y_meas};
    static const char *const xn[] = {"x_meas", "y_meas"};
    static const int names_r[] = {F64_x_ref, F64_y_ref, F64_vx_ref, F64_vy_ref, F64_ax_ref, F64_ay_ref};
    static const char *const rn[] = {"x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref"};
    static const int names_a[] = {F64_q11_meas_age, F64_q21_meas_age};
    static const char *const an[] = {"q11_meas_age", "q21_meas_age"};
    const double *f = s->f64;
    const int ext = s->i32[I32_est_pose_source] == 1;
    int k;
    for (k = 0; k < 4; k++)
        if (!isfinite(f[names_q[k]])) {
            snprintf(msg, size, "input %s = %g", qn[k], f[names_q[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; ext && k < 2; k++)
        if (!isfinite(f[names_x[k]])) {
            snprintf(msg, size, "input %s = %g", xn[k], f[names_x[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; s->i32[I32_ref_source] == 1 && k < 6; k++)
        if (!isfinite(f[names_r[k]])) {
            snprintf(msg, size, "input %s = %g", rn[k], f[names_r[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; k < 2; k++)
        if (!isfinite(f[names_a[k]])) {
            snprintf(msg, size, "input %s = %g", an[k], f[names_a[k]]);
            return CTRL_STATUS_NONFINITE;
        }
    for (k = 0; k < 2; k++)
        if (fabs(f[names_q[k]]) > Q_MAX) {
            snprintf(msg, size, "input %s = %g rad beyond +-%g", qn[k], f[names_q[k]], Q_MAX);
            return CTRL_STATUS_OUT_OF_RANGE;
        }
    for (k = 2; k < 4; k++)
        if (fabs(f[names_q[k]]) > DQ_MAX) {
            snprintf(msg, size, "input %s = %g rad/s beyond +-%g", qn[k], f[names_q[k]], DQ_MAX);
            return CTRL_STATUS_OUT_OF_RANGE;
        }
    for (k = 0; k < 2; k++)
        if (!(f[names_a[k]] >= 0.0 && f[names_a[k]] <= CTRL_MEAS_AGE_MAX)) {
            snprintf(msg, size, "input %s = %g s: a joint reading's age must be in [0, %g] s (the oldest the "
                     "estimators take)", an[k], f[names_a[k]], CTRL_MEAS_AGE_MAX);
            return CTRL_STATUS_OUT_OF_RANGE;
        }
    if (ext) {
        double a11[2], a21[2];
        const double *base[2];
        fb_base_points(&s->p, a11, a21);
        base[0] = a11;
        base[1] = a21;
        for (k = 0; k < 2; k++) {
            const FbLeg *L = &s->p.leg[k];
            const double rho = hypot(f[F64_x_meas] - base[k][0], f[F64_y_meas] - base[k][1]);
            if (!(fabs(L->lp - L->ld) <= rho && rho <= L->lp + L->ld)) {
                snprintf(msg, size, "external pose (x_meas, y_meas) = (%g, %g) out of reach of leg %d",
                         f[F64_x_meas], f[F64_y_meas], k + 1);
                return CTRL_STATUS_OUT_OF_RANGE;
            }
        }
    }
    return CTRL_STATUS_OK;
}

void ctrl_model_reference(FmuInstance *inst, double t, double lead, double x_d[2], double v_d[2], double a_d[2])
{
    const ModelState *s = inst->model;
    const double *f = s->f64;
    int k;
    if (s->i32[I32_ref_source] == 0) {
        ctrl_table_sample(ctrl_model_table(inst), t, x_d, v_d, a_d);
        return;
    }
    x_d[0] = f[F64_x_ref]; x_d[1] = f[F64_y_ref];
    v_d[0] = f[F64_vx_ref]; v_d[1] = f[F64_vy_ref];
    a_d[0] = f[F64_ax_ref]; a_d[1] = f[F64_ay_ref];
    if (lead == 0.0) return;
    for (k = 0; k < 2; k++) { /* the inputs are of t - lead: brought forward (PythonController._reference) */
        x_d[k] = x_d[k] + lead * v_d[k] + (0.5 * lead * lead) * a_d[k];
        v_d[k] = v_d[k] + lead * a_d[k];
    }
}
