/*
 * module_sim.h -- the flight harness of the PX4 module (not a PX4 interface): the compiled
 * PayloadMpc class on the PX4 stand-in's runtime (host_tests/px4_standin), with a stand-in of
 * Commander's external-mode management, driven by a simulation (codegen/sim/module_loop.py through
 * cffi).  Plain C declarations; times are PX4's hrt microseconds, frames NED / FRD as PX4's topics.
 *
 * Lock-step: between calls nothing runs; msim_advance_to(t) runs every work item and task due up to
 * t (the module's controller on each vehicle_local_position, its planner task, the Commander
 * stand-in every 10 ms) and returns when all wait beyond t.
 */
#ifndef MODULE_SIM_H
#define MODULE_SIM_H

#ifdef __cplusplus
extern "C" {
#endif

typedef struct msim_lpos {
    unsigned long long t_us;              /* timestamp and timestamp_sample */
    float x, y, z, vx, vy, vz;            /* [m], [m/s] NED */
    float heading;                        /* [rad] */
    int xy_valid, z_valid;
    float delta_xy[2], delta_z, delta_heading;
    unsigned char xy_reset_counter, z_reset_counter, heading_reset_counter;
} msim_lpos;

typedef struct msim_status {              /* the module's payload_mpc_status */
    unsigned long long timestamp;
    int engaged, mode_id, fallback, fault_flags, kf_status, mpc_status, plan_status, mpc_iterations, plan_iterations;
    unsigned int plans_committed, plans_discarded, resets_handled;
    float payload_ref[3], payload_est[3], heading_hold;
    float swing_est[4];
} msim_status;

typedef struct msim_commander {           /* the Commander stand-in's view */
    int nav_state, arming_state;
    int mode_id;                          /* the registered external mode's nav_state, -1 none */
    int setpoint_type, setpoint_timeout_ms;
    int mode_can_run, mode_unresponsive;
    unsigned int registrations, unregistrations, arming_requests, arming_replies, failsafes;
    int last_failsafe_reason;             /* 0 none, 1 set points stopped, 2 mode cannot run, 3 unresponsive, 4 unregistered */
} msim_commander;

/** A fresh PX4: the runtime reset to time 0, parameters at their defaults, the Commander stand-in
 *  running with the vehicle armed, in the air, in nav_state (e.g. POSCTL = 2).  concurrent: the
 *  threads runnable at one instant run at once (as on PX4's lock-step SITL; for ThreadSanitizer to
 *  see races between them; not deterministic), else one after another (deterministic). */
int msim_init(int nav_state, int concurrent);
/** Free everything (the runtime reset). */
void msim_shutdown(void);
/** A shell command ("payload_mpc start", "payload_mpc stop", "payload_mpc status"), run to its end
 *  with the clock advanced only for its own sleeps; returns its exit code. */
int msim_command(const char *line);
/** Start a shell command in its own task (it runs on while the simulation flies, as on a vehicle:
 *  `payload_mpc stop` waits for the module to leave): a handle >= 0, or -1. */
int msim_command_start(const char *line);
/** 1 and *ret its exit code once the command has returned, 0 while it runs, -1 for a bad handle. */
int msim_command_status(int handle, int *ret);
int msim_param_set_float(const char *name, float v);
int msim_param_set_int(const char *name, int v);

void msim_publish_local_position(const msim_lpos *p);
void msim_publish_attitude(unsigned long long t_us, const float q[4]);
/** mc_pos_control's vehicle_attitude_setpoint while it is in charge (the caller decides when). */
void msim_publish_other_setpoint(unsigned long long t_us, const float q_d[4], const float thrust_body[3]);
void msim_publish_hover_thrust(unsigned long long t_us, float hover_thrust, int valid);
/** payload_waypoints: n (1..64) waypoints, times [s] after t0_us, NED [m]; -1 if n is out of range. */
int msim_publish_waypoints(unsigned long long t_us, unsigned long long t0_us, int n, const float *t, const float *north,
                           const float *east, const float *down);

/** Lock-step to t_us; -1 if t_us is in the past. */
int msim_advance_to(unsigned long long t_us);
/** Run what is due before t_us and set the clock to t_us, leaving what is due at t_us pending: the
 *  sensor data published next (stamped t_us) then runs in one wave with it at msim_advance_to(t_us),
 *  with hrt_absolute_time() = t_us, as on a vehicle. */
int msim_advance_before(unsigned long long t_us);

/** The latest vehicle_attitude_setpoint (whoever published it): its generation (0: none yet). */
long long msim_attitude_setpoint(float q_d[4], float thrust_body[3], unsigned long long *timestamp);
/** The latest payload_mpc_status: its generation (0: none yet). */
long long msim_module_status(msim_status *s);

/** The user's mode switch (VEHICLE_CMD_SET_NAV_STATE): 0 accepted, 1 denied. */
int msim_request_nav_state(int nav_state);
void msim_commander_state(msim_commander *c);

/** perf counters: count, and record i (name up to 63 chars). */
int msim_perf_count(void);
int msim_perf(int i, char name[64], unsigned long long *events, unsigned long long *cpu_total_ns,
              unsigned long long *cpu_max_ns);
/** captured PX4_INFO/WARN/ERR lines since the last call */
unsigned long msim_log_take(char *buf, unsigned long size);

#ifdef __cplusplus
}
#endif

#endif /* MODULE_SIM_H */
