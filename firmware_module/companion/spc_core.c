/*
 * spc_core.c -- the companion's controller: the PX4 module's control cycle (PayloadMpc.cpp) on
 * PX4's estimate as MAVLink carries it.  What differs from the module, and why:
 * - ODOMETRY carries one reset counter for all of the estimator's resets and no deltas
 *   (streams/ODOMETRY.hpp: the sum of EKF2's quaternion, velocity and position reset counters), so
 *   on a change the position delta is the new sample less the filter's position predicted over the
 *   sample interval (its error: about one sample's noise), and the heading delta the jump of the
 *   reported yaw; both are applied as the module applies PX4's deltas (filter, plans, hover point
 *   and mission translated; the held heading turned).
 * - Estimates can be lost on the link: a cycle without one predicts the filter to the cycle's time
 *   (the module always has a local position, valid or not, at 100 Hz).
 * - The vehicle's setpoint before engagement is not read back: the filter is fed the hover command
 *   until the controller engages (PX4 flies Hold on its own position controller then).
 */
#define _POSIX_C_SOURCE 200809L
#include "spc_core.h"

#include <math.h>
#include <string.h>

#if SP_PLAN_N + 1 > SP_AD_PLAN_MAX
#error "the adapter's plan buffer (SP_AD_PLAN_MAX) is shorter than the planner's horizon: define SP_AD_PLAN_MAX >= SP_PLAN_N + 1"
#endif

static sp_plan_workspace g_plan_work; /* 35 KB (float, with its output 66 KB): static storage, one planner per process */
static sp_plan_output g_plan_out;

/* The steady-state command that holds the payload still: hover, or, when the filter estimates a
 * disturbance (its last SP_MPC_ND states), the command balancing it (sp_mpc_command_target). */
static void hold_command(const sp_mpc_real x[SP_MPC_NX], sp_mpc_real u[SP_MPC_NU])
{
#if SP_MPC_ND > 0
    (void)sp_mpc_command_target(&x[SP_MPC_NXM], u); /* a non-finite d: u_hover (ERR_INPUT) */
#else
    (void)x;
    for (int i = 0; i < SP_MPC_NU; ++i) { u[i] = (sp_mpc_real)sp_kf_u_hover[i]; }
#endif
}

#define HORIZON_S ((float)SP_PLAN_N * (float)SP_PLAN_TS)
#define WP_MARGIN_S 1.0f
#define MIN_DT_S 1e-4f /* [s] an estimate sampled before the time the filter was predicted to is fused at once */

void spc_core_defaults(spc_params *p)
{
    p->hover_throttle = 0.5f; /* PX4's MPC_THR_HOVER default */
    p->throttle_min = 0.12f;  /* MPC_THR_MIN default */
    p->throttle_max = 1.0f;   /* MPC_THR_MAX default */
    p->pos_timeout = 0.1f;    /* the module's PMPC_POS_TOUT, PMPC_ATT_TOUT, PMPC_HOLD_T defaults (module.yaml) */
    p->att_timeout = 0.05f;
    p->hold_time = 2.0f;
    p->engage_ramp = 0.5f;
    p->lockstep = 0;
}

static int finite3(const float v[3]) { return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]); }

void spc_core_init(spc_core *c, const spc_params *p)
{
    memset(c, 0, sizeof(*c));
    c->prm = *p;
    sp_kf_init(&c->kf, NULL);
    sp_mpc_init(&c->mpc_mem);
    sp_ad_plan_buffer_init(&c->plans);
    sp_ad_watchdog_init(&c->wd, 0U);
    for (int i = 0; i < SP_MPC_NU; ++i) { c->u_sent[i] = (sp_mpc_real)sp_kf_u_hover[i]; }
    c->mpc_status = -1;
    c->plan_status = -1;
    /* priority inheritance: the control loop may run SCHED_FIFO (sp_companion --rt-priority) and the
     * planner at normal priority; without it a planner preempted while holding the lock would stall
     * the control loop behind every other normal-priority process (priority inversion) */
    pthread_mutexattr_t ma;
    pthread_mutexattr_init(&ma);
    (void)pthread_mutexattr_setprotocol(&ma, PTHREAD_PRIO_INHERIT);
    pthread_mutex_init(&c->lock, &ma);
    pthread_mutexattr_destroy(&ma);
    pthread_cond_init(&c->wake, NULL);
    pthread_cond_init(&c->done, NULL);
}

