/*
 * sp_companion.c -- fly PX4 from a companion computer over MAVLink 2 (UDP): the generated filter,
 * MPC and planner (spc_core.c) as an offboard controller streaming attitude setpoints.
 *
 *   sp_companion [--listen HOST:PORT] [--vehicle HOST:PORT] [--target-system N] [--target-component N]
 *                [--sysid N] [--compid N] [--gcs SYS:COMP] [--waypoints FILE.csv] [--arm] [--duration S]
 *                [--on-stop hold|land] [--hover-throttle X] [--signing-key HEX64] [--lockstep PORT]
 *                [--rt-priority P] [--log FILE.csv] [--stats FILE.json] [--quiet]
 *
 * What it does, as PX4's offboard documentation (docs.px4.io, flight_modes/offboard) asks of an
 * offboard controller (sources cited in docs/companion.md and docs/notes/mavlink_offboard.md):
 * requests ODOMETRY at 100 Hz (MAV_CMD_SET_MESSAGE_INTERVAL), aligns its clock with the vehicle's
 * (TIMESYNC, and answers the vehicle's requests), streams SET_ATTITUDE_TARGET at every estimate
 * (100 Hz; at least every 15 ms without one) from the start, asks for OFFBOARD after 1 s of
 * streaming (MAV_CMD_DO_SET_MODE, PX4 custom mode 6), arms with --arm, and on stop (--duration,
 * SIGINT, SIGTERM) hands back to Hold (or Land) and exits once the vehicle reports the mode.
 * Messages are accepted only from the vehicle (--target-system/--target-component) and, for the
 * mission protocol, the GCS (--gcs); everything else is counted and ignored.
 *
 * Lock-step (--lockstep PORT): the vehicle owns the clock.  It sends a 16-byte tick (uint32 magic
 * 0x4B435053, uint32 seq, uint64 t_us, little-endian) to PORT after the messages of its time t_us;
 * the program handles every datagram waiting, runs its cycle(s) at t_us and answers (magic
 * 0x4E445053, same seq and t_us) once its messages for t_us are sent.
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sched.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <time.h>
#include <unistd.h>

#include <common/mavlink.h>

#include "spc_core.h"

#define CHAN MAVLINK_COMM_0
#define TICK_MAGIC 0x4B435053U
#define DONE_MAGIC 0x4E445053U
#define CYCLE_US 10000ULL               /* [us] the controller's period */
#define TIMER_SLACK_US 5000ULL          /* [us] a cycle runs without an estimate this long after one was due */
#define STREAM_BEFORE_OFFBOARD_US 1000000ULL
#define COMMAND_RETRY_US 500000ULL      /* MAVLink command protocol: resend after 0.5 s without an ack */
#define HANDBACK_TIMEOUT_US 5000000ULL
#define PX4_MAIN_AUTO 4
#define PX4_MAIN_OFFBOARD 6
#define PX4_SUB_AUTO_LOITER 3
#define PX4_SUB_AUTO_LAND 6
#define RTT_WINDOW 16U                  /* TIMESYNC: round trips over which the fastest is taken (8 s at 2 Hz) */
#define LAT_BINS 2001                   /* cycle-time histogram: 10 us bins up to 20 ms */
#define GUARD_TEXT "payload configuration does not match" /* the STATUSTEXT of the filter's mismatch guard */

/* ---------------------------------------------------------------- counters */

enum { M_HEARTBEAT, M_ODOMETRY, M_TIMESYNC, M_COMMAND_LONG, M_COMMAND_ACK, M_SET_ATTITUDE_TARGET, M_MISSION_COUNT,
       M_MISSION_ITEM_INT, M_MISSION_REQUEST_INT, M_MISSION_REQUEST, M_MISSION_ACK, M_MISSION_CLEAR_ALL, M_STATUSTEXT, M_OTHER, M_COUNT };
