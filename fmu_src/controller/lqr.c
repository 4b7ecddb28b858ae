/* lqr.c - the LQR gain schedule's parser and player (controller/lqr.py load, check; the format in lqr.h).
 * Layer: model (FiveBarController). */
#include "controller/lqr.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LINE_MAX_CHARS 1024
#define N_COLUMNS (1 + CTRL_LQR_COLS)
#define GRID_TOL 1e-9 /* = controller.lqr.check: t_k = k dt within [s] */

static const char *const COLUMNS[N_COLUMNS] = {"t", "k11", "k12", "k13", "k14", "k21", "k22", "k23", "k24"};
static const char *const HEADER = "t,k11,k12,k13,k14,k21,k22,k23,k24";

static const char *base_name(const char *path)
{
    const char *b = path, *c;
    for (c = path; *c; c++)
        if (*c == '/' || *c == '\\') b = c + 1;
    return b;
}

int ctrl_gains_path(const char *ref_path, char out[CTRL_PATH_MAX])
{
    size_t len = strlen(ref_path);
    if (len >= 4 && strcmp(ref_path + len - 4, ".csv") == 0) len -= 4;
    if (len + strlen(".lqr.csv") >= CTRL_PATH_MAX) return 0;
    memcpy(out, ref_path, len);
    strcpy(out + len, ".lqr.csv");
    return 1;
}

/* The next blank-separated word of *cursor, NUL-terminated in place; NULL at the end (strtok_r is not C99). */
static char *next_word(char **cursor)
{
    char *w = *cursor;
    while (*w == ' ' || *w == '\t') w++;
    if (!*w) return NULL;
    *cursor = w;
    while (**cursor && **cursor != ' ' && **cursor != '\t') (*cursor)++;
    if (**cursor) *(*cursor)++ = '\0';
    return w;
}

/* Line 1: "# fivebar-lqr 1" then key=value words; returns 0 with the reason in err. */
static int parse_meta(const char *path, char *line, CtrlGains *g, long *rows, char *err, size_t err_size)
{
    static const char *const KEYS[] = {"robot", "trajectory", "fnv1a64", "rows", "dt", "q_pos", "q_vel", "r_tau"};
    int seen[8] = {0}, k;
    char *word, *cur = line;
    word = next_word(&cur);
    if (!word || strcmp(word, "#") != 0 || !(word = next_word(&cur)) || strcmp(word, "fivebar-lqr") != 0
        || !(word = next_word(&cur)) || strcmp(word, "1") != 0) {
        snprintf(err, err_size, "%s:1: not '# fivebar-lqr 1 ...'", path);
        return 0;
    }
    while ((word = next_word(&cur)) != NULL) {
        char *eq = strchr(word, '='), *end;
        double v;
        if (!eq) continue;
        *eq = '\0';
        for (k = 0; k < 8 && strcmp(word, KEYS[k]) != 0; k++) {}
        if (k == 8) continue;
        seen[k] = 1;
        if (k == 0) snprintf(g->robot, sizeof g->robot, "%s", eq + 1);
        else if (k == 1) snprintf(g->trajectory, sizeof g->trajectory, "%s", eq + 1);
        else if (k == 2) {
            g->traj_digest = strtoull(eq + 1, &end, 16);
            if (end == eq + 1 || *end) {
                snprintf(err, err_size, "%s:1: fnv1a64=%s is not a hexadecimal number", path, eq + 1);
                return 0;
            }
        } else if (!ctrl_csv_number(eq + 1, &v)) {
            snprintf(err, err_size, "%s:1: %s=%s is not a number", path, KEYS[k], eq + 1);
            return 0;
        } else if (k == 3) *rows = (long)v;
        else if (k == 4) g->dt = v;
    }
    for (k = 0; k < 8; k++)
        if (!seen[k]) {
            snprintf(err, err_size, "%s:1: no '%s='", path, KEYS[k]);
            return 0;
        }
    return 1;
}

