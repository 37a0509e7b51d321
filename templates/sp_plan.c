/*
 * sp_plan.c -- MPCC planner, primal-dual interior point with Riccati recursion (see sp_plan.h).
 * Plain C, the same for every configuration: the dimensions and the tables of a configuration are
 * in the generated sp_plan_tables.h.
 *
 * Per block (states x in deviation from hover, inputs u = du), inequality row c of stage i >= 1
 * bounds component q of x_i: c = sg (b - x_q) + s >= 0 with sg = +1, b = hi (upper) or sg = -1,
 * b = lo (lower); s = 0 for hard rows, a free variable with penalty rho/2 s^2 for soft rows (s >= 0
 * need not be imposed: the minimizer over s is max(0, violation) anyway, and leaving it out keeps
 * every row strictly complementary).  Slack t = c (the workspace's `slack`), multiplier lam,
 * complementarity lam t = mu.  The Newton system
 * reduces to an LQ problem with Q_i + diag(D_i) and gradient g_i; its Riccati factorization is
 * shared by the predictor and the corrector of each iteration.
 */
#include "sp_plan.h"
#include "sp_plan_tables.h"
#include "sp_linalg.h"

#define MU_FLOOR (MU_TOL / (real)10)

#include <math.h> /* isfinite; EXP_REAL (exp or expf) for the time weights, the only libm call */

static real absr(real a)
{
    return a < ZERO ? -a : a;
}

/* w_i and r_i: the nearest waypoint in time attains max_k exp(-(t_k - t_i)^2 / (2 sigma^2)). */
static void time_weights(const real *wp, int n_wp, real *weight, real *ref)
{
    int i, j, k = 0;
    for (i = 0; i <= N; ++i) {
        const real ti = TS * (real)i;
        real d;
        while (k + 1 < n_wp && absr(wp[(k + 1) * WP_STRIDE] - ti) < absr(wp[k * WP_STRIDE] - ti)) {
            ++k;
        }
        d = wp[k * WP_STRIDE] - ti;
        weight[i] = EXP_REAL(-d * d * INV_TWO_SIGMA2);
        for (j = 0; j < NP; ++j) {
            ref[i * NP + j] = wp[k * WP_STRIDE + 1 + j];
        }
    }
}

/* Linear cost term of stage i: q = w_i (QC + QPOS r_i). */
static void stage_q(const block_t *B, const sp_plan_workspace *w, int i, real *q)
{
    int a, j;
    for (a = 0; a < B->nx; ++a) {
        real acc = B->qc[a];
        for (j = 0; j < NP; ++j) {
            acc += B->qpos[a * NP + j] * w->ref[i * NP + j];
        }
        q[a] = w->weight[i] * acc;
    }
}

/*
 * Contributions of stage i's rows to the Newton system: adds D to diag (if not NULL) and the
 * gradient terms to g.  target: complementarity target of the rows (0 in the predictor; sigma mu -
 * dlam_aff dt_aff in the corrector, which reads corr).
 */
static void rows_terms(const block_t *B, const sp_plan_block_work *bw, int i, real sigma_mu, int corrector,
                       real *diag, real *g)
{
    int j, sd;
    const real *x = &bw->x[i * NXB];
    for (j = 0; j < B->nbnd; ++j) {
        const int q = B->bidx[j];
        for (sd = 0; sd < 2; ++sd) {
            const int c = (i - 1) * NCB + 2 * j + sd;
            const real sg = sd ? ONE : -ONE;
            const real b = sd ? B->bhi[j] : B->blo[j];
            const real t = bw->slack[c], lam = bw->lam[c];
            const real gam = lam / t;
            const real target = corrector ? sigma_mu - bw->corr[c] : ZERO;
            if (B->bsoft[j]) {
                const real s = bw->s[c];
                const real rc = sg * (b - x[q]) + s - t;
                const real den = RHO + gam;
                const real rs = RHO * s - lam;
                const real e = -rs + (target / t - lam) - gam * rc;
                if (diag != 0) {
                    diag[q] += gam - gam * gam / den;
                }
                g[q] += sg * (target / t - gam * rc - gam * e / den);
            } else {
                const real rc = sg * (b - x[q]) - t;
                if (diag != 0) {
                    diag[q] += gam;
                }
                g[q] += sg * (target / t - gam * rc);
            }
        }
    }
}

