/* sp_adapter.c -- see sp_adapter.h. */
#include "sp_adapter.h"

#include <math.h>

static void frame_T(float psi_h, float T[9])
{
    const float c = cosf(psi_h), s = sinf(psi_h);
    T[0] = c;
    T[1] = s;
    T[2] = 0.0f;
    T[3] = s;
    T[4] = -c;
    T[5] = 0.0f;
    T[6] = 0.0f;
    T[7] = 0.0f;
    T[8] = -1.0f;
}

static void mat_vec(const float M[9], const float v[3], float out[3])
{
    int i;
    for (i = 0; i < 3; ++i) {
        out[i] = M[3 * i] * v[0] + M[3 * i + 1] * v[1] + M[3 * i + 2] * v[2];
    }
}

void sp_ad_ned_to_model(float psi_h, const float ned[3], float model[3])
{
    float T[9];
    frame_T(psi_h, T);
    mat_vec(T, ned, model);
}

void sp_ad_model_to_ned(float psi_h, const float model[3], float ned[3])
{
    float T[9];
    frame_T(psi_h, T); /* T^-1 = T */
    mat_vec(T, model, ned);
}

static void quat_to_mat(const float q[4], float R[9])
{
    const float w = q[0], x = q[1], y = q[2], z = q[3];
    R[0] = 1.0f - 2.0f * (y * y + z * z);
    R[1] = 2.0f * (x * y - w * z);
    R[2] = 2.0f * (x * z + w * y);
    R[3] = 2.0f * (x * y + w * z);
    R[4] = 1.0f - 2.0f * (x * x + z * z);
    R[5] = 2.0f * (y * z - w * x);
    R[6] = 2.0f * (x * z - w * y);
    R[7] = 2.0f * (y * z + w * x);
    R[8] = 1.0f - 2.0f * (x * x + y * y);
}

static void mat_to_quat(const float R[9], float q[4])
{
    const float tr = R[0] + R[4] + R[8];
    float s;
    if (tr > 0.0f) {
        s = sqrtf(tr + 1.0f) * 2.0f;
        q[0] = 0.25f * s;
        q[1] = (R[7] - R[5]) / s;
        q[2] = (R[2] - R[6]) / s;
        q[3] = (R[3] - R[1]) / s;
    } else if (R[0] > R[4] && R[0] > R[8]) {
        s = sqrtf(1.0f + R[0] - R[4] - R[8]) * 2.0f;
        q[0] = (R[7] - R[5]) / s;
        q[1] = 0.25f * s;
        q[2] = (R[1] + R[3]) / s;
        q[3] = (R[2] + R[6]) / s;
    } else if (R[4] > R[8]) {
        s = sqrtf(1.0f + R[4] - R[0] - R[8]) * 2.0f;
        q[0] = (R[2] - R[6]) / s;
        q[1] = (R[1] + R[3]) / s;
        q[2] = 0.25f * s;
        q[3] = (R[5] + R[7]) / s;
    } else {
        s = sqrtf(1.0f + R[8] - R[0] - R[4]) * 2.0f;
        q[0] = (R[3] - R[1]) / s;
        q[1] = (R[2] + R[6]) / s;
        q[2] = (R[5] + R[7]) / s;
        q[3] = 0.25f * s;
    }
    if (q[0] < 0.0f) { /* the hemisphere with w >= 0 */
        q[0] = -q[0];
        q[1] = -q[1];
        q[2] = -q[2];
        q[3] = -q[3];
    }
}

/* C = A B for 3 x 3 row-major matrices. */
static void mat_mul(const float A[9], const float B[9], float C[9])
{
    int i, j;
    for (i = 0; i < 3; ++i) {
        for (j = 0; j < 3; ++j) {
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
        }
    }
}