static const char *const k_msg_names[M_COUNT] = {
    "HEARTBEAT", "ODOMETRY", "TIMESYNC", "COMMAND_LONG", "COMMAND_ACK", "SET_ATTITUDE_TARGET", "MISSION_COUNT",
    "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "STATUSTEXT", "other"};

static int msg_slot(uint32_t id)
{
    switch (id) {
    case MAVLINK_MSG_ID_HEARTBEAT: return M_HEARTBEAT;
    case MAVLINK_MSG_ID_ODOMETRY: return M_ODOMETRY;
    case MAVLINK_MSG_ID_TIMESYNC: return M_TIMESYNC;
    case MAVLINK_MSG_ID_COMMAND_LONG: return M_COMMAND_LONG;
    case MAVLINK_MSG_ID_COMMAND_ACK: return M_COMMAND_ACK;
    case MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: return M_SET_ATTITUDE_TARGET;
    case MAVLINK_MSG_ID_MISSION_COUNT: return M_MISSION_COUNT;
    case MAVLINK_MSG_ID_MISSION_ITEM_INT: return M_MISSION_ITEM_INT;
    case MAVLINK_MSG_ID_MISSION_REQUEST_INT: return M_MISSION_REQUEST_INT;
    case MAVLINK_MSG_ID_MISSION_REQUEST: return M_MISSION_REQUEST;
    case MAVLINK_MSG_ID_STATUSTEXT: return M_STATUSTEXT;
    case MAVLINK_MSG_ID_MISSION_ACK: return M_MISSION_ACK;
    case MAVLINK_MSG_ID_MISSION_CLEAR_ALL: return M_MISSION_CLEAR_ALL;
    default: return M_OTHER;
    }
}

typedef struct peer {
    int known;
    struct sockaddr_in addr;
    uint8_t sysid, compid;
} peer;

typedef struct counts {
    unsigned long datagrams, rx[M_COUNT], tx[M_COUNT];
    unsigned long bad_crc, unknown, bad_signature, foreign, malformed, send_errors, stale_estimates, position_invalid,
        future_estimates, other_frames;
} counts;

/* ---------------------------------------------------------------- options */

typedef struct options {
    char listen_host[64];
    int listen_port;
    char vehicle_host[64];
    int vehicle_port;                  /* 0: learn the vehicle's address from its first packet */
    int target_system, target_component, sysid, compid, gcs_sysid, gcs_compid;
    const char *waypoints, *log_path, *stats_path;
    int arm, land_on_stop, quiet, lockstep_port, rt_priority;
    double duration;                   /* [s] of engaged flight, then hand back; <= 0: until a signal */
    float pos_std_max;                 /* [m] largest standard deviation of a usable position */
    int signing;
    uint8_t key[32];
    spc_params prm;
} options;

static void usage(FILE *f)
{
    fprintf(f,
            "usage: sp_companion [options]\n"
            "  --listen HOST:PORT       UDP address to bind (default 0.0.0.0:14540, PX4's offboard port)\n"
            "  --vehicle HOST:PORT      the autopilot's address (default: learned from its first packet)\n"
            "  --target-system N        the autopilot's system id (default 1)\n"
            "  --target-component N     the autopilot's component id (default 1)\n"
            "  --sysid N --compid N     this program's ids (default 1 and 191, MAV_COMP_ID_ONBOARD_COMPUTER)\n"
            "  --gcs SYS:COMP           the only sender whose mission upload is accepted (default 255:190)\n"
            "  --waypoints FILE         CSV rows t [s since engagement], north, east, down [m] (a header line is skipped)\n"
            "  --arm                    arm the vehicle once in OFFBOARD (default: wait for the pilot)\n"
            "  --duration S             hand back after S seconds of engaged flight (default: until SIGINT/SIGTERM)\n"
            "  --on-stop hold|land      the mode handed back to (default hold)\n"
            "  --hover-throttle X       the vehicle's MPC_THR_HOVER (default 0.5); --thr-min X --thr-max X (0.12, 1)\n"
            "  --pos-timeout S --att-timeout S --hold-time S   the watchdog (defaults 0.1, 0.05, 2, as PMPC_*)\n"
            "  --pos-std-max M          a position whose ODOMETRY standard deviation exceeds M is not used (default 0.1)\n"
            "  --signing-key HEX        MAVLink 2 signing with this 32-byte key (64 hex digits): sign all, accept only signed\n"
            "  --rt-priority P          run the control loop SCHED_FIFO at priority P (1-99) with memory locked\n"
            "                           (the planner thread stays at normal priority); needs CAP_SYS_NICE\n"
            "  --lockstep PORT          run on the vehicle's clock, ticked on this UDP port (simulation only)\n"
            "  --log FILE               one CSV row per control cycle\n"
            "  --stats FILE             counters, latencies and CPU use as JSON at exit (default: stderr)\n"
            "  --quiet                  no progress messages\n");
}

static int parse_hostport(const char *s, char *host, size_t n, int *port)
{
    const char *colon = strrchr(s, ':');
    if (colon == NULL || (size_t)(colon - s) >= n) { return -1; }
    memcpy(host, s, (size_t)(colon - s));
    host[colon - s] = '\0';
    char *end = NULL;
    long p = strtol(colon + 1, &end, 10);
    if (*end != '\0' || p < 1 || p > 65535) { return -1; }
    *port = (int)p;
    return 0;
}

static int parse_int(const char *s, int lo, int hi, int *out)
{
    char *end = NULL;
    long v = strtol(s, &end, 10);
    if (end == s || *end != '\0' || v < lo || v > hi) { return -1; }
    *out = (int)v;
    return 0;
}

/* a command-line option that sets one float parameter within [lo, hi] */
typedef struct float_option {
    const char *name;
    double lo, hi;
    float *dst;
} float_option;

static int parse_float(const char *s, double lo, double hi, double *out)
{
    char *end = NULL;
    double v = strtod(s, &end);
    if (end == s || *end != '\0' || !isfinite(v) || v < lo || v > hi) { return -1; }
    *out = v;
    return 0;
}

static int parse_options(int argc, char **argv, options *o)
{
    memset(o, 0, sizeof(*o));
    strcpy(o->listen_host, "0.0.0.0");
    o->listen_port = 14540;
    o->target_system = 1;
    o->target_component = 1;
    o->sysid = 1;
    o->compid = MAV_COMP_ID_ONBOARD_COMPUTER;
    o->gcs_sysid = 255;
    o->gcs_compid = MAV_COMP_ID_MISSIONPLANNER;
    spc_core_defaults(&o->prm);
    o->pos_std_max = 0.1f;
    /* the options that set one float: name, accepted range, the value they set */
    const float_option floats[] = {
        {"--hover-throttle", 0.05, 0.95, &o->prm.hover_throttle},
        {"--thr-min", 0.0, 1.0, &o->prm.throttle_min},
        {"--thr-max", 0.0, 1.0, &o->prm.throttle_max},
        {"--pos-timeout", 0.02, 1.0, &o->prm.pos_timeout},
        {"--att-timeout", 0.01, 1.0, &o->prm.att_timeout},
        {"--hold-time", 0.0, 10.0, &o->prm.hold_time},
        {"--pos-std-max", 1e-3, 100.0, &o->pos_std_max},
    };
    for (int i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        const float_option *fo = NULL;
        for (size_t k = 0; k < sizeof floats / sizeof floats[0]; ++k) {
            if (strcmp(a, floats[k].name) == 0) {
                fo = &floats[k];
            }
        }
        double d = 0.0;
        int ok = 1, takes = 1;
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout);
            exit(0);
        } else if (strcmp(a, "--arm") == 0) {
            o->arm = 1;
            takes = 0;
        } else if (strcmp(a, "--quiet") == 0) {
            o->quiet = 1;
            takes = 0;
        } else if (v == NULL) {
            fprintf(stderr, "sp_companion: %s: needs a value (or is unknown; see --help)\n", a);
            return -1;
        } else if (strcmp(a, "--listen") == 0) {
            ok = parse_hostport(v, o->listen_host, sizeof(o->listen_host), &o->listen_port) == 0;
        } else if (strcmp(a, "--vehicle") == 0) {
            ok = parse_hostport(v, o->vehicle_host, sizeof(o->vehicle_host), &o->vehicle_port) == 0;
        } else if (strcmp(a, "--target-system") == 0) {
            ok = parse_int(v, 1, 255, &o->target_system) == 0;
        } else if (strcmp(a, "--target-component") == 0) {
            ok = parse_int(v, 1, 255, &o->target_component) == 0;
        } else if (strcmp(a, "--sysid") == 0) {
            ok = parse_int(v, 1, 255, &o->sysid) == 0;
        } else if (strcmp(a, "--compid") == 0) {
            ok = parse_int(v, 1, 255, &o->compid) == 0;
        } else if (strcmp(a, "--gcs") == 0) {
            ok = sscanf(v, "%d:%d", &o->gcs_sysid, &o->gcs_compid) == 2 && o->gcs_sysid >= 1 && o->gcs_sysid <= 255
                 && o->gcs_compid >= 1 && o->gcs_compid <= 255;
        } else if (strcmp(a, "--waypoints") == 0) {
            o->waypoints = v;
        } else if (strcmp(a, "--log") == 0) {
            o->log_path = v;
        } else if (strcmp(a, "--stats") == 0) {
            o->stats_path = v;
        } else if (strcmp(a, "--duration") == 0) {
            ok = parse_float(v, 0.0, 1e7, &o->duration) == 0;
        } else if (strcmp(a, "--on-stop") == 0) {
            ok = strcmp(v, "hold") == 0 || strcmp(v, "land") == 0;
            o->land_on_stop = strcmp(v, "land") == 0;
        } else if (fo != NULL) {
            ok = parse_float(v, fo->lo, fo->hi, &d) == 0;
            *fo->dst = (float)d;
        } else if (strcmp(a, "--rt-priority") == 0) {
            ok = parse_int(v, 1, 99, &o->rt_priority) == 0;
        } else if (strcmp(a, "--lockstep") == 0) {
            ok = parse_int(v, 1, 65535, &o->lockstep_port) == 0;
            o->prm.lockstep = 1;
        } else if (strcmp(a, "--signing-key") == 0) {
            ok = strlen(v) == 64;
            for (int k = 0; ok && k < 32; ++k) {
                unsigned int b = 0;
                ok = sscanf(v + 2 * k, "%2x", &b) == 1;
                o->key[k] = (uint8_t)b;
            }
            o->signing = ok;
        } else {
            fprintf(stderr, "sp_companion: %s: unknown option (see --help)\n", a);
            return -1;
        }
        if (!ok) {
            fprintf(stderr, "sp_companion: %s: invalid value '%s' (see --help)\n", a, v);
            return -1;
        }
        i += takes;
    }
    if (o->prm.throttle_min >= o->prm.throttle_max) {
        fprintf(stderr, "sp_companion: --thr-min must be below --thr-max\n");
        return -1;
    }
    return 0;
}

/* ---------------------------------------------------------------- the program's state */

