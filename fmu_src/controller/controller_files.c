/* controller_files.c - what the FiveBarController reads from files into inst->model_data: the trajectory table
 * (ref.file, resolved in resources/) and, for ctrl.law = 4, its LQR gain schedule; read at initialization
 * (again only when a file's path or bytes changed: a campaign resets and re-initializes one instance per run)
 * and after setFMUstate, never in doStep; freed with the instance. Layer: model; controller_model.h describes
 * the model. */
#include <stdio.h>
#include <string.h>

#include "controller/controller_model.h"
#include "controller/laws.h"

#define DEFAULT_REF_FILE "default_crossing.csv" /* in resources/ */

/* What the instance reads from files (inst->model_data): the trajectory table and, for ctrl.law = 4, its gain
 * schedule. Allocated at the first initialization that needs a file, freed with the instance. */
typedef struct {
    CtrlTable *table;
    CtrlGains *gains;
} CtrlFiles;

static CtrlFiles *files_of(FmuInstance *inst) { return (CtrlFiles *)inst->model_data; }

CtrlTable *ctrl_model_table(FmuInstance *inst) { return files_of(inst) ? files_of(inst)->table : NULL; }

CtrlGains *ctrl_model_gains(FmuInstance *inst) { return files_of(inst) ? files_of(inst)->gains : NULL; }

static void *table_alloc(void *ctx, size_t n, size_t size) { return fmu_calloc((FmuInstance *)ctx, n, size); }

static void table_free(void *ctx, void *ptr) { fmu_free((FmuInstance *)ctx, ptr); }

static void free_table(FmuInstance *inst)
{
    if (!files_of(inst)) return;
    ctrl_table_free(files_of(inst)->table, table_free, inst);
    files_of(inst)->table = NULL;
}

static void free_gains(FmuInstance *inst)
{
    if (!files_of(inst)) return;
    ctrl_gains_free(files_of(inst)->gains, table_free, inst);
    files_of(inst)->gains = NULL;
}

void model_free_data(FmuInstance *inst)
{
    free_table(inst);
    free_gains(inst);
    if (inst->model_data) fmu_free(inst, inst->model_data);
    inst->model_data = NULL;
}

static FmuStatus ensure_files(FmuInstance *inst)
{
    if (inst->model_data) return FMU_OK;
    inst->model_data = fmu_calloc(inst, 1, sizeof(CtrlFiles));
    if (inst->model_data) return FMU_OK;
    fmu_error(inst, "out of memory for the trajectory table");
    return FMU_ERROR;
}

static int file_readable(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    fclose(f);
    return 1;
}

static int is_absolute(const char *path)
{
    if (path[0] == '/' || path[0] == '\\') return 1;
    return ((path[0] >= 'A' && path[0] <= 'Z') || (path[0] >= 'a' && path[0] <= 'z')) && path[1] == ':';
}

/* ref.file -> the path to read: "" = resources/default_crossing.csv; an absolute path as is; a relative one in
 * resources/ when it is there, else as given (the working directory). */
static FmuStatus resolve_ref_path(FmuInstance *inst, char out[CTRL_PATH_MAX])
{
    const ModelState *s = inst->model;
    const char *name = s->ref_file[0] ? s->ref_file : DEFAULT_REF_FILE;
    const char *res = inst->resource_dir ? inst->resource_dir : "";
    if (s->ref_file[0] && is_absolute(name)) {
        strcpy(out, name);
        return FMU_OK;
    }
    if (res[0]) {
        if (strlen(res) + strlen(name) >= CTRL_PATH_MAX) {
            fmu_error(inst, "ref.file = '%.100s': the path in resources/ is too long", name);
            return FMU_ERROR;
        }
        strcpy(out, res);
        strcat(out, name);
        if (file_readable(out) || !s->ref_file[0]) return FMU_OK;
    } else if (!s->ref_file[0]) {
        fmu_error(inst, "ref.file is empty (the default trajectory in resources/) but the importer gave no "
                        "resource location: set ref.file to a trajectory CSV");
        return FMU_ERROR;
    }
    strcpy(out, name);
    return FMU_OK;
}

/* The table in memory is the file's content now (compared once per initialization). */
static int table_current(FmuInstance *inst)
{
    CtrlTable *tb = ctrl_model_table(inst);
    uint64_t digest;
    long bytes;
    if (!tb) return 0;
    if (!tb->verified)
        tb->verified = ctrl_file_quick_digest(tb->path, &digest, &bytes) && digest == tb->quick && bytes == tb->bytes;
    return tb->verified;
}

