/* lqr.h - the gain schedule of ctrl.law = 4, the time-varying LQR (controller/lqr.py, its file format; the law
 * itself is ctrl_lqr_torque in laws.c). Layer: model (FiveBarController).
 *
 * File <trajectory stem>.lqr.csv beside the trajectory: line 1 "# fivebar-lqr 1 key=value ..." (robot,
 * trajectory, fnv1a64 of the trajectory CSV's bytes, rows, dt, q_pos, q_vel, r_tau), line 2 the header
 * "t,k11,k12,k13,k14,k21,k22,k23,k24", then one row per trajectory row. Read at exitInitializationMode into one
 * allocation pair the instance owns; playing it back allocates nothing. */
#ifndef CTRL_LQR_H
#define CTRL_LQR_H

#include <stddef.h>
#include <stdint.h>

#include "controller/reference.h"

#define CTRL_LQR_COLS 8 /* K (2 x 4) row-major, on (x - x_d, y - y_d, vx - vx_d, vy - vy_d) */

typedef struct {
    char path[CTRL_PATH_MAX];
    char robot[128];      /* the robot it was computed for (line 1) */
    char trajectory[256]; /* the trajectory's file name (line 1) */
    uint64_t traj_digest; /* fnv1a64 of that trajectory's bytes (line 1) */
    int32_t n;
    double dt;
    double *rows;    /* n x CTRL_LQR_COLS */
    uint64_t digest; /* ctrl_file_digest of the schedule as read: a later initialization reuses it */
    long bytes;
} CtrlGains;

/* The schedule's path beside the trajectory's: "<stem>.lqr.csv"; 0 when it does not fit. */
int ctrl_gains_path(const char *ref_path, char out[CTRL_PATH_MAX]);
/* Read and validate the file on its own (controller.lqr.load); NULL and "<path>:<line>: <what>" in err. */
CtrlGains *ctrl_gains_load(const char *path, CtrlCallocFn alloc, CtrlFreeFn free_fn, void *ctx, char *err,
                           size_t err_size);
/* 0 when the schedule is the one of the table (controller.lqr.check: rows, dt, the trajectory's bytes), else 1
 * and the reason in err. */
int ctrl_gains_check(const CtrlGains *g, const CtrlTable *tb, char *err, size_t err_size);
void ctrl_gains_free(CtrlGains *g, CtrlFreeFn free_fn, void *ctx);
/* K(t), interpolated as the reference (ctrl_grid_sample). */
void ctrl_gains_sample(const CtrlGains *g, double t, double K[CTRL_LQR_COLS]);

#endif /* CTRL_LQR_H */