typedef struct app {
    options opt;
    int fd, clock_fd;
    peer vehicle, gcs;
    int vehicle_learned;
    long long sock_wait_max_us;                /* kernel arrival -> read, local: the process's wake-up */
    unsigned long sock_wait_over_5ms, sock_wait_over_10ms;
    mavlink_signing_t sig;
    mavlink_signing_streams_t streams;
    counts n;
    spc_core core;
    FILE *log;

    /* the vehicle as its messages show it */
    int have_heartbeat, armed, offboard, custom_main, custom_sub;
    unsigned long long last_heartbeat_us;      /* local clock */
    spc_estimate est;
    int est_new;
    unsigned long long est_recv_local_us;
    unsigned long long last_est_t_us;          /* vehicle clock: the newest sample seen */
    unsigned int odom_interval_acked;

    /* time: vehicle_us = local_us + offset_us */
    int offset_valid;
    long long offset_us;
    unsigned long long best_rtt_us;            /* the fastest of the last RTT_WINDOW round trips */
    unsigned long long rtt_hist[RTT_WINDOW];
    unsigned int rtt_n;
    unsigned long long lock_now_us;            /* lock-step: the vehicle's time */
    unsigned long long start_local_us;

    /* the sequence */
    int state;                                 /* enum below */
    unsigned long long stream_since_us, last_cmd_us, last_cycle_us, last_sp_local_us, handback_since_us, last_hb_sent_us,
        last_ts_sent_us;
    double engaged_t0;                         /* [s] vehicle time at engagement (mission time 0) */
    int was_engaged, engaged_prev, cmd_pending, requested_main, requested_sub, landed_state;
    unsigned long long mode_ack_until_us, arm_ack_until_us; /* local clock: heartbeats older than an accepted ack are ignored until then */
    int last_upload_count, last_upload_ack;
    uint16_t cmd_id;
    int last_ack_result[3];                    /* set mode, arm, message interval */
    unsigned long cycles, cycles_timer, setpoints, engagements, disengagements;
    int guard_reported;                        /* the filter's mismatch guard was reported (STATUSTEXT) and has not cleared */
    unsigned long statustexts;                 /* STATUSTEXTs sent: one per declared mismatch */
    unsigned long gaps_over_cycle;             /* local clock: setpoint intervals > 10 ms + slack */
    unsigned long long max_gap_us;
    unsigned long lat_hist[LAT_BINS];          /* estimate received -> setpoint sent, local clock */
    unsigned long lat_n;

    /* mission protocol (receiving) */
    int mis_active, mis_count, mis_next;
    unsigned long long mis_last_us;
    int mis_retries;
    float mis_rows[SPC_MAX_WAYPOINTS * 4];
    int mis_cmd[SPC_MAX_WAYPOINTS];
    float mis_param1[SPC_MAX_WAYPOINTS];
    unsigned long missions_accepted, missions_rejected;
} app;

enum { ST_WAIT_VEHICLE, ST_STREAM, ST_OFFBOARD, ST_ARM, ST_RUN, ST_HANDBACK, ST_DONE };
static const char *const k_state_names[] = {"wait_vehicle", "stream", "request_offboard", "arm", "run", "handback", "done"};

static volatile sig_atomic_t g_stop = 0;
static void on_signal(int s) { (void)s; g_stop = 1; }
static app g_app; /* large (mission buffers, the core's workspaces): static storage */

static unsigned long long mono_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (unsigned long long)ts.tv_sec * 1000000ULL + (unsigned long long)ts.tv_nsec / 1000ULL;
}

static void say(const app *a, const char *fmt, ...)
{
    if (a->opt.quiet) { return; }
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "sp_companion: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

/** The vehicle's clock now [us] (lock-step: the vehicle's tick; else the local clock through TIMESYNC). */
static unsigned long long vehicle_now(const app *a)
{
    if (a->opt.lockstep_port) { return a->lock_now_us; }
    const long long v = (long long)mono_us() + a->offset_us;
    return v > 0 ? (unsigned long long)v : 0ULL;
}

/** The local clock as the messages' ns time base (TIMESYNC): lock-step runs on the vehicle's clock. */
static unsigned long long local_us(const app *a) { return a->opt.lockstep_port ? a->lock_now_us : mono_us(); }

/* ---------------------------------------------------------------- sending */

static void send_msg(app *a, const peer *to, mavlink_message_t *msg)
{
    if (!to->known) { return; }
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    const uint16_t len = mavlink_msg_to_send_buffer(buf, msg);
    const ssize_t r = sendto(a->fd, buf, len, 0, (const struct sockaddr *)&to->addr, sizeof(to->addr));
    if (r != (ssize_t)len) {
        ++a->n.send_errors;
        return;
    }
    ++a->n.tx[msg_slot(msg->msgid)];
}

static void send_command(app *a, uint16_t command, float p1, float p2, float p3, float p4, float p5, float p6, float p7)
{
    mavlink_message_t m;
    mavlink_msg_command_long_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, (uint8_t)a->opt.target_system,
                                       (uint8_t)a->opt.target_component, command, 0, p1, p2, p3, p4, p5, p6, p7);
    send_msg(a, &a->vehicle, &m);
    a->cmd_pending = 1;
    a->cmd_id = command;
    a->last_cmd_us = local_us(a);
}

static void send_setpoint(app *a, uint32_t time_boot_ms, const float q[4], float thrust)
{
    mavlink_message_t m;
    /* type_mask 7: ignore the body rates (PX4 reads the attitude and the thrust; mavlink_receiver.cpp) */
    mavlink_msg_set_attitude_target_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, time_boot_ms,
                                              (uint8_t)a->opt.target_system, (uint8_t)a->opt.target_component,
                                              ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                                                  | ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                                                  | ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                                              q, 0.f, 0.f, 0.f, thrust);
    send_msg(a, &a->vehicle, &m);
    ++a->setpoints;
}

/*
 * STATUSTEXT (common.xml, message 253: severity MAV_SEVERITY, text char[50] without a terminating
 * null when full, extensions id 0 and chunk_seq 0: a message of one chunk), to the vehicle (PX4
 * forwards it to the ground station) and to the ground station when it is known.
 */
static void send_statustext(app *a, uint8_t severity, const char *text)
{
    char buf[MAVLINK_MSG_STATUSTEXT_FIELD_TEXT_LEN];
    size_t n = strlen(text);
    if (n > sizeof buf) { n = sizeof buf; }
    memset(buf, 0, sizeof buf);
    memcpy(buf, text, n);
    mavlink_message_t m;
    mavlink_msg_statustext_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, severity, buf, 0, 0);
    send_msg(a, &a->vehicle, &m);
    if (a->gcs.known) { send_msg(a, &a->gcs, &m); }
    ++a->statustexts;
}

/* the filter's mismatch guard: one STATUSTEXT (warning) each time it declares a mismatch */
static void check_guard(app *a)
{
    sp_kf_guard_report g;
    if (sp_kf_guard(&a->core.kf, &g) != SP_KF_OK) { return; }
    const int mismatch = g.mismatch != 0U;
    if (mismatch && !a->guard_reported) {
        send_statustext(a, MAV_SEVERITY_WARNING, GUARD_TEXT);
        say(a, "%s (NIS window %.2f, bound %.2f; mass error %.3f)", GUARD_TEXT, (double)g.nis_ratio, (double)g.nis_bound,
            (double)g.mass_error);
    }
    a->guard_reported = mismatch;
}

static void send_heartbeat(app *a)
{
    mavlink_message_t m;
    mavlink_msg_heartbeat_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, MAV_TYPE_ONBOARD_CONTROLLER,
                                    MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE);
    send_msg(a, &a->vehicle, &m);
    if (a->gcs.known) { send_msg(a, &a->gcs, &m); }
}

static void send_mission_ack(app *a, uint8_t type)
{
    mavlink_message_t m;
    mavlink_msg_mission_ack_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, (uint8_t)a->opt.gcs_sysid,
                                      (uint8_t)a->opt.gcs_compid, type, MAV_MISSION_TYPE_MISSION);
    send_msg(a, &a->gcs, &m);
}

static void send_mission_request(app *a, int seq)
{
    mavlink_message_t m;
    mavlink_msg_mission_request_int_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m,
                                              (uint8_t)a->opt.gcs_sysid, (uint8_t)a->opt.gcs_compid, (uint16_t)seq,
                                              MAV_MISSION_TYPE_MISSION);
    send_msg(a, &a->gcs, &m);
    a->mis_last_us = local_us(a);
}

/* ---------------------------------------------------------------- receiving */

static void on_timesync(app *a, const mavlink_message_t *msg)
{
    mavlink_timesync_t ts;
    mavlink_msg_timesync_decode(msg, &ts);
    const unsigned long long now = local_us(a);
    if (ts.tc1 == 0) { /* a request: answer with our time (ns) and the requester's ts1 */
        mavlink_message_t m;
        mavlink_msg_timesync_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, (int64_t)now * 1000,
                                       ts.ts1);
        send_msg(a, &a->vehicle, &m);
        return;
    }
    /* a reply to our request (ts1 = our send time, ns): keep the offset of the fastest round trip */
    const long long sent = ts.ts1 / 1000;
    if (sent <= 0 || (unsigned long long)sent > now) { return; }
    const unsigned long long rtt = now - (unsigned long long)sent;
    if (rtt > 10000ULL) { return; } /* as PX4's Timesync: samples with a round trip of 10 ms or more are dropped */
    const long long off = ts.tc1 / 1000 - (sent + (long long)rtt / 2);
    /* the fastest round trip of a sliding window (8 s at 2 Hz): a link that became slower for good is
     * followed within the window, not frozen at a minimum it will not reach again */
    a->rtt_hist[a->rtt_n % RTT_WINDOW] = rtt;
    ++a->rtt_n;
    const unsigned int n = a->rtt_n < RTT_WINDOW ? a->rtt_n : RTT_WINDOW;
    unsigned long long best = rtt;
    for (unsigned int i = 0; i < n; ++i) {
        if (a->rtt_hist[i] < best) { best = a->rtt_hist[i]; }
    }
    a->best_rtt_us = best;
    if (!a->offset_valid || rtt <= best + 200ULL) {
        a->offset_us = a->offset_valid ? (a->offset_us * 7 + off) / 8 : off;
        a->offset_valid = 1;
    }
}

