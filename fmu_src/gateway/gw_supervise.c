/* gw_supervise.c - the gateway cycle's supervision (its one supervisor: controller/gateway/supervisor.py keeps
 * only the latch's record, the heartbeat stamps of the start-up and the counters handed on between runs),
 * the torque clamp and slew, the controller's step (its FMU's own fmi2 functions or a callback; the step after held
 * cycles redone from the saved state) and the torque or quick-stop commands. No global state. */
#include "gateway/gw_internal.h"

/* ------------------------------------------------------------------ supervision */

/* the feedback checks; meas receives q1 q2 dq1 dq2 (held where not fresh) */
void check_feedback(GwCycle *g, const int fresh[2], double meas[4])
{
    int i;
    for (i = 0; i < 2; i++) {
        GwAxis *a = &g->axis[i];
        double q, dq, elapsed;
        meas[i] = a->q;
        meas[2 + i] = a->dq;
        if (!fresh[i]) {
            a->missed++;
            g->dropped_feedback++;
            if (a->missed >= g->feedback_timeout_cycles) trip(g, GW_FEEDBACK_LOST, i, (double)a->missed, 0);
            continue;
        }
        a->missed = 0;
        q = a->sign * scaled(a->raw_pos, &a->pos) / a->gear + a->offset;
        dq = a->sign * scaled(a->raw_vel, &a->vel) / a->gear;
        if (!isfinite(q) || !isfinite(dq)) {
            trip(g, GW_ENCODER_NAN, i, q, dq);
            continue;
        }
        if (!(a->q_min <= q && q <= a->q_max)) {
            trip(g, GW_ENCODER_RANGE, i, q, 0);
            continue;
        }
        /* the time since the last good reading: the cycles without feedback, and the periods a late cycle skipped */
        elapsed = cyc_time(g) - a->last_q_t;
        if (elapsed < g->period * (1 + a->missed)) elapsed = g->period * (1 + a->missed);
        if (a->has_last_q && fabs(q - a->last_q) > g->max_joint_speed * elapsed) {
            trip(g, GW_ENCODER_JUMP, i, q - a->last_q, 0);
            continue;
        }
        if (a->has_last_raw && a->raw_pos == a->last_raw) { /* the motion the velocity implies meanwhile */
            a->same++;
            a->implied += dq * g->period;
        } else {
            a->same = 0;
            a->implied = 0.0;
        }
        if (a->same >= g->frozen_cycles && fabs(a->implied) > 2 * a->count_rad)
            trip(g, GW_FROZEN_ENCODER, i, (double)a->same, dq);
        a->last_raw = a->raw_pos;
        a->has_last_raw = 1;
        a->last_q = a->q = q;
        a->last_q_t = cyc_time(g);
        a->t_sample = a->t_rx;
        a->has_last_q = 1;
        a->dq = dq;
        meas[i] = q;
        meas[2 + i] = dq;
    }
    for (i = 0; i < 2; i++) {
        const double silence = now(g) - g->axis[i].last_heartbeat;
        if (silence > g->heartbeat_timeout) trip(g, GW_HEARTBEAT_LOST, i, silence, 0);
    }
}

/* the torque limit: zero when faulted, else clamp and slew */
void limit(GwCycle *g, const double in[2], double out[2])
{
    int i;
    for (i = 0; i < 2; i++) {
        GwAxis *a = &g->axis[i];
        double v;
        if (g->latched) {
            v = 0.0;
        } else if (!isfinite(in[i])) {
            trip(g, GW_CONTROLLER_ERROR, i, 5, in[i]);
            v = 0.0;
        } else {
            const double step = a->tau_rate_max * g->period;
            v = in[i] < -a->tau_max ? -a->tau_max : (in[i] > a->tau_max ? a->tau_max : in[i]);
            v = v < a->tau - step ? a->tau - step : (v > a->tau + step ? a->tau + step : v);
        }
        a->tau = v;
        out[i] = v;
    }
}

