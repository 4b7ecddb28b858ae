/* gw_bus.c - the gateway cycle's frames: the frame log and the fault record, the transport (udp_loopback,
 * SocketCAN raw, or the simulated clock's hooks), decoding by the descriptor table and dispatch of what arrived.
 * No global state: everything lives in the GwCycle the caller owns. */
#include "gateway/gw_internal.h"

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
void trip(GwCycle *g, int fault, int axis, double a, double b)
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
int send_frame(GwCycle *g, unsigned id, const unsigned char *data, int len, int *why)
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

/* recvmsg of one datagram or frame into buf, the kernel's receive stamp (SO_TIMESTAMPNS, CLOCK_REALTIME) moved
   onto the cycle's clock into *t (now when the kernel gave none) */
static ssize_t recv_stamped(GwCycle *g, void *buf, size_t cap, double *t)
{
    struct iovec iov;
    struct msghdr m;
    struct cmsghdr *c;
    union {
        char buf[CMSG_SPACE(sizeof(struct timespec))];
        struct cmsghdr align;
    } ctl;
    ssize_t n;
    iov.iov_base = buf;
    iov.iov_len = cap;
    memset(&m, 0, sizeof m);
    m.msg_iov = &iov;
    m.msg_iovlen = 1;
    m.msg_control = ctl.buf;
    m.msg_controllen = sizeof ctl.buf;
    n = recvmsg(g->fd, &m, MSG_DONTWAIT);
    *t = now(g);
    if (n < 0) return n;
    for (c = CMSG_FIRSTHDR(&m); c; c = CMSG_NXTHDR(&m, c))
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof ts);
            if (ts.tv_sec > 0 && !g->sim) {
                const double stamp = (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
                const double at = stamp - wall() + mono() - g->t0; /* realtime -> monotonic -> the clock */
                if (at < *t) *t = at; /* never after its reading: a clock step cannot make it newer */
            }
        }
    return n;
}

/* 1 a frame, 0 nothing waiting; datagrams that are not frames are skipped */
int recv_frame(GwCycle *g, Frame *f)
{
    for (;;) {
        memset(f, 0, sizeof *f);
        if (g->transport == GW_HOOK) {
            unsigned id = 0;
            int len = 0;
            double t = NAN;
            if (!g->recv_hook(&id, f->data, &len, &t)) return 0;
            if (len < 0 || len > 8) continue;
            f->id = id & 0x1FFFFFFFU;
            f->len = len;
            f->t = isfinite(t) ? t : now(g);
        } else if (g->transport == GW_UDP) {
            unsigned char buf[128];
            ssize_t n = recv_stamped(g, buf, sizeof buf, &f->t);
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
            ssize_t n = recv_stamped(g, &cf, sizeof cf, &f->t);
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
void wait_readable(GwCycle *g, double until)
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

/* CiA 402 statusword -> 0 Operation Enabled, 1 Fault / Fault Reaction Active, 2 any other state (cia402.py) */
int sw_class(long sw)
{
    if ((sw & 0x6F) == 0x27) return 0;
    if ((sw & 0x4F) == 0x0F || (sw & 0x4F) == 0x08) return 1;
    return 2;
}

void dispatch(GwCycle *g, const Frame *f)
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
                    a->t_rx = g->protocol == GW_CIA402 ? g->t_sync : f->t;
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
void drain(GwCycle *g)
{
    Frame f;
    int n;
    for (n = 0; n < GW_DRAIN_MAX; n++) {
        if (!recv_frame(g, &f)) return;
        dispatch(g, &f);
    }
    g->drain_capped++;
}

int feedback_complete(const GwCycle *g)
{
    int i, j;
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++)
            if (g->axis[i].fb_len[j] > 0 && !g->axis[i].got[j]) return 0;
    return 1;
}