static void on_command_ack(app *a, const mavlink_message_t *msg)
{
    mavlink_command_ack_t ack;
    mavlink_msg_command_ack_decode(msg, &ack);
    /* PX4 sends every ack on every link, addressed to the command's sender: only ours count (0: unset) */
    if ((ack.target_system != 0 && ack.target_system != a->opt.sysid)
        || (ack.target_component != 0 && ack.target_component != a->opt.compid)) {
        return;
    }
    const int ours = a->cmd_pending && ack.command == a->cmd_id;
    const int accepted = ack.result == MAV_RESULT_ACCEPTED;
    const unsigned long long now = local_us(a);
    /* PX4 acks a mode change or an arming once it is done (Commander.cpp): act on it at once, not on the
     * next heartbeat (1 Hz), and let no heartbeat sent before it undo it for 1.5 s */
    if (ack.command == MAV_CMD_DO_SET_MODE) {
        a->last_ack_result[0] = ack.result;
        if (accepted && ours) {
            a->custom_main = a->requested_main;
            a->custom_sub = a->requested_sub;
            a->offboard = a->requested_main == PX4_MAIN_OFFBOARD;
            a->mode_ack_until_us = now + 1500000ULL;
        }
    }
    if (ack.command == MAV_CMD_COMPONENT_ARM_DISARM) {
        a->last_ack_result[1] = ack.result;
        if (accepted && ours) {
            a->armed = 1;
            a->arm_ack_until_us = now + 1500000ULL;
        }
    }
    if (ack.command == MAV_CMD_SET_MESSAGE_INTERVAL) {
        a->last_ack_result[2] = ack.result;
        if (accepted) { a->odom_interval_acked = 1; }
    }
    if (ours) {
        if (accepted) {
            a->cmd_pending = 0;
        } else if (ack.result != MAV_RESULT_IN_PROGRESS) {
            a->last_cmd_us = now; /* refused: retried after COMMAND_RETRY_US, not at once */
        }
    }
}

static void mission_item(app *a, const mavlink_message_t *msg)
{
    mavlink_mission_item_int_t it;
    mavlink_msg_mission_item_int_decode(msg, &it);
    if (it.mission_type != MAV_MISSION_TYPE_MISSION) { return; }
    if (!a->mis_active) { /* the GCS resends the last item when our ack was lost: ack it again */
        if (a->last_upload_count > 0 && it.seq == a->last_upload_count - 1) {
            send_mission_ack(a, (uint8_t)a->last_upload_ack);
        }
        return;
    }
    if (it.seq != a->mis_next) {
        if (it.seq < a->mis_next) { return; } /* a duplicate of one we have */
        send_mission_request(a, a->mis_next); /* out of order: ask again for the one we need */
        return;
    }
    const int k = a->mis_next;
    if (it.command == MAV_CMD_NAV_WAYPOINT) {
        if (it.frame != MAV_FRAME_LOCAL_NED) {
            a->mis_active = 0;
            ++a->missions_rejected;
            send_mission_ack(a, MAV_MISSION_UNSUPPORTED_FRAME);
            return;
        }
        a->mis_rows[4 * k + 1] = 1e-4f * (float)it.x;   /* local frames: x, y are metres * 1e4 (mission protocol) */
        a->mis_rows[4 * k + 2] = 1e-4f * (float)it.y;
        a->mis_rows[4 * k + 3] = it.z;
    } else if (it.command != MAV_CMD_NAV_DELAY) {
        a->mis_active = 0;
        ++a->missions_rejected;
        send_mission_ack(a, MAV_MISSION_UNSUPPORTED);
        return;
    }
    a->mis_cmd[k] = it.command;
    a->mis_param1[k] = it.param1;
    ++a->mis_next;
    a->mis_retries = 0;
    if (a->mis_next < a->mis_count) {
        send_mission_request(a, a->mis_next);
        return;
    }
    /* complete: timed waypoints.  A leading NAV_DELAY gives the first waypoint's time (param1 [s] after
     * engagement); each waypoint's hold time (param1 [s]) is the time to the next one. */
    float rows[SPC_MAX_WAYPOINTS * 4];
    int n = 0, bad = 0;
    double t = 0.0;
    for (int i = 0; i < a->mis_count; ++i) {
        if (a->mis_cmd[i] == MAV_CMD_NAV_DELAY) {
            if (n > 0 || !(a->mis_param1[i] >= 0.f)) { bad = 1; }
            t = (double)a->mis_param1[i];
            continue;
        }
        rows[4 * n] = (float)t;
        memcpy(&rows[4 * n + 1], &a->mis_rows[4 * i + 1], 3 * sizeof(float));
        ++n;
        if (!(a->mis_param1[i] > 0.f) && i + 1 < a->mis_count) { bad = 1; } /* times must increase */
        t += (double)a->mis_param1[i];
    }
    a->mis_active = 0;
    a->last_upload_count = a->mis_count;
    if (bad || spc_core_set_mission(&a->core, rows, n) != 0) {
        ++a->missions_rejected;
        a->last_upload_ack = MAV_MISSION_INVALID_PARAM1;
        send_mission_ack(a, MAV_MISSION_INVALID_PARAM1);
        return;
    }
    ++a->missions_accepted;
    a->last_upload_ack = MAV_MISSION_ACCEPTED;
    send_mission_ack(a, MAV_MISSION_ACCEPTED);
    say(a, "mission of %d waypoints accepted", n);
}

static void on_gcs_message(app *a, const mavlink_message_t *msg)
{
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_MISSION_COUNT: {
        mavlink_mission_count_t mc;
        mavlink_msg_mission_count_decode(msg, &mc);
        if (mc.target_system != a->opt.sysid || mc.target_component != a->opt.compid
            || mc.mission_type != MAV_MISSION_TYPE_MISSION) {
            return;
        }
        if (mc.count > SPC_MAX_WAYPOINTS) {
            ++a->missions_rejected;
            send_mission_ack(a, MAV_MISSION_NO_SPACE);
            return;
        }
        if (mc.count == 0) { /* an empty mission clears it (and ends an upload in progress) */
            a->mis_active = 0;
            spc_core_set_mission(&a->core, NULL, 0);
            send_mission_ack(a, MAV_MISSION_ACCEPTED);
            return;
        }
        a->mis_active = 1;
        a->mis_count = mc.count;
        a->mis_next = 0;
        a->mis_retries = 0;
        send_mission_request(a, 0);
        break;
    }
    case MAVLINK_MSG_ID_MISSION_ITEM_INT: {
        mavlink_mission_item_int_t it;
        mavlink_msg_mission_item_int_decode(msg, &it);
        if (it.target_system == a->opt.sysid && it.target_component == a->opt.compid) { mission_item(a, msg); }
        break;
    }
    case MAVLINK_MSG_ID_MISSION_CLEAR_ALL: {
        mavlink_mission_clear_all_t ca;
        mavlink_msg_mission_clear_all_decode(msg, &ca);
        if (ca.target_system != a->opt.sysid || ca.target_component != a->opt.compid
            || ca.mission_type != MAV_MISSION_TYPE_MISSION) {
            return; /* the autopilot's mission, fence or rally: not ours */
        }
        a->mis_active = 0;
        spc_core_set_mission(&a->core, NULL, 0);
        send_mission_ack(a, MAV_MISSION_ACCEPTED);
        break;
    }
    default:
        break;
    }
}

