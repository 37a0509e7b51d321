/*
 * DAQP on the MPC's blocks, for `python -m codegen bench mpc` (not part of the generated code).
 *
 * The peer is given the same work as the generated solver: for each instance, from x, u_last and
 * ref, the linear term f and the bounds of each of the independent blocks are formed here in C
 * (from the condensed QP's block rows, handed over by codegen/devtools/bench.py; with the disturbance
 * states of estimator.disturbance = "split", x ends with d and the rows' d columns are among them),
 * and DAQP's C
 * library (built from its source distribution) solves each block:
 *
 *   min 1/2 z' H_b z + f_b' z   s.t.  blower_b <= A_b z <= bupper_b,
 *
 * the command rows hard and the velocity rows soft with the same quadratic penalty 1/2 rho s^2 as
 * the generated solver (DAQP's per-constraint weights: it adds s^2 / (2 w) for a weight w, so
 * w = 1 / rho; DAQP's uniform rho_soft is defined on the normalized rows, which differ).  Each
 * block's Hessian is factored once by setup_daqp; each solve updates f and the bounds
 * (daqp_update_ldp) and starts from the working set and LDL' factor that the previous solve left
 * in the workspace, as the generated solver keeps its own.
 *
 * Timing is that of mpc_bench.c: per instance `reps` repetitions, the start (the workspace of
 * every block as the previous instance left it, or as set up: a cold start) restored before each
 * outside the timed region, clock_gettime around the whole step (forming every block's data,
 * DAQP's update and solve, du scattered to the global order), the fastest repetition returned.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "api.h"
#include "utils.h"

#define BD_MAX_BLOCKS 8
#define BD_NX 13     /* the model's state, first in x */
#define BD_MAX_ND 3  /* disturbance states after it in x (0 without) */
#define BD_NXI_MAX (BD_NX + 3 + BD_MAX_ND) /* xi = [x (13); u_last (3); d (nd)] */

/* One buffer of a DAQP workspace that a solve changes, and its saved contents. */
typedef struct {
    void *p;
    size_t bytes;
    unsigned char *save;
} bd_buf;

#define BD_NBUF 15

typedef struct {
    DAQPWorkspace work;  /* the workspace struct as saved (its pointers included) */
    bd_buf buf[BD_NBUF];
} bd_snapshot;

typedef struct {
    int nz, nc, nfx, nfr, ncx;
    const int *vars;            /* global du index of each variable */
    const int *fx_idx, *fr_idx; /* columns of xi and of ref that f depends on */
    const double *fx, *fr;      /* their coefficients, column by column (nz each) */
    const double *f0;           /* f = f0 + FX xi[fx_idx] + FR ref[fr_idx] */
    const int *cx_idx;
    const double *cx;           /* constraint offsets c = CX xi[cx_idx] (nc per column) */
    const double *hu, *hl;      /* bupper = hu - c, blower = hl - c */
    double *f, *bu, *bl, *x, *H, *A, *rho_w;
    int *sense;
    DAQPProblem qp;
    DAQPSettings settings;
    DAQPWorkspace work;
    DAQPResult res;
    bd_snapshot cold, warm;
} bd_block;

/* A set of blocks solved together (the MPC's blocks, or the coupled QP as one block). */
typedef struct bd_set {
    int nb, nz_total, mask, nd;
    double *z_first;
    bd_block blk[BD_MAX_BLOCKS];
} bd_set;