/* ---------------------------------------------------------------- mission */

int spc_core_set_mission(spc_core *c, const float *rows, int n)
{
    if (n < 0 || n > SPC_MAX_WAYPOINTS || (n > 0 && rows == NULL)) { return -1; }
    for (int k = 0; k < n; ++k) {
        const float *r = &rows[4 * k];
        if (!isfinite(r[0]) || !finite3(&r[1]) || (k > 0 && !(r[0] > rows[4 * (k - 1)]))) { return -1; }
    }
    pthread_mutex_lock(&c->lock);
    if (n > 0) { memcpy(c->wp, rows, sizeof(float) * 4U * (size_t)n); }
    c->n_wp = n;
    pthread_mutex_unlock(&c->lock);
    return 0;
}

/* ---------------------------------------------------------------- planner thread */

static void plan_once(spc_core *c)
{
    /* called with the lock held; returns with it held */
    const unsigned int req = c->request;
    const double t_start = c->request_t_start;
    const double t0 = c->mission_t0;            /* the mission's time 0: the first engagement (a re-engagement resumes it) */
    const unsigned int epoch = c->request_epoch;
    const float psi_f = c->psi_f;
    int n = c->n_wp;
    for (int k = 0; k < n; ++k) { c->wp_rel[k] = (float)((double)c->wp[4 * k] - (t_start - t0)); }
    int first = 0;
    const int n_sel = sp_ad_waypoint_window(c->wp_rel, n, HORIZON_S, WP_MARGIN_S, SP_PLAN_MAX_WP, &first);
    for (int k = 0; k < n_sel; ++k) {
        float m[3];
        sp_ad_ned_to_model(psi_f, &c->wp[4 * (first + k) + 1], m);
        c->plan_wp[SP_PLAN_WP_STRIDE * k] = (sp_plan_real)c->wp_rel[first + k];
        for (int j = 0; j < 3; ++j) { c->plan_wp[SP_PLAN_WP_STRIDE * k + 1 + j] = (sp_plan_real)m[j]; }
    }
    for (int i = 0; i < SP_PLAN_NXA; ++i) { c->plan_xi0[i] = (sp_plan_real)c->request_xi0[i]; }
    c->served = req;
    if (n_sel == 0) {
        c->finished = req;
        pthread_cond_broadcast(&c->done);
        return;
    }
    pthread_mutex_unlock(&c->lock);

    const int status = sp_plan_solve(&g_plan_work, c->plan_xi0, c->plan_wp, n_sel, &g_plan_out);
    const int usable = status == SP_PLAN_OPTIMAL || status == SP_PLAN_ITER_LIMIT;

    pthread_mutex_lock(&c->lock);
    c->plan_status = status;
    c->plan_iterations = g_plan_out.iterations;
    sp_ad_plan *slot = usable ? sp_ad_plan_write_slot(&c->plans) : NULL;
    pthread_mutex_unlock(&c->lock);

    if (slot != NULL) { /* read by the main loop only after the commit */
        slot->t_start = t_start;
        slot->ts = (float)SP_PLAN_TS;
        slot->n = SP_PLAN_N + 1;
        slot->hold_t = HUGE_VAL;
        for (int k = n_sel - 1; k >= 0; --k) { /* hold the last waypoint within the horizon once reached */
            if ((float)c->plan_wp[SP_PLAN_WP_STRIDE * k] <= HORIZON_S) {
                slot->hold_t = t_start + (double)c->plan_wp[SP_PLAN_WP_STRIDE * k];
                sp_mpc_real xs[SP_MPC_NX], u_hold[SP_MPC_NU]; /* the disturbance the plan started from */
                for (int i = 0; i < SP_MPC_NX; ++i) { xs[i] = (sp_mpc_real)c->plan_xi0[i]; }
                hold_command(xs, u_hold);
                for (int j = 0; j < 3; ++j) {
                    slot->hold[j] = (float)c->plan_wp[SP_PLAN_WP_STRIDE * k + 1 + j];
                    slot->hold[3 + j] = (float)u_hold[j];
                }
                break;
            }
        }
        for (int i = 0; i <= SP_PLAN_N; ++i) {
            for (int j = 0; j < 3; ++j) {
                slot->payload[3 * i + j] = (float)g_plan_out.payload[3 * i + j];
                slot->u[3 * i + j] = (float)g_plan_out.traj[i * SP_PLAN_NXA + SP_PLAN_NX + j];
            }
        }
    }

    pthread_mutex_lock(&c->lock);
    if (usable) {
        if (slot != NULL && epoch == c->frame_epoch && c->request_valid && req == c->request) {
            sp_ad_plan_commit(&c->plans);
            ++c->plans_committed;
        } else {
            ++c->plans_discarded; /* the previous plan still in use, an estimator reset, the mode left, or superseded */
        }
    }
    c->finished = req;
    pthread_cond_broadcast(&c->done);
}

