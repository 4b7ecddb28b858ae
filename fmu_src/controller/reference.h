/* reference.h - the controller's trajectory table (ref.file) and its player (controller/reference_player.py,
 * file format of controller/trajectory.py). Layer: model (FiveBarController).
 *
 * File: one header line "t,x,y,vx,vy,ax,ay", then rows of 7 finite numbers, no blank lines, on a uniform grid
 * t_k = k dt from 0 with dt <= 1 ms. Parsed once, at exitInitializationMode, into one allocation that the
 * instance owns (inst->model_data); playing it back allocates nothing. */
#ifndef CTRL_REFERENCE_H
#define CTRL_REFERENCE_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#define CTRL_PATH_MAX 2048 /* ref.file and resolved paths, with the terminating NUL */
#define CTRL_REF_COLS 6    /* x, y, vx, vy, ax, ay */

typedef void *(*CtrlCallocFn)(void *ctx, size_t n, size_t size);
typedef void (*CtrlFreeFn)(void *ctx, void *p);

typedef struct {
    char path[CTRL_PATH_MAX]; /* the file it was read from */
    double t0, dt;
    int32_t n;     /* rows (>= 2) */
    double *rows;  /* n x CTRL_REF_COLS, row-major */
    uint64_t digest; /* ctrl_file_digest of the file as it was read (the LQR schedule's record of its trajectory) */
    uint64_t quick;  /* ctrl_file_quick_digest of it: a later initialization reuses the table */
    long bytes;      /* only while the file still has these bytes (reading is ~30x cheaper than parsing) */
    int verified;    /* the current initialization has compared them */
} CtrlTable;

/* FNV-1a 64 of the file's bytes and their count; 0 when it cannot be read. */
int ctrl_file_digest(const char *path, uint64_t *digest, long *bytes);
/* A digest that only tells whether the file's bytes changed since it was taken, ~20x cheaper than FNV-1a's multiply
 * per byte (8-byte words in four independent chains h = (h ^ w) K, K odd: a bijection per word, so any one changed
 * word changes it); and the bytes' count; 0 when the file cannot be read. */
int ctrl_file_quick_digest(const char *path, uint64_t *digest, long *bytes);

/* Read and validate path (same checks and tolerances as controller.trajectory.load_csv). On failure returns
 * NULL and writes "<path>:<line>: <what>" (or "<path>: <what>") into err. */
CtrlTable *ctrl_table_load(const char *path, CtrlCallocFn alloc, CtrlFreeFn free_fn, void *ctx, char *err,
                           size_t err_size);
void ctrl_table_free(CtrlTable *tb, CtrlFreeFn free_fn, void *ctx);

/* (x_d, x_d', x_d'') at t: linear interpolation on the grid, the first row before t0, the last held after. */
void ctrl_table_sample(const CtrlTable *tb, double t, double x[2], double v[2], double a[2]);

/* Row at t of any table on the grid t_k = t0 + k dt (n rows of cols, row-major): the interpolation of
 * ctrl_table_sample (reference_player.grid_sample), shared with the LQR gain schedule. cols <= 8. */
void ctrl_grid_sample(const double *rows, int32_t n, int cols, double t0, double dt, double t, double *out);

/* The CSV helpers of the table parser, shared with the gain schedule's (controller/lqr.c). */
int ctrl_csv_read_line(FILE *f, char *buf, size_t size); /* 1, 0 at end of file, -1 when the line does not fit */
int ctrl_csv_split(char *line, char *cells[], int max);  /* cells (max + 1: too many) */
int ctrl_csv_number(const char *cell, double *out);      /* a whole cell as a number */

#endif /* CTRL_REFERENCE_H */