/* q normalized into qn; 0 if q is not finite or (near) zero. */
static int normalized(const float q[4], float qn[4])
{
    const float n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    float n;
    int i;
    if (!isfinite(n2) || !(n2 > 1e-12f)) {
        return 0;
    }
    n = sqrtf(n2);
    for (i = 0; i < 4; ++i) {
        qn[i] = q[i] / n;
    }
    return 1;
}

int sp_ad_quat_to_tilt(float psi_h, const float q[4], float *theta, float *phi, float *yaw_err)
{
    float qn[4], R[9], T[9], TR[9], RM[9];
    const float D[9] = {1.0f, 0.0f, 0.0f, 0.0f, -1.0f, 0.0f, 0.0f, 0.0f, -1.0f};
    float s;
    if (theta == 0 || phi == 0 || !normalized(q, qn)) {
        return 0;
    }
    quat_to_mat(qn, R);
    frame_T(psi_h, T);
    mat_mul(T, R, TR);
    mat_mul(TR, D, RM);
    s = -RM[6];
    s = s > 1.0f ? 1.0f : (s < -1.0f ? -1.0f : s);
    *theta = asinf(s);
    *phi = atan2f(RM[7], RM[8]);
    if (yaw_err != 0) {
        *yaw_err = atan2f(RM[3], RM[0]);
    }
    return 1;
}

void sp_ad_tilt_to_quat(float psi_h, float theta, float phi, float q[4])
{
    const float ct = cosf(theta), st = sinf(theta), cp = cosf(phi), sp = sinf(phi);
    /* R_M = Ry(theta) Rx(phi) */
    const float RM[9] = {ct, st * sp, st * cp, 0.0f, cp, -sp, -st, ct * sp, ct * cp};
    const float D[9] = {1.0f, 0.0f, 0.0f, 0.0f, -1.0f, 0.0f, 0.0f, 0.0f, -1.0f};
    float T[9], TR[9], R[9];
    frame_T(psi_h, T);
    mat_mul(T, RM, TR);
    mat_mul(TR, D, R);
    mat_to_quat(R, q);
}

int sp_ad_thrust_tilt(float psi_f, const float q[4], float *theta, float *phi)
{
    float qn[4], R[9], t_ned[3], t_m[3], s;
    if (theta == 0 || phi == 0 || !normalized(q, qn)) {
        return 0;
    }
    quat_to_mat(qn, R);
    t_ned[0] = -R[2]; /* thrust along -z of the FRD body: -R e3 */
    t_ned[1] = -R[5];
    t_ned[2] = -R[8];
    sp_ad_ned_to_model(psi_f, t_ned, t_m);
    s = -t_m[1];
    s = s > 1.0f ? 1.0f : (s < -1.0f ? -1.0f : s);
    *phi = asinf(s);
    *theta = atan2f(t_m[0], t_m[2]);
    return 1;
}

void sp_ad_thrust_attitude(float psi_f, float psi_h, float theta, float phi, float q[4])
{
    const float ct = cosf(theta), st = sinf(theta), cp = cosf(phi), sp = sinf(phi);
    const float t_m[3] = {cp * st, -sp, cp * ct};
    float t_ned[3], zb[3], xb[3], yb[3], R[9], n;
    const float yc[3] = {-sinf(psi_h), cosf(psi_h), 0.0f}; /* NED: the heading's right-hand horizontal axis */
    int i;
    sp_ad_model_to_ned(psi_f, t_m, t_ned);
    for (i = 0; i < 3; ++i) {
        zb[i] = -t_ned[i]; /* FRD body z points against the thrust */
    }
    xb[0] = yc[1] * zb[2] - yc[2] * zb[1]; /* x_b = y_c x z_b */
    xb[1] = yc[2] * zb[0] - yc[0] * zb[2];
    xb[2] = yc[0] * zb[1] - yc[1] * zb[0];
    n = sqrtf(xb[0] * xb[0] + xb[1] * xb[1] + xb[2] * xb[2]); /* > 0 for tilts below 90 deg */
    for (i = 0; i < 3; ++i) {
        xb[i] /= n;
    }
    yb[0] = zb[1] * xb[2] - zb[2] * xb[1]; /* y_b = z_b x x_b */
    yb[1] = zb[2] * xb[0] - zb[0] * xb[2];
    yb[2] = zb[0] * xb[1] - zb[1] * xb[0];
    for (i = 0; i < 3; ++i) { /* columns: the body axes in NED */
        R[3 * i] = xb[i];
        R[3 * i + 1] = yb[i];
        R[3 * i + 2] = zb[i];
    }
    mat_to_quat(R, q);
}