static void *planner_main(void *arg)
{
    spc_core *c = (spc_core *)arg;
    pthread_mutex_lock(&c->lock);
    while (!c->quit) {
        if (c->request_valid && c->request != c->served) {
            plan_once(c);
            continue;
        }
        pthread_cond_wait(&c->wake, &c->lock);
    }
    c->finished = c->request; /* nobody waits for a plan after this */
    pthread_cond_broadcast(&c->done);
    pthread_mutex_unlock(&c->lock);
    return NULL;
}

int spc_core_start_planner(spc_core *c)
{
    pthread_mutex_lock(&c->lock);
    c->quit = 0;
    pthread_mutex_unlock(&c->lock);
    const int rc = pthread_create(&c->thread, NULL, planner_main, c);
    if (rc == 0) { c->thread_running = 1; }
    return rc;
}

void spc_core_stop_planner(spc_core *c)
{
    if (!c->thread_running) { return; }
    pthread_mutex_lock(&c->lock);
    c->quit = 1;
    pthread_cond_broadcast(&c->wake);
    pthread_mutex_unlock(&c->lock);
    pthread_join(c->thread, NULL);
    c->thread_running = 0;
}

/* ---------------------------------------------------------------- control cycle */

/* A reset of the estimator (its counter stepped), or (pending) the first usable position after a reset
 * that came with an unusable one: move filter, plans and mission by the jump.  The heading is taken at
 * the reset's own sample only. */
