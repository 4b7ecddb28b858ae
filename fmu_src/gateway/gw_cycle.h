/* gw_cycle.h - the gateway's real-time cycle in C (libfivebar_gwcycle), mirrored by controller/gateway/ccycle.py.
 *
 * Python keeps the configuration, the SDO/NMT start-up, the enable sequence and the safe stop; it computes
 * the frame descriptor table (COB-IDs, byte offsets, scales, signs: from the configuration and the EDS) and
 * hands this library the bus's socket and the controller FMU's instance. gw_run executes the cyclic phase:
 * absolute deadlines with a final spin, SYNC and the gateway's heartbeat, the drives' feedback received with a
 * deadline, decoded by descriptor and supervised, the controller FMU's doStep, the torque clamped, slew-limited,
 * encoded and sent, the lateness budget, and fixed-size records (one row per cycle, every frame, the faults)
 * that Python reads afterwards (or while the cycle runs, from another thread: the counters are published with
 * release stores). No allocation and no system call other than the bus's and the clock's inside the cycle. */
#ifndef GW_CYCLE_H
#define GW_CYCLE_H

#define GW_API __attribute__((visibility("default")))

enum { GW_UDP = 0, GW_SOCKETCAN = 1, GW_HOOK = 2 };   /* transport (GW_HOOK: send_hook/recv_hook, tests) */
enum { GW_CIA402 = 0, GW_ODRIVE = 1 };                 /* protocol */
enum { GW_F_I8, GW_F_U8, GW_F_I16, GW_F_U16, GW_F_I32, GW_F_U32, GW_F_F32 }; /* field types */

/* The fault table: the one list of the C cycle's fault codes (1, 2, ... in this order) and their names, the
 * values of controller.gateway.supervisor.Fault; ccycle.py reads it through gw_fault_name and checks at load time
 * that every Fault has a code here. */
#define GW_FAULT_TABLE(X) \
    X(GW_FEEDBACK_LOST, "feedback_lost") X(GW_FROZEN_ENCODER, "frozen_encoder") X(GW_ENCODER_NAN, "encoder_nan") \
    X(GW_ENCODER_RANGE, "encoder_range") X(GW_ENCODER_JUMP, "encoder_jump") X(GW_DRIVE_FAULT, "drive_fault") \
    X(GW_EMCY, "emcy") X(GW_DRIVE_STATE, "drive_state") X(GW_HEARTBEAT_LOST, "heartbeat_lost") \
    X(GW_DRIVE_REBOOT, "drive_reboot") X(GW_SEND_FAILED, "send_failed") X(GW_BUS_OFF, "bus_off") \
    X(GW_CONTROLLER_ERROR, "controller_error") X(GW_OVERRUN, "overrun")
#define GW_FAULT_ENUM_(code, name) code,
enum { GW_NO_FAULT = 0, GW_FAULT_TABLE(GW_FAULT_ENUM_) GW_N_FAULTS };
#undef GW_FAULT_ENUM_

/* At most this many frames are read from the socket in one drain (the dispatch before SYNC): a babbling node
 * cannot hold the cycle (the rest waits for the next cycle; such cycles are counted in drain_capped). */
#define GW_DRAIN_MAX 64

/* One field of a received frame: where it is and how raw units become motor units (raw * mul / div * post). */
typedef struct {
    int offset, type;
    double mul, div, post;
} GwField;

