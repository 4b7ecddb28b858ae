/* fivebar_inline.h - the small 2-vector helpers every part of the core uses (private to core/: not an API).
 * static inline, so each translation unit keeps its own copy and the split into files costs no call. */
#ifndef FIVEBAR_INLINE_H
#define FIVEBAR_INLINE_H

#include "core/fivebar.h"

#include <math.h>

/* t's entry j from angle a, by libm (a by value: GCC merges the two calls into one sincos, whatever t may alias). */
static inline void trig_set(FbTrig *t, int j, double a)
{
    t->c[j] = cos(a);
    t->s[j] = sin(a);
}
/* t's actuated entries (q11, q21) from qa: what the kinematics of (qa, x) read. */
static inline void trig_qa(const double qa[2], FbTrig *t)
{
    trig_set(t, 0, qa[0]);
    trig_set(t, 2, qa[1]);
}
static inline double dot2(const double a[2], const double b[2]) { return a[0] * b[0] + a[1] * b[1]; }
static inline double sgn(double v) { return (v > 0.0) - (v < 0.0); }

/* Solve the 2x2 system A y = r (row-major); FB_ERR_SINGULAR when det(A) = 0. */
static inline int solve2(const double A[4], const double r[2], double y[2])
{
    const double det = A[0] * A[3] - A[1] * A[2];
    if (det == 0.0 || !isfinite(det)) return FB_ERR_SINGULAR;
    y[0] = (A[3] * r[0] - A[1] * r[1]) / det;
    y[1] = (A[0] * r[1] - A[2] * r[0]) / det;
    return FB_OK;
}


#endif