CtrlGains *ctrl_gains_load(const char *path, CtrlCallocFn alloc, CtrlFreeFn free_fn, void *ctx, char *err,
                           size_t err_size)
{
    char line[LINE_MAX_CHARS], copy[LINE_MAX_CHARS];
    char *cells[N_COLUMNS + 1];
    CtrlGains *g = NULL;
    FILE *f;
    long rows = -1, lineno, i;
    int r, k, n;
    if (strlen(path) >= CTRL_PATH_MAX) {
        snprintf(err, err_size, "%.200s...: path longer than %d characters", path, CTRL_PATH_MAX - 1);
        return NULL;
    }
    f = fopen(path, "rb");
    if (!f) {
        snprintf(err, err_size, "%s: no such file (the gain schedule of ctrl.law = 4; write it with fivebar plan)",
                 path);
        return NULL;
    }
    g = (CtrlGains *)alloc(ctx, 1, sizeof(CtrlGains));
    if (!g) {
        snprintf(err, err_size, "%s: out of memory", path);
        goto fail;
    }
    r = ctrl_csv_read_line(f, line, sizeof line);
    if (r <= 0) {
        snprintf(err, err_size, r == 0 ? "%s: empty file" : "%s:1: line too long", path);
        goto fail;
    }
    if (!parse_meta(path, line, g, &rows, err, err_size)) goto fail;
    if (rows < 2 || rows > 100000000L) {
        snprintf(err, err_size, "%s:1: rows=%ld must be >= 2", path, rows);
        goto fail;
    }
    r = ctrl_csv_read_line(f, line, sizeof line);
    memcpy(copy, line, sizeof line);
    n = r > 0 ? ctrl_csv_split(copy, cells, N_COLUMNS) : 0;
    for (k = 0; k < n && n == N_COLUMNS; k++)
        if (strcmp(cells[k], COLUMNS[k]) != 0) break;
    if (r <= 0 || n != N_COLUMNS || k != N_COLUMNS) {
        snprintf(err, err_size, "%s:2: header is '%.200s', expected '%s'", path, r > 0 ? line : "", HEADER);
        goto fail;
    }
    g->rows = (double *)alloc(ctx, (size_t)rows * CTRL_LQR_COLS, sizeof(double));
    if (!g->rows) {
        snprintf(err, err_size, "%s: out of memory for %ld rows", path, rows);
        goto fail;
    }
    for (i = 0, lineno = 3; (r = ctrl_csv_read_line(f, line, sizeof line)) != 0; i++, lineno++) {
        double vals[N_COLUMNS];
        if (r < 0) {
            snprintf(err, err_size, "%s:%ld: line too long", path, lineno);
            goto fail;
        }
        if (i >= rows) {
            snprintf(err, err_size, "%s: more data rows than line 1's rows=%ld", path, rows);
            goto fail;
        }
        memcpy(copy, line, sizeof line);
        n = ctrl_csv_split(copy, cells, N_COLUMNS);
        if (n != N_COLUMNS) {
            snprintf(err, err_size, "%s:%ld: %s%d values, expected %d (%s)", path, lineno, n > N_COLUMNS ? "more than " : "",
                     n > N_COLUMNS ? N_COLUMNS : n, N_COLUMNS, HEADER);
            goto fail;
        }
        for (k = 0; k < N_COLUMNS; k++) {
            if (!ctrl_csv_number(cells[k], &vals[k])) {
                snprintf(err, err_size, "%s:%ld: not a number in '%.200s'", path, lineno, line);
                goto fail;
            }
            if (!isfinite(vals[k])) {
                snprintf(err, err_size, "%s:%ld: %s = %g is not finite", path, lineno, COLUMNS[k], vals[k]);
                goto fail;
            }
        }
        if (fabs(vals[0] - (double)i * g->dt) > GRID_TOL + 1e-12 * fabs(vals[0])) {
            snprintf(err, err_size, "%s:%ld: t = %.12g is off its grid k dt = %.12g (dt = %g s, line 1)", path, lineno,
                     vals[0], (double)i * g->dt, g->dt);
            goto fail;
        }
        for (k = 0; k < CTRL_LQR_COLS; k++) g->rows[i * CTRL_LQR_COLS + k] = vals[k + 1];
    }
    if (i != rows) {
        snprintf(err, err_size, "%s: %ld data rows, line 1 says rows=%ld", path, i, rows);
        goto fail;
    }
    fclose(f);
    g->n = (int32_t)rows;
    strcpy(g->path, path);
    if (!ctrl_file_digest(path, &g->digest, &g->bytes)) {
        snprintf(err, err_size, "%s: could not be read again", path);
        ctrl_gains_free(g, free_fn, ctx);
        return NULL;
    }
    return g;
fail:
    fclose(f);
    ctrl_gains_free(g, free_fn, ctx);
    return NULL;
}

int ctrl_gains_check(const CtrlGains *g, const CtrlTable *tb, char *err, size_t err_size)
{
    const char *csv = base_name(tb->path);
    if (g->n != tb->n) {
        snprintf(err, err_size, "%s: %ld rows, but the trajectory %s has %ld: not its schedule (rewrite it with "
                 "fivebar plan)", g->path, (long)g->n, csv, (long)tb->n);
        return 1;
    }
    if (fabs(g->dt - tb->dt) > 1e-12) {
        snprintf(err, err_size, "%s: dt = %g s (%g s long), but the trajectory %s has dt = %g s (%g s long)", g->path,
                 g->dt, (g->n - 1) * g->dt, csv, tb->dt, (tb->n - 1) * tb->dt);
        return 1;
    }
    if (g->traj_digest != tb->digest) {
        snprintf(err, err_size, "%s: computed for trajectory %s of robot %s (fnv1a64 %016llx), but %s has fnv1a64 "
                 "%016llx: not its schedule (rewrite it with fivebar plan)", g->path, g->trajectory, g->robot,
                 (unsigned long long)g->traj_digest, tb->path, (unsigned long long)tb->digest);
        return 1;
    }
    return 0;
}

void ctrl_gains_free(CtrlGains *g, CtrlFreeFn free_fn, void *ctx)
{
    if (!g) return;
    if (g->rows) free_fn(ctx, g->rows);
    free_fn(ctx, g);
}

void ctrl_gains_sample(const CtrlGains *g, double t, double K[CTRL_LQR_COLS])
{
    ctrl_grid_sample(g->rows, g->n, CTRL_LQR_COLS, 0.0, g->dt, t, K);
}
