/* fmu_state.c - FMU state save / restore / serialize, shared by the FMI 2 and FMI 3 entry points: the instance's
 * generic fields and the model's state bytes behind a checked header (magic, model size, checksum), so a state
 * from another build, model or a corrupted buffer is refused instead of restored. Layer: generic FMI. */
#include "fmi/instance.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

typedef struct {
    char magic[8];
    uint32_t token_hash;
    uint32_t model_size;
    int32_t machine_state;
    int32_t stop_time_defined;
    uint32_t checksum; /* FNV-1a of the model bytes (set when serialized) */
    double time, start_time, stop_time, last_successful_time;
} FmuStateHeader;

struct FmuSavedState {
    FmuStateHeader h;
    unsigned char model[1]; /* model_state_size() bytes follow (allocated with the header) */
};

static const char STATE_MAGIC[8] = {'F', 'B', 'S', 'T', 'A', 'T', 'E', '1'};

static uint32_t token_hash(void)
{
    /* FNV-1a of the instantiation token: a state from another model or build is rejected */
    const char *s = MODEL_INSTANTIATION_TOKEN;
    uint32_t hsh = 2166136261u;
    while (*s) { hsh ^= (uint8_t)*s++; hsh *= 16777619u; }
    return hsh;
}

static uint32_t fnv1a(const unsigned char *p, size_t n)
{
    uint32_t hsh = 2166136261u;
    size_t i;
    for (i = 0; i < n; i++) { hsh ^= p[i]; hsh *= 16777619u; }
    return hsh;
}

static size_t saved_state_size(void)
{
    return offsetof(FmuSavedState, model) + model_state_size();
}

static void fill_header(const FmuInstance *inst, FmuStateHeader *h)
{
    memset(h, 0, sizeof *h);
    memcpy(h->magic, STATE_MAGIC, sizeof STATE_MAGIC);
    h->token_hash = token_hash();
    h->model_size = (uint32_t)model_state_size();
    h->machine_state = (int32_t)inst->state;
    h->stop_time_defined = inst->stop_time_defined;
    h->time = inst->time;
    h->start_time = inst->start_time;
    h->stop_time = inst->stop_time;
    h->last_successful_time = inst->last_successful_time;
}

static int header_valid(const FmuStateHeader *h)
{
    const int32_t ms = h->machine_state;
    return memcmp(h->magic, STATE_MAGIC, sizeof STATE_MAGIC) == 0 && h->token_hash == token_hash() &&
           h->model_size == (uint32_t)model_state_size() && ms > 0 && (ms & (ms - 1)) == 0 &&
           (unsigned)ms <= (unsigned)FMU_STATE_FATAL && isfinite(h->time);
}

/* The state to write into: the caller's own (checked) or a new one; NULL (logged) when neither is possible. */
static FmuSavedState *state_slot(FmuInstance *inst, FmuSavedState *s)
{
    if (s && !header_valid(&s->h)) {
        fmu_error(inst, "*FMUstate is not a state of this FMU (pass NULL to get a new one)");
        return NULL;
    }
    if (!s) {
        s = (FmuSavedState *)fmu_calloc(inst, 1, saved_state_size());
        if (!s) fmu_error(inst, "out of memory allocating %lu bytes", (unsigned long)saved_state_size());
    }
    return s;
}

FmuStatus fmu_get_state(FmuInstance *inst, FmuSavedState **state)
{
    FmuSavedState *s;
    if (!state) {
        fmu_error(inst, "FMUstate = NULL");
        return FMU_ERROR;
    }
    s = state_slot(inst, *state);
    if (!s) return FMU_ERROR;
    fill_header(inst, &s->h);
    memcpy(s->model, inst->model, model_state_size());
    *state = s;
    return FMU_OK;
}

FmuStatus fmu_set_state(FmuInstance *inst, const FmuSavedState *s)
{
    if (!s || !header_valid(&s->h)) {
        fmu_error(inst, "FMUstate is NULL or not a state of this FMU");
        return FMU_ERROR;
    }
    inst->state = (FmuMachineState)s->h.machine_state;
    inst->stop_time_defined = s->h.stop_time_defined;
    inst->time = s->h.time;
    inst->start_time = s->h.start_time;
    inst->stop_time = s->h.stop_time;
    inst->last_successful_time = s->h.last_successful_time;
    memcpy(inst->model, s->model, model_state_size());
    return model_state_restored(inst);
}

FmuStatus fmu_free_state(FmuInstance *inst, FmuSavedState **state)
{
    if (!state) {
        fmu_error(inst, "FMUstate = NULL");
        return FMU_ERROR;
    }
    if (*state && !header_valid(&(*state)->h)) {
        fmu_error(inst, "*FMUstate is not a state of this FMU");
        return FMU_ERROR;
    }
    fmu_free(inst, *state);
    *state = NULL;
    return FMU_OK;
}

size_t fmu_serialized_size(void)
{
    return sizeof(FmuStateHeader) + model_state_size();
}

FmuStatus fmu_serialize(FmuInstance *inst, const FmuSavedState *s, uint8_t *bytes, size_t size)
{
    if (!s || !header_valid(&s->h)) {
        fmu_error(inst, "FMUstate is NULL or not a state of this FMU");
        return FMU_ERROR;
    }
    if (!bytes || size < fmu_serialized_size()) {
        fmu_error(inst, "serializedState buffer of %lu bytes is too small (need %lu)", (unsigned long)size,
                  (unsigned long)fmu_serialized_size());
        return FMU_ERROR;
    }
    {
        FmuStateHeader h = s->h;
        h.checksum = fnv1a(s->model, model_state_size());
        memcpy(bytes, &h, sizeof h);
    }
    memcpy(bytes + sizeof(FmuStateHeader), s->model, model_state_size());
    return FMU_OK;
}

FmuStatus fmu_deserialize(FmuInstance *inst, const uint8_t *bytes, size_t size, FmuSavedState **state)
{
    FmuStateHeader h;
    FmuSavedState *s;
    if (!state || !bytes) {
        fmu_error(inst, "serializedState or FMUstate = NULL");
        return FMU_ERROR;
    }
    if (size != fmu_serialized_size()) {
        fmu_error(inst, "serializedState has %lu bytes, a state of this FMU has %lu", (unsigned long)size,
                  (unsigned long)fmu_serialized_size());
        return FMU_ERROR;
    }
    memcpy(&h, bytes, sizeof h);
    if (!header_valid(&h)) {
        fmu_error(inst, "serializedState is not a state of this FMU (wrong header or instantiation token)");
        return FMU_ERROR;
    }
    if (h.checksum != fnv1a(bytes + sizeof(FmuStateHeader), model_state_size())) {
        fmu_error(inst, "serializedState is corrupted (checksum mismatch)");
        return FMU_ERROR;
    }
    s = state_slot(inst, *state);
    if (!s) return FMU_ERROR;
    s->h = h;
    memcpy(s->model, bytes + sizeof(FmuStateHeader), model_state_size());
    *state = s;
    return FMU_OK;
}