static FmuStatus load_table(FmuInstance *inst, const char *path)
{
    char err[FMU_MESSAGE_SIZE - 64];
    CtrlTable *tb;
    if (ensure_files(inst) != FMU_OK) return FMU_ERROR;
    free_table(inst);
    tb = ctrl_table_load(path, table_alloc, table_free, inst, err, sizeof err);
    if (!tb) {
        fmu_error(inst, "ref.file: %s", err);
        return FMU_ERROR;
    }
    files_of(inst)->table = tb;
    fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "ref.file: %s: %ld rows, dt = %g s, %g s long", path, (long)tb->n, tb->dt,
            tb->dt * (tb->n - 1));
    return FMU_OK;
}

/* ctrl.law = 4: the gain schedule beside the table, read (again only when its bytes changed) and checked against
 * the table (controller.lqr.check: rows, dt, the trajectory's bytes); an error names the file and the reason. */
static FmuStatus load_gains(FmuInstance *inst)
{
    char path[CTRL_PATH_MAX], err[FMU_MESSAGE_SIZE - 64];
    const CtrlTable *tb = ctrl_model_table(inst);
    CtrlGains *g = ctrl_model_gains(inst);
    uint64_t digest;
    long bytes;
    if (!tb) {
        fmu_error(inst, "ctrl.law = 4 (lqr) needs ref.source = 0: its gain schedule is computed along the "
                        "trajectory table");
        return FMU_ERROR;
    }
    if (!ctrl_gains_path(tb->path, path)) {
        fmu_error(inst, "ctrl.law = 4 (lqr): the gain schedule's path beside %.200s is too long", tb->path);
        return FMU_ERROR;
    }
    if (!(g && strcmp(g->path, path) == 0 && ctrl_file_digest(path, &digest, &bytes) && digest == g->digest
          && bytes == g->bytes)) {
        free_gains(inst);
        g = ctrl_gains_load(path, table_alloc, table_free, inst, err, sizeof err);
        if (!g) {
            fmu_error(inst, "ctrl.law = 4 (lqr): %s", err);
            return FMU_ERROR;
        }
        files_of(inst)->gains = g;
        fmu_log(inst, FMU_OK, FMU_LOG_EVENTS, "ctrl.law = 4 (lqr): %s: %ld rows, robot %s", path, (long)g->n,
                g->robot);
    }
    if (ctrl_gains_check(g, tb, err, sizeof err)) {
        fmu_error(inst, "ctrl.law = 4 (lqr): %s", err);
        return FMU_ERROR;
    }
    return FMU_OK;
}

FmuStatus ctrl_model_read_files(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const CtrlTable *tb;
    FmuStatus st = resolve_ref_path(inst, s->ref_path);
    tb = ctrl_model_table(inst);
    if (st == FMU_OK && !(tb && strcmp(tb->path, s->ref_path) == 0 && table_current(inst)))
        st = load_table(inst, s->ref_path);
    if (st == FMU_OK && s->i32[I32_ctrl_law] == CTRL_LAW_LQR) st = load_gains(inst);
    if (st != FMU_OK) s->ref_path[0] = '\0';
    return st;
}

FmuStatus model_state_restored(FmuInstance *inst)
{
    ModelState *s = inst->model;
    const CtrlTable *tb = ctrl_model_table(inst);
    char path[CTRL_PATH_MAX];
    FmuStatus st;
    if (!s->initialized || s->i32[I32_ref_source] != 0) return FMU_OK;
    if (tb && strcmp(tb->path, s->ref_path) == 0)
        return s->i32[I32_ctrl_law] == CTRL_LAW_LQR ? load_gains(inst) : FMU_OK;
    /* a fresh instance, or one that plays another table: read the state's table (not in doStep); a state saved
     * by an instance unzipped elsewhere names that instance's resources/: ref.file is resolved here again */
    if (file_readable(s->ref_path)) st = load_table(inst, s->ref_path);
    else if (resolve_ref_path(inst, path) != FMU_OK) return FMU_ERROR;
    else if (tb && strcmp(tb->path, path) == 0) {
        strcpy(s->ref_path, path);
        st = FMU_OK;
    } else {
        st = load_table(inst, path);
        if (st == FMU_OK) strcpy(s->ref_path, path);
    }
    return st == FMU_OK && s->i32[I32_ctrl_law] == CTRL_LAW_LQR ? load_gains(inst) : st;
}