static void on_vehicle_message(app *a, const mavlink_message_t *msg)
{
    switch (msg->msgid) {
    case MAVLINK_MSG_ID_HEARTBEAT: {
        mavlink_heartbeat_t hb;
        mavlink_msg_heartbeat_decode(msg, &hb);
        const unsigned long long now = local_us(a);
        a->have_heartbeat = 1;
        a->last_heartbeat_us = now;
        const int armed = (hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) != 0;
        if (now >= a->arm_ack_until_us || armed == a->armed) { a->armed = armed; }
        /* PX4 custom mode: main mode in bits 16..23, sub mode in 24..31 (px4_custom_mode.h) */
        const int main_mode = (int)((hb.custom_mode >> 16) & 0xffU);
        const int sub_mode = (int)((hb.custom_mode >> 24) & 0xffU);
        if (now >= a->mode_ack_until_us || (main_mode == a->custom_main && sub_mode == a->custom_sub)) {
            a->custom_main = main_mode;
            a->custom_sub = sub_mode;
            a->offboard = (hb.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) && main_mode == PX4_MAIN_OFFBOARD;
        }
        break;
    }
    case MAVLINK_MSG_ID_ODOMETRY: {
        mavlink_odometry_t od;
        mavlink_msg_odometry_decode(msg, &od);
        if (od.frame_id != MAV_FRAME_LOCAL_NED) {
            ++a->n.other_frames;
            break;
        }
        /* a time beyond 2^62 us, or over 1 s ahead of the vehicle's clock as far as it is known: not a sample */
        if (od.time_usec >= (1ULL << 62)
            || ((a->offset_valid || a->opt.lockstep_port) && a->last_est_t_us != 0
                && od.time_usec > vehicle_now(a) + 1000000ULL)) {
            ++a->n.future_estimates;
            break;
        }
        if (a->last_est_t_us != 0 && od.time_usec <= a->last_est_t_us) { /* duplicated or reordered */
            ++a->n.stale_estimates;
            break;
        }
        a->last_est_t_us = od.time_usec;
        spc_estimate *e = &a->est;
        e->t_us = od.time_usec;
        e->pos[0] = od.x;
        e->pos[1] = od.y;
        e->pos[2] = od.z;
        for (int j = 0; j < 3; ++j) { e->pos_reported[j] = e->pos[j]; }
        /* PX4 streams ODOMETRY whatever the position's validity (EKF2 publishes every update): a position
         * whose reported standard deviation exceeds --pos-std-max is not used (NaN variance: unknown, used) */
        const float vmax = a->opt.pos_std_max * a->opt.pos_std_max;
        if (od.pose_covariance[0] > vmax || od.pose_covariance[6] > vmax || od.pose_covariance[11] > vmax) {
            e->pos[0] = e->pos[1] = e->pos[2] = NAN;
            ++a->n.position_invalid;
        }
        float v[3] = {od.vx, od.vy, od.vz};
        if (od.child_frame_id == MAV_FRAME_BODY_FRD) { /* velocity in the body frame: rotate into NED */
            const float w = od.q[0], x = od.q[1], y = od.q[2], z = od.q[3];
            const float r[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                                2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                                2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)};
            for (int i = 0; i < 3; ++i) { e->vel[i] = r[3 * i] * v[0] + r[3 * i + 1] * v[1] + r[3 * i + 2] * v[2]; }
        } else {
            memcpy(e->vel, v, sizeof(v));
        }
        memcpy(e->q, od.q, sizeof(e->q));
        e->reset_counter = od.reset_counter;
        a->est_new = 1;
        a->est_recv_local_us = mono_us();
        if (!a->offset_valid && !a->opt.lockstep_port) { /* until TIMESYNC answers: the sample time at arrival */
            a->offset_us = (long long)od.time_usec - (long long)mono_us();
        }
        break;
    }
    case MAVLINK_MSG_ID_TIMESYNC:
        on_timesync(a, msg);
        break;
    case MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        a->landed_state = mavlink_msg_extended_sys_state_get_landed_state(msg);
        break;
    case MAVLINK_MSG_ID_COMMAND_ACK:
        on_command_ack(a, msg);
        break;
    default:
        break;
    }
}

static void handle_message(app *a, const struct sockaddr_in *from, const mavlink_message_t *msg)
{
    if (msg->sysid == a->opt.target_system && msg->compid == a->opt.target_component) {
        if (!a->vehicle.known) {
            a->vehicle.addr = *from;
            a->vehicle.known = 1;
            a->vehicle_learned = 1;
        } else if (a->vehicle_learned && (from->sin_addr.s_addr != a->vehicle.addr.sin_addr.s_addr
                                          || from->sin_port != a->vehicle.addr.sin_port)) {
            ++a->n.foreign; /* the vehicle's ids from another address */
            return;
        }
        ++a->n.rx[msg_slot(msg->msgid)];
        on_vehicle_message(a, msg);
    } else if (msg->sysid == a->opt.gcs_sysid && msg->compid == a->opt.gcs_compid) {
        a->gcs.addr = *from; /* answer where the GCS is now */
        a->gcs.known = 1;
        ++a->n.rx[msg_slot(msg->msgid)];
        on_gcs_message(a, msg);
    } else {
        ++a->n.foreign;
    }
}

static int poll_link(app *a)
{
    uint8_t buf[2048];
    int got = 0;
    for (int k = 0; k < 64; ++k) { /* at most 64 datagrams per pass: a flood cannot starve the control loop */
        struct sockaddr_in from;
        struct iovec iov = {buf, sizeof(buf)};
        union { struct cmsghdr align; unsigned char b[CMSG_SPACE(sizeof(struct timespec))]; } ctl;
        struct msghdr mh;
        memset(&mh, 0, sizeof(mh));
        mh.msg_name = &from;
        mh.msg_namelen = sizeof(from);
        mh.msg_iov = &iov;
        mh.msg_iovlen = 1;
        mh.msg_control = ctl.b;
        mh.msg_controllen = sizeof(ctl.b);
        const ssize_t r = recvmsg(a->fd, &mh, MSG_DONTWAIT | MSG_TRUNC);
        if (r < 0) { break; }
        ++got;
        ++a->n.datagrams;
#ifdef SO_TIMESTAMPNS
        /* how long the datagram waited in the socket before this loop read it (the kernel's arrival time) */
        for (struct cmsghdr *cm = CMSG_FIRSTHDR(&mh); cm != NULL; cm = CMSG_NXTHDR(&mh, cm)) {
            if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SO_TIMESTAMPNS) { /* SCM_TIMESTAMPNS is SO_TIMESTAMPNS */
                struct timespec arr, now;
                memcpy(&arr, CMSG_DATA(cm), sizeof(arr));
                clock_gettime(CLOCK_REALTIME, &now);
                const long long w = (long long)(now.tv_sec - arr.tv_sec) * 1000000LL + (now.tv_nsec - arr.tv_nsec) / 1000;
                if (w > a->sock_wait_max_us) { a->sock_wait_max_us = w; }
                if (w > 5000) { ++a->sock_wait_over_5ms; }
                if (w > 10000) { ++a->sock_wait_over_10ms; }
            }
        }
#endif
        if ((size_t)r > sizeof(buf)) { /* MSG_TRUNC: the datagram's real length */
            ++a->n.malformed;
            continue;
        }
        mavlink_status_t *st = mavlink_get_channel_status(CHAN);
        for (ssize_t i = 0; i < r; ++i) {
            mavlink_message_t msg;
            mavlink_status_t status;
            const uint8_t f = mavlink_frame_char(CHAN, buf[i], &msg, &status);
            if (f == MAVLINK_FRAMING_OK) {
                handle_message(a, &from, &msg);
            } else if (f == MAVLINK_FRAMING_BAD_CRC) {
                if (mavlink_get_msg_entry(msg.msgid) == NULL) { ++a->n.unknown; } else { ++a->n.bad_crc; }
            } else if (f == MAVLINK_FRAMING_BAD_SIGNATURE) {
                ++a->n.bad_signature;
            }
        }
        if (st->parse_state != MAVLINK_PARSE_STATE_IDLE) { /* the datagram ended inside a frame */
            ++a->n.malformed;
            st->parse_state = MAVLINK_PARSE_STATE_IDLE;
        }
    }
    return got;
}