float sp_ad_newton_to_throttle(const sp_ad_thrust_map *m, float f_n)
{
    float thr;
    if (!isfinite(f_n)) {
        return m->hover_throttle;
    }
    thr = f_n / m->hover_thrust_n * m->hover_throttle;
    if (thr < m->throttle_min) {
        thr = m->throttle_min;
    }
    if (thr > m->throttle_max) {
        thr = m->throttle_max;
    }
    return thr;
}

float sp_ad_throttle_to_newton(const sp_ad_thrust_map *m, float throttle)
{
    return throttle / m->hover_throttle * m->hover_thrust_n;
}

void sp_ad_plan_buffer_init(sp_ad_plan_buffer *b)
{
    b->read = 0;
    b->has_plan = 0;
    b->has_prev = 0;
    b->last_t = 0.0;
    b->slot[0].n = 0;
    b->slot[1].n = 0;
    b->slot[0].hold_t = HUGE_VAL;
    b->slot[1].hold_t = HUGE_VAL;
}

sp_ad_plan *sp_ad_plan_write_slot(sp_ad_plan_buffer *b)
{
    if (b->has_plan && b->has_prev && b->slot[b->read].t_start > b->last_t) {
        return 0; /* the plan before the newest is still in force */
    }
    b->has_prev = 0; /* the slot handed out no longer holds a readable plan (nor is it shifted on a reset) */
    return &b->slot[1 - b->read];
}

void sp_ad_plan_commit(sp_ad_plan_buffer *b)
{
    b->has_prev = b->has_plan;
    b->read = 1 - b->read;
    b->has_plan = 1;
}

void sp_ad_plan_clear(sp_ad_plan_buffer *b)
{
    b->has_plan = 0;
    b->has_prev = 0;
}

static void shift_plan(sp_ad_plan *p, const float d[3])
{
    int i, j;
    if (p->n < 1 || p->n > SP_AD_PLAN_MAX) {
        return;
    }
    for (i = 0; i < p->n; ++i) {
        for (j = 0; j < 3; ++j) {
            p->payload[3 * i + j] += d[j];
        }
    }
}

static void shift_hold(sp_ad_plan *p, const float d[3])
{
    int j;
    for (j = 0; j < 3; ++j) {
        p->hold[j] += d[j];
    }
}

void sp_ad_plan_shift(sp_ad_plan_buffer *b, const float d[3])
{
    if (b->has_plan) {
        shift_plan(&b->slot[b->read], d);
        shift_hold(&b->slot[b->read], d);
    }
    if (b->has_prev) {
        shift_plan(&b->slot[1 - b->read], d);
        shift_hold(&b->slot[1 - b->read], d);
    }
}

