/* cosim_driver.h - the C co-simulation engine's API (libfivebar_cosim), mirrored by ssp/cengine.py's ctypes
 * structures: open both FMI 2.0 co-simulation binaries once, run scenarios, read the FMUs' messages. */
#ifndef COSIM_DRIVER_H
#define COSIM_DRIVER_H

#include <stddef.h>

#define FBC_API __attribute__((visibility("default")))

typedef struct FbcEngine FbcEngine;

/* One parameter: comp 0 plant / 1 controller; type 'R', 'I', 'B' (integer != 0) or 'S'. */
typedef struct {
    int comp;
    int type;
    unsigned vr;
    double real;
    int integer;
    const char *string;
} FbcParam;

/* One run: parameters, connections, recorded outputs and the time grid t0 + k step, k < n_steps. */
typedef struct {
    const FbcParam *params;
    size_t n_params;
    const unsigned *p2c_src, *p2c_dst; /* plant output -> controller input */
    size_t n_p2c;
    const unsigned *c2p_src, *c2p_dst; /* controller output -> plant input */
    size_t n_c2p;
    const unsigned *out_p, *out_c; /* recorded outputs */
    size_t n_out_p, n_out_c;
    double t0, step;
    long n_steps;
    int jacobi; /* 0 Gauss-Seidel, 1 Jacobi */
    /* the Integer outputs recorded per step too (the controller's status: controller.metrics needs it) */
    const unsigned *out_pi, *out_ci;
    size_t n_out_pi, n_out_ci;
    int *rec_pi, *rec_ci; /* n_steps x n_out_pi / n_out_ci (NULL when that count is 0) */
    /* the Integer connections (the plant's cam_valid -> the controller's), moved with fmi2Get/SetInteger */
    const unsigned *p2c_isrc, *p2c_idst;
    size_t n_p2ci;
    const unsigned *c2p_isrc, *c2p_idst;
    size_t n_c2pi;
} FbcScenario;

/* Many runs of one scenario in one call (campaigns): run r sets the scenario's parameters, then the n_vary
 * parameters vary[j] (comp, type and vr; their value fields unused) to values[r * n_vary + j] ('R' as is, 'I'
 * rounded, 'B' != 0), and records into row block r of the arrays: rec_p n_runs x n_steps x n_out_p, rec_c
 * n_runs x n_steps x n_out_c, rec_pi / rec_ci n_runs x n_steps x n_out_pi / n_out_ci (NULL when that count is
 * 0), final_p n_runs x n_out_p; status[r] is fbc_run's return of run r, plant_retries[r] its retried steps,
 * wall_s[r] its wall time from the parameters to the last step. The scenario's own rec_pi / rec_ci are not
 * used. Names and values of any parameter kind are the caller's: the engine knows no parameter by name. */
typedef struct {
    const FbcParam *vary;
    size_t n_vary;
    long n_runs;
    const double *values;
    double *rec_p, *rec_c, *final_p;
    int *rec_pi, *rec_ci;
    int *status;
    long *plant_retries;
    double *wall_s;
} FbcBatch;

/* Row i of the ABI table of FbcParam, FbcScenario and FbcBatch (structure, field or NULL for its size, offset, size in
 * bytes): 1, or 0 past the last row. ssp/cengine.py compares its ctypes mirrors with it at load
 * (controller/c_abi.py). */
FBC_API int fbc_layout(int i, const char **structure, const char **field, long *offset, long *size);

/* Load both binaries; NULL on failure with the reason in err (err_size bytes). */
FBC_API FbcEngine *fbc_open(const char *plant_so, const char *plant_guid, const char *plant_resources,
                            const char *ctrl_so, const char *ctrl_guid, const char *ctrl_resources, char *err,
                            size_t err_size);
/* Instantiate both FMUs (the first run; later runs reset the last run's instances with fmi2Reset, a failed
 * run's are freed), set the parameters, initialize, step, terminate. rec_p: n_steps x n_out_p, rec_c:
 * n_steps x n_out_c (row-major), final_p: n_out_p (the plant at t_n); step_s (n_steps x 2: controller and
 * plant doStep wall time [s]) may be NULL; *wall_s (may be NULL): the stepping loop's wall time. Returns 0,
 * 1 with the reason and the FMUs' messages in fbc_log(), or 2 when the plant discarded a step even after
 * FBC_MAX_HALVINGS halvings (the rows before that step are recorded; the reason in fbc_log()); after a failure
 * the rows of rec_p and rec_c not recorded are NaN. */
FBC_API int fbc_run(FbcEngine *e, const FbcScenario *s, double *rec_p, double *rec_c, double *final_p,
                    double *step_s, double *wall_s);
/* Runs b->n_runs runs (FbcBatch) and returns how many it ran: all of them, or up to and including the first
 * whose status is not 0, whose messages are then in fbc_log() and fbc_failed_param() (an index into the
 * scenario's params, or n_params + j for vary[j]): the caller reports that run and calls again for the rest.
 * -1 when the arguments are unusable (the reason in fbc_log()). */
FBC_API long fbc_run_batch(FbcEngine *e, const FbcScenario *s, const FbcBatch *b);
/* A plant step the plant discards is redone as two halves, at most this many times nested (step / 64). */
#define FBC_MAX_HALVINGS 6
/* The plant steps redone as two halves in the last fbc_run. */
FBC_API long fbc_plant_retries(const FbcEngine *e);
/* The FMUs' warning and error messages and the engine's own of the last fbc_run ("" when none). */
FBC_API const char *fbc_log(const FbcEngine *e);
/* The index into FbcScenario.params of the value an FMU refused in the last fbc_run, or -1. */
FBC_API long fbc_failed_param(const FbcEngine *e);
/* Debug logging (fivebar --debug): when debug != 0 the FMUs are instantiated with logging on and every log
 * category enabled, and each of their messages, whatever its status, is passed to echo(ctx, line) as one line
 * "[instance] Status category: message" (the warnings and errors still go to fbc_log too). Off by default. */
typedef void (*FbcEchoFn)(void *ctx, const char *line);
FBC_API void fbc_set_debug(FbcEngine *e, int debug, FbcEchoFn echo, void *ctx);
FBC_API void fbc_close(FbcEngine *e);

#endif /* COSIM_DRIVER_H */
