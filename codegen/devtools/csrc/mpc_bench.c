/*
 * Timing helper for `python -m codegen bench mpc` (not part of the generated code): runs
 * sp_mpc_solve `reps` times on one instance, restoring the warm start (or emptying it) before
 * each repetition outside the timed region, and returns the fastest repetition in nanoseconds.
 * Timing in C removes the cffi call overhead from the figure, as DAQP's own solve_time does.
 */
#define _POSIX_C_SOURCE 199309L
#include <string.h>
#include <time.h>

#include "sp_mpc.h"

double sp_bench_mpc(sp_mpc_memory *mem, const sp_mpc_memory *start, sp_mpc_workspace *w,
                    const sp_mpc_real *x, const sp_mpc_real *u_last, const sp_mpc_real *ref,
                    sp_mpc_output *out, int reps, int cold)
{
    double best = 1e30;
    int r;
    for (r = 0; r < reps; ++r) {
        struct timespec a, b;
        double ns;
        if (cold) {
            sp_mpc_init(mem);
        } else {
            memcpy(mem, start, sizeof(*mem));
        }
        clock_gettime(CLOCK_MONOTONIC, &a);
        sp_mpc_solve(mem, w, x, u_last, ref, out);
        clock_gettime(CLOCK_MONOTONIC, &b);
        ns = (double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec);
        if (ns < best) {
            best = ns;
        }
    }
    return best;
}
