/* gw_cycle.c - the gateway's real-time cycle (see gw_cycle.h): one cycle k at its absolute deadline
 *   1. sleep (clock_nanosleep, absolute) until `spin` before the deadline, then spin to it; the lateness policy
 *   2. dispatch what arrived; CiA 402: SYNC (and the gateway's heartbeat when due)
 *   3. receive the drives' feedback until it is complete or the window closes (poll() or busy poll)
 *   4. supervise: drive state, missing / non-finite / out-of-range / jumping / frozen feedback, heartbeats
 *   5. the controller's step (the FMU's fmi2DoStep through its own binary, or a callback)
 *   6. clamp + slew, zero on any fault; encode and send (quick stop while faulted)
 *   7. one row of the record, every frame in the frame log
 * The gateway's one cycle, on every clock: the wall clock (hardware, drives out of process) and the simulated
 * clock (lock-step: every wait arrives at its deadline; the drives simulated in the caller's process behind the
 * GW_HOOK transport). The faults are reported as numbers and worded by ccycle_records.py. No global state.
 * The steps live in gw_bus.c (frames, decoding, the fault record) and gw_supervise.c (checks, limits, controller,
 * commands); this file is the cycle, the checks of its descriptor table and the library's entry points. */
#include "gateway/gw_internal.h"

/* ------------------------------------------------------------------ the cycle */