/* ---------------------------------------------------------------- the sequence and the control cycle */

static void set_mode(app *a, int main_mode, int sub_mode)
{
    const float base = (float)(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (a->armed ? MAV_MODE_FLAG_SAFETY_ARMED : 0));
    a->requested_main = main_mode;
    a->requested_sub = sub_mode;
    send_command(a, MAV_CMD_DO_SET_MODE, base, (float)main_mode, (float)sub_mode, 0.f, 0.f, 0.f, 0.f);
}

static void sequence(app *a)
{
    const unsigned long long now = local_us(a);
    const int due = !a->cmd_pending || now - a->last_cmd_us >= COMMAND_RETRY_US;
    if (g_stop && a->state < ST_HANDBACK) {
        a->state = a->offboard ? ST_HANDBACK : ST_DONE; /* hand back only what we have: never command a pilot's mode */
        a->handback_since_us = now;
        a->cmd_pending = 0;
        say(a, a->offboard ? "stop: handing back" : "stop: the vehicle is not in OFFBOARD, nothing to hand back");
    }
    if (!a->odom_interval_acked && a->have_heartbeat && a->vehicle.known && a->state < ST_HANDBACK
        && (!a->cmd_pending || a->cmd_id == MAV_CMD_SET_MESSAGE_INTERVAL) && due) {
        send_command(a, MAV_CMD_SET_MESSAGE_INTERVAL, (float)MAVLINK_MSG_ID_ODOMETRY, (float)CYCLE_US, 0.f, 0.f, 0.f,
                     0.f, 0.f);
        return;
    }
    switch (a->state) {
    case ST_WAIT_VEHICLE:
        if (a->have_heartbeat && a->last_est_t_us != 0) {
            a->state = ST_STREAM;
            a->stream_since_us = now;
            say(a, "vehicle %d:%d found, streaming setpoints", a->opt.target_system, a->opt.target_component);
        }
        break;
    case ST_STREAM:
        if (now - a->stream_since_us >= STREAM_BEFORE_OFFBOARD_US) { a->state = ST_OFFBOARD; }
        break;
    case ST_OFFBOARD:
        if (a->offboard) {
            a->state = (a->opt.arm && !a->armed) ? ST_ARM : ST_RUN;
            a->cmd_pending = 0;
            say(a, "vehicle in OFFBOARD");
        } else if (due) {
            set_mode(a, PX4_MAIN_OFFBOARD, 0);
        }
        break;
    case ST_ARM:
        if (!a->offboard) { /* the mode changed meanwhile: never arm outside OFFBOARD */
            a->state = ST_OFFBOARD;
            a->cmd_pending = 0;
        } else if (a->armed) {
            a->state = ST_RUN;
            a->cmd_pending = 0;
            say(a, "armed");
        } else if (due) {
            send_command(a, MAV_CMD_COMPONENT_ARM_DISARM, 1.f, 0.f, 0.f, 0.f, 0.f, 0.f, 0.f);
        }
        break;
    case ST_RUN:
        if (a->opt.duration > 0.0 && a->was_engaged
            && 1e-6 * (double)vehicle_now(a) - a->engaged_t0 >= a->opt.duration - 1e-9) {
            a->state = a->offboard ? ST_HANDBACK : ST_DONE; /* the pilot or a failsafe took over: leave it */
            a->handback_since_us = now;
            a->cmd_pending = 0;
            say(a, "mission time %.1f s flown: handing back to %s", a->opt.duration, a->opt.land_on_stop ? "Land" : "Hold");
        }
        break;
    case ST_HANDBACK:
        if (a->custom_main == PX4_MAIN_AUTO
            && a->custom_sub == (a->opt.land_on_stop ? PX4_SUB_AUTO_LAND : PX4_SUB_AUTO_LOITER)) {
            a->state = ST_DONE;
            say(a, "vehicle in %s", a->opt.land_on_stop ? "Land" : "Hold");
        } else if (now - a->handback_since_us >= HANDBACK_TIMEOUT_US) {
            a->state = ST_DONE;
            say(a, "no hand-back confirmed within %.0f s", 1e-6 * (double)HANDBACK_TIMEOUT_US);
        } else if (due) {
            set_mode(a, PX4_MAIN_AUTO, a->opt.land_on_stop ? PX4_SUB_AUTO_LAND : PX4_SUB_AUTO_LOITER);
        }
        break;
    default:
        break;
    }
    if (a->mis_active && now - a->mis_last_us >= 250000ULL) { /* mission protocol: item timeout 250 ms, 5 retries */
        if (++a->mis_retries > 5) {
            a->mis_active = 0;
            ++a->missions_rejected;
            send_mission_ack(a, MAV_MISSION_OPERATION_CANCELLED);
        } else {
            send_mission_request(a, a->mis_next);
        }
    }
    if (now - a->last_hb_sent_us >= 1000000ULL || a->last_hb_sent_us == 0) {
        send_heartbeat(a);
        a->last_hb_sent_us = now;
    }
    if (a->vehicle.known && now - a->last_ts_sent_us >= 500000ULL) { /* TIMESYNC request, 2 Hz */
        mavlink_message_t m;
        mavlink_msg_timesync_pack_chan((uint8_t)a->opt.sysid, (uint8_t)a->opt.compid, CHAN, &m, 0,
                                       (int64_t)now * 1000);
        send_msg(a, &a->vehicle, &m);
        a->last_ts_sent_us = now;
    }
}

static void cycle(app *a, int with_estimate)
{
    /* the controller's time is the vehicle's now (lock-step: its tick, which is the sample's time); the
     * setpoint is stamped with the sample it used (the vehicle matches it for the latency) */
    const unsigned long long vnow = vehicle_now(a);
    const unsigned long long stamp = with_estimate ? a->est.t_us : vnow;
    const int fly = a->state >= ST_ARM && a->state <= ST_HANDBACK;
    /* armed and not reported on the ground (EXTENDED_SYS_STATE; unknown counts as in the air) */
    const int flying = a->armed && a->landed_state != MAV_LANDED_STATE_ON_GROUND;
    float q[4], thrust = 0.f;
    const int engaged = spc_core_step(&a->core, vnow, with_estimate ? &a->est : NULL, flying, a->offboard && fly, q, &thrust);
    check_guard(a);
    if (engaged && !a->engaged_prev) {
        spc_status s;
        spc_core_status(&a->core, &s);
        a->engaged_t0 = s.engaged_at_s; /* the first engagement's: the mission's time 0 (a re-engagement resumes) */
        a->was_engaged = 1;
        ++a->engagements;
        say(a, "engaged at vehicle time %.3f s", a->engaged_t0);
    } else if (!engaged && a->engaged_prev) {
        /* handed back by the user or a failsafe: stream the level hover, do not ask again */
        ++a->disengagements;
        say(a, "disengaged (mode %d/%d, %s)", a->custom_main, a->custom_sub, a->armed ? "armed" : "disarmed");
    }
    a->engaged_prev = engaged;
    if (a->state >= ST_STREAM && a->state < ST_DONE) {
        send_setpoint(a, (uint32_t)(stamp / 1000ULL), q, thrust);
        const unsigned long long t = mono_us();
        if (a->last_sp_local_us != 0) {
            const unsigned long long gap = t - a->last_sp_local_us;
            if (gap > a->max_gap_us) { a->max_gap_us = gap; }
            if (gap > CYCLE_US + TIMER_SLACK_US) { ++a->gaps_over_cycle; }
        }
        a->last_sp_local_us = t;
        if (with_estimate) {
            unsigned long long lat = (t - a->est_recv_local_us) / 10ULL;
            if (lat >= LAT_BINS) { lat = LAT_BINS - 1; }
            ++a->lat_hist[lat];
            ++a->lat_n;
        }
    }
    a->last_cycle_us = local_us(a);
    ++a->cycles;
    if (!with_estimate) { ++a->cycles_timer; }
    if (a->log != NULL) {
        spc_status s;
        spc_core_status(&a->core, &s);
        const double tm = a->was_engaged ? 1e-6 * (double)vnow - a->engaged_t0 : (double)NAN;
        fprintf(a->log, "%.6f,%.6f,%d,%d,%d,%d,%d,%d,%d,%d,%d,%u,%u,%.5f,%.5f,%.5f,%.5f,%.5f,%.5f,%.6f,%.6f,%.6f,%.6f,%d,%.5f,%.5f,%.5f,%.5f\n",
                1e-6 * (double)vnow, tm, s.engaged, a->custom_main, a->armed, s.fallback, s.fault_flags, s.kf_status,
                s.mpc_status, s.mpc_iterations, s.plan_status, s.plans_committed, s.resets_handled,
                (double)s.payload_ref_ned[0], (double)s.payload_ref_ned[1], (double)s.payload_ref_ned[2],
                (double)s.payload_est_ned[0], (double)s.payload_est_ned[1], (double)s.payload_est_ned[2],
                (double)s.swing_est[0], (double)s.swing_est[1], (double)s.swing_est[2], (double)s.swing_est[3],
                with_estimate, (double)q[0], (double)q[1], (double)q[2], (double)q[3]);
    }
}