/* Riccati factorization for the current D: K_i and the Cholesky factor of R + B' P_{i+1} B. */
static int riccati_factor(const block_t *B, sp_plan_block_work *bw, sp_plan_workspace *w)
{
    const int nx = B->nx, nu = B->nu;
    int i, a, b, c;
    real diag[NXB], dummy[NXB];
    if (nx > NXB || nu > NUB) {
        return 0; /* never: the tables are generated within these sizes (tells the compiler the ranges) */
    }
    /* P_N = w_N Q + D_N */
    for (a = 0; a < nx; ++a) {
        diag[a] = ZERO;
        dummy[a] = ZERO;
    }
    rows_terms(B, bw, N, ZERO, 0, diag, dummy);
    for (a = 0; a < nx * nx; ++a) {
        w->P[a] = w->weight[N] * B->Q[a];
    }
    for (a = 0; a < nx; ++a) {
        w->P[a * nx + a] += diag[a];
    }
    for (i = N - 1; i >= 0; --i) {
        real *K = &bw->K[i * NUB * NXB];
        real *L = &bw->L[i * NUB * NUB];
        /* PA = P A, PB = P B */
        for (a = 0; a < nx; ++a) {
            for (b = 0; b < nx; ++b) {
                real acc = ZERO;
                for (c = 0; c < nx; ++c) {
                    acc += w->P[a * nx + c] * B->A[c * nx + b];
                }
                w->PA[a * nx + b] = acc;
            }
            for (b = 0; b < nu; ++b) {
                real acc = ZERO;
                for (c = 0; c < nx; ++c) {
                    acc += w->P[a * nx + c] * B->B[c * nu + b];
                }
                w->PB[a * nu + b] = acc;
            }
        }
        /* Re = R + B' P B (into L, factored in place below), Ge = B' P A */
        for (a = 0; a < nu; ++a) {
            for (b = 0; b < nu; ++b) {
                real acc = (a == b) ? B->R[a] : ZERO;
                for (c = 0; c < nx; ++c) {
                    acc += B->B[c * nu + a] * w->PB[c * nu + b];
                }
                L[a * nu + b] = acc;
            }
            for (b = 0; b < nx; ++b) {
                real acc = ZERO;
                for (c = 0; c < nx; ++c) {
                    acc += B->B[c * nu + a] * w->PA[c * nx + b];
                }
                w->Ge[a * nx + b] = acc;
            }
        }
        /* Re = L D L' (L unit lower, D on the diagonal of L) */
        if (!sp_ldl_factor(L, nu, nu)) {
            return 0;
        }
        /* K = -Re^-1 Ge, column by column of Ge */
        for (b = 0; b < nx; ++b) {
            for (a = 0; a < nu; ++a) {
                w->tu[a] = w->Ge[a * nx + b];
            }
            sp_ldl_solve(L, nu, nu, w->tu);
            for (a = 0; a < nu; ++a) {
                K[a * nx + b] = -w->tu[a];
            }
        }
        if (i == 0) {
            break;
        }
        /* P_i = w_i Q + D_i + A' P A + Ge' K */
        for (a = 0; a < nx; ++a) {
            diag[a] = ZERO;
        }
        rows_terms(B, bw, i, ZERO, 0, diag, dummy);
        for (a = 0; a < nx; ++a) {
            for (b = a; b < nx; ++b) {
                real acc = w->weight[i] * B->Q[a * nx + b];
                for (c = 0; c < nx; ++c) {
                    acc += B->A[c * nx + a] * w->PA[c * nx + b];
                }
                for (c = 0; c < nu; ++c) {
                    acc += w->Ge[c * nx + a] * K[c * nx + b];
                }
                if (a == b) {
                    acc += diag[a];
                }
                w->P[a * nx + b] = acc;
                w->P[b * nx + a] = acc;
            }
        }
    }
    return 1;
}

/*
 * One Newton direction for the factored system: backward pass for k_i and p_i, forward pass for
 * dx, ddu, then the rows' directions.  corrector = 0: affine (predictor) direction, and it stores
 * corr = dlam dt for the corrector; corrector = 1: combined direction for target sigma_mu.
 */