GW_API void gw_check_feedback(GwCycle *g, const int fresh[2], double meas[4]) { check_feedback(g, fresh, meas); }

GW_API void gw_limit(GwCycle *g, const double in[2], double out[2]) { limit(g, in, out); }

GW_API int gw_late_policy(GwCycle *g, double late, int *why)
{
    *why = 0;
    if (late <= g->period) {
        g->late_run = 0;
        return 0;
    }
    g->late_run++;
    if (g->late_run > g->late_run_max) g->late_run_max = g->late_run;
    if (late > g->max_late) {
        *why = 1;
        trip(g, GW_OVERRUN, -1, late, g->max_late);
        return 2;
    }
    if (g->late_run > g->max_consecutive_late) {
        *why = 2; /* b < 0: the count budget (b > 0: max_late) */
        trip(g, GW_OVERRUN, -1, (double)g->late_run, -(double)g->max_consecutive_late);
        return 2;
    }
    g->late_held++;
    return 1;
}

/* ------------------------------------------------------------------ the controller */

/* one call of the controller at (t, h): the status, or GW_CALLBACK_ERROR after a failed call (a fault is tripped
   with the call's number) */
static int controller_call(GwCycle *g, double t, double h, const double meas[6], double tau[2])
{
    if (g->callback) {
        const int st = g->callback(t, h, meas, tau);
        if (st == GW_CALLBACK_ERROR) trip(g, GW_CONTROLLER_ERROR, -1, 3, t);
        return st;
    } else {
        int status = 0, st;
        if ((st = g->set_real(g->component, g->vr_meas, (unsigned long)g->n_meas, meas)) > 1) {
            trip(g, GW_CONTROLLER_ERROR, -1, 1, (double)st);
            return GW_CALLBACK_ERROR;
        }
        if ((st = g->do_step(g->component, t, h, 1)) > 1) {
            trip(g, GW_CONTROLLER_ERROR, -1, 2, (double)st);
            return GW_CALLBACK_ERROR;
        }
        if (g->get_real(g->component, g->vr_tau, 2, tau) > 1 || g->get_integer(g->component, &g->vr_status, 1, &status) > 1) {
            trip(g, GW_CONTROLLER_ERROR, -1, 6, t);
            return GW_CALLBACK_ERROR;
        }
        return status;
    }
}

/* 1 when the controller's state can be saved and restored: an FMU with fmi2Get/SetFMUstate, or a callback's */
static int has_state(const GwCycle *g)
{
    return g->callback ? g->state_cb != NULL : (g->saved && g->get_state && g->set_state);
}

/* op 0: save the controller's state, 1: restore the saved one; 0, or GW_CALLBACK_ERROR (tripped) */
static int controller_state(GwCycle *g, int op)
{
    int st;
    if (g->callback) {
        if (g->state_cb(op) != 0) {
            trip(g, GW_CONTROLLER_ERROR, -1, 3, cyc_time(g)); /* the callback's words in ccycle's errors */
            return GW_CALLBACK_ERROR;
        }
        return 0;
    }
    st = op ? g->set_state(g->component, g->saved) : g->get_state(g->component, &g->saved);
    if (st > 1) {
        trip(g, GW_CONTROLLER_ERROR, -1, 7, (double)st);
        return GW_CALLBACK_ERROR;
    }
    return 0;
}

/* The controller's step for the cycle at cyclic time tc. Its communication points are contiguous (ctrl_t), the
   cycle's are not after held cycles (late, or without feedback: the drives held the last torque through them).
   Such a gap is covered so that the step at tc begins at tc with the measurement taken at tc (the controller's
   time, its reference and its estimator's prediction stay on the plant's clock): the last step is redone over the
   time its torque was really held, from the state saved before it with the same inputs (the same torque). A
   controller whose state cannot be saved is refused in real time (ccycle.py); before the first step (nothing
   saved yet) the first step is longer by the gap (stretched). */