static void snap_init(bd_snapshot *s, DAQPWorkspace *w, int n, int ns, int m)
{
    const size_t nn = (size_t)(n + ns + 1);
    const size_t f = sizeof(c_float);
    int k = 0;
    bd_buf *b = s->buf;
    b[k].p = w->lam; b[k++].bytes = nn * f;
    b[k].p = w->lam_star; b[k++].bytes = nn * f;
    b[k].p = w->WS; b[k++].bytes = nn * sizeof(int);
    b[k].p = w->D; b[k++].bytes = nn * f;
    b[k].p = w->xldl; b[k++].bytes = nn * f;
    b[k].p = w->zldl; b[k++].bytes = nn * f;
    b[k].p = w->L; b[k++].bytes = nn * (nn + 1) / 2 * f;
    b[k].p = w->x; b[k++].bytes = (size_t)n * f;
    b[k].p = w->xold; b[k++].bytes = (size_t)n * f;
    b[k].p = w->prox_mask; b[k++].bytes = (size_t)n * sizeof(int);
    b[k].p = w->dupper; b[k++].bytes = (size_t)m * f;
    b[k].p = w->dlower; b[k++].bytes = (size_t)m * f;
    b[k].p = w->sense; b[k++].bytes = (size_t)m * sizeof(int);
    b[k].p = w->v; b[k++].bytes = (size_t)n * f;
    b[k].p = w->Mu; b[k++].bytes = (size_t)m * f;
    for (k = 0; k < BD_NBUF; ++k) {
        if (b[k].p == NULL) {
            b[k].bytes = 0;
        }
        b[k].save = malloc(b[k].bytes + 1);
    }
}

/* Save the workspace's state (the struct and the buffers it points to now). */
static void snap_take(bd_snapshot *s, const DAQPWorkspace *w)
{
    int k;
    s->work = *w;
    for (k = 0; k < BD_NBUF; ++k) {
        if (s->buf[k].bytes > 0) {
            memcpy(s->buf[k].save, s->buf[k].p, s->buf[k].bytes);
        }
    }
}

/* Put the saved state back (DAQP swaps some buffers between two pointers: the struct copy
 * restores which pointer holds which, the copies the contents of each). */
static void snap_restore(const bd_snapshot *s, DAQPWorkspace *w)
{
    int k;
    *w = s->work;
    for (k = 0; k < BD_NBUF; ++k) {
        if (s->buf[k].bytes > 0) {
            memcpy(s->buf[k].p, s->buf[k].save, s->buf[k].bytes);
        }
    }
}

/* y += sum_k T[:, k] v[idx[k]] over ncol columns of length len (four columns per pass, as the
 * generated solver forms its unconstrained optimum). */
static void add_cols(double *y, const double *T, const int *idx, const double *v, int ncol, int len)
{
    int i, k;
    for (k = 0; k + 3 < ncol; k += 4) {
        const double *c0 = &T[(size_t)k * (size_t)len], *c1 = c0 + len, *c2 = c1 + len, *c3 = c2 + len;
        const double a0 = v[idx[k]], a1 = v[idx[k + 1]], a2 = v[idx[k + 2]], a3 = v[idx[k + 3]];
        for (i = 0; i < len; ++i) {
            y[i] += c0[i] * a0 + c1[i] * a1 + c2[i] * a2 + c3[i] * a3;
        }
    }
    for (; k < ncol; ++k) {
        const double *c0 = &T[(size_t)k * (size_t)len];
        const double a0 = v[idx[k]];
        for (i = 0; i < len; ++i) {
            y[i] += c0[i] * a0;
        }
    }
}

/* xi = [x (13); u_last (3); d (nd)] (x holds the model's 13 states, then d): the columns the
 * blocks' linear terms and constraint offsets depend on, with ref */
static void stack_xi(double *xi, const double *x, const double *u_last, int nd)
{
    int i;
    for (i = 0; i < BD_NX; ++i) {
        xi[i] = x[i];
    }
    for (i = 0; i < 3; ++i) {
        xi[BD_NX + i] = u_last[i];
    }
    for (i = 0; i < nd; ++i) {
        xi[BD_NX + 3 + i] = x[BD_NX + i];
    }
}