static void sleep_until(GwCycle *g, double target)
{
    const double t = g->t0 + target;
    struct timespec ts;
    if (g->sim) {
        if (g->sim_now < target) g->sim_now = target;
        return;
    }
    ts.tv_sec = (time_t)t;
    ts.tv_nsec = (long)((t - (double)ts.tv_sec) * 1e9);
    if (ts.tv_nsec >= 1000000000L) {
        ts.tv_sec++;
        ts.tv_nsec -= 1000000000L;
    }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

static int stop_requested(const GwCycle *g)
{
    char buf[16];
    return g->stop_fd >= 0 && read(g->stop_fd, buf, sizeof buf) > 0;
}

static void one_cycle(GwCycle *g)
{
    const long k = g->k_abs - g->k0;
    const double target = (double)g->k_abs * g->period + g->slip;
    double t, late, c0, w0, wait = 0.0, ctrl = 0.0, meas[6], tau_ctrl[2] = {0.0, 0.0}, tau_cmd[2], pay[2];
    double *row;
    int i, hold, why, status = -1, fresh[2], failed;
    /* 1. the deadline */
    if (g->sim) sleep_until(g, target);
    if (target - now(g) > g->spin) sleep_until(g, target - g->spin);
    while (now(g) < target) {
    }
    late = now(g) - target;
    c0 = mono(); /* the cycle's cost (total, controller, wait) is the host's time on any clock */
    if (late > g->late_max) g->late_max = late;
    if (late > g->period) {
        g->late_count++;
        /* skip whole missed periods: the grid keeps its phase (1e-9: a whole number of periods late is that number) */
        g->slip += floor(late / g->period + 1e-9) * g->period;
    }
    t = cyc_time(g);
    if (t >= g->t_bus_off - 1e-12) trip(g, GW_BUS_OFF, -1, 0, 0);
    hold = gw_late_policy(g, late, &why) == 1;
    /* 2. what arrived, then SYNC and the heartbeat */
    drain(g);
    if (g->protocol == GW_CIA402) /* a TPDO that came in since belongs to the previous SYNC: stale */
        for (i = 0; i < 2; i++) g->axis[i].got[0] = g->axis[i].got[1] = 0;
    if (g->protocol == GW_CIA402) {
        g->t_sync = now(g); /* the drives sample what their TPDOs carry on this SYNC */
        if (!send_checked(g, g->sync_id, NULL, 0, 1) && now(g) >= g->next_hb) {
            const unsigned char op = 0x05;
            g->next_hb = now(g) + g->hb_period - 1e-9;
            send_checked(g, g->master_hb_id, &op, 1, 1);
        }
    }
    /* 3. the feedback, until complete or the window closes */
    w0 = mono();
    {
        const double until = target + g->feedback_window;
        Frame f;
        while (!feedback_complete(g)) { /* the window bounds it: frames that keep coming cannot hold the cycle */
            if (recv_frame(g, &f)) {
                dispatch(g, &f);
                if (now(g) >= until) break;
                continue;
            }
            if (now(g) >= until) break;
            wait_readable(g, until);
        }
    }
    wait = mono() - w0;
    /* 4. supervision */
    for (i = 0; i < 2; i++) {
        GwAxis *a = &g->axis[i];
        fresh[i] = a->got[0] && (a->fb_len[1] <= 0 || a->got[1]);
        a->fresh_state = -1;
        if (!fresh[i]) continue;
        if (g->protocol == GW_CIA402) {
            const int c = sw_class(a->sw);
            a->fresh_state = (int)a->sw;
            if (c == 1) trip(g, GW_DRIVE_FAULT, i, (double)a->sw, (double)a->errcode);
            else if (c == 2 && !g->latched) trip(g, GW_DRIVE_STATE, i, (double)a->sw, 0);
        } else {
            a->fresh_state = a->hb_state >= 0 ? (int)a->hb_state : -1;
        }
    }
    check_feedback(g, fresh, meas);
    for (i = 0; i < 2; i++) { /* each reading's age at the step's time (the deadline): the controller's inputs */
        const double age = target - g->axis[i].t_sample;
        meas[4 + i] = age < 0.0 ? 0.0 : age; /* sampled after the deadline (a late SYNC, the window): as of it */
    }
    if (g->protocol == GW_ODRIVE) /* the drive sends on its own clock: what arrives from now on is the next cycle's */
        for (i = 0; i < 2; i++) g->axis[i].got[0] = g->axis[i].got[1] = 0;
    /* 5. the controller: stepped on fresh feedback of both axes in a cycle on time; otherwise the cycle holds
       the last torque, as the drives did meanwhile (never a step on a held reading: the estimator would take it
       for a measurement), and the next step covers the gap (controller_step) */
    if (!g->latched && !hold && !(fresh[0] && fresh[1])) {
        hold = 2;
        g->fb_held++;
    }
    if (!g->latched && !hold) {
        const double s0 = mono();
        status = controller_step(g, t, meas, tau_ctrl);
        ctrl = mono() - s0;
        if (status == GW_CALLBACK_ERROR) {
            tau_ctrl[0] = tau_ctrl[1] = 0.0;
        } else if (status == 6) {
            g->waiting++; /* not started yet: zero torque, not a fault */
        } else if (status != 0) {
            trip(g, GW_CONTROLLER_ERROR, -1, 0, (double)status);
        }
        g->last_status = status;
        g->last_tau_ctrl[0] = tau_ctrl[0];
        g->last_tau_ctrl[1] = tau_ctrl[1];
    } else if (!g->latched) { /* held: the record shows the controller's last output and status */
        status = g->last_status;
        tau_ctrl[0] = g->last_tau_ctrl[0];
        tau_ctrl[1] = g->last_tau_ctrl[1];
    }
    /* 6. limit, send */
    limit(g, hold && !g->latched ? g->last_cmd : tau_ctrl, tau_cmd);
    pay[0] = pay[1] = NAN;
    failed = send_command(g, tau_cmd, pay);
    if (failed) {
        pay[0] = pay[1] = NAN;
        limit(g, tau_cmd, tau_cmd);
    } else if (g->latched) {
        pay[0] = pay[1] = 0.0;
    }
    g->was_faulted = g->latched != 0;
    g->last_cmd[0] = tau_cmd[0];
    g->last_cmd[1] = tau_cmd[1];
    /* 7. the record */
    row = g->rec + (g->rec_count % g->rec_cap) * GW_REC_COLS;
    row[GW_R_K] = (double)k;
    row[GW_R_T] = t;
    for (i = 0; i < 2; i++) {
        row[GW_R_Q1 + i] = meas[i];
        row[GW_R_DQ1 + i] = meas[2 + i];
        row[GW_R_FRESH1 + i] = fresh[i];
        row[GW_R_TAUC1 + i] = tau_ctrl[i];
        row[GW_R_TAU1 + i] = tau_cmd[i];
        row[GW_R_PAY1 + i] = pay[i];
        row[GW_R_STATE1 + i] = g->axis[i].fresh_state;
        row[GW_R_AGE1 + i] = target - g->axis[i].t_sample; /* signed: the controller gets it from 0 on */
    }
    row[GW_R_STATUS] = status;
    row[GW_R_FAULTED] = g->latched != 0;
    row[GW_R_FAULT] = g->latched;
    row[GW_R_LATE] = late;
    row[GW_R_CTRL] = ctrl;
    row[GW_R_WAIT] = wait;
    row[GW_R_HELD] = hold;
    row[GW_R_TOTAL] = mono() - c0;
    publish(&g->rec_count, g->rec_count + 1);
    g->cycles++;
    g->k_abs++;
    if (t >= g->t_stall - 1e-12) { /* injected: held up once, the next deadlines pass meanwhile */
        g->t_stall = 1e300;
        hold_up(g, g->stall_s);
    }
}

/* one sentence into g->error; -1 */
static int refuse(GwCycle *g, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    (void)vsnprintf(g->error, sizeof g->error, fmt, ap);
    va_end(ap);
    return -1;
}

static int field_size(int type)
{
    switch (type) {
    case GW_F_I8: case GW_F_U8: return 1;
    case GW_F_I16: case GW_F_U16: return 2;
    case GW_F_I32: case GW_F_U32: case GW_F_F32: return 4;
    default: return 0;
    }
}

/* a field of axis i read from frame `frame`: a known type, inside the frame's length, a finite scale */
static int check_field(GwCycle *g, int i, const char *name, const GwField *d, int frame)
{
    const int len = g->axis[i].fb_len[frame];
    if (!field_size(d->type))
        return refuse(g, "gw_run: axis[%d].%s.type = %d is not a field type of gw_cycle.h", i, name, d->type);
    if (d->offset < 0 || d->offset + field_size(d->type) > len)
        return refuse(g, "gw_run: axis[%d].%s.offset = %d does not fit its %d bytes in frame %d of %d bytes", i,
                      name, d->offset, field_size(d->type), frame, len);
    if (!isfinite(d->mul) || !isfinite(d->post) || !isfinite(d->div) || d->div == 0)
        return refuse(g, "gw_run: axis[%d].%s scale (mul %g, div %g, post %g) must be finite with div != 0", i, name,
                      d->mul, d->div, d->post);
    return 0;
}

GW_API int gw_validate(GwCycle *g)
{
    int i, j;
    if (!g) return -1;
    g->error[0] = '\0';
    if (!(g->period > 0) || !isfinite(g->period)) return refuse(g, "gw_run: period = %g s must be > 0", g->period);
    if (!(g->spin >= 0) || !(g->feedback_window >= 0))
        return refuse(g, "gw_run: spin = %g s and feedback_window = %g s must be >= 0", g->spin, g->feedback_window);
    if (!(g->max_late > 0)) return refuse(g, "gw_run: max_late = %g s must be > 0", g->max_late);
    if (g->max_consecutive_late < 0)
        return refuse(g, "gw_run: max_consecutive_late = %d must be >= 0", g->max_consecutive_late);
    if (g->feedback_timeout_cycles < 1 || g->frozen_cycles < 1)
        return refuse(g, "gw_run: feedback_timeout_cycles = %d and frozen_cycles = %d must be >= 1",
                      g->feedback_timeout_cycles, g->frozen_cycles);
    if (!g->rec || g->rec_cap < 1) return refuse(g, "gw_run: rec_cap = %ld (the cycle record) must be >= 1", g->rec_cap);
    if (!g->faults || g->fault_cap < 1) return refuse(g, "gw_run: fault_cap = %ld must be >= 1", g->fault_cap);
    if (g->frames && g->frame_cap < 1) return refuse(g, "gw_run: frame_cap = %ld must be >= 1", g->frame_cap);
    if (g->log && (!g->log->entries || g->log->cap < 1))
        return refuse(g, "gw_run: log.cap = %ld (the FMU's message ring) must be >= 1", g->log->cap);
    if (g->transport != GW_UDP && g->transport != GW_SOCKETCAN && g->transport != GW_HOOK)
        return refuse(g, "gw_run: transport = %d must be %d (udp_loopback), %d (socketcan) or %d (hooks)",
                      g->transport, GW_UDP, GW_SOCKETCAN, GW_HOOK);
    if (g->transport == GW_HOOK && (!g->send_hook || !g->recv_hook))
        return refuse(g, "gw_run: transport %d without its send_hook and recv_hook", GW_HOOK);
    if (g->transport != GW_HOOK && g->fd < 0) return refuse(g, "gw_run: fd = %d: no socket", g->fd);
    if (g->sim != 0 && g->sim != 1) return refuse(g, "gw_run: sim = %d must be 0 or 1", g->sim);
    if (g->sim && !isfinite(g->sim_now)) return refuse(g, "gw_run: sim_now = %g must be finite", g->sim_now);
    if (g->n_peers < 0 || g->n_peers > 8) return refuse(g, "gw_run: n_peers = %d must be within 0..8", g->n_peers);
    if (g->protocol != GW_CIA402 && g->protocol != GW_ODRIVE)
        return refuse(g, "gw_run: protocol = %d must be %d (CiA 402) or %d (ODrive)", g->protocol, GW_CIA402,
                      GW_ODRIVE);
    if (g->callback == NULL && (!g->component || !g->do_step || !g->set_real || !g->get_real || !g->get_integer))
        return refuse(g, "gw_run: no controller (neither a callback nor an FMU instance with its fmi2 functions)");
    if (g->callback == NULL && g->n_meas != 4 && g->n_meas != 6)
        return refuse(g, "gw_run: n_meas = %d must be 4 (the joints) or 6 (and their ages)", g->n_meas);
    if (!g->callback && (g->saved || g->get_state || g->set_state) && !(g->saved && g->get_state && g->set_state))
        return refuse(g, "gw_run: the FMU state needs saved, get_state and set_state together");
    if (g->latched < 0 || g->latched >= GW_N_FAULTS)
        return refuse(g, "gw_run: latched = %d is not a fault code", g->latched);
    for (i = 0; i < 2; i++) {
        const GwAxis *a = &g->axis[i];
        if (a->own_step < 1) return refuse(g, "gw_run: axis[%d].own_step = %u must be >= 1", i, a->own_step);
        if (a->own_lo > a->own_hi)
            return refuse(g, "gw_run: axis[%d].own_lo = 0x%X must be <= own_hi = 0x%X", i, a->own_lo, a->own_hi);
        for (j = 0; j < 2; j++)
            if (a->fb_len[j] < 0 || a->fb_len[j] > 8)
                return refuse(g, "gw_run: axis[%d].fb_len[%d] = %d must be within 0..8", i, j, a->fb_len[j]);
        if (a->fb_len[0] < 1) return refuse(g, "gw_run: axis[%d].fb_len[0] = %d: no feedback frame", i, a->fb_len[0]);
        if (a->vel_frame != 0 && a->vel_frame != 1)
            return refuse(g, "gw_run: axis[%d].vel_frame = %d must be 0 or 1", i, a->vel_frame);
        if (a->fb_len[a->vel_frame] < 1)
            return refuse(g, "gw_run: axis[%d].vel_frame = %d names a frame of length 0", i, a->vel_frame);
        if (check_field(g, i, "pos", &a->pos, 0) || check_field(g, i, "vel", &a->vel, a->vel_frame)) return -1;
        if (g->protocol == GW_CIA402
            && (check_field(g, i, "status", &a->status, 0) || check_field(g, i, "err", &a->err, a->vel_frame)))
            return -1;
        if (a->sign != 1.0 && a->sign != -1.0) return refuse(g, "gw_run: axis[%d].sign = %g must be +1 or -1", i, a->sign);
        if (!(a->gear > 0) || !isfinite(a->gear)) return refuse(g, "gw_run: axis[%d].gear = %g must be > 0", i, a->gear);
        if (!isfinite(a->offset)) return refuse(g, "gw_run: axis[%d].offset = %g must be finite", i, a->offset);
        if (!(a->q_min < a->q_max))
            return refuse(g, "gw_run: axis[%d].q_min = %g must be < q_max = %g", i, a->q_min, a->q_max);
        if (!(a->tau_max > 0) || !(a->tau_rate_max > 0))
            return refuse(g, "gw_run: axis[%d].tau_max = %g and tau_rate_max = %g must be > 0", i, a->tau_max,
                          a->tau_rate_max);
        if (a->torque_permille && !(a->rated_torque > 0))
            return refuse(g, "gw_run: axis[%d].rated_torque = %g must be > 0", i, a->rated_torque);
        if (!(a->count_rad > 0)) return refuse(g, "gw_run: axis[%d].count_rad = %g must be > 0", i, a->count_rad);
        if (a->cmd_len != 4) return refuse(g, "gw_run: axis[%d].cmd_len = %d must be 4", i, a->cmd_len);
    }
    return 0;
}

GW_API int gw_run(GwCycle *g)
{
    long n;
    if (!g || gw_validate(g) != 0) return -1;
    if (g->transport != GW_HOOK) { /* the kernel stamps each frame's arrival (recv_frame: the readings' time) */
        const int on = 1;
        (void)setsockopt(g->fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on);
    }
    if (g->log) g->log->in_cycle = 1;
    for (n = 0; n < g->n_cycles; n++) {
        one_cycle(g);
        if (stop_requested(g)) break;
    }
    if (g->log) g->log->in_cycle = 0;
    return 0;
}

GW_API const char *gw_fault_name(int code)
{
#define GW_FAULT_NAME_(c, name) name,
    static const char *const names[] = {"", GW_FAULT_TABLE(GW_FAULT_NAME_)};
#undef GW_FAULT_NAME_
    return code >= 1 && code < GW_N_FAULTS ? names[code] : NULL;
}

GW_API void gw_fmu_log(void *env, const char *instance, int status, const char *category, const char *message, ...)
{
    GwLog *log = (GwLog *)env;
    char text[GW_LOG_TEXT];
    va_list ap;
    (void)instance;
    if (!log || !message) return;
    va_start(ap, message);
    (void)vsnprintf(text, sizeof text, message, ap); /* the FMI 2 logger's message is a printf format */
    va_end(ap);
    if (log->in_cycle) {
        GwLogEntry *e;
        if (!log->entries || log->cap < 1) return;
        e = &log->entries[log->count % log->cap];
        e->status = status;
        (void)snprintf(e->category, sizeof e->category, "%s", category ? category : "");
        (void)snprintf(e->text, sizeof e->text, "%s", text);
        publish(&log->count, log->count + 1);
    } else if (log->forward) {
        log->forward(log->forward_env, status, category ? category : "", text);
    }
}

/* the ABI, field by field (gw_layout) */
typedef struct {
    const char *structure, *field;
    long offset, size;
} GwLayout;
#define GW_F_(S, m) {#S, #m, (long)offsetof(S, m), (long)sizeof(((S *)0)->m)}
#define GW_S_(S) {#S, NULL, 0, (long)sizeof(S)}
static const GwLayout GW_LAYOUT[] = {
    GW_S_(GwField), GW_F_(GwField, offset), GW_F_(GwField, type), GW_F_(GwField, mul), GW_F_(GwField, div),
    GW_F_(GwField, post),
    GW_S_(GwAxis), GW_F_(GwAxis, fb_id), GW_F_(GwAxis, fb_len), GW_F_(GwAxis, hb_id), GW_F_(GwAxis, emcy_id),
    GW_F_(GwAxis, cmd_id), GW_F_(GwAxis, state_cmd_id), GW_F_(GwAxis, hb_len), GW_F_(GwAxis, emcy_len),
    GW_F_(GwAxis, cmd_len), GW_F_(GwAxis, own_lo), GW_F_(GwAxis, own_hi), GW_F_(GwAxis, own_step),
    GW_F_(GwAxis, extra_id), GW_F_(GwAxis, extra_len), GW_F_(GwAxis, pos), GW_F_(GwAxis, vel),
    GW_F_(GwAxis, status), GW_F_(GwAxis, err), GW_F_(GwAxis, vel_frame), GW_F_(GwAxis, sign), GW_F_(GwAxis, gear),
    GW_F_(GwAxis, offset), GW_F_(GwAxis, q_min), GW_F_(GwAxis, q_max), GW_F_(GwAxis, tau_max),
    GW_F_(GwAxis, tau_rate_max), GW_F_(GwAxis, rated_torque), GW_F_(GwAxis, count_rad),
    GW_F_(GwAxis, torque_permille), GW_F_(GwAxis, missed), GW_F_(GwAxis, same), GW_F_(GwAxis, last_raw),
    GW_F_(GwAxis, last_q), GW_F_(GwAxis, q), GW_F_(GwAxis, dq), GW_F_(GwAxis, tau), GW_F_(GwAxis, last_heartbeat),
    GW_F_(GwAxis, implied), GW_F_(GwAxis, last_q_t), GW_F_(GwAxis, has_last_raw), GW_F_(GwAxis, has_last_q),
    GW_F_(GwAxis, got), GW_F_(GwAxis, fresh_state), GW_F_(GwAxis, raw_pos), GW_F_(GwAxis, raw_vel),
    GW_F_(GwAxis, sw), GW_F_(GwAxis, errcode), GW_F_(GwAxis, hb_state), GW_F_(GwAxis, hb_error),
    GW_F_(GwAxis, t_rx), GW_F_(GwAxis, t_sample),
    GW_S_(GwFrame), GW_F_(GwFrame, t), GW_F_(GwFrame, id), GW_F_(GwFrame, dlc), GW_F_(GwFrame, rx),
    GW_F_(GwFrame, pad), GW_F_(GwFrame, data),
    GW_S_(GwFaultEvent), GW_F_(GwFaultEvent, cycle), GW_F_(GwFaultEvent, t), GW_F_(GwFaultEvent, fault),
    GW_F_(GwFaultEvent, axis), GW_F_(GwFaultEvent, a), GW_F_(GwFaultEvent, b),
    GW_S_(GwLogEntry), GW_F_(GwLogEntry, status), GW_F_(GwLogEntry, category), GW_F_(GwLogEntry, text),
    GW_S_(GwLog), GW_F_(GwLog, in_cycle), GW_F_(GwLog, forward), GW_F_(GwLog, forward_env), GW_F_(GwLog, entries),
    GW_F_(GwLog, cap), GW_F_(GwLog, count),
    GW_S_(GwCycle), GW_F_(GwCycle, transport), GW_F_(GwCycle, fd), GW_F_(GwCycle, n_peers),
    GW_F_(GwCycle, peer_port), GW_F_(GwCycle, busy_poll), GW_F_(GwCycle, send_hook), GW_F_(GwCycle, recv_hook),
    GW_F_(GwCycle, protocol), GW_F_(GwCycle, sync_id),
    GW_F_(GwCycle, master_hb_id), GW_F_(GwCycle, hb_period), GW_F_(GwCycle, next_hb), GW_F_(GwCycle, axis),
    GW_F_(GwCycle, t0), GW_F_(GwCycle, period), GW_F_(GwCycle, spin), GW_F_(GwCycle, feedback_window),
    GW_F_(GwCycle, slip), GW_F_(GwCycle, k_abs), GW_F_(GwCycle, k0), GW_F_(GwCycle, n_cycles), GW_F_(GwCycle, sim),
    GW_F_(GwCycle, sim_now),
    GW_F_(GwCycle, max_late), GW_F_(GwCycle, max_consecutive_late), GW_F_(GwCycle, feedback_timeout_cycles),
    GW_F_(GwCycle, frozen_cycles), GW_F_(GwCycle, heartbeat_timeout), GW_F_(GwCycle, max_joint_speed),
    GW_F_(GwCycle, component), GW_F_(GwCycle, do_step), GW_F_(GwCycle, set_real), GW_F_(GwCycle, get_real),
    GW_F_(GwCycle, get_integer), GW_F_(GwCycle, vr_meas), GW_F_(GwCycle, vr_tau), GW_F_(GwCycle, vr_status),
    GW_F_(GwCycle, n_meas),
    GW_F_(GwCycle, callback), GW_F_(GwCycle, state_cb), GW_F_(GwCycle, log), GW_F_(GwCycle, get_state),
    GW_F_(GwCycle, set_state), GW_F_(GwCycle, saved), GW_F_(GwCycle, ctrl_t), GW_F_(GwCycle, ctrl_t_last),
    GW_F_(GwCycle, meas_last), GW_F_(GwCycle, t_origin), GW_F_(GwCycle, redone), GW_F_(GwCycle, stretched),
    GW_F_(GwCycle, fb_held), GW_F_(GwCycle, gap_max), GW_F_(GwCycle, last_status), GW_F_(GwCycle, last_tau_ctrl),
    GW_F_(GwCycle, t_send_fail), GW_F_(GwCycle, t_bus_off), GW_F_(GwCycle, t_ctrl_fail), GW_F_(GwCycle, t_stall),
    GW_F_(GwCycle, stall_s), GW_F_(GwCycle, rec), GW_F_(GwCycle, rec_cap), GW_F_(GwCycle, rec_count),
    GW_F_(GwCycle, frames), GW_F_(GwCycle, frame_cap), GW_F_(GwCycle, frame_count), GW_F_(GwCycle, faults),
    GW_F_(GwCycle, fault_cap), GW_F_(GwCycle, fault_count), GW_F_(GwCycle, latched), GW_F_(GwCycle, was_faulted),
    GW_F_(GwCycle, late_run), GW_F_(GwCycle, late_run_max), GW_F_(GwCycle, stop_fd), GW_F_(GwCycle, latched_cycle),
    GW_F_(GwCycle, late_held), GW_F_(GwCycle, late_count), GW_F_(GwCycle, dropped_feedback),
    GW_F_(GwCycle, malformed), GW_F_(GwCycle, unknown), GW_F_(GwCycle, emcy_frames), GW_F_(GwCycle, waiting),
    GW_F_(GwCycle, tx_errors), GW_F_(GwCycle, cycles), GW_F_(GwCycle, late_max), GW_F_(GwCycle, last_cmd),
    GW_F_(GwCycle, drain_capped), GW_F_(GwCycle, t_sync), GW_F_(GwCycle, error),
};
#undef GW_F_
#undef GW_S_

GW_API int gw_layout(int i, const char **structure, const char **field, long *offset, long *size)
{
    if (i < 0 || i >= (int)(sizeof GW_LAYOUT / sizeof GW_LAYOUT[0])) return 0;
    *structure = GW_LAYOUT[i].structure;
    *field = GW_LAYOUT[i].field;
    *offset = GW_LAYOUT[i].offset;
    *size = GW_LAYOUT[i].size;
    return 1;
}

/* The host alone: the cycle's clock (sleep to `spin` before each deadline, spin to it, skip whole missed
   periods) with no bus and no work, for `seconds`; the lateness of every cycle into late[k % cap]. What this
   sees late, no cycle on this host can be on time for: the baseline of `fivebar bench`. */
GW_API long gw_probe(double seconds, double period, double spin, double *late, long cap)
{
    GwCycle g;
    long k = 0, n = 0;
    double end;
    if (!(period > 0) || !late || cap < 1) return -1;
    memset(&g, 0, sizeof g);
    g.t0 = mono();
    end = seconds;
    while ((double)k * period + g.slip < end) {
        const double target = (double)k * period + g.slip;
        double l;
        if (target - now(&g) > spin) sleep_until(&g, target - spin);
        while (now(&g) < target) {
        }
        l = now(&g) - target;
        late[n % cap] = l;
        n++;
        if (l > period) g.slip += floor(l / period) * period;
        k++;
    }
    return n;
}
