/* fivebar_model_params.h - the model parameters that both FMUs share (same names, design section 6), read
 * from a model's Float64 table into FbParams and checked together. Include after the generated
 * model_variables.h: the F64_* indices are each FMU's own. */
#ifndef FIVEBAR_MODEL_PARAMS_H
#define FIVEBAR_MODEL_PARAMS_H

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "core/fivebar.h"

static void fb_params_from_f64(const double *f, FbParams *p)
{
    memset(p, 0, sizeof *p);
    p->d = f[F64_base_d];
#define FB_LEG_FROM_F64(i, L)                                                                \
    p->leg[i].lp = f[F64_##L##_lp]; p->leg[i].ld = f[F64_##L##_ld];                          \
    p->leg[i].m_p = f[F64_##L##_prox_m]; p->leg[i].c_p = f[F64_##L##_prox_c];                \
    p->leg[i].I_p = f[F64_##L##_prox_Izz]; p->leg[i].m_d = f[F64_##L##_dist_m];              \
    p->leg[i].c_d = f[F64_##L##_dist_c]; p->leg[i].I_d = f[F64_##L##_dist_Izz];              \
    p->leg[i].Ia = f[F64_##L##_Ia]; p->leg[i].fv = f[F64_##L##_fv]; p->leg[i].fc = f[F64_##L##_fc]
    FB_LEG_FROM_F64(0, leg1);
    FB_LEG_FROM_F64(1, leg2);
#undef FB_LEG_FROM_F64
    p->m_e = f[F64_ee_m];
    p->gx = f[F64_gravity_x];
    p->gy = f[F64_gravity_y];
}

/* The cross-parameter checks of plant.params.validate (each value's own range is the FMI layer's): CoMs on
 * their links, a reachable geometry. Returns 0, or 1 with one sentence naming the value in msg; reach[i] is
 * leg i's annulus [|lp - ld|, lp + ld]. */
static int fb_check_geometry(const FbParams *p, double reach[2][2], char *msg, size_t size)
{
    int i;
    for (i = 0; i < 2; i++) {
        const FbLeg *L = &p->leg[i];
        if (L->c_p > L->lp) {
            snprintf(msg, size, "leg%d.prox.c = %g must lie on the link, in [0, leg%d.lp = %g]", i + 1, L->c_p, i + 1,
                     L->lp);
            return 1;
        }
        if (L->c_d > L->ld) {
            snprintf(msg, size, "leg%d.dist.c = %g must lie on the link, in [0, leg%d.ld = %g]", i + 1, L->c_d, i + 1,
                     L->ld);
            return 1;
        }
        reach[i][0] = fabs(L->lp - L->ld);
        reach[i][1] = L->lp + L->ld;
    }
    if (p->d >= reach[0][1] + reach[1][1]) {
        snprintf(msg, size, "base.d = %g is too wide: the legs reach at most %g together", p->d,
                 reach[0][1] + reach[1][1]);
        return 1;
    }
    if (p->d + reach[0][1] <= reach[1][0] || p->d + reach[1][1] <= reach[0][0]) {
        snprintf(msg, size, "base.d = %g leaves no reachable point: one leg's reach lies inside the other's hole",
                 p->d);
        return 1;
    }
    return 0;
}

#endif /* FIVEBAR_MODEL_PARAMS_H */