/* f, bupper and blower of block B for the instance. */
static void form(bd_block *B, const double *xi, const double *ref)
{
    int i;
    double *c = B->bu; /* c first, then the bounds in place */
    memcpy(B->f, B->f0, (size_t)B->nz * sizeof(double));
    add_cols(B->f, B->fx, B->fx_idx, xi, B->nfx, B->nz);
    add_cols(B->f, B->fr, B->fr_idx, ref, B->nfr, B->nz);
    memset(c, 0, (size_t)B->nc * sizeof(double));
    add_cols(c, B->cx, B->cx_idx, xi, B->ncx, B->nc);
    for (i = 0; i < B->nc; ++i) {
        const double ci = c[i];
        B->bl[i] = B->hl[i] - ci;
        B->bu[i] = B->hu[i] - ci;
    }
}

/*
 * Set up nb blocks (arrays concatenated block after block; matrices row-major, tables column by
 * column; ref has nref entries; x has 13 + nd entries, d last).  The tables are referenced, not copied: the caller keeps them
 * alive.  Returns the set, or NULL with *status < 0 (bad arguments, a DAQP setup failure, a path
 * this harness does not save; a failed setup's memory is not freed).  check_unconstrained: each
 * update asks DAQP to test the unconstrained optimum first (DAQP_UPDATE_unconstrained; DAQP uses it
 * only when no constraint is in the working set).
 */
