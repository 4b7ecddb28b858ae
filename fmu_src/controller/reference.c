/* reference.c - trajectory table parser and player of FiveBarController (controller/reference_player.py,
 * controller/trajectory.py). Layer: model. */
#include "controller/reference.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LINE_MAX_CHARS 1024
#define N_COLUMNS 7
#define DT_TOL 1e-9      /* = trajectory.load_csv dt_tol: grid tolerance [s] */
#define DT_MAX (1e-3 + 1e-12) /* a table coarser than the 1 ms control period is refused */

static const char *const COLUMNS[N_COLUMNS] = {"t", "x", "y", "vx", "vy", "ax", "ay"};

/* fgets with the line ending removed; 0 at end of file, -1 when the line does not fit. */
int ctrl_csv_read_line(FILE *f, char *buf, size_t size)
{
    size_t len;
    if (!fgets(buf, (int)size, f)) return 0;
    len = strlen(buf);
    if (len == size - 1 && buf[len - 1] != '\n' && !feof(f)) return -1;
    while (len > 0 && (buf[len - 1] == '\n' || buf[len - 1] == '\r')) buf[--len] = '\0';
    return 1;
}

static int blank(const char *s)
{
    while (*s) {
        if (!isspace((unsigned char)*s)) return 0;
        s++;
    }
    return 1;
}

/* Split a line at commas in place; returns the number of cells (up to max, then max + 1 = too many). */
int ctrl_csv_split(char *line, char *cells[], int max)
{
    int n = 0;
    char *c = line;
    for (;;) {
        char *comma = strchr(c, ',');
        if (n == max) return max + 1;
        cells[n++] = c;
        if (!comma) break;
        *comma = '\0';
        c = comma + 1;
    }
    return n;
}

/* A whole cell as a number (surrounding blanks allowed, as Python's float()). */
int ctrl_csv_number(const char *cell, double *out)
{
    char *end;
    errno = 0;
    *out = strtod(cell, &end);
    if (end == cell) return 0;
    while (*end && isspace((unsigned char)*end)) end++;
    if (*end) return 0;
    while (*cell && isspace((unsigned char)*cell)) cell++;
    return *cell != '\0';
}

static void strip(char *s)
{
    size_t len = strlen(s), i = 0;
    while (len > 0 && isspace((unsigned char)s[len - 1])) s[--len] = '\0';
    while (s[i] && isspace((unsigned char)s[i])) i++;
    if (i) memmove(s, s + i, len - i + 1);
}

int ctrl_file_digest(const char *path, uint64_t *digest, long *bytes)
{
    unsigned char buf[8192];
    uint64_t h = 14695981039346656037ull;
    long total = 0;
    size_t n, i;
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    while ((n = fread(buf, 1, sizeof buf, f)) > 0) {
        for (i = 0; i < n; i++) {
            h ^= buf[i];
            h *= 1099511628211ull;
        }
        total += (long)n;
    }
    fclose(f);
    *digest = h;
    *bytes = total;
    return 1;
}

int ctrl_file_quick_digest(const char *path, uint64_t *digest, long *bytes)
{
    static const uint64_t K = 0x9E3779B97F4A7C15ull; /* odd */
    unsigned char buf[8192];                          /* a multiple of the 32 bytes of the four lanes */
    uint64_t lane[4] = {1, 2, 3, 4}, h = 14695981039346656037ull;
    long total = 0;
    size_t n, i;
    int l;
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    while ((n = fread(buf, 1, sizeof buf, f)) > 0) {
        const size_t whole = n / 32 * 32;
        for (i = 0; i < whole; i += 32)
            for (l = 0; l < 4; l++) {
                uint64_t w;
                memcpy(&w, buf + i + 8 * (size_t)l, sizeof w);
                lane[l] = (lane[l] ^ w) * K;
            }
        for (; i < n; i++) h = (h ^ buf[i]) * 1099511628211ull; /* the last read's tail, bytewise */
        total += (long)n;
    }
    fclose(f);
    for (l = 0; l < 4; l++) h = (h ^ lane[l]) * K;
    *digest = (h ^ (uint64_t)total) * K;
    *bytes = total;
    return 1;
}