int sp_ad_plan_reference(sp_ad_plan_buffer *b, double t, float ts_mpc, int n_stages, float *ref)
{
    const sp_ad_plan *p = &b->slot[b->read];
    int k, j;
    if (!b->has_plan) {
        return 0;
    }
    b->last_t = t;
    if (p->t_start > t && b->has_prev) {
        p = &b->slot[1 - b->read];
    }
    if (p->n < 1 || p->n > SP_AD_PLAN_MAX) {
        return 0;
    }
    for (k = 0; k < n_stages; ++k) {
        /* stage position and interpolation weight in double (float32 would lose 1e-5 at s ~ 300) */
        double s = (t - p->t_start + (double)ts_mpc * (double)(k + 1)) / (double)p->ts;
        int i0, i1;
        float a;
        if (!(s > 0.0)) {
            s = 0.0;
        }
        if (s > (double)(p->n - 1)) {
            s = (double)(p->n - 1);
        }
        i0 = (int)s;
        i1 = i0 + 1 < p->n ? i0 + 1 : i0;
        a = (float)(s - (double)i0);
        if (t + (double)ts_mpc * (double)(k + 1) >= p->hold_t) {
            for (j = 0; j < 6; ++j) {
                ref[6 * k + j] = p->hold[j];
            }
            continue;
        }
        for (j = 0; j < 3; ++j) {
            ref[6 * k + j] = (1.0f - a) * p->payload[3 * i0 + j] + a * p->payload[3 * i1 + j];
            ref[6 * k + 3 + j] = (1.0f - a) * p->u[3 * i0 + j] + a * p->u[3 * i1 + j];
        }
    }
    return 1;
}

void sp_ad_watchdog_init(sp_ad_watchdog *w, unsigned int reset_counter)
{
    w->mode = SP_AD_NORMAL;
    w->flags = 0;
    w->solver_failures = 0;
    w->reset_counter = reset_counter;
    w->fault_since = 0U;
    w->ok_since = 0U;
}

/* us -> s of an interval (an interval of hours still has us resolution in float: 1e4 s -> 1 ms ulp is
 * reached only by faults lasting hours) */
static float seconds_between(unsigned long long t0, unsigned long long t1)
{
    return t1 >= t0 ? (float)(t1 - t0) * 1e-6f : 0.0f;
}

int sp_ad_watchdog_update(sp_ad_watchdog *w, const sp_ad_watchdog_cfg *c, unsigned long long now_us, float pos_age,
                          float att_age, int solver_ok, unsigned int reset_counter)
{
    int flags = 0;
    if (!(pos_age <= c->pos_timeout)) { /* NaN counts as stale */
        flags |= SP_AD_FLAG_POS_STALE;
    }
    if (!(att_age <= c->att_timeout)) {
        flags |= SP_AD_FLAG_ATT_STALE;
    }
    w->solver_failures = solver_ok ? 0 : w->solver_failures + 1;
    if (w->solver_failures >= c->max_solver_failures) {
        flags |= SP_AD_FLAG_SOLVER;
    }
    if (reset_counter != w->reset_counter) {
        flags |= SP_AD_FLAG_EST_RESET;
        w->reset_counter = reset_counter;
    }
    w->flags = flags;
    if (flags != 0) {
        if (w->mode == SP_AD_NORMAL) {
            w->mode = SP_AD_HOLD_PLAN;
            w->fault_since = now_us;
        } else if (w->mode == SP_AD_HOLD_PLAN && seconds_between(w->fault_since, now_us) > c->hold_time) {
            w->mode = SP_AD_HOVER;
        }
        w->ok_since = now_us;
    } else if (w->mode != SP_AD_NORMAL && seconds_between(w->ok_since, now_us) >= c->recover_time) {
        w->mode = SP_AD_NORMAL;
    }
    return w->mode;
}

int sp_ad_setpoint(float psi_h, const sp_ad_thrust_map *m, const float u_cmd[3], float q_d[4], float thrust_body[3])
{
    const int ok = isfinite(u_cmd[0]) && isfinite(u_cmd[1]) && isfinite(u_cmd[2]);
    const float theta = ok ? u_cmd[0] : 0.0f, phi = ok ? u_cmd[1] : 0.0f;
    const float f = ok ? u_cmd[2] : m->hover_thrust_n;
    sp_ad_tilt_to_quat(psi_h, theta, phi, q_d);
    thrust_body[0] = 0.0f;
    thrust_body[1] = 0.0f;
    thrust_body[2] = -sp_ad_newton_to_throttle(m, f);
    return ok;
}