/* One axis: its frames (ids, lengths), its fields, its joint transform and limits, and the supervisor's state. */
typedef struct {
    /* descriptor (Python) */
    unsigned fb_id[2];      /* CiA 402: TPDO1, TPDO2; ODrive: encoder estimates, (unused) */
    int fb_len[2];
    unsigned hb_id, emcy_id, cmd_id, state_cmd_id; /* heartbeat, EMCY (CiA 402), torque command, ODrive axis state */
    int hb_len, emcy_len, cmd_len;
    unsigned own_lo, own_hi, own_step; /* CiA 402: own ids own_lo + n own_step <= own_hi (unknown ids counted) */
    unsigned extra_id[4];   /* ids of this drive that are known but not used in the cycle (SDO replies) */
    int extra_len[4];
    GwField pos, vel, status, err; /* position (frame 0), velocity (frame 0 or 1), statusword / heartbeat */
    int vel_frame;
    double sign, gear, offset, q_min, q_max, tau_max, tau_rate_max, rated_torque, count_rad;
    /* count_rad: one encoder count at the joint [rad] (the frozen-encoder check) */
    int torque_permille;    /* 1: 0x6071 INTEGER16 per-mille of rated_torque at cmd offset 2 after the controlword;
                               0: float32 N m at offset 0 (ODrive) */
    /* supervisor state (Python sets it from its Supervisor at the start; gw_run carries it on) */
    int missed, same;
    double last_raw, last_q, q, dq, tau, last_heartbeat, implied, last_q_t; /* last_q_t: last_q's cyclic time */
    int has_last_raw, has_last_q;
    /* this cycle (gw_run's working values) */
    int got[2], fresh_state;
    double raw_pos, raw_vel;
    long sw, errcode, hb_state, hb_error;
    /* when the reading was sampled, on the cycle's clock: t_rx that of this cycle's frame (ODrive: the arrival of
       its encoder estimates, the kernel's receive stamp on a socket; CiA 402: the SYNC it answers), t_sample that of
       the reading the controller gets (the last one accepted; NAN: none yet), carried on between runs */
    double t_rx, t_sample;
} GwAxis;

typedef int (*GwFmi2DoStep)(void *c, double t, double h, int no_prior);
typedef int (*GwFmi2SetReal)(void *c, const unsigned *vr, unsigned long n, const double *v);
typedef int (*GwFmi2GetReal)(void *c, const unsigned *vr, unsigned long n, double *v);
typedef int (*GwFmi2GetInteger)(void *c, const unsigned *vr, unsigned long n, int *v);
typedef int (*GwFmi2GetFMUstate)(void *c, void **state);
typedef int (*GwFmi2SetFMUstate)(void *c, void *state);
/* A controller that is not an FMU (the Python reference): meas q1 q2 dq1 dq2 age1 age2 in, tau out; the status, or
 * GW_CALLBACK_ERROR when it raised. */
typedef int (*GwStepCallback)(double t, double h, const double *meas, double *tau);
#define GW_CALLBACK_ERROR (-1000)
/* Its state (the redo of a step after held cycles, as fmi2Get/SetFMUstate): op 0 save, 1 restore the saved one;
 * 0, or non-zero when it failed. */
typedef int (*GwStateCallback)(int op);

/* A bus in the caller's hands (transport GW_HOOK, the simulated clock's tests: frames to and from drives simulated
 * in the same process): send 0 sent, non-zero refused; recv 1 a frame (id, data, *len, *t: when it arrived on the
 * cycle's clock, left NAN: now), 0 nothing waiting. */
typedef int (*GwSendHook)(unsigned id, const unsigned char *data, int len);
typedef int (*GwRecvHook)(unsigned *id, unsigned char *data, int *len, double *t);

/* The controller FMU's messages. Its logger is gw_fmu_log (fmi2CallbackLogger) with a GwLog as its environment:
 * outside the cycle each message is formatted and forwarded (Python's FmuLog); while gw_run runs (in_cycle) it is
 * formatted into a fixed-size ring that the drainer thread reads (no Python in the real-time thread). */
#define GW_LOG_TEXT 240
typedef struct {
    int status;
    char category[28];
    char text[GW_LOG_TEXT];
} GwLogEntry;
typedef void (*GwLogForward)(void *env, int status, const char *category, const char *message);
typedef struct {
    int in_cycle;            /* set and cleared by gw_run */
    GwLogForward forward;    /* outside the cycle (may be NULL: dropped) */
    void *forward_env;
    GwLogEntry *entries;     /* the ring (cap entries), count published with a release store */
    long cap, count;
} GwLog;