CtrlTable *ctrl_table_load(const char *path, CtrlCallocFn alloc, CtrlFreeFn free_fn, void *ctx, char *err,
                           size_t err_size)
{
    char line[LINE_MAX_CHARS], copy[LINE_MAX_CHARS];
    char *cells[N_COLUMNS + 1];
    FILE *f;
    CtrlTable *tb = NULL;
    long rows = 0, lineno;
    int r, k, n;
    double dt = 0.0;
    if (strlen(path) >= CTRL_PATH_MAX) {
        snprintf(err, err_size, "%.200s...: path longer than %d characters", path, CTRL_PATH_MAX - 1);
        return NULL;
    }
    f = fopen(path, "rb");
    if (!f) {
        snprintf(err, err_size, "%s: no such file (or not readable)", path);
        return NULL;
    }
    /* pass 1: header and the number of rows */
    r = ctrl_csv_read_line(f, line, sizeof line);
    if (r == 0) {
        snprintf(err, err_size, "%s: empty file", path);
        goto fail;
    }
    if (r < 0) {
        snprintf(err, err_size, "%s:1: line longer than %d characters", path, LINE_MAX_CHARS - 2);
        goto fail;
    }
    memcpy(copy, line, sizeof line);
    n = ctrl_csv_split(copy, cells, N_COLUMNS);
    for (k = 0; k < n && n == N_COLUMNS; k++) {
        strip(cells[k]);
        if (strcmp(cells[k], COLUMNS[k]) != 0) break;
    }
    if (n != N_COLUMNS || k != N_COLUMNS) {
        snprintf(err, err_size, "%s:1: header is '%.200s', expected 't,x,y,vx,vy,ax,ay'", path, line);
        goto fail;
    }
    for (lineno = 2; (r = ctrl_csv_read_line(f, line, sizeof line)) != 0; lineno++) {
        if (r < 0) {
            snprintf(err, err_size, "%s:%ld: line longer than %d characters", path, lineno, LINE_MAX_CHARS - 2);
            goto fail;
        }
        rows++;
    }
    if (rows < 2) {
        snprintf(err, err_size, "%s: %ld data row(s); at least 2 are needed", path, rows);
        goto fail;
    }
    if (rows > 100000000L) {
        snprintf(err, err_size, "%s: %ld rows is too many", path, rows);
        goto fail;
    }
    tb = (CtrlTable *)alloc(ctx, 1, sizeof(CtrlTable));
    if (!tb) {
        snprintf(err, err_size, "%s: out of memory", path);
        goto fail;
    }
    tb->rows = (double *)alloc(ctx, (size_t)rows * CTRL_REF_COLS, sizeof(double));
    if (!tb->rows) {
        snprintf(err, err_size, "%s: out of memory for %ld rows", path, rows);
        goto fail;
    }
    strcpy(tb->path, path);
    tb->n = (int32_t)rows;
    /* pass 2: the numbers */
    rewind(f);
    (void)ctrl_csv_read_line(f, line, sizeof line);
    for (lineno = 2; lineno < rows + 2; lineno++) {
        double vals[N_COLUMNS], t_expected, off;
        const long i = lineno - 2;
        if (ctrl_csv_read_line(f, line, sizeof line) <= 0) {
            snprintf(err, err_size, "%s:%ld: the file changed while it was read", path, lineno);
            goto fail;
        }
        if (blank(line)) {
            snprintf(err, err_size, "%s:%ld: blank line", path, lineno);
            goto fail;
        }
        memcpy(copy, line, sizeof line);
        n = ctrl_csv_split(copy, cells, N_COLUMNS);
        if (n != N_COLUMNS) {
            if (n > N_COLUMNS) snprintf(err, err_size, "%s:%ld: more than 7 values, expected 7 (t,x,y,vx,vy,ax,ay)",
                                        path, lineno);
            else snprintf(err, err_size, "%s:%ld: %d values, expected 7 (t,x,y,vx,vy,ax,ay)", path, lineno, n);
            goto fail;
        }
        for (k = 0; k < N_COLUMNS; k++)
            if (!ctrl_csv_number(cells[k], &vals[k])) {
                snprintf(err, err_size, "%s:%ld: not a number in '%.200s'", path, lineno, line);
                goto fail;
            }
        for (k = 0; k < N_COLUMNS; k++)
            if (!isfinite(vals[k])) {
                snprintf(err, err_size, "%s:%ld: %s not finite", path, lineno, COLUMNS[k]);
                goto fail;
            }
        if (i == 0 && vals[0] != 0.0) {
            snprintf(err, err_size, "%s:2: t = %g, the grid must start at 0", path, vals[0]);
            goto fail;
        }
        if (i == 1) {
            dt = vals[0] - 0.0;
            if (!(dt > 0.0)) {
                snprintf(err, err_size, "%s:3: t = %g does not increase", path, vals[0]);
                goto fail;
            }
        }
        if (i >= 1) {
            t_expected = (double)i * dt;
            off = fabs(vals[0] - t_expected);
            if (off > DT_TOL + 1e-12 * fabs(vals[0])) {
                snprintf(err, err_size, "%s:%ld: t = %.12g is off the uniform grid k dt = %.12g (dt = %g s from "
                                        "the first two rows)", path, lineno, vals[0], t_expected, dt);
                goto fail;
            }
        }
        for (k = 0; k < CTRL_REF_COLS; k++) tb->rows[i * CTRL_REF_COLS + k] = vals[k + 1];
    }
    if (dt > DT_MAX) {
        snprintf(err, err_size, "%s: dt = %g s is coarser than the 1 ms control period", path, dt);
        goto fail;
    }
    tb->t0 = 0.0;
    tb->dt = dt;
    fclose(f);
    if (!ctrl_file_digest(path, &tb->digest, &tb->bytes) || !ctrl_file_quick_digest(path, &tb->quick, &tb->bytes)) {
        snprintf(err, err_size, "%s: could not be read again", path);
        ctrl_table_free(tb, free_fn, ctx);
        return NULL;
    }
    tb->verified = 1;
    return tb;
fail:
    fclose(f);
    ctrl_table_free(tb, free_fn, ctx);
    return NULL;
}

