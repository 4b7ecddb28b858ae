/* controller_model.h - the FiveBarController model: its state and what its files share among themselves
 * (private to the model; the FMI layer calls only fmi/model.h). The model is a line-by-line port of
 * controller/python_controller.py (PythonController.do_step; its module docstring is the specification: step
 * algorithm, initialization decisions, start check, status codes): inputs check, reference (table or inputs),
 * pose estimator, Cartesian computed-torque law, torque limit. Layer: model (plugs into the FMI layer through
 * fmi/model.h). Its files, by concern:
 *   controller_variables.c  start values, the setters and getters (initial unknowns computed on demand)
 *   controller_files.c      the trajectory table and LQR gain schedule read into inst->model_data
 *   controller_init.c       parameter checks, initialization, reset
 *   controller_start.c      the first step's decisions (working modes, assembly mode, start check) and the
 *                           outputs after initialization
 *   controller_inputs.c     the step's input checks and the reference sample
 *   controller_step.c       doStep: estimator, law, torque limit, outputs, fault and waiting states
 * and its parts estimators.c (+ estimator_ekf.c, estimator_fused.c), laws.c, lqr.c and reference.c.
 *
 * Timing (design section 7): doStep(t, H) samples the inputs set before it, computes tau_k and holds it over
 * [t, t + H): the outputs after doStep(t, H) are those of time t. ctrl.actuation_delay = d: the torque is computed
 * for tc = t + d (when a Jacobi master applies it), the outputs stay of t (PythonController's step 2).
 *
 * Status output: 0 ok; faults 1 non-finite measurement, 2 out-of-range measurement, 3 no consistent assembly,
 * 4 estimator divergence, 5 non-finite torque: zero torque, logged once, latched until reset; the doStep where
 * the fault appears returns Warning (ctrl.warn_on_fault = true, the default) or OK (false: for importers that
 * stop at any Warning, such as fmusim and OMSimulator); 6 waiting for a measurement consistent with the
 * reference start (zero torque, logged once as an event, doStep returns OK: waiting is normal operation, not
 * latched: the initialization is retried at the next step).
 *
 * Outputs after exitInitializationMode (before the first doStep): x_des, y_des the reference at the start
 * time; x_est, y_est the pose of the current measurement when it is consistent with the reference start (else
 * the reference pose), kappa_est there, assembly_mode_est from init.assembly_mode or the same decision as the
 * first step; err their distance; zero torque, velocities and criterion; status 0. The same values are the
 * initial unknowns read in initialization mode, from the parameters and inputs set so far.
 *
 * Initialization decisions (as the Python reference): working modes init.working_mode1/2, or (either 0) the
 * pair whose IGM of the reference pose is nearest the encoders; assembly mode init.assembly_mode, or (0) the
 * DGM branch nearest the reference pose (est.pose_source 0) / sign(kappa(x_meas)) (1). The trajectory's JSON
 * sidecar is not read: the reference decides from the measurements, not from the plan's promise, so the C
 * port needs no JSON parser (the Python reference only cross-checks the sidecar and logs a warning). The one
 * difference this leaves: a malformed sidecar is refused by the Python player (and `fivebar check`), ignored here.
 *
 * Memory: the trajectory table is read at exitInitializationMode into inst->model_data (one allocation pair,
 * the instance owns it, freed by model_free_data); doStep allocates nothing. The FMU state (ModelState) holds
 * values only, among them the resolved path of the table; setFMUstate reloads the table when the restoring
 * instance holds another one (or none: a fresh instance). */
#ifndef CTRL_CONTROLLER_MODEL_H
#define CTRL_CONTROLLER_MODEL_H

#include <stddef.h>
#include <stdint.h>

#include "controller/estimators.h"
#include "controller/lqr.h"
#include "controller/reference.h"
#include "core/fivebar.h"
#include "fmi/instance.h"
#include "fmi/model.h"

struct ModelState {
    double f64[MODEL_N_FLOAT64]; /* every Float64 variable, by F64_* index */
    int32_t i32[MODEL_N_INT32];  /* every Int32 variable, by I32_* index */
    int32_t b[MODEL_N_BOOLEAN];  /* every Boolean variable, by BOOL_* index */
    char ref_file[CTRL_PATH_MAX]; /* the parameter ref.file */
    char ref_path[CTRL_PATH_MAX]; /* resolved path of the table this state plays ("" when ref.source = 1) */
    FbParams p;                   /* assembled from the parameters at initialization */
    CtrlEstimator est;
    double xi[2];                 /* integral of the error (anti-windup) */
    int32_t wm[2];                /* working modes decided at the first step */
    int32_t status;               /* latched fault (1..5) or 0 */
    int32_t started;              /* the estimator is initialized */
    int32_t waiting_logged;       /* status 6 was logged */
    int32_t initialized;          /* exitInitializationMode succeeded */
};

/* controller_variables.c: the outputs of a controller that has not stepped (zero torque, status 0). */
void ctrl_model_zero_outputs(ModelState *s);

/* controller_files.c: the table and gain schedule read (NULL when none is). */
CtrlTable *ctrl_model_table(FmuInstance *inst);
CtrlGains *ctrl_model_gains(FmuInstance *inst);
/* ref.file resolved into s->ref_path and its table read (again only when its path or bytes changed), with the
 * gain schedule for ctrl.law = 4; on failure s->ref_path is "" and the error logged. ref.source = 0 only. */
FmuStatus ctrl_model_read_files(FmuInstance *inst);

/* controller_init.c: parameters checked, files read, controller reset, the outputs after initialization. */
FmuStatus ctrl_model_prepare(FmuInstance *inst);

/* controller_start.c */
void ctrl_model_initial_outputs(FmuInstance *inst);
void ctrl_model_start(FmuInstance *inst, double t, const CtrlMeasurement *m, const double x_d[2],
                      const double v_d[2], CtrlEstimate *out);

/* controller_inputs.c: CTRL_STATUS_OK, or the fault code with the offending input in msg. */
int ctrl_model_check_inputs(const ModelState *s, char *msg, size_t size);
/* The reference at t: the table (ref.source = 0) or the inputs x_ref ... ay_ref (1), which are of t - lead,
 * brought forward by lead (to second order). */
void ctrl_model_reference(FmuInstance *inst, double t, double lead, double x_d[2], double v_d[2], double a_d[2]);

/* controller_step.c: the estimators' log of an assembly-mode change (a CtrlEstLogFn; ctx is the instance). */
void ctrl_model_est_log(void *ctx, double t, const char *what, int old_mode, int new_mode, double kappa,
                        const char *why);

#endif
