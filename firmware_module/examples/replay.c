/*
 * sp_replay -- run the generated filter and MPC on a recorded measurement log (companion computer).
 *
 *   sp_replay LOG.csv X_REF Y_REF Z_REF > commands.csv
 *
 * LOG.csv: a header line, then per loop step "dt,x,y,z,theta,phi,mask" (loop interval [s], RTK
 * position [m] and attitude [rad] in the model frame, measurement group mask: 1 position, 2 attitude).
 * The MPC holds the payload at (X_REF, Y_REF, Z_REF) [m].  Output per step:
 * "theta_cmd,phi_cmd,F_cmd,mpc_status,kf_status" (the command is applied during the next interval).
 */
#include <stdio.h>
#include <stdlib.h>

#include "sp_kf.h"
#include "sp_mpc.h"

static sp_kf_state kf;
static sp_kf_workspace kfw;
static sp_mpc_memory mem;
static sp_mpc_workspace mw;
static sp_mpc_output out;
static sp_mpc_real ref[SP_MPC_N * SP_MPC_NYT];

int main(int argc, char **argv)
{
    FILE *f;
    char line[512];
    sp_mpc_real u[3], x[SP_KF_NX];
    double r[3];
    int k, i;
    if (argc != 5) {
        fprintf(stderr, "usage: sp_replay LOG.csv X_REF Y_REF Z_REF\n");
        return 2;
    }
    f = fopen(argv[1], "r");
    if (f == NULL) {
        fprintf(stderr, "sp_replay: cannot open %s\n", argv[1]);
        return 2;
    }
    for (i = 0; i < 3; ++i) {
        r[i] = atof(argv[2 + i]);
    }
    sp_kf_init(&kf, NULL);
    sp_mpc_init(&mem);
    for (i = 0; i < 3; ++i) {
        u[i] = (sp_mpc_real)sp_kf_u_hover[i];
    }
    for (k = 0; k < SP_MPC_N; ++k) {
        for (i = 0; i < 3; ++i) {
            ref[k * 6 + i] = (sp_mpc_real)r[i];
            ref[k * 6 + 3 + i] = (sp_mpc_real)sp_kf_u_hover[i];
        }
    }
    if (fgets(line, sizeof line, f) == NULL) { /* header */
        fclose(f);
        return 2;
    }
    printf("theta_cmd,phi_cmd,F_cmd,mpc_status,kf_status\n");
    while (fgets(line, sizeof line, f) != NULL) {
        double dt, y[5];
        unsigned int mask;
        sp_kf_real yk[5], uk[3];
        int kst, mst;
        if (sscanf(line, "%lf,%lf,%lf,%lf,%lf,%lf,%u", &dt, &y[0], &y[1], &y[2], &y[3], &y[4], &mask) != 7) {
            fprintf(stderr, "sp_replay: malformed line: %s", line);
            fclose(f);
            return 2;
        }
        for (i = 0; i < 5; ++i) {
            yk[i] = (sp_kf_real)y[i];
        }
        for (i = 0; i < 3; ++i) {
            uk[i] = (sp_kf_real)u[i];
        }
        kst = sp_kf_step(&kf, &kfw, (sp_kf_real)dt, uk, yk, mask);
        for (i = 0; i < SP_KF_NX; ++i) {
            x[i] = (sp_mpc_real)kf.x[i];
        }
        mst = sp_mpc_solve(&mem, &mw, x, u, ref, &out);
        for (i = 0; i < 3; ++i) {
            u[i] = out.u_cmd[i];
        }
        printf("%.17g,%.17g,%.17g,%d,%d\n", (double)u[0], (double)u[1], (double)u[2], mst, kst);
    }
    fclose(f);
    return 0;
}