static void handle_reset(spc_core *c, const spc_estimate *e, int pending)
{
    /* the filter's state is at last_sample_us (timer cycles predicted it forward); the previous sample at prev.t_us */
    const float dt_kf = 1e-6f * (float)((long long)e->t_us - (long long)c->last_sample_us);
    const float dt = e->t_us > c->prev.t_us ? 1e-6f * (float)(e->t_us - c->prev.t_us) : 0.f;
    float d_ned[3] = {0.f, 0.f, 0.f};
    int moved = 0;
    if (finite3(e->pos) && c->kf_running) {
        /* the jump against the filter's position predicted over the interval (its noise is below a
         * sample's: the error of the delta is about one sample's noise) */
        float p_m[3], v_m[3], p_ned[3], v_ned[3];
        for (int j = 0; j < 3; ++j) {
            p_m[j] = (float)c->kf.x[SP_KF_IX_X + j];
            v_m[j] = (float)c->kf.x[SP_KF_IX_VX + j];
        }
        sp_ad_model_to_ned(c->psi_f, p_m, p_ned);
        sp_ad_model_to_ned(c->psi_f, v_m, v_ned);
        for (int j = 0; j < 3; ++j) { d_ned[j] = e->pos[j] - (p_ned[j] + v_ned[j] * dt_kf); }
        moved = 1;
    } else if (!pending && finite3(e->pos_reported) && finite3(c->prev.pos_reported)) {
        /* no filter to compare with, or the position is not usable (dead reckoning: PX4 reports it with
         * a large variance, continuous but for the reset): the jump of the reported position against
         * the previous sample carried over the interval by its velocity */
        const int vel_ok = finite3(c->prev.vel);
        for (int j = 0; j < 3; ++j) {
            d_ned[j] = e->pos_reported[j] - (c->prev.pos_reported[j] + (vel_ok ? c->prev.vel[j] * dt : 0.f));
        }
        moved = 1;
    }
    float y_new = 0.f, y_old = 0.f;
    if (!pending && sp_ad_quat_heading(e->q, &y_new) && sp_ad_quat_heading(c->prev.q, &y_old)) {
        /* the estimate of the heading jumped, the vehicle did not turn: hold the same physical heading */
        c->psi_h = sp_ad_wrap_pi(c->psi_h + sp_ad_wrap_pi(y_new - y_old));
    }
    if (!pending) { ++c->resets_handled; }
    /* no position at the reset at all (and a filter to compare with): the jump is taken at the next usable one */
    c->pos_reset_pending = !moved && c->kf_running;
    if (!moved) { return; }
    float d[3];
    sp_ad_ned_to_model(c->psi_f, d_ned, d);
    const sp_kf_real dk[3] = {(sp_kf_real)d[0], (sp_kf_real)d[1], (sp_kf_real)d[2]};
    sp_kf_translate(&c->kf, dk);
    for (int j = 0; j < 3; ++j) {
        c->hover_pos[j] += d[j];
        c->engage_pos[j] += d[j];
    }
    pthread_mutex_lock(&c->lock);
    sp_ad_plan_shift(&c->plans, d);
    ++c->frame_epoch; /* a plan being computed now is in the old frame: dropped */
    for (int k = 0; k < c->n_wp; ++k) {
        for (int j = 0; j < 3; ++j) { c->wp[4 * k + 1 + j] += d_ned[j]; }
    }
    pthread_mutex_unlock(&c->lock);
}

static void hover_setpoint(const spc_core *c, float heading, float q_d[4], float *thrust)
{
    const float u[3] = {(float)sp_kf_u_hover[0], (float)sp_kf_u_hover[1], (float)sp_kf_u_hover[2]};
    float tb[3];
    sp_ad_setpoint_frame(c->psi_f, heading, &c->map, u, q_d, tb);
    *thrust = -tb[2];
}