static void newton_direction(const block_t *B, sp_plan_block_work *bw, sp_plan_workspace *w, real sigma_mu,
                             int corrector)
{
    const int nx = B->nx, nu = B->nu;
    int i, a, c, j, sd;
    /* p_N = g_N */
    stage_q(B, w, N, w->p);
    for (a = 0; a < nx; ++a) {
        real acc = w->p[a];
        for (c = 0; c < nx; ++c) {
            acc += w->weight[N] * B->Q[a * nx + c] * bw->x[N * NXB + c];
        }
        w->p[a] = acc;
    }
    rows_terms(B, bw, N, sigma_mu, corrector, 0, w->p);
    for (i = N - 1; i >= 0; --i) {
        const real *K = &bw->K[i * NUB * NXB];
        /* ge = R u_i + B' p_{i+1};  k_i = -Re^-1 ge */
        for (a = 0; a < nu; ++a) {
            real acc = B->R[a] * bw->du[i * NUB + a];
            for (c = 0; c < nx; ++c) {
                acc += B->B[c * nu + a] * w->p[c];
            }
            w->ge[a] = acc;
            w->tu[a] = acc;
        }
        sp_ldl_solve(&bw->L[i * NUB * NUB], nu, nu, w->tu);
        for (a = 0; a < nu; ++a) {
            bw->k[i * NUB + a] = -w->tu[a];
        }
        if (i == 0) {
            break;
        }
        /* p_i = g_i + A' p_{i+1} + K' ge,  g_i = w_i Q x_i + q_i + rows */
        stage_q(B, w, i, w->gx);
        for (a = 0; a < nx; ++a) {
            for (c = 0; c < nx; ++c) {
                w->gx[a] += w->weight[i] * B->Q[a * nx + c] * bw->x[i * NXB + c];
            }
        }
        rows_terms(B, bw, i, sigma_mu, corrector, 0, w->gx);
        for (a = 0; a < nx; ++a) {
            real acc = w->gx[a];
            for (c = 0; c < nx; ++c) {
                acc += B->A[c * nx + a] * w->p[c];
            }
            for (c = 0; c < nu; ++c) {
                acc += K[c * nx + a] * w->ge[c];
            }
            w->pn[a] = acc;
        }
        for (a = 0; a < nx; ++a) {
            w->p[a] = w->pn[a];
        }
    }
    /* forward: dx_0 = 0, ddu_i = K_i dx_i + k_i, dx_{i+1} = A dx_i + B ddu_i */
    for (a = 0; a < nx; ++a) {
        bw->dx[a] = ZERO;
    }
    for (i = 0; i < N; ++i) {
        const real *K = &bw->K[i * NUB * NXB];
        const real *dx = &bw->dx[i * NXB];
        real *dxn = &bw->dx[(i + 1) * NXB];
        real *ddu = &bw->ddu[i * NUB];
        for (a = 0; a < nu; ++a) {
            real acc = bw->k[i * NUB + a];
            for (c = 0; c < nx; ++c) {
                acc += K[a * nx + c] * dx[c];
            }
            ddu[a] = acc;
        }
        for (a = 0; a < nx; ++a) {
            real acc = ZERO;
            for (c = 0; c < nx; ++c) {
                acc += B->A[a * nx + c] * dx[c];
            }
            for (c = 0; c < nu; ++c) {
                acc += B->B[a * nu + c] * ddu[c];
            }
            dxn[a] = acc;
        }
    }
    /* rows: ds, dt, dlam */
    for (i = 1; i <= N; ++i) {
        const real *x = &bw->x[i * NXB];
        const real *dx = &bw->dx[i * NXB];
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            for (sd = 0; sd < 2; ++sd) {
                const int cc = (i - 1) * NCB + 2 * j + sd;
                const real sg = sd ? ONE : -ONE;
                const real b = sd ? B->bhi[j] : B->blo[j];
                const real t = bw->slack[cc], lam = bw->lam[cc];
                const real gam = lam / t;
                const real target = corrector ? sigma_mu - bw->corr[cc] : ZERO;
                real ds = ZERO, rc;
                if (B->bsoft[j]) {
                    const real s = bw->s[cc];
                    const real den = RHO + gam;
                    const real rs = RHO * s - lam;
                    real e;
                    rc = sg * (b - x[q]) + s - t;
                    e = -rs + (target / t - lam) - gam * rc;
                    ds = (e + gam * sg * dx[q]) / den;
                    bw->ds[cc] = ds;
                } else {
                    rc = sg * (b - x[q]) - t;
                }
                bw->dslack[cc] = -sg * dx[q] + ds + rc;
                bw->dlam[cc] = (target / t - lam) - gam * bw->dslack[cc];
                if (!corrector) {
                    bw->corr[cc] = bw->dlam[cc] * bw->dslack[cc];
                }
            }
        }
    }
}

