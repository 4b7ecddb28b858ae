/* gw_internal.h - what the files of the gateway's cycle share (gw_bus.c: the frames in and out, decoding,
 * the fault record; gw_supervise.c: the feedback checks, the torque limits, the controller's step, the commands;
 * gw_cycle.c: the cycle, its checks of the descriptor table, the entry points). Not installed: the library's
 * interface is gw_cycle.h; these functions are hidden from its exported symbols. */
#ifndef GW_INTERNAL_H
#define GW_INTERNAL_H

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
#include <sys/uio.h>
#include <time.h>
#include <unistd.h>
#include "gateway/gw_cycle.h"

#define GW_HIDDEN __attribute__((visibility("hidden")))

#ifndef SCM_TIMESTAMPNS /* the control message of SO_TIMESTAMPNS (asm-generic/socket.h names it so) */
#define SCM_TIMESTAMPNS SO_TIMESTAMPNS
#endif


#define CAN_EFF_FLAG_ 0x80000000U
#define CAN_RTR_FLAG_ 0x40000000U
#define CAN_ERR_FLAG_ 0x20000000U

enum { UDP_EXT = 1, UDP_RTR = 2, UDP_ERR = 4, UDP_FD = 8 };

/* one frame as the cycle sees it */
typedef struct {
    unsigned id;
    int ext, rtr, err, len;
    unsigned char data[64];
    double t; /* received: when it arrived, on the cycle's clock (recv_frame) */
} Frame;

/* SocketCAN's struct can_frame, spelled out (no kernel header needed to build) */
typedef struct {
    uint32_t can_id;
    uint8_t len, pad, res0, len8_dlc;
    uint8_t data[8];
} CanFrame;

static inline double mono(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static inline double wall(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static inline double now(const GwCycle *g) { return g->sim ? g->sim_now : mono() - g->t0; }

/* held up `s` seconds in the cycle (an injected stall): a spin, or the simulated clock moved on */
static inline void hold_up(GwCycle *g, double s)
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
static inline double cyc_time(const GwCycle *g) { return (double)(g->k_abs - g->k0) * g->period + g->slip - g->t_origin; }

static inline void publish(long *counter, long value) { __atomic_store_n(counter, value, __ATOMIC_RELEASE); }

static inline double scaled(double raw, const GwField *d) { return raw * d->mul / d->div * d->post; }

/* gw_bus.c */
GW_HIDDEN void trip(GwCycle *g, int fault, int axis, double a, double b);
GW_HIDDEN int send_frame(GwCycle *g, unsigned id, const unsigned char *data, int len, int *why);
GW_HIDDEN int recv_frame(GwCycle *g, Frame *f);
GW_HIDDEN void wait_readable(GwCycle *g, double until);
GW_HIDDEN int sw_class(long sw);
GW_HIDDEN void dispatch(GwCycle *g, const Frame *f);
GW_HIDDEN void drain(GwCycle *g);
GW_HIDDEN int feedback_complete(const GwCycle *g);

/* gw_supervise.c */
GW_HIDDEN void check_feedback(GwCycle *g, const int fresh[2], double meas[4]);
GW_HIDDEN void limit(GwCycle *g, const double in[2], double out[2]);
GW_HIDDEN int controller_step(GwCycle *g, double tc, const double meas[6], double tau[2]);
GW_HIDDEN int send_checked(GwCycle *g, unsigned id, const unsigned char *data, int len, int what);
GW_HIDDEN int send_command(GwCycle *g, const double tau[2], double pay[2]);

#endif
