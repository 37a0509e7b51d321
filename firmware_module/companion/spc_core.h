/*
 * spc_core.h -- the controller of sp_companion without any I/O: the generated filter, MPC and
 * planner behind the adapter, as the PX4 module (firmware_module/src/modules/payload_mpc) runs them,
 * fed by PX4's estimate as it arrives over MAVLink (ODOMETRY: local NED position and velocity, the
 * attitude FRD -> NED, the estimator's reset counter, the sample time).
 *
 * Threads: spc_core_step and the other calls run on the companion's main loop; the planner runs on
 * its own thread (spc_core_start_planner), handed requests and plans under one mutex.
 * Clock: every time is the vehicle's, in microseconds since its boot (the ODOMETRY time base; the
 * caller converts through TIMESYNC or, in lock-step, gets it from the vehicle).
 */
#ifndef SPC_CORE_H
#define SPC_CORE_H

#include <pthread.h>

#include "sp_adapter.h"
#include "sp_kf.h"
#include "sp_mpc.h"
#include "sp_plan.h"

#define SPC_MAX_WAYPOINTS 1024 /* waypoints of a mission (the planner sees a window of SP_PLAN_MAX_WP of them) */

/** PX4's estimate of the vehicle, as one ODOMETRY message carries it (NaN position or q: not valid). */
typedef struct spc_estimate {
    unsigned long long t_us;  /* [us] sample time, vehicle clock */
    float pos[3];             /* [m] local NED; NaN when not usable (its variance too large) */
    float pos_reported[3];    /* [m] local NED as reported, usable or not: the reset deltas (NaN: none) */
    float vel[3];             /* [m/s] local NED */
    float q[4];               /* attitude FRD -> NED, w x y z */
    unsigned int reset_counter;
} spc_estimate;

/** Tuning that PX4 users set as parameters (the module's PMPC_* and PX4's MPC_*; defaults in spc_core_defaults). */
typedef struct spc_params {
    float hover_throttle;     /* [-] MPC_THR_HOVER of the vehicle */
    float throttle_min;       /* [-] MPC_THR_MIN */
    float throttle_max;       /* [-] MPC_THR_MAX */
    float pos_timeout;        /* [s] PMPC_POS_TOUT: largest age of the position */
    float att_timeout;        /* [s] PMPC_ATT_TOUT: largest age of the attitude */
    float hold_time;          /* [s] PMPC_HOLD_T: time on the last plan before hovering */
    float engage_ramp;        /* [s] the reference moves from the payload to the plan over this after engagement */
    int lockstep;             /* 1: a plan is waited for at its start time (deterministic runs on the vehicle's clock) */
} spc_params;

void spc_core_defaults(spc_params *p);

typedef struct spc_status {
    int engaged;
    int fallback;             /* enum sp_ad_mode */
    int fault_flags;          /* enum sp_ad_flag */
    int kf_status, mpc_status, mpc_iterations;
    int plan_status, plan_iterations;
    unsigned int plans_committed, plans_discarded, plans_requested;
    unsigned int resets_handled;
    float payload_ref_ned[3]; /* [m] the MPC's first reference stage */
    float payload_est_ned[3]; /* [m] the payload as the filter sees it */
    float swing_est[4];       /* theta_l phi_l [rad], dtheta_l dphi_l [rad/s] */
    float heading_hold;       /* [rad] */
    double engaged_at_s;      /* [s] vehicle time of the engagement */
    int guard_mismatch;       /* 1: the filter's mismatch guard declares "payload configuration does not match" */
    unsigned int guard_fired; /* times it declared a mismatch since the filter started */
    float guard_nis_ratio;    /* its NIS window per degree of freedom [-] */
    float guard_mass_error;   /* the payload-mass error its disturbance estimate implies, a fraction [-] */
} spc_status;

typedef struct spc_core {
    spc_params prm;
    /* filter, MPC (main loop only) */
    sp_kf_state kf;
    sp_kf_workspace kf_work;
    sp_mpc_memory mpc_mem;
    sp_mpc_workspace mpc_work;
    sp_mpc_output mpc_out;
    sp_mpc_real u_sent[SP_MPC_NU];
    sp_mpc_real ref[SP_MPC_N * SP_MPC_NYT];
    float ref_f[SP_MPC_N * SP_MPC_NYT];
    sp_ad_thrust_map map;
    sp_ad_watchdog wd;
    int kf_running, frame_set, have_prev, engaged, first_plan, mpc_status, kf_status;
    float psi_f, psi_h;                      /* [rad] model frame, held heading */
    float hover_pos[3], engage_pos[3];       /* [m] model frame */
    double engage_t, next_plan_t;            /* [s] vehicle time: this engagement (the reference's ramp), the next plan */
    double mission_t0;                       /* [s] vehicle time of the first engagement: the mission's time 0 */
    int mission_started;
    unsigned long long last_sample_us, last_pos_us, last_att_us;
    spc_estimate prev;                       /* the previous estimate (reset deltas) */
    unsigned int resets_handled;
    int pos_reset_pending;                   /* a reset came with an unusable position: moved at the next usable one */

    /* shared with the planner thread: everything below under `lock` */
    pthread_mutex_t lock;
    pthread_cond_t wake, done;
    pthread_t thread;
    int thread_running, quit;
    sp_ad_plan_buffer plans;
    unsigned int request, served, finished;  /* planner requests: issued, taken, finished */
    int request_valid;
    double request_t_start;                  /* [s] */
    float request_xi0[SP_PLAN_NXA];
    unsigned int frame_epoch, request_epoch;
    int n_wp;                                /* the mission: rows t [s since engagement], north, east, down [m] */
    float wp[SPC_MAX_WAYPOINTS * 4];
    int plan_status, plan_iterations;
    unsigned int plans_committed, plans_discarded;
    /* planner thread only */
    float wp_rel[SPC_MAX_WAYPOINTS];
    sp_plan_real plan_wp[SP_PLAN_MAX_WP * SP_PLAN_WP_STRIDE];
    sp_plan_real plan_xi0[SP_PLAN_NXA];
} spc_core;

/** Initialize (no thread yet).  The planner's workspace is static (one core per process). */
void spc_core_init(spc_core *c, const spc_params *p);
/** Start / stop the planner thread.  Returns 0 or an errno value. */
int spc_core_start_planner(spc_core *c);
void spc_core_stop_planner(spc_core *c);

/**
 * Replace the mission (times since engagement [s], strictly increasing; local NED [m]).
 * Returns 0, or -1 if n is out of [0, SPC_MAX_WAYPOINTS] or a row is not finite / not increasing
 * (the mission is then unchanged).
 */
int spc_core_set_mission(spc_core *c, const float *rows, int n);

/**
 * One control cycle at vehicle time now_us (the reference, the plans and the inputs' ages are at
 * now_us; the filter runs on the estimate's sample time).  est: a new estimate, or NULL (none
 * arrived: the filter predicts to now_us, the watchdog ages the inputs).  armed: the vehicle is armed (flying); offboard: PX4 is
 * in OFFBOARD (the setpoints are flown).  Writes the attitude setpoint to send (q_d w x y z, FRD ->
 * NED, normalized thrust); returns 1 if the controller is engaged (the MPC's command), 0 if the
 * setpoint is the level hover at the current heading (before engagement or after a hand-back).
 */
int spc_core_step(spc_core *c, unsigned long long now_us, const spc_estimate *est, int armed, int offboard,
                  float q_d[4], float *thrust);

void spc_core_status(spc_core *c, spc_status *s);

#endif /* SPC_CORE_H */