/* Largest step in (0, 1] keeping t and lam >= (1 - frac) times their value. */
static real max_step(const block_t *B, const sp_plan_block_work *bw, real frac)
{
    int c, j, sd, i;
    real alpha = ONE;
    for (i = 1; i <= N; ++i) {
        for (j = 0; j < B->nbnd; ++j) {
            for (sd = 0; sd < 2; ++sd) {
                c = (i - 1) * NCB + 2 * j + sd;
                if (bw->dslack[c] < ZERO && alpha * bw->dslack[c] < -frac * bw->slack[c]) {
                    alpha = -frac * bw->slack[c] / bw->dslack[c];
                }
                if (bw->dlam[c] < ZERO && alpha * bw->dlam[c] < -frac * bw->lam[c]) {
                    alpha = -frac * bw->lam[c] / bw->dlam[c];
                }
            }
        }
    }
    return alpha;
}

/* Average complementarity after a step alpha along the current direction (alpha = 0: now). */
static real complementarity(const block_t *B, const sp_plan_block_work *bw, real alpha, int *m_out)
{
    int c, j, sd, i, m = 0;
    real acc = ZERO;
    for (i = 1; i <= N; ++i) {
        for (j = 0; j < B->nbnd; ++j) {
            for (sd = 0; sd < 2; ++sd) {
                c = (i - 1) * NCB + 2 * j + sd;
                acc += (bw->lam[c] + alpha * bw->dlam[c]) * (bw->slack[c] + alpha * bw->dslack[c]);
                ++m;
            }
        }
    }
    *m_out = m;
    return m > 0 ? acc / (real)m : ZERO;
}

/*
 * Convergence measures of the current iterate: largest row residual |c - t| (and |rho s - lam -
 * for soft rows) and largest stationarity residual |R u_i + B' nu_{i+1}| with the dynamics
 * multipliers nu from the backward recursion nu_i = w_i Q x_i + q_i + sum sg lam + A' nu_{i+1}.
 */
static void residuals(const block_t *B, const sp_plan_block_work *bw, sp_plan_workspace *w, real *res_p,
                      real *res_d, real *scale)
{
    const int nx = B->nx, nu = B->nu;
    int i, a, c, j, sd;
    real rp = ZERO, rd = ZERO, sc = ONE;
    for (a = 0; a < nx; ++a) {
        w->p[a] = ZERO;
    }
    for (i = N; i >= 1; --i) {
        const real *x = &bw->x[i * NXB];
        stage_q(B, w, i, w->gx);
        for (a = 0; a < nx; ++a) {
            /* the scale of the stationarity residual: the larger of the linear and the quadratic
             * gradient terms (with references near 0 and the state far from them the linear term
             * alone is ~0 and a float solve could never reach TOL) */
            real qx = ZERO;
            if (absr(w->gx[a]) > sc) {
                sc = absr(w->gx[a]);
            }
            for (c = 0; c < nx; ++c) {
                qx += w->weight[i] * B->Q[a * nx + c] * x[c];
            }
            if (absr(qx) > sc) {
                sc = absr(qx);
            }
            w->gx[a] += qx;
        }
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            for (sd = 0; sd < 2; ++sd) {
                const int cc = (i - 1) * NCB + 2 * j + sd;
                const real sg = sd ? ONE : -ONE;
                const real b = sd ? B->bhi[j] : B->blo[j];
                real r = sg * (b - x[q]) - bw->slack[cc];
                if (B->bsoft[j]) {
                    const real rs = absr(RHO * bw->s[cc] - bw->lam[cc]);
                    r += bw->s[cc];
                    if (rs > rd) {
                        rd = rs;
                    }
                }
                if (absr(r) > rp) {
                    rp = absr(r);
                }
                w->gx[q] += sg * bw->lam[cc];
            }
        }
        /* nu_i = g_i + A' nu_{i+1} (w->p holds nu_{i+1}) */
        for (a = 0; a < nx; ++a) {
            real acc = w->gx[a];
            for (c = 0; c < nx; ++c) {
                acc += B->A[c * nx + a] * w->p[c];
            }
            w->pn[a] = acc;
        }
        for (a = 0; a < nx; ++a) {
            w->p[a] = w->pn[a];
        }
        /* stationarity of u_{i-1}: R u + B' nu_i */
        for (a = 0; a < nu; ++a) {
            real acc = B->R[a] * bw->du[(i - 1) * NUB + a];
            for (c = 0; c < nx; ++c) {
                acc += B->B[c * nu + a] * w->p[c];
            }
            if (absr(acc) > rd) {
                rd = absr(acc);
            }
        }
    }
    *res_p = rp;
    *res_d = rd;
    *scale = sc;
}