#define GW_REC_COLS 26
/* cycle record columns; GW_R_LATE is on the cycle's clock (simulated: 0 unless a delay was injected), GW_R_TOTAL,
   GW_R_CTRL and GW_R_WAIT are the host's time on any clock (CLOCK_MONOTONIC: what the cycle cost); GW_R_AGE1/2 the
   age of each joint reading at the cycle's time (its deadline minus the reading's t_sample: > 0 sampled before it,
   < 0 after it, a late cycle's SYNC; NAN before the first reading) */
enum {
    GW_R_K, GW_R_T, GW_R_Q1, GW_R_Q2, GW_R_DQ1, GW_R_DQ2, GW_R_FRESH1, GW_R_FRESH2, GW_R_TAUC1, GW_R_TAUC2,
    GW_R_TAU1, GW_R_TAU2, GW_R_PAY1, GW_R_PAY2, GW_R_STATE1, GW_R_STATE2, GW_R_STATUS, GW_R_FAULTED, GW_R_FAULT,
    GW_R_LATE, GW_R_TOTAL, GW_R_CTRL, GW_R_WAIT, GW_R_HELD, GW_R_AGE1, GW_R_AGE2
};

/* one frame of the log: wall time (CLOCK_REALTIME), id with flags, length, data, direction */
typedef struct {
    double t;
    unsigned id; /* bit 31: extended, bit 30: remote */
    unsigned char dlc, rx, pad[2];
    unsigned char data[8];
} GwFrame;

typedef struct {
    long cycle;
    double t;
    int fault, axis;
    double a, b; /* the numbers of the detail (ccycle.py words them as the Python supervisor does) */
} GwFaultEvent;

typedef struct {
    /* transport */
    int transport, fd, n_peers;
    unsigned short peer_port[8]; /* udp_loopback: the other endpoints on 127.0.0.1 */
    int busy_poll;               /* 1: poll the socket for the feedback instead of sleeping in poll() */
    GwSendHook send_hook;        /* transport GW_HOOK */
    GwRecvHook recv_hook;
    /* protocol */
    int protocol;
    unsigned sync_id, master_hb_id;
    double hb_period, next_hb;   /* the gateway's heartbeat (CiA 402); next_hb on the clock's scale, carried on */
    GwAxis axis[2];
    /* clock: now = CLOCK_MONOTONIC - t0 (= time.perf_counter() - RealTimeClock.t0); cycle k_abs is due at
       k_abs period + slip */
    double t0, period, spin, feedback_window, slip;
    long k_abs, k0, n_cycles;
    /* the simulated clock (sim 1: the cycle's logic without the host's timing, for tests): now = sim_now, which a
       sleep or spin to a deadline sets to it, a feedback window that closes without the frames sets to its end,
       an injected stall moves on by its length, and whoever runs in the cycle (a callback) may move on to
       simulate its own cost; nothing else takes time */
    int sim;
    double sim_now;
    double max_late;
    int max_consecutive_late;
    /* safety */
    int feedback_timeout_cycles, frozen_cycles;
    double heartbeat_timeout, max_joint_speed;
    /* controller: an FMU instance (fmi2 functions of its binary) or a callback */
    void *component;
    GwFmi2DoStep do_step;
    GwFmi2SetReal set_real;
    GwFmi2GetReal get_real;
    GwFmi2GetInteger get_integer;
    unsigned vr_meas[6], vr_tau[2], vr_status; /* vr_meas: q11, q21, dq11, dq21 and their ages q11_meas_age,
                                                  q21_meas_age (n_meas 6; 4: an FMU without the age inputs) */
    int n_meas;
    GwStepCallback callback;
    GwStateCallback state_cb;    /* the callback controller's state (NULL: none) */
    GwLog *log;                  /* the controller FMU's messages (NULL: its logger is not gw_fmu_log) */
    /* the controller's time: its communication points are contiguous (ctrl_t: where its next step begins; its
       start time before the first; ctrl_t_last NAN until a state is saved). A step after held cycles covers the
       gap by redoing the last step over the time its torque was really held, from the state saved before it
       (get/set_state of an FMU with canGetAndSetFMUstate, or state_cb), so that the step at the cycle's time
       gets the measurement taken then; without a saved state (before the first step) the step is longer by the
       gap (stretched). ccycle.py refuses a controller whose state cannot be saved. */
    GwFmi2GetFMUstate get_state;
    GwFmi2SetFMUstate set_state;
    void *saved;                 /* the FMU state before the last step (allocated by the FMU before the run) */
    double ctrl_t, ctrl_t_last, meas_last[6], t_origin; /* t_origin: the slip when the cyclic phase began */
    long redone, stretched, fb_held;
    double gap_max;
    int last_status;
    double last_tau_ctrl[2];
    /* injected gateway faults: from this cyclic time on (a large number: never) */
    double t_send_fail, t_bus_off, t_ctrl_fail;
    double t_stall, stall_s;     /* injected: once, at this cyclic time, the cycle is held up stall_s (a host stall) */
    /* records (Python's arrays) */
    double *rec;                 /* rec_cap x GW_REC_COLS, a ring */
    long rec_cap, rec_count;
    GwFrame *frames;
    long frame_cap, frame_count;
    GwFaultEvent *faults;
    long fault_cap, fault_count;
    /* results and running state */
    int latched, was_faulted, late_run, late_run_max, stop_fd; /* stop_fd: readable = stop (Python's wakeup fd) */
    long latched_cycle, late_held, late_count, dropped_feedback, malformed, unknown, emcy_frames, waiting,
        tx_errors, cycles;
    double late_max, last_cmd[2];
    long drain_capped;           /* cycles whose drain stopped at GW_DRAIN_MAX frames */
    double t_sync;               /* CiA 402: when this cycle's SYNC went out, on the cycle's clock (NAN: none yet) */
    char error[192];             /* gw_run's refusal in words (gw_validate) */
} GwCycle;