int sp_ad_setpoint_frame(float psi_f, float psi_h, const sp_ad_thrust_map *m, const float u_cmd[3], float q_d[4],
                         float thrust_body[3])
{
    const int ok = isfinite(u_cmd[0]) && isfinite(u_cmd[1]) && isfinite(u_cmd[2]);
    const float theta = ok ? u_cmd[0] : 0.0f, phi = ok ? u_cmd[1] : 0.0f;
    const float f = ok ? u_cmd[2] : m->hover_thrust_n;
    sp_ad_thrust_attitude(psi_f, psi_h, theta, phi, q_d);
    thrust_body[0] = 0.0f;
    thrust_body[1] = 0.0f;
    thrust_body[2] = -sp_ad_newton_to_throttle(m, f);
    return ok;
}

int sp_ad_command_of_setpoint(float psi_f, const sp_ad_thrust_map *m, const float q_d[4], const float thrust_body[3],
                              float u[3])
{
    float theta, phi;
    const float thr = sqrtf(thrust_body[0] * thrust_body[0] + thrust_body[1] * thrust_body[1] +
                            thrust_body[2] * thrust_body[2]);
    if (!isfinite(thr) || !(m->hover_throttle > 0.0f) || !sp_ad_thrust_tilt(psi_f, q_d, &theta, &phi)) {
        u[0] = 0.0f;
        u[1] = 0.0f;
        u[2] = m->hover_thrust_n;
        return 0;
    }
    u[0] = theta;
    u[1] = phi;
    u[2] = sp_ad_throttle_to_newton(m, thr);
    return 1;
}

float sp_ad_hover_throttle(float param_override, int estimate_valid, float estimate, float mpc_thr_hover)
{
    if (param_override > 0.0f) {
        return param_override;
    }
    if (param_override < 0.0f && estimate_valid && isfinite(estimate) && estimate > 0.0f) {
        return estimate;
    }
    return mpc_thr_hover;
}

int sp_ad_waypoint_window(const float *t_rel, int n, float horizon, float margin, int cap, int *first)
{
    int k, lo = 0, hi = 0;
    if (n < 1 || cap < 1) {
        *first = 0;
        return 0;
    }
    for (k = 0; k < n; ++k) {
        if (t_rel[k] <= -margin) {
            lo = k;
        }
        if (t_rel[k] <= horizon + margin) {
            hi = k + 1;
        }
    }
    hi = hi + 1 < n ? hi + 1 : n; /* and the first one beyond */
    if (hi > lo + cap) {
        hi = lo + cap;
    }
    *first = lo;
    return hi > lo ? hi - lo : 0;
}

void sp_ad_reference_ramp(float *ref, int n_stages, const float from[3], float ts_mpc, float t_since, float t_ramp)
{
    int k, j;
    if (!(t_ramp > 0.0f)) {
        return;
    }
    for (k = 0; k < n_stages; ++k) {
        float a = (t_since + (float)(k + 1) * ts_mpc) / t_ramp;
        if (!(a < 1.0f)) {
            return; /* this stage and the later ones are the plan's */
        }
        if (a < 0.0f) {
            a = 0.0f;
        }
        for (j = 0; j < 3; ++j) {
            ref[6 * k + j] = from[j] + a * (ref[6 * k + j] - from[j]);
        }
    }
}

int sp_ad_quat_heading(const float q[4], float *yaw)
{
    float qn[4], y;
    if (yaw == 0 || !normalized(q, qn)) {
        return 0;
    }
    y = atan2f(2.0f * (qn[0] * qn[3] + qn[1] * qn[2]), 1.0f - 2.0f * (qn[2] * qn[2] + qn[3] * qn[3]));
    if (!isfinite(y)) {
        return 0;
    }
    *yaw = y;
    return 1;
}

float sp_ad_wrap_pi(float a)
{
    const float pi = 3.14159265f, two_pi = 6.28318531f;
    if (!isfinite(a)) {
        return a;
    }
    a = fmodf(a + pi, two_pi);
    return a < 0.0f ? a + pi : a - pi;
}