bd_set *sp_bd_setup(int *status, int nb, int nref, int nd, int check_unconstrained, const int *nz, const int *nc, const int *vars,
                const double *H, const double *A, const int *soft, const double *rho_w, double primal_tol,
                const int *nfx, const int *fx_idx, const double *fx, const int *nfr, const int *fr_idx,
                const double *fr, const double *f0, const int *ncx, const int *cx_idx, const double *cx,
                const double *hu, const double *hl)
{
    int b, i;
    size_t oz = 0, oc = 0, ozz = 0, ocz = 0, ofx = 0, ofr = 0, ocx = 0, ofxt = 0, ofrt = 0, ocxt = 0;
    double *zero_ref;
    static const double zero_xi[BD_NXI_MAX] = {0};
    bd_set *S;
    *status = -100;
    if (nb < 1 || nb > BD_MAX_BLOCKS || nref < 1 || nd < 0 || nd > BD_MAX_ND) {
        return NULL;
    }
    S = calloc(1, sizeof(bd_set));
    zero_ref = calloc((size_t)nref, sizeof(double));
    S->nb = nb;
    S->nd = nd;
    S->nz_total = 0;
    S->mask = DAQP_UPDATE_v | DAQP_UPDATE_d | (check_unconstrained ? DAQP_UPDATE_unconstrained : 0);
    for (b = 0; b < nb; ++b) {
        bd_block *B = &S->blk[b];
        int ns = 0, flag;
        memset(B, 0, sizeof(*B));
        B->nz = nz[b];
        B->nc = nc[b];
        B->nfx = nfx[b];
        B->nfr = nfr[b];
        B->ncx = ncx[b];
        B->vars = vars + oz;
        B->fx_idx = fx_idx + ofx;
        B->fr_idx = fr_idx + ofr;
        B->cx_idx = cx_idx + ocx;
        B->fx = fx + ofxt;
        B->fr = fr + ofrt;
        B->cx = cx + ocxt;
        B->f0 = f0 + oz;
        B->hu = hu + oc;
        B->hl = hl + oc;
        B->f = malloc((size_t)B->nz * sizeof(double));
        B->x = malloc((size_t)B->nz * sizeof(double));
        B->bu = malloc((size_t)B->nc * sizeof(double));
        B->bl = malloc((size_t)B->nc * sizeof(double));
        B->sense = malloc((size_t)B->nc * sizeof(int));
        B->rho_w = malloc((size_t)B->nc * sizeof(double));
        B->H = malloc((size_t)B->nz * (size_t)B->nz * sizeof(double));
        B->A = malloc((size_t)B->nc * (size_t)B->nz * sizeof(double));
        memcpy(B->H, H + ozz, (size_t)B->nz * (size_t)B->nz * sizeof(double));
        memcpy(B->A, A + ocz, (size_t)B->nc * (size_t)B->nz * sizeof(double));
        for (i = 0; i < B->nc; ++i) {
            B->sense[i] = soft[oc + (size_t)i] ? DAQP_SOFT : 0;
            B->rho_w[i] = rho_w[oc + (size_t)i];
            ns += soft[oc + (size_t)i] ? 1 : 0;
        }
        for (i = 0; i < B->nfr; ++i) {
            if (B->fr_idx[i] < 0 || B->fr_idx[i] >= nref) {
                return NULL;
            }
        }
        for (i = 0; i < B->nfx; ++i) {
            if (B->fx_idx[i] < 0 || B->fx_idx[i] >= BD_NX + 3 + nd) {
                return NULL;
            }
        }
        for (i = 0; i < B->ncx; ++i) {
            if (B->cx_idx[i] < 0 || B->cx_idx[i] >= BD_NX + 3 + nd) {
                return NULL;
            }
        }
        form(B, zero_xi, zero_ref); /* any consistent data for the setup */
        B->qp.n = B->nz;
        B->qp.m = B->nc;
        B->qp.ms = 0;
        B->qp.H = B->H;
        B->qp.f = B->f;
        B->qp.A = B->A;
        B->qp.bupper = B->bu;
        B->qp.blower = B->bl;
        B->qp.sense = B->sense;
        B->qp.break_points = NULL;
        B->qp.nh = 0;
        B->qp.problem_type = 0;
        daqp_default_settings(&B->settings);
        B->settings.primal_tol = primal_tol;
        B->work.settings = &B->settings;
        flag = setup_daqp(&B->qp, &B->work, NULL);
        if (flag < 0) {
            *status = flag;
            return NULL;
        }
        if (ns > 0 && !daqp_set_soft_weights(&B->work, B->rho_w, B->rho_w, NULL, NULL)) {
            *status = -101;
            return NULL;
        }
        if (B->work.bnb != NULL || B->work.avi != NULL || B->work.eq != NULL || B->work.hierarchy != NULL
            || B->work.RinvD != NULL || B->work.Rinv == NULL || B->work.v == NULL || B->work.n_prox != 0) {
            *status = -102; /* a path whose state snap_* does not save (not the case for these QPs) */
            return NULL;
        }
        B->res.x = B->x;
        B->res.lam = NULL; /* the multipliers are not needed: not extracted */
        snap_init(&B->cold, &B->work, B->nz, ns, B->nc);
        snap_init(&B->warm, &B->work, B->nz, ns, B->nc);
        snap_take(&B->cold, &B->work);
        snap_take(&B->warm, &B->work);
        S->nz_total += B->nz;
        oz += (size_t)B->nz;
        oc += (size_t)B->nc;
        ozz += (size_t)B->nz * (size_t)B->nz;
        ocz += (size_t)B->nc * (size_t)B->nz;
        ofx += (size_t)B->nfx;
        ofr += (size_t)B->nfr;
        ocx += (size_t)B->ncx;
        ofxt += (size_t)B->nfx * (size_t)B->nz;
        ofrt += (size_t)B->nfr * (size_t)B->nz;
        ocxt += (size_t)B->ncx * (size_t)B->nc;
    }
    free(zero_ref);
    S->z_first = malloc((size_t)S->nz_total * sizeof(double));
    *status = 0;
    return S;
}

/* Forget the warm start: the next warm instance starts from the set-up workspaces. */
void sp_bd_reset(bd_set *S)
{
    int b;
    for (b = 0; b < S->nb; ++b) {
        snap_restore(&S->blk[b].cold, &S->blk[b].work);
        snap_take(&S->blk[b].warm, &S->blk[b].work);
    }
}

/* The data handed to DAQP for one instance (for the tests): f (global du order), bupper and blower
 * (block after block). */
void sp_bd_form(bd_set *S, const double *x, const double *u_last, const double *ref, double *f, double *bu, double *bl)
{
    int b, i;
    size_t oc = 0;
    double xi[BD_NXI_MAX];
    stack_xi(xi, x, u_last, S->nd);
    for (b = 0; b < S->nb; ++b) {
        bd_block *B = &S->blk[b];
        form(B, xi, ref);
        for (i = 0; i < B->nz; ++i) {
            f[B->vars[i]] = B->f[i];
        }
        memcpy(bu + oc, B->bu, (size_t)B->nc * sizeof(double));
        memcpy(bl + oc, B->bl, (size_t)B->nc * sizeof(double));
        oc += (size_t)B->nc;
    }
}