/* ---------------------------------------------------------------- set-up and statistics */

static int load_waypoints(app *a, const char *path)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        fprintf(stderr, "sp_companion: --waypoints %s: %s\n", path, strerror(errno));
        return -1;
    }
    static float rows[SPC_MAX_WAYPOINTS * 4];
    char line[512];
    int n = 0, lineno = 0;
    while (fgets(line, sizeof(line), f) != NULL) {
        ++lineno;
        float r[4];
        char extra = 0;
        if (line[0] == '#' || line[0] == '\n' || line[0] == '\r') { continue; }
        const int got = sscanf(line, " %f , %f , %f , %f %c", &r[0], &r[1], &r[2], &r[3], &extra);
        if (got != 4) {
            if (lineno == 1 && n == 0) { continue; } /* a header */
            fprintf(stderr, "sp_companion: --waypoints %s:%d: expected t, north, east, down\n", path, lineno);
            fclose(f);
            return -1;
        }
        if (n >= SPC_MAX_WAYPOINTS) {
            fprintf(stderr, "sp_companion: --waypoints %s: more than %d waypoints\n", path, SPC_MAX_WAYPOINTS);
            fclose(f);
            return -1;
        }
        memcpy(&rows[4 * n], r, sizeof(r));
        ++n;
    }
    fclose(f);
    if (spc_core_set_mission(&a->core, rows, n) != 0) {
        fprintf(stderr, "sp_companion: --waypoints %s: times must increase strictly and every value be finite\n", path);
        return -1;
    }
    say(a, "%d waypoints from %s", n, path);
    return 0;
}

static int open_udp(const char *host, int port)
{
    const int fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0) { return -1; }
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof(sa));
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, host, &sa.sin_addr) != 1 || bind(fd, (struct sockaddr *)&sa, sizeof(sa)) != 0) {
        close(fd);
        return -1;
    }
    const int rcv = 1 << 20;
    (void)setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcv, sizeof(rcv));
#ifdef SO_TIMESTAMPNS
    const int on = 1;
    (void)setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof(on));
#endif
    return fd;
}

static double lat_quantile(const app *a, double q)
{
    if (a->lat_n == 0) { return NAN; }
    const unsigned long target = (unsigned long)ceil(q * (double)a->lat_n);
    unsigned long acc = 0;
    for (int i = 0; i < LAT_BINS; ++i) {
        acc += a->lat_hist[i];
        if (acc >= target) { return 10.0 * (i + 0.5); }
    }
    return 10.0 * LAT_BINS;
}

static void write_stats(app *a, double wall_s)
{
    FILE *f = a->opt.stats_path ? fopen(a->opt.stats_path, "w") : stderr;
    if (f == NULL) { f = stderr; }
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    const double cpu = (double)ru.ru_utime.tv_sec + 1e-6 * (double)ru.ru_utime.tv_usec + (double)ru.ru_stime.tv_sec
                       + 1e-6 * (double)ru.ru_stime.tv_usec;
    spc_status s;
    spc_core_status(&a->core, &s);
    fprintf(f, "{\"state\": \"%s\", \"wall_s\": %.3f, \"cpu_s\": %.3f, \"cpu_fraction\": %.5f,\n", k_state_names[a->state],
            wall_s, cpu, wall_s > 0 ? cpu / wall_s : 0.0);
    fprintf(f, " \"cycles\": %lu, \"cycles_without_estimate\": %lu, \"setpoints\": %lu, \"engagements\": %lu, \"disengagements\": %lu,\n",
            a->cycles, a->cycles_timer, a->setpoints, a->engagements, a->disengagements);
    fprintf(f, " \"setpoint_gap_max_us\": %llu, \"setpoint_gaps_over_15ms\": %lu,\n", a->max_gap_us, a->gaps_over_cycle);
    fprintf(f, " \"socket_wait_us\": {\"max\": %lld, \"over_5ms\": %lu, \"over_10ms\": %lu},\n", a->sock_wait_max_us,
            a->sock_wait_over_5ms, a->sock_wait_over_10ms);
    fprintf(f, " \"estimate_to_setpoint_us\": {\"n\": %lu, \"median\": %.1f, \"p99\": %.1f, \"max\": %.1f},\n", a->lat_n,
            lat_quantile(a, 0.5), lat_quantile(a, 0.99), lat_quantile(a, 1.0));
    fprintf(f, " \"timesync\": {\"valid\": %d, \"offset_us\": %lld, \"best_rtt_us\": %llu},\n", a->offset_valid, a->offset_us,
            a->best_rtt_us);
    fprintf(f, " \"link\": {\"datagrams\": %lu, \"bad_crc\": %lu, \"unknown\": %lu, \"bad_signature\": %lu, \"foreign\": %lu, "
               "\"malformed\": %lu, \"send_errors\": %lu, \"stale_estimates\": %lu, \"positions_invalid\": %lu, \"future_estimates\": %lu, \"other_frames\": %lu, \"signing\": %d,\n",
            a->n.datagrams, a->n.bad_crc, a->n.unknown, a->n.bad_signature, a->n.foreign, a->n.malformed, a->n.send_errors,
            a->n.stale_estimates, a->n.position_invalid, a->n.future_estimates, a->n.other_frames, a->opt.signing);
    fprintf(f, "  \"received\": {");
    for (int i = 0; i < M_COUNT; ++i) { fprintf(f, "%s\"%s\": %lu", i ? ", " : "", k_msg_names[i], a->n.rx[i]); }
    fprintf(f, "},\n  \"sent\": {");
    for (int i = 0; i < M_COUNT; ++i) { fprintf(f, "%s\"%s\": %lu", i ? ", " : "", k_msg_names[i], a->n.tx[i]); }
    fprintf(f, "}},\n");
    fprintf(f, " \"missions\": {\"accepted\": %lu, \"rejected\": %lu},\n", a->missions_accepted, a->missions_rejected);
    fprintf(f, " \"guard\": {\"mismatch\": %d, \"fired\": %u, \"statustexts\": %lu, \"nis_ratio\": %.4f, \"mass_error\": %.4f},\n",
            s.guard_mismatch, s.guard_fired, a->statustexts, (double)s.guard_nis_ratio, (double)s.guard_mass_error);
    fprintf(f, " \"controller\": {\"plans_requested\": %u, \"plans_committed\": %u, \"plans_discarded\": %u, \"plan_status\": %d, "
               "\"resets_handled\": %u, \"fallback\": %d, \"engaged_at_s\": %.6f},\n",
            s.plans_requested, s.plans_committed, s.plans_discarded, s.plan_status, s.resets_handled, s.fallback, a->engaged_t0);
    fprintf(f, " \"acks\": {\"set_mode\": %d, \"arm\": %d, \"message_interval\": %d}}\n", a->last_ack_result[0],
            a->last_ack_result[1], a->last_ack_result[2]);
    if (f != stderr) { fclose(f); }
}

