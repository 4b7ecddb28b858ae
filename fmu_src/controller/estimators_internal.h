/* estimators_internal.h - what the estimator files share among themselves (private to the controller model:
 * estimators.c, estimator_ekf.c, estimator_fused.c); the controller calls only estimators.h. */
#ifndef ESTIMATORS_INTERNAL_H
#define ESTIMATORS_INTERNAL_H

#include "controller/estimators.h"

#include <stdint.h>

void ctrl_est_set(CtrlEstimate *o, const double x[2], const double v[2], double kappa, int mode, int status);
int ctrl_est_pose_kappa(const FbParams *p, const double x[2], const int32_t wm32[2], double *kappa);
int ctrl_est_decide_mode(CtrlEstimator *e, double t, double kappa, CtrlEstLogFn log, void *ctx);
double ctrl_ekf_nis(int n, const double *P, const double r[2], const double *Hm, double R, double Sinv[4],
    double *PHt);
/* K (n x 2, NULL: not wanted) receives the gain */
double ctrl_ekf_correct(int n, double *X, double *P, const double r[2], const double *Hm, double R, double *K);
int ctrl_ekf_innovation(const CtrlEstimator *e, const FbParams *p, const double *X, const double q[2],
    const double q_age[2], const double x_ext[2], double r[2], double *Hm, char *msg, size_t size);
void ctrl_ekf_update(CtrlEstimator *e, const FbParams *p, double t, const CtrlMeasurement *m, CtrlEstimate *o,
    CtrlEstLogFn log, void *ctx);
void ctrl_ekf_propagate(CtrlEstimator *e, const FbParams *p, const double tau[2], double H, double *X,
    double *P);
void ctrl_ekf_predict(CtrlEstimator *e, const FbParams *p, const double tau[2], double H);
void ctrl_fused_transition(CtrlEstimator *e, const double *K, const double *Hm);
void ctrl_fused_push(CtrlEstimator *e, double t);
void ctrl_fused_camera(CtrlEstimator *e, double t, const CtrlMeasurement *m, CtrlEstimate *o);

#endif