/* One step: every block formed, updated and solved; du scattered to z.  Returns the worst
 * (smallest) exit flag; adds the iterations to *iters and the working-set sizes to *n_active. */
static int step(bd_set *S, const double *x, const double *u_last, const double *ref, double *z, int *iters, int *n_active)
{
    int b, i, worst = 1000;
    double xi[BD_NXI_MAX];
    stack_xi(xi, x, u_last, S->nd);
    *iters = 0;
    *n_active = 0;
    for (b = 0; b < S->nb; ++b) {
        bd_block *B = &S->blk[b];
        int flag;
        form(B, xi, ref);
        flag = daqp_update_ldp(S->mask, &B->work, &B->qp);
        if (flag < 0) {
            worst = flag < worst ? flag : worst;
            continue;
        }
        daqp_solve(&B->res, &B->work);
        worst = B->res.exitflag < worst ? B->res.exitflag : worst;
        *iters += B->res.iter;
        *n_active += B->work.n_active;
        for (i = 0; i < B->nz; ++i) {
            z[B->vars[i]] = B->x[i];
        }
    }
    return worst;
}

/*
 * One instance, `reps` times from the same start (warm: the state the previous instance left;
 * cold: as set up).  Returns the fastest repetition in nanoseconds; writes du (global order), the
 * worst exit flag, the iterations and the working-set size of the last repetition, and in
 * *differ whether any repetition's du or iterations differed from the first's (the restored start
 * not being the same start would show there).
 */
double sp_bd_bench(bd_set *S, const double *x, const double *u_last, const double *ref, int reps, int cold,
                   double *z, int *exitflag, int *iters, int *n_active, int *differ)
{
    double best = 1e30;
    int r, b, i;
    double *z_first = S->z_first;
    int it_first = 0;
    *differ = 0;
    for (r = 0; r < reps; ++r) {
        struct timespec t0, t1;
        double ns;
        for (b = 0; b < S->nb; ++b) {
            snap_restore(cold ? &S->blk[b].cold : &S->blk[b].warm, &S->blk[b].work);
        }
        clock_gettime(CLOCK_MONOTONIC, &t0);
        *exitflag = step(S, x, u_last, ref, z, iters, n_active);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
        if (ns < best) {
            best = ns;
        }
        if (r == 0) {
            memcpy(z_first, z, (size_t)S->nz_total * sizeof(double));
            it_first = *iters;
        } else {
            if (*iters != it_first) {
                *differ = 1;
            }
            for (i = 0; i < S->nz_total; ++i) {
                if (z[i] != z_first[i]) {
                    *differ = 1;
                }
            }
        }
    }
    for (b = 0; b < S->nb; ++b) {
        snap_take(&S->blk[b].warm, &S->blk[b].work);
    }
    return best;
}

/* Release a set (DAQP's workspaces and the harness's buffers). */
void sp_bd_free(bd_set *S)
{
    int b, k;
    if (S == NULL) {
        return;
    }
    for (b = 0; b < S->nb; ++b) {
        bd_block *B = &S->blk[b];
        snap_restore(&B->cold, &B->work); /* the struct's own pointers, as allocated */
        B->work.settings = NULL;          /* embedded in the block: not DAQP's to free */
        free_daqp_workspace(&B->work);
        free_daqp_ldp(&B->work);
        for (k = 0; k < BD_NBUF; ++k) {
            free(B->cold.buf[k].save);
            free(B->warm.buf[k].save);
        }
        free(B->f);
        free(B->x);
        free(B->bu);
        free(B->bl);
        free(B->sense);
        free(B->rho_w);
        free(B->H);
        free(B->A);
    }
    free(S->z_first);
    free(S);
}