/* The cyclic phase: n_cycles cycles from k_abs (cyclic cycle k = k_abs - k0). Returns 0, or -1 on bad
   arguments (gw_validate's sentence in g->error). A byte on stop_fd (signal.set_wakeup_fd: Ctrl-C) ends it after
   the current cycle. */
GW_API int gw_run(GwCycle *g);

/* 0 when the structure can run: the descriptor table, the clock, the records, the controller; else -1 and one
   sentence in g->error naming the field and its value ("gw_run: axis[0].own_step = 0 must be >= 1"). */
GW_API int gw_validate(GwCycle *g);

/* The name of fault code `code` (GW_FAULT_TABLE), NULL beyond the table. */
GW_API const char *gw_fault_name(int code);

/* The ABI of this header, field by field: entry i (0, 1, ...) gives the structure's name, the field's name (NULL:
   the structure's size), its offset and size in bytes; 0 beyond the last entry. ccycle.py compares its ctypes
   mirrors with it at load time. */
GW_API int gw_layout(int i, const char **structure, const char **field, long *offset, long *size);

/* fmi2CallbackLogger for the controller FMU, env a GwLog (see GwLog). */
GW_API void gw_fmu_log(void *env, const char *instance, int status, const char *category, const char *message, ...);

/* The lateness policy alone (gw_run applies it every cycle): 0 on time, 1 late within budget (hold the last
   torque), 2 beyond budget (overrun: *why 1 = later than max_late, 2 = too many in a row). */
GW_API int gw_late_policy(GwCycle *g, double late, int *why);

/* The cycle's supervision alone, on one cycle's feedback (fresh[i], the axis's raw_pos / raw_vel) and torques: the
   same functions the cycle calls (step 4 and 6), the gateway's one supervisor, for its unit tests
   (tests/test_gateway_supervisor.py) */
GW_API void gw_check_feedback(GwCycle *g, const int fresh[2], double meas[4]);
GW_API void gw_limit(GwCycle *g, const double in[2], double out[2]);

/* The cycle's clock alone, no bus, no work: the host's own lateness (the benchmark's baseline); cycles run. */
GW_API long gw_probe(double seconds, double period, double spin, double *late, long cap);


#endif