/* Interior-point iterations on one block; returns the status and the iteration count in *iters. */
static int solve_block(const block_t *B, sp_plan_block_work *bw, sp_plan_workspace *w, const real *xi0dev,
                       int *iters)
{
    const int nx = B->nx, nu = B->nu;
    int i, a, c, j, sd, it, m;
    /* start: du = 0, the states by simulation (dynamically feasible), t = max(c, 1), lam = 1, s = 1 */
    for (a = 0; a < nx; ++a) {
        bw->x[a] = xi0dev[B->states[a]];
    }
    for (i = 0; i < N; ++i) {
        for (a = 0; a < nu; ++a) {
            bw->du[i * NUB + a] = ZERO;
        }
        for (a = 0; a < nx; ++a) {
            real acc = ZERO;
            for (c = 0; c < nx; ++c) {
                acc += B->A[a * nx + c] * bw->x[i * NXB + c];
            }
            bw->x[(i + 1) * NXB + a] = acc;
        }
    }
    for (i = 1; i <= N; ++i) {
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            for (sd = 0; sd < 2; ++sd) {
                const int cc = (i - 1) * NCB + 2 * j + sd;
                const real sg = sd ? ONE : -ONE;
                const real b = sd ? B->bhi[j] : B->blo[j];
                real cv = sg * (b - bw->x[i * NXB + q]);
                bw->s[cc] = ZERO;
                bw->ds[cc] = ZERO;
                bw->dslack[cc] = ZERO;   /* no direction yet: complementarity(.., ZERO, ..) must not */
                bw->dlam[cc] = ZERO; /* see a previous solve's (possibly non-finite) direction */
                bw->slack[cc] = cv > ONE ? cv : ONE;
                bw->lam[cc] = ONE;
            }
        }
    }
    for (it = 0; it < SP_PLAN_MAX_ITER; ++it) {
        real mu, mu_aff, sigma, alpha, res_p, res_d, scale;
        mu = complementarity(B, bw, ZERO, &m);
        residuals(B, bw, w, &res_p, &res_d, &scale);
        if (!isfinite(mu) || !isfinite(res_p) || !isfinite(res_d)) {
            *iters = it;
            return SP_PLAN_ERR_NUMERIC;
        }
        if (res_d <= TOL * scale && res_p <= TOL * BND_SCALE && mu <= MU_TOL) {
            *iters = it;
            return SP_PLAN_OPTIMAL;
        }
        if (!riccati_factor(B, bw, w)) {
            *iters = it;
            return SP_PLAN_ERR_NUMERIC;
        }
        /* predictor (affine), then sigma = (mu_aff / mu)^3 and the corrector */
        newton_direction(B, bw, w, ZERO, 0);
        alpha = max_step(B, bw, ONE);
        mu_aff = complementarity(B, bw, alpha, &m);
        sigma = mu > ZERO ? mu_aff / mu : ZERO;
        sigma = sigma * sigma * sigma;
        /* centre no lower than a tenth of MU_TOL: below it the rows' lam / t grow without bound and
         * the Riccati factorization loses the accuracy the dual residual needs (float) */
        newton_direction(B, bw, w, sigma * mu > MU_FLOOR ? sigma * mu : MU_FLOOR, 1);
        alpha = max_step(B, bw, TAU);
        for (i = 0; i <= N; ++i) {
            for (a = 0; a < nx; ++a) {
                bw->x[i * NXB + a] += alpha * bw->dx[i * NXB + a];
            }
            if (i < N) {
                for (a = 0; a < nu; ++a) {
                    bw->du[i * NUB + a] += alpha * bw->ddu[i * NUB + a];
                }
            }
        }
        for (i = 1; i <= N; ++i) {
            for (j = 0; j < B->nbnd; ++j) {
                for (sd = 0; sd < 2; ++sd) {
                    const int cc = (i - 1) * NCB + 2 * j + sd;
                    bw->slack[cc] += alpha * bw->dslack[cc];
                    bw->lam[cc] += alpha * bw->dlam[cc];
                    if (B->bsoft[j]) {
                        bw->s[cc] += alpha * bw->ds[cc];
                    }
                }
            }
        }
    }
    *iters = it;
    return SP_PLAN_ITER_LIMIT;
}