int controller_step(GwCycle *g, double tc, const double meas[6], double tau[2])
{
    const double gap = tc - g->ctrl_t;
    double t = g->ctrl_t, h = g->period;
    int i;
    if (tc >= g->t_ctrl_fail - 1e-12) {
        trip(g, GW_CONTROLLER_ERROR, -1, 4, tc);
        return GW_CALLBACK_ERROR;
    }
    if (gap > 0.5 * g->period) {
        double redo_tau[2];
        int st;
        if (gap > g->gap_max) g->gap_max = gap;
        if (has_state(g) && isfinite(g->ctrl_t_last)) {
            if (controller_state(g, 1) == GW_CALLBACK_ERROR) return GW_CALLBACK_ERROR;
            st = controller_call(g, g->ctrl_t_last, tc - g->ctrl_t_last, g->meas_last, redo_tau);
            if (st == GW_CALLBACK_ERROR || (st != 0 && st != 6)) return st;
            g->redone++;
            t = tc;
        } else { /* nothing saved (before the first step, or a controller without state): a longer step */
            h += gap;
            g->stretched++;
        }
    }
    if (has_state(g)) {
        if (controller_state(g, 0) == GW_CALLBACK_ERROR) return GW_CALLBACK_ERROR;
        g->ctrl_t_last = t;
        for (i = 0; i < 6; i++) g->meas_last[i] = meas[i];
    }
    g->ctrl_t = t + h;
    return controller_call(g, t, h, meas, tau);
}

/* ------------------------------------------------------------------ sending */

static void put_u16(unsigned char *p, unsigned v)
{
    p[0] = (unsigned char)(v & 0xFF);
    p[1] = (unsigned char)((v >> 8) & 0xFF);
}

/* 1 when a send failed (tripped: SEND_FAILED, what = 1 SYNC / 2 torque command) */
int send_checked(GwCycle *g, unsigned id, const unsigned char *data, int len, int what)
{
    int why = 0;
    if (send_frame(g, id, data, len, &why)) {
        trip(g, GW_SEND_FAILED, -1, what, why);
        return 1;
    }
    return 0;
}

/* the torque (payload values into pay), or the quick stop while faulted; 1 when a send failed */
int send_command(GwCycle *g, const double tau[2], double pay[2])
{
    int i;
    unsigned char d[8];
    for (i = 0; i < 2; i++) {
        GwAxis *a = &g->axis[i];
        const double motor = a->sign * tau[i] / a->gear;
        if (g->protocol == GW_CIA402) {
            double pm = g->latched ? 0.0 : nearbyint(1000.0 * motor / a->rated_torque); /* ties to even: round() */
            if (pm < -32768) pm = -32768;
            if (pm > 32767) pm = 32767;
            put_u16(d, g->latched ? 0x0002 : 0x000F);
            put_u16(d + 2, (unsigned)(uint16_t)(int16_t)pm);
            if (send_checked(g, a->cmd_id, d, 4, 2)) return 1;
            pay[i] = pm;
        } else {
            const float x = g->latched ? 0.0f : (float)motor;
            uint32_t u;
            memcpy(&u, &x, sizeof u);
            d[0] = (unsigned char)(u & 0xFF);
            d[1] = (unsigned char)((u >> 8) & 0xFF);
            d[2] = (unsigned char)((u >> 16) & 0xFF);
            d[3] = (unsigned char)((u >> 24) & 0xFF);
            if (send_checked(g, a->cmd_id, d, 4, 2)) return 1;
            if (g->latched && !g->was_faulted) { /* the latch cycle: IDLE (CAN Simple has no quick-stop ramp) */
                memset(d, 0, 4);
                d[0] = 1;
                if (send_checked(g, a->state_cmd_id, d, 4, 2)) return 1;
            }
            pay[i] = (double)x;
        }
    }
    return 0;
}
