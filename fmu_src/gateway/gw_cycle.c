/* gw_cycle.c - the gateway's real-time cycle (see gw_cycle.h): one cycle k at its absolute deadline
 *   1. sleep (clock_nanosleep, absolute) until `spin` before the deadline, then spin to it; the lateness policy
 *   2. dispatch what arrived; CiA 402: SYNC (and the gateway's heartbeat when due)
 *   3. receive the drives' feedback until it is complete or the window closes (poll() or busy poll)
 *   4. supervise: drive state, missing / non-finite / out-of-range / jumping / frozen feedback, heartbeats
 *   5. the controller's step (the FMU's fmi2DoStep through its own binary, or a callback)
 *   6. clamp + slew, zero on any fault; encode and send (quick stop while faulted)
 *   7. one row of the record, every frame in the frame log
 * The same checks, in the same order, as the Python lock-step cycle (controller/gateway/loop.py,
 * supervisor.py, drives.py): the faults are reported as numbers and worded by ccycle.py. No global state. */
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <arpa/inet.h>
#include <stdint.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "gateway/gw_cycle.h"

#define CAN_EFF_FLAG_ 0x80000000U
#define CAN_RTR_FLAG_ 0x40000000U
#define CAN_ERR_FLAG_ 0x20000000U

enum { UDP_EXT = 1, UDP_RTR = 2, UDP_ERR = 4, UDP_FD = 8 };

/* one frame as the cycle sees it */
typedef struct {
    unsigned id;
    int ext, rtr, err, len;
    unsigned char data[64];
} Frame;

/* SocketCAN's struct can_frame, spelled out (no kernel header needed to build) */
typedef struct {
    uint32_t can_id;
    uint8_t len, pad, res0, len8_dlc;
    uint8_t data[8];
} CanFrame;