int spc_core_step(spc_core *c, unsigned long long now_us, const spc_estimate *est, int armed, int offboard,
                  float q_d[4], float *thrust)
{
    const double t_now = 1e-6 * (double)now_us;
    c->map.hover_thrust_n = (float)SP_KF_HOVER_THRUST;
    c->map.hover_throttle = c->prm.hover_throttle;
    c->map.throttle_min = armed ? c->prm.throttle_min : 0.f;
    c->map.throttle_max = c->prm.throttle_max;

    if (est != NULL && c->have_prev && est->t_us <= c->prev.t_us) {
        est = NULL; /* a duplicate or a late (reordered) sample: nothing new */
    }
    float yaw = 0.f;
    if (est != NULL && !c->frame_set && sp_ad_quat_heading(est->q, &yaw)) {
        pthread_mutex_lock(&c->lock);
        c->psi_f = yaw;
        pthread_mutex_unlock(&c->lock);
        c->psi_h = yaw;
        c->frame_set = 1;
    }
    if (!c->frame_set) {
        hover_setpoint(c, 0.f, q_d, thrust);
        return 0;
    }

    float pos[3] = {0.f, 0.f, 0.f}, tilt[2] = {0.f, 0.f};
    int pos_ok = 0, att_ok = 0;
    float dt = 0.f;
    unsigned int mask = 0U;
    if (est != NULL) {
        if (c->have_prev && est->reset_counter != c->prev.reset_counter) {
            handle_reset(c, est, 0);
        } else if (c->pos_reset_pending && finite3(est->pos)) {
            handle_reset(c, est, 1);
        }
        sp_ad_ned_to_model(c->psi_f, est->pos, pos);
        pos_ok = finite3(pos);
        att_ok = sp_ad_thrust_tilt(c->psi_f, est->q, &tilt[0], &tilt[1]);
        if (pos_ok) { c->last_pos_us = est->t_us; }
        if (att_ok) { c->last_att_us = est->t_us; }
        dt = c->last_sample_us > 0 ? (est->t_us > c->last_sample_us ? 1e-6f * (float)(est->t_us - c->last_sample_us) : MIN_DT_S)
                                   : 0.01f;
        c->last_sample_us = est->t_us > c->last_sample_us ? est->t_us : c->last_sample_us;
        mask = (pos_ok ? (unsigned int)SP_KF_MEAS_POSITION : 0U) | (att_ok ? (unsigned int)SP_KF_MEAS_ATTITUDE : 0U);
        c->prev = *est;
        c->have_prev = 1;
    } else if (c->last_sample_us > 0 && now_us > c->last_sample_us) {
        dt = 1e-6f * (float)(now_us - c->last_sample_us); /* predict to now */
        c->last_sample_us = now_us;
    }
    const sp_kf_real y[SP_KF_NY] = {(sp_kf_real)pos[0], (sp_kf_real)pos[1], (sp_kf_real)pos[2], (sp_kf_real)tilt[0],
                                    (sp_kf_real)tilt[1]};

    if (!c->engaged) {
        for (int i = 0; i < SP_MPC_NU; ++i) { c->u_sent[i] = (sp_mpc_real)sp_kf_u_hover[i]; }
    }
    if (!armed) { /* on the ground (cable slack, model invalid): wait at the measured position */
        if (pos_ok) {
            sp_kf_real x0[SP_KF_NX];
            for (int i = 0; i < SP_KF_NX; ++i) { x0[i] = sp_kf_x_hover[i]; }
            x0[SP_KF_IX_X] = (sp_kf_real)pos[0];
            x0[SP_KF_IX_Y] = (sp_kf_real)pos[1];
            x0[SP_KF_IX_Z] = (sp_kf_real)pos[2];
            sp_kf_init(&c->kf, x0);
        }
        c->kf_running = 0;
    } else if (dt > 0.f) {
        sp_kf_real u_applied[SP_KF_NU];
        for (int i = 0; i < SP_KF_NU; ++i) { u_applied[i] = (sp_kf_real)c->u_sent[i]; }
        c->kf_status = sp_kf_step(&c->kf, &c->kf_work, (sp_kf_real)dt, u_applied, mask ? y : NULL, mask);
        c->kf_running = c->kf_running || pos_ok;
    }

    /* engagement: PX4 flies our setpoints (OFFBOARD, armed) and the filter has a position */
    const int active = offboard && armed && c->kf_running;
    if (active && !c->engaged) {
        float h = c->psi_h;
        c->psi_h = (c->have_prev && sp_ad_quat_heading(c->prev.q, &h)) ? h : c->psi_f;
        sp_mpc_init(&c->mpc_mem);
        sp_ad_watchdog_init(&c->wd, 0U);
        sp_mpc_real x[SP_MPC_NX], yo[SP_MPC_NYT];
        for (int i = 0; i < SP_MPC_NX; ++i) { x[i] = (sp_mpc_real)c->kf.x[i]; }
        sp_mpc_tracked_output(x, c->u_sent, yo);
        for (int j = 0; j < 3; ++j) { c->hover_pos[j] = c->engage_pos[j] = (float)yo[j]; }
        pthread_mutex_lock(&c->lock);
        c->engage_t = t_now;
        if (!c->mission_started) {
            c->mission_t0 = t_now;
            c->mission_started = 1;
        }
        sp_ad_plan_clear(&c->plans);
        c->request_valid = 0;
        pthread_mutex_unlock(&c->lock);
        c->engaged = 1;
        c->first_plan = 1;
        c->next_plan_t = t_now;
    } else if (!active && c->engaged) {
        c->engaged = 0; /* the user or a failsafe switched away */
        c->mpc_status = -1;
        pthread_mutex_lock(&c->lock);
        c->request_valid = 0;
        pthread_mutex_unlock(&c->lock);
    }

    const sp_ad_watchdog_cfg wd_cfg = {c->prm.pos_timeout, c->prm.att_timeout, 5, c->prm.hold_time, 1.0f};
    const int solver_ok = c->mpc_status < SP_MPC_ERR_NULL;
    /* a sample stamped ahead of now (clock offset) is fresh; one stamped far ahead (over 1 s) is not trusted */
    const float pos_age = (c->last_pos_us > 0 && now_us >= c->last_pos_us) ? 1e-6f * (float)(now_us - c->last_pos_us)
                          : ((c->last_pos_us > 0 && now_us + 1000000ULL >= c->last_pos_us) ? 0.f : INFINITY);
    const float att_age = (c->last_att_us > 0 && now_us >= c->last_att_us) ? 1e-6f * (float)(now_us - c->last_att_us)
                          : ((c->last_att_us > 0 && now_us + 1000000ULL >= c->last_att_us) ? 0.f : INFINITY);
    const int wd = sp_ad_watchdog_update(&c->wd, &wd_cfg, now_us, pos_age, att_age, solver_ok, 0U);

    if (!c->engaged) {
        float h = c->psi_h;
        if (c->have_prev) { (void)sp_ad_quat_heading(c->prev.q, &h); }
        hover_setpoint(c, h, q_d, thrust);
        return 0;
    }

    int have_plan = 0;
    pthread_mutex_lock(&c->lock);
    while (c->prm.lockstep && c->thread_running && c->request_valid && c->finished != c->request
           && c->request_t_start <= t_now + 1e-9) {
        pthread_cond_wait(&c->done, &c->lock); /* lock-step: the plan is there when it starts, as on a fast enough computer */
    }
    have_plan = sp_ad_plan_reference(&c->plans, t_now, (float)SP_MPC_TS, SP_MPC_N, c->ref_f) != 0;
    pthread_mutex_unlock(&c->lock);
    sp_ad_reference_ramp(c->ref_f, SP_MPC_N, c->engage_pos, (float)SP_MPC_TS, (float)(t_now - c->engage_t),
                         c->prm.engage_ramp);
    for (int i = 0; i < SP_MPC_N * SP_MPC_NYT; ++i) { c->ref[i] = (sp_mpc_real)c->ref_f[i]; }
    sp_mpc_real x[SP_MPC_NX];
    for (int i = 0; i < SP_MPC_NX; ++i) { x[i] = (sp_mpc_real)c->kf.x[i]; }
    if (wd == SP_AD_HOVER || !have_plan) {
        sp_mpc_real u_hold[SP_MPC_NU];
        hold_command(x, u_hold);
        for (int k = 0; k < SP_MPC_N; ++k) {
            for (int j = 0; j < 3; ++j) {
                c->ref[k * SP_MPC_NYT + j] = (sp_mpc_real)c->hover_pos[j];
                c->ref[k * SP_MPC_NYT + 3 + j] = u_hold[j];
            }
        }
    }
    c->mpc_status = sp_mpc_solve(&c->mpc_mem, &c->mpc_work, x, c->u_sent, c->ref, &c->mpc_out);
    if (wd == SP_AD_NORMAL) {
        sp_mpc_real yo[SP_MPC_NYT];
        sp_mpc_tracked_output(x, c->u_sent, yo);
        for (int j = 0; j < 3; ++j) { c->hover_pos[j] = (float)yo[j]; }
    }
    if (t_now >= c->next_plan_t - 1e-6) {
        const int stage = (int)lroundf((float)SP_PLAN_T_PLAN / (float)SP_MPC_TS);
        pthread_mutex_lock(&c->lock);
        c->request_valid = 1;
        c->request_epoch = c->frame_epoch;
        ++c->request;
        if (c->first_plan) {
            c->request_t_start = t_now;
            /* [x; d; u]: the filter's state (d last when it estimates a disturbance), the command */
            for (int i = 0; i < SP_MPC_NX; ++i) { c->request_xi0[i] = (float)x[i]; }
            for (int i = 0; i < SP_MPC_NU; ++i) { c->request_xi0[SP_PLAN_NX + i] = (float)c->u_sent[i]; }
        } else {
            /* the MPC's predicted [x; u] at the stage, with the disturbance estimated now (constant) */
            c->request_t_start = t_now + (double)SP_PLAN_T_PLAN;
            for (int i = 0; i < SP_MPC_NXM; ++i) { c->request_xi0[i] = (float)c->mpc_out.traj[stage * SP_MPC_NXA + i]; }
            for (int i = SP_MPC_NXM; i < SP_MPC_NX; ++i) { c->request_xi0[i] = (float)x[i]; }
            for (int i = 0; i < SP_MPC_NU; ++i) {
                c->request_xi0[SP_PLAN_NX + i] = (float)c->mpc_out.traj[stage * SP_MPC_NXA + SP_MPC_NXM + i];
            }
        }
        pthread_cond_signal(&c->wake);
        pthread_mutex_unlock(&c->lock);
        c->first_plan = 0;
        c->next_plan_t += (double)SP_PLAN_PERIOD;
    }
    for (int i = 0; i < SP_MPC_NU; ++i) { c->u_sent[i] = c->mpc_out.u_cmd[i]; }
    const float u_cmd[3] = {(float)c->u_sent[0], (float)c->u_sent[1], (float)c->u_sent[2]};
    float tb[3];
    sp_ad_setpoint_frame(c->psi_f, c->psi_h, &c->map, u_cmd, q_d, tb);
    *thrust = -tb[2];
    return 1;
}

