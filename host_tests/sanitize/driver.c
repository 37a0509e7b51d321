/*
 * Sanitizer driver: every generated entry point (and the adapter) under AddressSanitizer and
 * UndefinedBehaviorSanitizer, on valid and on bad input (NaN, Inf, dt <= 0 or too large, loop gaps
 * predicted in sub-steps, unknown
 * mask bits, commands outside their bounds, 5 m reference jumps, malformed waypoints).  Any
 * sanitizer report aborts (-fno-sanitize-recover=all); a NaN output exits 1.  The status of every
 * filter step and MPC solve is printed (one digit per call), for the test to check against the
 * bad-input contract.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "sp_adapter.h"
#include "sp_kf.h"
#include "sp_mpc.h"
#include "sp_plan.h"

static sp_kf_state kf;
static sp_kf_workspace kfw;
static sp_mpc_memory mem;
static sp_mpc_workspace mw;
static sp_mpc_output mo;
static sp_plan_workspace pw;
static sp_plan_output po;
static sp_mpc_real ref[SP_MPC_N * SP_MPC_NYT];
static char kf_status[2001], mpc_status[201];

static unsigned int lcg = 12345U;
static double rnd(void) /* uniform in [-1, 1) */
{
    lcg = lcg * 1103515245U + 12345U;
    return (double)((lcg >> 8) & 0xFFFFU) / 32768.0 - 1.0;
}

static int finite_all(const sp_mpc_real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

int main(void)
{
    int k, i;
    sp_kf_real u[3], y[5];
    sp_mpc_real x[SP_MPC_NX], ul[3];
    sp_plan_real xi0[SP_PLAN_NXA], wp[4 * 4];
    const double bad[4] = {NAN, INFINITY, -1.0, 1e9};

    sp_kf_init(&kf, NULL);
    sp_mpc_init(&mem);
    for (k = 0; k < 2000; ++k) {
        double dt = 0.01 + 0.005 * rnd();
        unsigned int mask = (unsigned int)(k % 5);   /* 4: an unknown bit */
        for (i = 0; i < 3; ++i) {
            u[i] = (sp_kf_real)(sp_kf_u_hover[i] + (i == 2 ? 5.0 : 0.2) * rnd());
        }
        for (i = 0; i < 5; ++i) {
            y[i] = (sp_kf_real)(0.1 * rnd());
        }
        if (k % 53 == 0) {
            dt = 0.5 * SP_KF_MAX_GAP;                /* a loop gap: predicted through in sub-steps */
        }
        if (k % 97 == 0) {
            dt = bad[(k / 97) % 4];
        }
        if (k % 89 == 0) {
            y[k % 5] = (sp_kf_real)bad[(k / 89) % 2];
        }
        if (k % 83 == 0) {
            u[k % 3] = (sp_kf_real)bad[(k / 83) % 2];
        }
        kf_status[k] = (char)('0' + sp_kf_step(&kf, &kfw, (sp_kf_real)dt, u, y, mask));
        for (i = 0; i < SP_MPC_NX; ++i) {
            x[i] = (sp_mpc_real)kf.x[i];
        }
        for (i = 0; i < 3; ++i) {
            ul[i] = (sp_mpc_real)(sp_kf_u_hover[i] + (i == 2 ? 60.0 : 1.2) * rnd()); /* often outside the bounds */
        }
        for (i = 0; i < SP_MPC_N * SP_MPC_NYT; ++i) {
            ref[i] = (sp_mpc_real)((i % 6 == 5) ? sp_kf_u_hover[2] : ((i % 6 < 3) ? 5.0 * rnd() : 0.0));
        }
        if (k % 101 == 0) {
            ref[k % (SP_MPC_N * SP_MPC_NYT)] = (sp_mpc_real)NAN;
        }
        if (k % 10 == 0) {
            mpc_status[k / 10] = (char)('0' + sp_mpc_solve(&mem, &mw, x, ul, ref, &mo));
            if (!finite_all(mo.u_cmd, 3) || !finite_all(mo.traj, (SP_MPC_N + 1) * SP_MPC_NXA)) {
                fprintf(stderr, "NaN output of sp_mpc_solve at step %d\n", k);
                return 1;
            }
        }
    }
    if (kf.n_split == 0U) {
        fprintf(stderr, "no loop gap was predicted through\n");
        return 1;
    }
    for (i = 0; i < SP_PLAN_NXA; ++i) {
        xi0[i] = (sp_plan_real)(i < SP_MPC_NX ? sp_kf_x_hover[i] : sp_kf_u_hover[i - SP_MPC_NX]);
    }
    for (k = 0; k < 4; ++k) {
        wp[4 * k] = (sp_plan_real)(1.0 + 1.5 * k);
        wp[4 * k + 1] = (sp_plan_real)(5.0 * (k % 2));
        wp[4 * k + 2] = (sp_plan_real)(5.0 * ((k / 2) % 2));
        wp[4 * k + 3] = (sp_plan_real)-2.0;
    }
    if (sp_plan_solve(&pw, xi0, wp, 4, &po) != SP_PLAN_OPTIMAL) {
        return 1;
    }
    wp[8] = wp[4];                                   /* times not increasing */
    if (sp_plan_solve(&pw, xi0, wp, 4, &po) != SP_PLAN_ERR_WAYPOINTS || sp_plan_solve(&pw, xi0, wp, 0, &po) != SP_PLAN_ERR_WAYPOINTS) {
        return 1;
    }
    {
        float q[4], tb[3];
        const float cmd[3] = {NAN, 0.0f, 49.0f};
        const sp_ad_thrust_map m = {49.05f, 0.5f, 0.1f, 0.9f};
        if (sp_ad_setpoint(0.3f, &m, cmd, q, tb) != 0 || !isfinite(q[0]) || !isfinite(tb[2])) {
            return 1;
        }
    }
    printf("kf-status %s\nmpc-status %s\n", kf_status, mpc_status);
    printf("sanitized run ok\n");
    return 0;
}