static double mono(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double wall(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double now(const GwCycle *g) { return g->sim ? g->sim_now : mono() - g->t0; }

/* held up `s` seconds in the cycle (an injected stall): a spin, or the simulated clock moved on */
static void hold_up(GwCycle *g, double s)
{
    const double until = now(g) + s;
    if (g->sim) {
        g->sim_now = until;
        return;
    }
    while (now(g) < until) {
    }
}

/* the cyclic time of the current cycle: its deadline on the cyclic phase's clock (whole missed periods included:
   the plant and the reference went on meanwhile) */
static double cyc_time(const GwCycle *g) { return (double)(g->k_abs - g->k0) * g->period + g->slip - g->t_origin; }

static void publish(long *counter, long value) { __atomic_store_n(counter, value, __ATOMIC_RELEASE); }

/* ------------------------------------------------------------------ log and faults */

static void log_frame(GwCycle *g, const Frame *f, int rx)
{
    GwFrame *r;
    int n = f->len > 8 ? 8 : f->len;
    if (!g->frames || g->frame_cap <= 0) return;
    r = &g->frames[g->frame_count % g->frame_cap];
    r->t = g->sim ? g->sim_now : wall(); /* the simulated clock's frames on its time (GatewayBus's in Python) */
    r->id = f->id | (f->ext ? CAN_EFF_FLAG_ : 0) | (f->rtr ? CAN_RTR_FLAG_ : 0);
    r->dlc = (unsigned char)f->len;
    r->rx = (unsigned char)rx;
    memset(r->data, 0, sizeof r->data);
    if (!f->rtr) memcpy(r->data, f->data, (size_t)n);
    publish(&g->frame_count, g->frame_count + 1);
}

/* Record a fault and latch it; the same fault on the same axis is recorded once per latch (supervisor.trip). */
static void trip(GwCycle *g, int fault, int axis, double a, double b)
{
    long i, first = g->fault_count > g->fault_cap ? g->fault_count - g->fault_cap : 0;
    int seen = 0;
    if (g->latched)
        for (i = first; i < g->fault_count; i++) {
            const GwFaultEvent *e = &g->faults[i % g->fault_cap];
            if (e->cycle >= g->latched_cycle && e->fault == fault && e->axis == axis) seen = 1;
        }
    if (!seen && g->faults && g->fault_cap > 0) {
        GwFaultEvent *e = &g->faults[g->fault_count % g->fault_cap];
        e->cycle = g->k_abs - g->k0;
        e->t = cyc_time(g);
        e->fault = fault;
        e->axis = axis;
        e->a = a;
        e->b = b;
        publish(&g->fault_count, g->fault_count + 1);
    }
    if (!g->latched) {
        g->latched = fault;
        g->latched_cycle = g->k_abs - g->k0;
    }
}

/* ------------------------------------------------------------------ transport */

/* 0 sent (or dropped as a full socket drops it), 1 failed (the reason in *why: 1 injected, 2 bus-off, 3 OS) */
static int send_frame(GwCycle *g, unsigned id, const unsigned char *data, int len, int *why)
{
    const double t = cyc_time(g);
    Frame f;
    int p;
    if (t >= g->t_bus_off - 1e-12) {
        *why = 2;
        return 1;
    }
    if (t >= g->t_send_fail - 1e-12) {
        *why = 1;
        return 1;
    }
    memset(&f, 0, sizeof f);
    f.id = id;
    f.len = len;
    if (len) memcpy(f.data, data, (size_t)len);
    if (g->transport == GW_HOOK) {
        if (g->send_hook(id, data, len) != 0) {
            *why = 3;
            return 1;
        }
    } else if (g->transport == GW_UDP) {
        unsigned char buf[6 + 8];
        buf[0] = (unsigned char)(id & 0xFF);
        buf[1] = (unsigned char)((id >> 8) & 0xFF);
        buf[2] = (unsigned char)((id >> 16) & 0xFF);
        buf[3] = (unsigned char)((id >> 24) & 0xFF);
        buf[4] = 0; /* standard id, data frame */
        buf[5] = (unsigned char)len;
        if (len) memcpy(buf + 6, data, (size_t)len);
        for (p = 0; p < g->n_peers; p++) {
            struct sockaddr_in to;
            memset(&to, 0, sizeof to);
            to.sin_family = AF_INET;
            to.sin_port = htons(g->peer_port[p]);
            to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
            if (sendto(g->fd, buf, (size_t)(6 + len), MSG_DONTWAIT, (const struct sockaddr *)&to, sizeof to) < 0) {
                if (errno == ECONNREFUSED || errno == ENOBUFS || errno == EAGAIN || errno == EWOULDBLOCK) {
                    g->tx_errors++;
                } else {
                    *why = 3;
                    return 1;
                }
            }
        }
    } else {
        CanFrame cf;
        memset(&cf, 0, sizeof cf);
        cf.can_id = id;
        cf.len = (uint8_t)len;
        if (len) memcpy(cf.data, data, (size_t)len);
        if (write(g->fd, &cf, sizeof cf) != (ssize_t)sizeof cf) {
            if (errno == ENOBUFS || errno == EAGAIN || errno == EWOULDBLOCK) {
                g->tx_errors++;
            } else {
                *why = 3;
                return 1;
            }
        }
    }
    log_frame(g, &f, 0);
    return 0;
}

/* 1 a frame, 0 nothing waiting; datagrams that are not frames are skipped */
static int recv_frame(GwCycle *g, Frame *f)
{
    for (;;) {
        memset(f, 0, sizeof *f);
        if (g->transport == GW_HOOK) {
            unsigned id = 0;
            int len = 0;
            if (!g->recv_hook(&id, f->data, &len)) return 0;
            if (len < 0 || len > 8) continue;
            f->id = id & 0x1FFFFFFFU;
            f->len = len;
        } else if (g->transport == GW_UDP) {
            unsigned char buf[128];
            ssize_t n = recv(g->fd, buf, sizeof buf, MSG_DONTWAIT);
            unsigned flags;
            if (n < 0) return 0;
            if (n < 6) continue;
            f->id = (unsigned)buf[0] | ((unsigned)buf[1] << 8) | ((unsigned)buf[2] << 16) | ((unsigned)buf[3] << 24);
            flags = buf[4];
            f->len = (int)(n - 6);
            if (f->len > 64 || (!(flags & UDP_FD) && f->len > 8) || f->id > 0x1FFFFFFFU) continue;
            f->ext = (flags & UDP_EXT) != 0;
            f->rtr = (flags & UDP_RTR) != 0;
            f->err = (flags & UDP_ERR) != 0;
            if (f->rtr) f->len = buf[5];
            else memcpy(f->data, buf + 6, (size_t)f->len);
        } else {
            CanFrame cf;
            ssize_t n = recv(g->fd, &cf, sizeof cf, MSG_DONTWAIT);
            if (n < 0) return 0;
            if (n != (ssize_t)sizeof cf) continue;
            f->ext = (cf.can_id & CAN_EFF_FLAG_) != 0;
            f->rtr = (cf.can_id & CAN_RTR_FLAG_) != 0;
            f->err = (cf.can_id & CAN_ERR_FLAG_) != 0;
            f->id = cf.can_id & (f->ext ? 0x1FFFFFFFU : 0x7FFU);
            f->len = cf.len > 8 ? 8 : cf.len;
            if (!f->rtr) memcpy(f->data, cf.data, (size_t)f->len);
        }
        log_frame(g, f, 1);
        return 1;
    }
}

/* wait until the socket is readable or `until` (clock scale) passes; busy poll: return at once */
static void wait_readable(GwCycle *g, double until)
{
    fd_set rd;
    struct timeval tv;
    double dt = until - now(g);
    if (g->sim) { /* what the hook had, it gave: nothing more comes before the window closes */
        if (dt > 0) g->sim_now = until;
        return;
    }
    if (g->busy_poll || dt <= 0 || g->fd >= FD_SETSIZE) return; /* beyond select's set: poll instead */
    FD_ZERO(&rd);
    FD_SET(g->fd, &rd);
    tv.tv_sec = (time_t)dt;
    tv.tv_usec = (suseconds_t)((dt - (double)tv.tv_sec) * 1e6);
    (void)select(g->fd + 1, &rd, NULL, NULL, &tv);
}

/* ------------------------------------------------------------------ decoding */

static double field(const Frame *f, const GwField *d)
{
    const unsigned char *p = f->data + d->offset;
    uint32_t u;
    float x;
    double raw;
    switch (d->type) {
    case GW_F_I8: raw = (double)(int8_t)p[0]; break;
    case GW_F_U8: raw = (double)p[0]; break;
    case GW_F_I16: raw = (double)(int16_t)(uint16_t)(p[0] | (p[1] << 8)); break;
    case GW_F_U16: raw = (double)(uint16_t)(p[0] | (p[1] << 8)); break;
    case GW_F_I32:
        u = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
        raw = (double)(int32_t)u;
        break;
    case GW_F_U32:
        u = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
        raw = (double)u;
        break;
    default:
        u = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
        memcpy(&x, &u, sizeof x);
        raw = (double)x;
        break;
    }
    return raw;
}

static double scaled(double raw, const GwField *d) { return raw * d->mul / d->div * d->post; }

/* CiA 402 statusword -> 0 Operation Enabled, 1 Fault / Fault Reaction Active, 2 any other state (cia402.py) */
static int sw_class(long sw)
{
    if ((sw & 0x6F) == 0x27) return 0;
    if ((sw & 0x4F) == 0x0F || (sw & 0x4F) == 0x08) return 1;
    return 2;
}

static void dispatch(GwCycle *g, const Frame *f)
{
    int i, j;
    if (f->err || f->rtr) return;
    if (g->protocol == GW_ODRIVE && f->ext) return;
    for (i = 0; i < 2; i++) {
        GwAxis *a = &g->axis[i];
        int known = 0;
        if (f->id < a->own_lo || f->id > a->own_hi || (f->id - a->own_lo) % a->own_step) continue;
        for (j = 0; j < 2; j++)
            if (a->fb_len[j] > 0 && f->id == a->fb_id[j]) {
                if (f->len != a->fb_len[j]) {
                    g->malformed++;
                    return;
                }
                if (j == 0) {
                    a->raw_pos = field(f, &a->pos);
                    if (g->protocol == GW_CIA402) a->sw = (long)field(f, &a->status);
                }
                if (j == a->vel_frame) {
                    a->raw_vel = field(f, &a->vel);
                    if (g->protocol == GW_CIA402) a->errcode = (long)field(f, &a->err);
                }
                a->got[j] = 1;
                return;
            }
        if (f->id == a->hb_id) {
            if (f->len != a->hb_len) {
                g->malformed++;
                return;
            }
            if (g->protocol == GW_CIA402) {
                const int state = f->data[0] & 0x7F;
                if (state == 0) { /* boot-up: the drive restarted and lost its configuration */
                    trip(g, GW_DRIVE_REBOOT, i, 0, 0);
                    return;
                }
                a->last_heartbeat = now(g);
                if (state != 5) trip(g, GW_DRIVE_STATE, i, (double)state, 1); /* b = 1: the NMT state */
            } else {
                Frame h = *f;
                const GwField ferr = {0, GW_F_U32, 1, 1, 1}, fst = {4, GW_F_U8, 1, 1, 1};
                a->hb_error = (long)field(&h, &ferr);
                a->hb_state = (long)field(&h, &fst);
                a->last_heartbeat = now(g);
                if (a->hb_error) trip(g, GW_DRIVE_FAULT, i, (double)a->hb_error, 0);
                else if (a->hb_state != 8 && !g->latched) trip(g, GW_DRIVE_STATE, i, (double)a->hb_state, 0);
            }
            return;
        }
        if (a->emcy_len > 0 && f->id == a->emcy_id) {
            if (f->len != a->emcy_len) {
                g->malformed++;
                return;
            }
            g->emcy_frames++;
            {
                const long code = f->data[0] | (f->data[1] << 8);
                if (code != 0) trip(g, GW_EMCY, i, (double)code, (double)f->data[2]);
            }
            return;
        }
        for (j = 0; j < 4; j++)
            if (a->extra_len[j] > 0 && f->id == a->extra_id[j]) known = a->extra_len[j];
        if (!known) g->unknown++;
        else if (f->len != known) g->malformed++;
        return;
    }
}

/* what arrived, at most GW_DRAIN_MAX frames (the rest waits for the next cycle: counted) */
static void drain(GwCycle *g)
{
    Frame f;
    int n;
    for (n = 0; n < GW_DRAIN_MAX; n++) {
        if (!recv_frame(g, &f)) return;
        dispatch(g, &f);
    }
    g->drain_capped++;
}

static int feedback_complete(const GwCycle *g)
{
    int i, j;
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++)
            if (g->axis[i].fb_len[j] > 0 && !g->axis[i].got[j]) return 0;
    return 1;
}

/* ------------------------------------------------------------------ supervision */

/* the feedback checks of supervisor.check_feedback; meas receives q1 q2 dq1 dq2 (held where not fresh) */
static void check_feedback(GwCycle *g, const int fresh[2], double meas[4])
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

/* supervisor.limit: zero when faulted, else clamp and slew */
static void limit(GwCycle *g, const double in[2], double out[2])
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
static int controller_call(GwCycle *g, double t, double h, const double meas[4], double tau[2])
{
    if (g->callback) {
        const int st = g->callback(t, h, meas, tau);
        if (st == GW_CALLBACK_ERROR) trip(g, GW_CONTROLLER_ERROR, -1, 3, t);
        return st;
    } else {
        int status = 0, st;
        if ((st = g->set_real(g->component, g->vr_meas, 4, meas)) > 1) {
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
static int controller_step(GwCycle *g, double tc, const double meas[4], double tau[2])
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
        for (i = 0; i < 4; i++) g->meas_last[i] = meas[i];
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
static int send_checked(GwCycle *g, unsigned id, const unsigned char *data, int len, int what)
{
    int why = 0;
    if (send_frame(g, id, data, len, &why)) {
        trip(g, GW_SEND_FAILED, -1, what, why);
        return 1;
    }
    return 0;
}

/* the torque (payload values into pay), or the quick stop while faulted; 1 when a send failed */
static int send_command(GwCycle *g, const double tau[2], double pay[2])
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
    double t, late, c0, w0, wait = 0.0, ctrl = 0.0, meas[4], tau_ctrl[2] = {0.0, 0.0}, tau_cmd[2], pay[2];
    double *row;
    int i, hold, why, status = -1, fresh[2], failed;
    /* 1. the deadline */
    if (g->sim) sleep_until(g, target);
    if (target - now(g) > g->spin) sleep_until(g, target - g->spin);
    while (now(g) < target) {
    }
    late = now(g) - target;
    c0 = now(g);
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
        if (!send_checked(g, g->sync_id, NULL, 0, 1) && now(g) >= g->next_hb) {
            const unsigned char op = 0x05;
            g->next_hb = now(g) + g->hb_period - 1e-9;
            send_checked(g, g->master_hb_id, &op, 1, 1);
        }
    }
    /* 3. the feedback, until complete or the window closes */
    w0 = now(g);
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
    wait = now(g) - w0;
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
        const double s0 = now(g);
        status = controller_step(g, t, meas, tau_ctrl);
        ctrl = now(g) - s0;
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
    }
    row[GW_R_STATUS] = status;
    row[GW_R_FAULTED] = g->latched != 0;
    row[GW_R_FAULT] = g->latched;
    row[GW_R_LATE] = late;
    row[GW_R_CTRL] = ctrl;
    row[GW_R_WAIT] = wait;
    row[GW_R_HELD] = hold;
    row[GW_R_TOTAL] = now(g) - c0;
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
    GW_F_(GwCycle, drain_capped), GW_F_(GwCycle, error),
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
