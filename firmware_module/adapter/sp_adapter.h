/*
 * sp_adapter.h -- everything between PX4 (or a companion computer) and the generated code that is
 * not PX4 wiring: frames, attitude, thrust mapping, plan hand-over, watchdog and fallback.
 * Plain C99, no heap, float32 (the precision of PX4's topics), prefix sp_ad_.
 *
 * Frames.  PX4: world NED, body FRD, quaternions Hamilton (w x y z) rotating FRD into NED.
 * Model:    world M with x forward at the held heading psi_h (NED yaw of the vehicle, [rad]), y left,
 *           z up; body FLU.  p_M = T p_NED with T = [[c, s, 0], [s, -c, 0], [0, 0, -1]],
 *           c = cos(psi_h), s = sin(psi_h) (T is its own inverse), and R_M = T R_NED D,
 *           D = diag(1, -1, -1) (FLU <-> FRD).  The model's attitude is R_M = Ry(theta) Rx(phi):
 *           theta > 0 tilts the thrust forward (nose down), phi > 0 tilts it to the right (-y_M).
 */
#ifndef SP_ADAPTER_H
#define SP_ADAPTER_H

#ifdef __cplusplus
extern "C" {
#endif

#ifndef SP_AD_PLAN_MAX
#define SP_AD_PLAN_MAX 301 /* stages of a plan the buffer holds (the planner's N + 1) */
#endif

/* ---- frames and attitude ---- */

/** p_M = T p_NED for positions or velocities (3). */
void sp_ad_ned_to_model(float psi_h, const float ned[3], float model[3]);
/** p_NED = T p_M. */
void sp_ad_model_to_ned(float psi_h, const float model[3], float ned[3]);
/**
 * Pitch theta and roll phi [rad] of the model from a PX4 attitude quaternion; yaw_err [rad] is the
 * heading error against psi_h (may be NULL).  Returns 0 if q is not finite or not normalizable.
 */
int sp_ad_quat_to_tilt(float psi_h, const float q[4], float *theta, float *phi, float *yaw_err);
/** NED heading (yaw of the ZYX decomposition) [rad] of a PX4 attitude q; 0 if q is unusable. */
int sp_ad_quat_heading(const float q[4], float *yaw);
/** a wrapped into [-pi, pi] [rad]. */
float sp_ad_wrap_pi(float a);
/** The PX4 attitude set point q_d (w x y z) for the model's theta, phi at the held heading psi_h. */
void sp_ad_tilt_to_quat(float psi_h, float theta, float phi, float q[4]);

/*
 * The model frame and the held heading apart.  psi_f [rad] is the NED yaw of the model frame M
 * (fixed while the module runs: the filter's state lives in it); psi_h [rad] is the heading the
 * vehicle holds (it moves by delta_heading on an estimator heading reset, as PX4's position
 * controller moves its yaw set point, while M and the positions in it stay).  The model's
 * (theta, phi) describe the thrust direction in M: t_M = (cos phi sin theta, -sin phi, cos phi cos theta)
 * (z up), i.e. the third column of Ry(theta) Rx(phi).  With psi_f = psi_h these functions agree
 * with sp_ad_quat_to_tilt / sp_ad_tilt_to_quat at zero yaw error.
 */
/** Model tilt (theta, phi) [rad] of the thrust direction of a PX4 attitude q (FRD -> NED) in frame psi_f. 0 if q is unusable. */
int sp_ad_thrust_tilt(float psi_f, const float q[4], float *theta, float *phi);
/**
 * q_d (w x y z, w >= 0) whose thrust direction has model tilt (theta, phi) in frame psi_f and whose
 * heading is psi_h: PX4's construction of an attitude from a body z axis and a yaw (body x in the
 * vertical plane of the heading, as ControlMath::bodyzToAttitude in mc_pos_control).
 */
void sp_ad_thrust_attitude(float psi_f, float psi_h, float theta, float phi, float q[4]);

/* ---- thrust: newtons <-> normalized throttle, linear through the hover point ---- */

typedef struct sp_ad_thrust_map {
    float hover_thrust_n;  /* [N] the model's hover thrust (m_u + m_l + m_c) g */
    float hover_throttle;  /* [-] PX4's hover throttle (MPC_THR_HOVER or the hover thrust estimate) */
    float throttle_min;    /* [-] */
    float throttle_max;    /* [-] */
} sp_ad_thrust_map;

/** throttle = F / F_hover * hover_throttle, clamped; NaN/Inf gives the hover throttle. */
float sp_ad_newton_to_throttle(const sp_ad_thrust_map *m, float f_n);
/** F = throttle / hover_throttle * F_hover. */
float sp_ad_throttle_to_newton(const sp_ad_thrust_map *m, float throttle);

/*
 * ---- plan hand-over: a double buffer (one writer thread, one reader thread) ----
 * A plan takes over at its t_start (the planner starts it T_PLAN ahead of the state it plans from);
 * until then the reader keeps the previous plan, as the simulation's loop does.  Not synchronized
 * by itself: the caller holds one lock around sp_ad_plan_write_slot, sp_ad_plan_commit,
 * sp_ad_plan_reference, sp_ad_plan_shift and sp_ad_plan_clear (each a few instructions, the
 * reference 50 interpolated stages), and fills the slot sp_ad_plan_write_slot returned without the
 * lock: the reader reads it only after the commit.
 */

typedef struct sp_ad_plan {
    double t_start;                      /* [s] time of stage 0 on the controller's clock (double: hours of flight at us resolution) */
    float ts;                            /* [s] stage length */
    int n;                               /* stages (<= SP_AD_PLAN_MAX) */
    float payload[SP_AD_PLAN_MAX * 3];   /* [m] payload position per stage, model frame */
    float u[SP_AD_PLAN_MAX * 3];         /* [rad, rad, N] command per stage */
    double hold_t;                       /* [s] from this time on the reference is `hold` (the last waypoint within
                                          * the plan's horizon, reached: the plan beyond it is free of waypoints);
                                          * +Inf (HUGE_VAL) for none */
    float hold[6];                       /* payload position [m] (model frame), hover command [rad, rad, N] */
} sp_ad_plan;

typedef struct sp_ad_plan_buffer {
    sp_ad_plan slot[2];
    int read;        /* the newest committed plan (0 or 1) */
    int has_plan;    /* slot[read] holds a plan */
    int has_prev;    /* slot[1 - read] holds the plan before it */
    double last_t;   /* [s] the reader's latest time */
} sp_ad_plan_buffer;

void sp_ad_plan_buffer_init(sp_ad_plan_buffer *b);
/**
 * The slot the writer may fill, or NULL while the reader may still read it: the newest plan has
 * not started yet at the reader's latest time, so the plan before it is still in use.
 */
sp_ad_plan *sp_ad_plan_write_slot(sp_ad_plan_buffer *b);
/** Publish the filled slot: the newest plan; the one before it stays readable until it starts. */
void sp_ad_plan_commit(sp_ad_plan_buffer *b);
/**
 * Reference of the MPC for its stages 1..n_stages at times t + k ts_mpc (k = 1..n_stages) from the
 * plan in force at t (the newest once t >= its t_start, else the one before it), linear between
 * plan stages and held at its ends, and `hold` from the plan's hold_t on: ref (n_stages x 6) =
 * payload position, command.  Returns 0 (and writes nothing) when no plan was committed yet.
 */
int sp_ad_plan_reference(sp_ad_plan_buffer *b, double t, float ts_mpc, int n_stages, float *ref);
/** Move the plans' payload positions by d (model frame [m]) after an estimator position reset. */
void sp_ad_plan_shift(sp_ad_plan_buffer *b, const float d[3]);
/** Forget the plan (the reference falls back to hover until the next commit). */
void sp_ad_plan_clear(sp_ad_plan_buffer *b);

/**
 * The reference's first seconds after the controller takes over: stage k's payload position moves
 * from `from` (the payload where it is, model frame [m]) to the plan's by the weight
 * a_k = clamp((t_since + (k + 1) ts_mpc) / t_ramp, 0, 1), commands unchanged; a re-entry several
 * centimetres from the held waypoint then starts without a step.  t_since [s] since engagement.
 */
void sp_ad_reference_ramp(float *ref, int n_stages, const float from[3], float ts_mpc, float t_since, float t_ramp);

/* ---- waypoints handed to the planner ---- */

/**
 * The waypoints that matter for a plan over [0, horizon] (t_rel [s]: their times relative to the
 * plan's start, increasing): from the last one at or before -margin to the first one after
 * horizon + margin, at most cap.  Writes the index of the first into *first and returns the count
 * (0 for n < 1).  The simulation's planner hand-over (codegen/sim/closedloop.py) selects the same.
 */
int sp_ad_waypoint_window(const float *t_rel, int n, float horizon, float margin, int cap, int *first);

/* ---- watchdog and fallback ---- */

enum sp_ad_mode {
    SP_AD_NORMAL = 0,     /* track the current plan */
    SP_AD_HOLD_PLAN = 1,  /* inputs stale or solver failing: keep tracking the last good plan (in time) */
    SP_AD_HOVER = 2       /* the fault lasted longer than hold_time: hover over the payload's last position */
};
enum sp_ad_flag {
    SP_AD_FLAG_POS_STALE = 1, SP_AD_FLAG_ATT_STALE = 2, SP_AD_FLAG_SOLVER = 4, SP_AD_FLAG_EST_RESET = 8,
    SP_AD_FLAG_BAD_SETPOINT = 16
};

typedef struct sp_ad_watchdog_cfg {
    float pos_timeout;        /* [s] largest age of the local position */
    float att_timeout;        /* [s] largest age of the attitude */
    int max_solver_failures;  /* consecutive failed MPC solves before the fault */
    float hold_time;          /* [s] time in HOLD_PLAN before HOVER */
    float recover_time;       /* [s] fault-free time before NORMAL again */
} sp_ad_watchdog_cfg;

typedef struct sp_ad_watchdog {
    int mode;                 /* enum sp_ad_mode */
    int flags;                /* enum sp_ad_flag bits of the last update */
    int solver_failures;
    unsigned int reset_counter;
    unsigned long long fault_since; /* [us] (C99: at least 64 bits, like PX4's hrt_abstime) */
    unsigned long long ok_since;    /* [us] */
} sp_ad_watchdog;

void sp_ad_watchdog_init(sp_ad_watchdog *w, unsigned int reset_counter);
/**
 * One update at time now_us [us] (PX4's hrt clock: integer, so a hold of 2 s is 2 s after days of
 * flight): ages of the inputs [s], whether the MPC solve succeeded, and the estimator's reset counter
 * (a change is a reset: the caller moves its state into the new frame).  Returns the mode.
 */
int sp_ad_watchdog_update(sp_ad_watchdog *w, const sp_ad_watchdog_cfg *c, unsigned long long now_us, float pos_age,
                          float att_age, int solver_ok, unsigned int reset_counter);

/* ---- hover throttle: which source PX4's users expect ---- */

/**
 * The hover throttle of the thrust map: param_override > 0 (the module's PMPC_THR_HOV) wins; a
 * negative override takes the hover thrust estimate when it is valid and finite, else PX4's
 * MPC_THR_HOVER (mpc_thr_hover); zero takes MPC_THR_HOVER.
 */
float sp_ad_hover_throttle(float param_override, int estimate_valid, float estimate, float mpc_thr_hover);

/**
 * The attitude and thrust set point for PX4 from a command (theta, phi [rad], F [N]): q_d and
 * thrust_body[3] (thrust_body[2] = -throttle).  A non-finite command is replaced by the level
 * hover command and reported by the return value 0.
 */
int sp_ad_setpoint(float psi_h, const sp_ad_thrust_map *m, const float u_cmd[3], float q_d[4], float thrust_body[3]);
/** As sp_ad_setpoint, with the model frame psi_f apart from the held heading psi_h (sp_ad_thrust_attitude). */
int sp_ad_setpoint_frame(float psi_f, float psi_h, const sp_ad_thrust_map *m, const float u_cmd[3], float q_d[4],
                         float thrust_body[3]);
/**
 * The command (theta, phi [rad], F [N]) a PX4 attitude set point asks for, in frame psi_f: its
 * thrust direction's model tilt and |thrust_body| through the thrust map (what the filter is fed
 * while another controller flies).  Returns 0 (and the hover command) if the set point is unusable.
 */
int sp_ad_command_of_setpoint(float psi_f, const sp_ad_thrust_map *m, const float q_d[4], const float thrust_body[3],
                              float u[3]);

#ifdef __cplusplus
}
#endif

#endif /* SP_ADAPTER_H */