void spc_core_status(spc_core *c, spc_status *s)
{
    memset(s, 0, sizeof(*s));
    s->engaged = c->engaged;
    s->fallback = c->wd.mode;
    s->fault_flags = c->wd.flags;
    s->kf_status = c->kf_status;
    s->mpc_status = c->engaged ? c->mpc_status : -1;
    s->mpc_iterations = c->engaged ? c->mpc_out.iterations : 0;
    pthread_mutex_lock(&c->lock);
    s->plan_status = c->plan_status;
    s->plan_iterations = c->plan_iterations;
    s->plans_committed = c->plans_committed;
    s->plans_discarded = c->plans_discarded;
    s->plans_requested = c->request;
    s->engaged_at_s = c->mission_t0;
    pthread_mutex_unlock(&c->lock);
    s->resets_handled = c->resets_handled;
    const float ref_m[3] = {(float)c->ref[0], (float)c->ref[1], (float)c->ref[2]};
    sp_ad_model_to_ned(c->psi_f, ref_m, s->payload_ref_ned);
    sp_mpc_real x[SP_MPC_NX], yo[SP_MPC_NYT];
    for (int i = 0; i < SP_MPC_NX; ++i) { x[i] = (sp_mpc_real)c->kf.x[i]; }
    sp_mpc_tracked_output(x, c->u_sent, yo);
    const float est_m[3] = {(float)yo[0], (float)yo[1], (float)yo[2]};
    sp_ad_model_to_ned(c->psi_f, est_m, s->payload_est_ned);
    s->swing_est[0] = (float)c->kf.x[SP_KF_IX_THETA_L];
    s->swing_est[1] = (float)c->kf.x[SP_KF_IX_PHI_L];
    s->swing_est[2] = (float)c->kf.x[SP_KF_IX_DTHETA_L];
    s->swing_est[3] = (float)c->kf.x[SP_KF_IX_DPHI_L];
    s->heading_hold = c->psi_h;
    sp_kf_guard_report g;
    if (sp_kf_guard(&c->kf, &g) == SP_KF_OK) {
        s->guard_mismatch = g.mismatch != 0U;
        s->guard_fired = g.fired;
        s->guard_nis_ratio = (float)g.nis_ratio;
        s->guard_mass_error = (float)g.mass_error;
    }
}