void ctrl_table_free(CtrlTable *tb, CtrlFreeFn free_fn, void *ctx)
{
    if (!tb) return;
    if (tb->rows) free_fn(ctx, tb->rows);
    free_fn(ctx, tb);
}

void ctrl_grid_sample(const double *rows, int32_t n, int cols, double t0, double dt, double t, double *out)
{
    const double s = (t - t0) / dt;
    const double fl = floor(s);
    const double *r0, *r1;
    double w;
    int32_t i;
    int k;
    if (fl < 0.0) {
        i = 0;
        w = 0.0;
    } else if (fl > (double)(n - 2)) {
        i = n - 2;
        w = 1.0;
    } else {
        i = (int32_t)fl;
        w = s - (double)i;
        w = w < 0.0 ? 0.0 : (w > 1.0 ? 1.0 : w);
    }
    r0 = rows + (size_t)i * (size_t)cols;
    r1 = r0 + cols;
    for (k = 0; k < cols; k++) out[k] = (1.0 - w) * r0[k] + w * r1[k];
}

void ctrl_table_sample(const CtrlTable *tb, double t, double x[2], double v[2], double a[2])
{
    double out[CTRL_REF_COLS];
    ctrl_grid_sample(tb->rows, tb->n, CTRL_REF_COLS, tb->t0, tb->dt, t, out);
    x[0] = out[0]; x[1] = out[1];
    v[0] = out[2]; v[1] = out[3];
    a[0] = out[4]; a[1] = out[5];
}