int sp_plan_solve(sp_plan_workspace *w, const real xi0[NXA], const real *wp, int n_wp, sp_plan_output *out)
{
    int b, i, a, k, status = SP_PLAN_OPTIMAL, iters_max = 0;
    real xi0dev[NXA];
    if (w == 0 || xi0 == 0 || out == 0 || (n_wp > 0 && wp == 0)) {
        return SP_PLAN_ERR_NULL;
    }
    if (!sp_all_finite(xi0, NXA)) {
        return SP_PLAN_ERR_INPUT;
    }
    if (n_wp < 1 || n_wp > SP_PLAN_MAX_WP || !sp_all_finite(wp, WP_STRIDE * n_wp)) {
        return SP_PLAN_ERR_WAYPOINTS;
    }
    for (k = 1; k < n_wp; ++k) {
        if (!(wp[k * WP_STRIDE] > wp[(k - 1) * WP_STRIDE])) {
            return SP_PLAN_ERR_WAYPOINTS;
        }
    }
    for (a = 0; a < NXA; ++a) {
        xi0dev[a] = xi0[a] - XI_HOVER[a];
    }
    time_weights(wp, n_wp, w->weight, w->ref);
    for (b = 0; b < NB; ++b) {
        int it = 0;
        const int st = solve_block(&BLOCKS[b], &w->blk[b], w, xi0dev, &it);
        if (st == SP_PLAN_ERR_NUMERIC) {
            return st;
        }
        if (st > status) {
            status = st;
        }
        if (it > iters_max) {
            iters_max = it;
        }
    }
    /* write the plan: absolute augmented trajectory, inputs, payload positions, weights */
    for (b = 0; b < NB; ++b) {
        const block_t *B = &BLOCKS[b];
        const sp_plan_block_work *bw = &w->blk[b];
        for (i = 0; i <= N; ++i) {
            for (a = 0; a < B->nx; ++a) {
                out->traj[i * NXA + B->states[a]] = bw->x[i * NXB + a] + XI_HOVER[B->states[a]];
            }
            if (i < N) {
                for (a = 0; a < B->nu; ++a) {
                    out->du[i * NU + B->inputs[a]] = bw->du[i * NUB + a];
                }
            }
        }
    }
    for (i = 0; i <= N; ++i) {
        for (k = 0; k < NP; ++k) {
            real acc = CY0[k];
            for (a = 0; a < NXA; ++a) {
                acc += CY_POS[k * NXA + a] * out->traj[i * NXA + a];
            }
            out->payload[i * NP + k] = acc;
            out->ref[i * NP + k] = w->ref[i * NP + k];
        }
        out->weight[i] = w->weight[i];
    }
    out->status = status;
    out->iterations = iters_max;
    out->n_waypoints = n_wp;
    out->reserved = 0;
    return status;
}

/* The tables; the NB-entry descriptor BLOCKS (pointers, size depends on the target) is not counted. */
unsigned long sp_plan_const_bytes(void)
{
    return (unsigned long)(CONST_BYTES);
}
