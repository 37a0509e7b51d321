/* Prints the hover thrust the installed filter starts from and one MPC solve's status. */
#include <stdio.h>

#include "sp_adapter.h"
#include "sp_kf.h"
#include "sp_mpc.h"

static sp_kf_state kf;
static sp_mpc_memory mem;
static sp_mpc_workspace w;
static sp_mpc_output out;
static sp_mpc_real ref[SP_MPC_N * SP_MPC_NYT];

int main(void)
{
    int k, st;
    sp_mpc_real x[SP_KF_NX], u[3];
    sp_kf_init(&kf, NULL);
    sp_mpc_init(&mem);
    for (k = 0; k < SP_KF_NX; ++k) {
        x[k] = (sp_mpc_real)kf.x[k];
    }
    for (k = 0; k < 3; ++k) {
        u[k] = (sp_mpc_real)sp_kf_u_hover[k];
    }
    for (k = 0; k < SP_MPC_N; ++k) {
        ref[k * 6 + 2] = (sp_mpc_real)-2.0;
        ref[k * 6 + 5] = u[2];
    }
    st = sp_mpc_solve(&mem, &w, x, u, ref, &out);
    printf("hover_thrust=%.6f status=%d throttle=%.4f\n", (double)kf.x[12], st,
           (double)sp_ad_newton_to_throttle(&(sp_ad_thrust_map){49.05f, 0.5f, 0.1f, 0.9f}, (float)out.u_cmd[2]));
    return 0;
}
