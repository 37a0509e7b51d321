/*
 * Timing helper for `python -m codegen bench planner` (not part of the generated code).  It
 * includes the generated sp_plan.c itself, so that the library it is built into holds the planner
 * exactly as generated, and adds two entry points:
 *
 *   sp_bench_plan: runs sp_plan_solve `reps` times on one problem and returns the fastest
 *   repetition in nanoseconds (timed in C: no cffi overhead in the figure).
 *
 *   sp_bench_plan_blocks: the same solve block by block (sp_plan_solve_block), giving each
 *   block's iteration count, status and fastest time of `reps`.  sp_plan_solve reports only the largest iteration count of its blocks; the benchmark
 *   compares iterations per block with the peers.  The caller passes a valid problem (sp_plan_solve
 *   checks it) and checks that the largest count here equals sp_plan_solve's `iterations`.
 *
 * It relies on NB of sp_plan.c and on the public API (sp_plan_solve_block, w->iterations).
 */
#define _POSIX_C_SOURCE 199309L
#include <time.h>

#include "sp_plan.c"

static double elapsed_ns(const struct timespec *a, const struct timespec *b)
{
    return (double)(b->tv_sec - a->tv_sec) * 1e9 + (double)(b->tv_nsec - a->tv_nsec);
}

double sp_bench_plan(sp_plan_workspace *w, const sp_plan_real *xi0, const sp_plan_real *wp, int n_wp,
                     sp_plan_output *out, int reps, int *status)
{
    double best = 1e30;
    int r;
    for (r = 0; r < reps; ++r) {
        struct timespec a, b;
        double ns;
        clock_gettime(CLOCK_MONOTONIC, &a);
        *status = sp_plan_solve(w, xi0, wp, n_wp, out);
        clock_gettime(CLOCK_MONOTONIC, &b);
        ns = elapsed_ns(&a, &b);
        if (ns < best) {
            best = ns;
        }
    }
    return best;
}

/* iters, status, ns: NB entries each (block order of BLOCKS); returns NB.  Each block through the
 * public sp_plan_solve_block, whose time includes the input checks and time weights that
 * sp_plan_solve does once for all blocks (a few us: the per-block times are slightly high). */
int sp_bench_plan_blocks(sp_plan_workspace *w, const sp_plan_real *xi0, const sp_plan_real *wp, int n_wp, int reps,
                         int *iters, int *status, double *ns)
{
    int b, r;
    for (b = 0; b < NB; ++b) {
        ns[b] = 1e30;
        for (r = 0; r < reps; ++r) {
            struct timespec t0, t1;
            double t;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            status[b] = sp_plan_solve_block(w, b, xi0, wp, n_wp);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            iters[b] = w->iterations[b];
            t = elapsed_ns(&t0, &t1);
            if (t < ns[b]) {
                ns[b] = t;
            }
        }
    }
    return NB;
}