static int wait_tick(app *a, uint32_t *seq, struct sockaddr_in *from)
{
    /* lock-step: block until the vehicle's next tick (MAVLink datagrams are handled meanwhile) */
    int idle = 0;
    for (;;) {
        struct pollfd p[2] = {{a->clock_fd, POLLIN, 0}, {a->fd, POLLIN, 0}};
        const int r = poll(p, 2, 200);
        if (r < 0 && errno != EINTR) { return -1; }
        /* handed back: idle on the vehicle's clock until it stops ticking (2 s); stopped by a signal
         * while the vehicle does not tick (gone, or never there): exit */
        if (r == 0 && ((a->state == ST_DONE && ++idle >= 10) || g_stop)) { return -1; }
        if (r > 0 && (p[1].revents & POLLIN)) { poll_link(a); }
        if (r > 0 && (p[0].revents & POLLIN)) {
            uint8_t b[16];
            socklen_t fl = sizeof(*from);
            const ssize_t n = recvfrom(a->clock_fd, b, sizeof(b), 0, (struct sockaddr *)from, &fl);
            uint32_t magic = 0;
            uint64_t t = 0;
            if (n != 16) { continue; }
            memcpy(&magic, b, 4);
            memcpy(seq, b + 4, 4);
            memcpy(&t, b + 8, 8);
            if (magic != TICK_MAGIC) { continue; }
            a->lock_now_us = t;
            return 0;
        }
    }
}

static void send_done(app *a, uint32_t seq, const struct sockaddr_in *to)
{
    uint8_t b[16];
    const uint32_t magic = DONE_MAGIC;
    const uint64_t t = a->lock_now_us;
    memcpy(b, &magic, 4);
    memcpy(b + 4, &seq, 4);
    memcpy(b + 8, &t, 8);
    (void)sendto(a->clock_fd, b, sizeof(b), 0, (const struct sockaddr *)to, sizeof(*to));
}

int main(int argc, char **argv)
{
    app *a = &g_app;
    if (parse_options(argc, argv, &a->opt) != 0) { return 2; }
    spc_core_init(&a->core, &a->opt.prm);
    a->last_ack_result[0] = a->last_ack_result[1] = a->last_ack_result[2] = -1; /* never acked */
    if (a->opt.waypoints != NULL && load_waypoints(a, a->opt.waypoints) != 0) { return 2; }
    a->fd = open_udp(a->opt.listen_host, a->opt.listen_port);
    if (a->fd < 0) {
        fprintf(stderr, "sp_companion: --listen %s:%d: %s\n", a->opt.listen_host, a->opt.listen_port, strerror(errno));
        return 2;
    }
    if (a->opt.lockstep_port) {
        a->clock_fd = open_udp("127.0.0.1", a->opt.lockstep_port);
        if (a->clock_fd < 0) {
            fprintf(stderr, "sp_companion: --lockstep %d: %s\n", a->opt.lockstep_port, strerror(errno));
            return 2;
        }
    }
    a->vehicle.sysid = (uint8_t)a->opt.target_system;
    a->vehicle.compid = (uint8_t)a->opt.target_component;
    if (a->opt.vehicle_port) {
        a->vehicle.addr.sin_family = AF_INET;
        a->vehicle.addr.sin_port = htons((uint16_t)a->opt.vehicle_port);
        if (inet_pton(AF_INET, a->opt.vehicle_host, &a->vehicle.addr.sin_addr) != 1) {
            fprintf(stderr, "sp_companion: --vehicle %s: not an IPv4 address\n", a->opt.vehicle_host);
            return 2;
        }
        a->vehicle.known = 1;
    }
    if (a->opt.signing) {
        struct timespec wall;
        clock_gettime(CLOCK_REALTIME, &wall);
        if (wall.tv_sec < 1420070400) { /* signing timestamps count from 2015: a clock before that signs nothing usable */
            fprintf(stderr, "sp_companion: --signing-key: the wall clock reads before 2015 (no RTC, no NTP yet?): set it first\n");
            return 2;
        }
        a->sig.flags = MAVLINK_SIGNING_FLAG_SIGN_OUTGOING;
        a->sig.link_id = 0;
        /* 10 us units since 2015-01-01 (MAVLink message signing) */
        a->sig.timestamp = ((uint64_t)wall.tv_sec - 1420070400ULL) * 100000ULL + (uint64_t)wall.tv_nsec / 10000ULL;
        memcpy(a->sig.secret_key, a->opt.key, 32);
        a->sig.accept_unsigned_callback = NULL; /* every frame must be signed with the key */
        mavlink_status_t *st = mavlink_get_channel_status(CHAN);
        st->signing = &a->sig;
        st->signing_streams = &a->streams;
    }
    if (a->opt.log_path != NULL) {
        a->log = fopen(a->opt.log_path, "w");
        if (a->log == NULL) {
            fprintf(stderr, "sp_companion: --log %s: %s\n", a->opt.log_path, strerror(errno));
            return 2;
        }
        (void)setvbuf(a->log, NULL, _IOFBF, 1U << 20); /* few, large writes from the control loop */
        fprintf(a->log, "t_vehicle_s,t_mission_s,engaged,px4_main_mode,armed,fallback,fault_flags,kf_status,mpc_status,"
                        "mpc_iterations,plan_status,plans_committed,resets_handled,ref_n,ref_e,ref_d,payload_est_n,"
                        "payload_est_e,payload_est_d,theta_l,phi_l,dtheta_l,dphi_l,with_estimate,q_w,q_x,q_y,q_z\n");
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    const int prc = spc_core_start_planner(&a->core);
    if (prc != 0) {
        fprintf(stderr, "sp_companion: planner thread: %s\n", strerror(prc));
        return 1;
    }
    if (a->opt.rt_priority) { /* after the planner thread is created: it keeps the normal policy */
        struct sched_param sp;
        memset(&sp, 0, sizeof(sp));
        sp.sched_priority = a->opt.rt_priority;
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0 || mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
            fprintf(stderr, "sp_companion: --rt-priority %d: %s (needs CAP_SYS_NICE and CAP_IPC_LOCK or root)\n",
                    a->opt.rt_priority, strerror(errno));
            spc_core_stop_planner(&a->core);
            return 2;
        }
    }
    a->start_local_us = mono_us();
    say(a, "listening on %s:%d for system %d component %d%s%s", a->opt.listen_host, a->opt.listen_port, a->opt.target_system,
        a->opt.target_component, a->opt.signing ? ", signed" : "", a->opt.lockstep_port ? ", lock-step" : "");

    while (a->state != ST_DONE || a->opt.lockstep_port) {
        if (a->opt.lockstep_port) {
            uint32_t seq = 0;
            struct sockaddr_in from;
            if (wait_tick(a, &seq, &from) != 0) { break; }
            poll_link(a);
            sequence(a);
            const int est = a->est_new;
            a->est_new = 0;
            if (est || (a->state >= ST_STREAM && a->lock_now_us >= a->last_cycle_us + CYCLE_US)) { cycle(a, est); }
            send_done(a, seq, &from);
        } else {
            const unsigned long long now = mono_us();
            const unsigned long long due = a->last_cycle_us + CYCLE_US + TIMER_SLACK_US;
            int timeout_ms = 2;
            if (a->state >= ST_STREAM && due > now) { timeout_ms = (int)((due - now + 999ULL) / 1000ULL); }
            if (a->state >= ST_STREAM && due <= now) { timeout_ms = 0; }
            struct pollfd p = {a->fd, POLLIN, 0};
            const int r = poll(&p, 1, timeout_ms);
            if (r > 0) { poll_link(a); }
            sequence(a);
            if (a->est_new) {
                a->est_new = 0;
                cycle(a, 1);
            } else if (a->state >= ST_STREAM && mono_us() >= a->last_cycle_us + CYCLE_US + TIMER_SLACK_US) {
                cycle(a, 0);
            }
        }
    }
    spc_core_stop_planner(&a->core);
    if (a->log != NULL) { fclose(a->log); }
    write_stats(a, 1e-6 * (double)(mono_us() - a->start_local_us));
    close(a->fd);
    if (a->clock_fd > 0) { close(a->clock_fd); }
    return a->was_engaged ? 0 : 3;
}
