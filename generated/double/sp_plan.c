/*
 * sp_plan.c -- MPCC planner, primal-dual interior point with Riccati recursion (see sp_plan.h).
 * Plain C, the same for every configuration: the dimensions and the tables of a configuration are
 * in the generated sp_plan_tables.h.
 *
 * Per block (states x in deviation from hover, input u = du, nx states, one input): du increments
 * the block's command state c, then the dynamics act, x_{i+1} = A (x_i + e_c u_i) (B = A e_c).
 * Inequality row r of stage i >= 1 bounds component q of x_i:
 *     cv = sg (b - x_q) >= 0   (sg = -1, b = lo: lower; sg = +1, b = hi: upper)
 * hard (the commands) or soft (the velocities: cv + s >= 0 with the penalty rho/2 s^2; at every
 * iterate s = lam / rho, the minimizer of the Lagrangian over s, so s is not stored).  Slack t,
 * multiplier lam:  cv + delta lam - t = 0 (delta = 1/rho soft, 0 hard), t, lam > 0, t lam -> 0.
 *
 * A Newton step with the complementarity target `target` (0: predictor) gives for a row
 *     dlam = gam (sg dx_q + e),  gam = lam / (t + delta lam),  e = target / lam - cv - delta lam,
 *     dt   = rp - sg dx_q + delta dlam,   rp = cv + delta lam - t,
 * and adds gam to the Hessian and sg (lam + gam e) to the gradient of x_q: an LQ problem per
 * Newton step, solved by a Riccati recursion.  With P the cost-to-go of x_{i+1} and P_y = A' P A
 * that of y = x_i + e_c u_i, the input's pivot is R + P_y[c][c] and the update of the command
 * state's row and column is a product (P_y[c][.] R / (R + P_y[c][c])), not a difference: the hard
 * rows' gam (up to 1e10 near the end) enters P_y[c][c] only, and float keeps its precision.
 *
 * Per interior-point iteration: one backward pass (factorization and predictor), a forward pass
 * (predictor step), a backward and a forward pass (Mehrotra corrector), a forward pass (update:
 * the step's forward recursion repeated).  The blocks are solved one after another in one
 * block-sized workspace; each keeps its inputs, and the plan's states are simulated from them.
 */
#include "sp_plan.h"
#include "sp_plan_tables.h"

#include <math.h> /* isfinite; EXP_REAL (exp or expf) for the time weights, the only libm call */

#define MU_FLOOR (MU_TOL / (real)10)

static real absr(real a)
{
    return a < ZERO ? -a : a;
}

/* w_i and k_i: the nearest waypoint in time attains max_k exp(-(t_k - t_i)^2 / (2 sigma^2)). */
static void time_weights(const real *wp, int n_wp, real *weight, sp_plan_wpidx *wpk)
{
    int i, k = 0;
    for (i = 0; i <= N; ++i) {
        const real ti = TS * (real)i;
        real d;
        while (k + 1 < n_wp && absr(wp[(k + 1) * WP_STRIDE] - ti) < absr(wp[k * WP_STRIDE] - ti)) {
            ++k;
        }
        d = wp[k * WP_STRIDE] - ti;
        weight[i] = EXP_REAL(-d * d * INV_TWO_SIGMA2);
        wpk[i] = (sp_plan_wpidx)k;
    }
}

/* y = A x (nx x nx, row-major). */
static void mul_A(const block_t *B, const real *x, real *y)
{
    const int nx = B->nx;
    int a, c;
    for (a = 0; a < nx; ++a) {
        real acc = ZERO;
        for (c = 0; c < nx; ++c) {
            acc += B->A[a * nx + c] * x[c];
        }
        y[a] = acc;
    }
}

/* y = A' x. */
static void mul_At(const block_t *B, const real *x, real *y)
{
    const int nx = B->nx;
    int a, c;
    for (a = 0; a < nx; ++a) {
        real acc = ZERO;
        for (c = 0; c < nx; ++c) {
            acc += B->A[c * nx + a] * x[c];
        }
        y[a] = acc;
    }
}

/* Py = A' P A (P symmetric, full storage NXB x NXB). */
static void congruence(const block_t *B, const real *P, real *Py)
{
    const int nx = B->nx;
    real PA[NXB * NXB];
    int a, b, c;
    for (a = 0; a < nx; ++a) {
        for (b = 0; b < nx; ++b) {
            real acc = ZERO;
            for (c = 0; c < nx; ++c) {
                acc += P[a * NXB + c] * B->A[c * nx + b];
            }
            PA[a * NXB + b] = acc;
        }
    }
    for (a = 0; a < nx; ++a) {
        for (b = a; b < nx; ++b) {
            real acc = ZERO;
            for (c = 0; c < nx; ++c) {
                acc += B->A[c * nx + a] * PA[c * NXB + b];
            }
            Py[a * NXB + b] = acc;
            Py[b * NXB + a] = acc;
        }
    }
}

/*
 * Gradient of stage i's cost at x: g = w_i (Q x + QC + QPOS r_i).  With scale != NULL, raises
 * *scale to the largest magnitude of its two terms (the scale of the stationarity residual).
 */
static void stage_grad(const block_t *B, const sp_plan_workspace *w, const real *wp, int i, const real *x,
                       real *g, real *scale)
{
    const int nx = B->nx;
    const real wi = w->weight[i];
    const real *r = &wp[(int)w->wpk[i] * WP_STRIDE + 1];
    int a, c, j;
    for (a = 0; a < nx; ++a) {
        real lin = B->qc[a], qx = ZERO;
        for (j = 0; j < NP; ++j) {
            lin += B->qpos[a * NP + j] * r[j];
        }
        for (c = 0; c < nx; ++c) {
            qx += B->Q[a * nx + c] * x[c];
        }
        lin *= wi;
        qx *= wi;
        if (scale != 0) {
            if (absr(lin) > *scale) {
                *scale = absr(lin);
            }
            if (absr(qx) > *scale) {
                *scale = absr(qx);
            }
        }
        g[a] = lin + qx;
    }
}

/*
 * The rows of stage i (1..N) in a Newton system with complementarity target sm - rdir (corrector)
 * or 0 (predictor): adds gam to diag (if not NULL) and sg (lam + gam e) to g.
 */
static void rows_newton(const block_t *B, const sp_plan_workspace *w, int i, real sm, int corrector, real *diag,
                        real *g)
{
    const real *x = &w->x[i * NXB];
    int j, sd;
    for (j = 0; j < B->nbnd; ++j) {
        const int q = B->bidx[j];
        const real delta = B->bsoft[j] ? INV_RHO : ZERO;
        for (sd = 0; sd < 2; ++sd) {
            const int r = (i - 1) * NCB + 2 * j + sd;
            const real sg = sd ? ONE : -ONE;
            const real cv = sg * ((sd ? B->bhi[j] : B->blo[j]) - x[q]);
            const real t = w->t[r], lam = w->lam[r];
            const real gam = lam / (t + delta * lam);
            const real target = corrector ? sm - w->rdir[r] : ZERO;
            const real e = target / lam - cv - delta * lam;
            if (diag != 0) {
                diag[q] += gam;
            }
            g[q] += sg * (lam + gam * e);
        }
    }
}

/*
 * Backward pass of a Newton step.  factor = 1: Riccati factorization (K, 1 / pivot in K's command
 * slot) with the predictor's right-hand side; factor = 0: the right-hand side of the corrector on
 * the stored factorization.  Writes the feed-forward k_i into kdu.  Returns 0 when a pivot is not
 * positive and finite.
 */
static int backward(const block_t *B, sp_plan_workspace *w, const real *wp, real sm, int factor)
{
    const int nx = B->nx, c = B->cmd;
    const real R = B->R[0];
    real P[NXB * NXB], Py[NXB * NXB], p[NXB], py[NXB], g[NXB], diag[NXB];
    int i, a, b;
    if (nx > NXB || c >= nx) {
        return 0; /* never: the tables are generated within these sizes (tells the compiler the ranges) */
    }
    /* stage N: P = w_N Q + D_N, p = g_N + rows */
    for (a = 0; a < nx; ++a) {
        diag[a] = ZERO;
    }
    stage_grad(B, w, wp, N, &w->x[N * NXB], p, 0);
    rows_newton(B, w, N, sm, !factor, factor ? diag : 0, p);
    if (factor) {
        for (a = 0; a < nx; ++a) {
            for (b = 0; b < nx; ++b) {
                P[a * NXB + b] = w->weight[N] * B->Q[a * nx + b];
            }
            P[a * NXB + a] += diag[a];
        }
    }
    for (i = N - 1; i >= 0; --i) {
        real *K = &w->K[i * NXB];
        const real u = w->du[i * NU + B->input];
        real rinv, G, s;
        mul_At(B, p, py);
        if (factor) {
            real piv;
            congruence(B, P, Py);
            piv = R + Py[c * NXB + c];
            if (!(piv > ZERO) || !isfinite(piv)) {
                return 0;
            }
            rinv = ONE / piv;
            for (a = 0; a < nx; ++a) {
                K[a] = -Py[c * NXB + a] * rinv;
            }
            K[c] = rinv;
        } else {
            rinv = K[c];
        }
        s = R * u + py[c];
        w->kdu[i] = -s * rinv;
        if (i == 0) {
            break;
        }
        /* cost-to-go of x_i before stage i's terms: p_x = p_y + K s (command slot: G p_y - (1 - G) R u) */
        G = R * rinv;
        for (a = 0; a < nx; ++a) {
            p[a] = py[a] + K[a] * s;
        }
        p[c] = G * py[c] - (ONE - G) * (R * u);
        stage_grad(B, w, wp, i, &w->x[i * NXB], g, 0);
        for (a = 0; a < nx; ++a) {
            p[a] += g[a];
            diag[a] = ZERO;
        }
        rows_newton(B, w, i, sm, !factor, factor ? diag : 0, p);
        if (factor) {
            /* P_x = P_y - P_y e_c e_c' P_y / pivot (command row and column: P_y[c][.] G), + w_i Q + D_i */
            for (a = 0; a < nx; ++a) {
                for (b = a; b < nx; ++b) {
                    real v;
                    if (a == c || b == c) {
                        v = Py[a * NXB + b] * G;
                    } else {
                        v = Py[a * NXB + b] + K[a] * Py[c * NXB + b];
                    }
                    v += w->weight[i] * B->Q[a * nx + b];
                    if (a == b) {
                        v += diag[a];
                    }
                    P[a * NXB + b] = v;
                    P[b * NXB + a] = v;
                }
            }
        }
    }
    return 1;
}

/*
 * Forward pass of a Newton step: du_i's step from the feedback, dx_{i+1} = A (dx_i + e_c ddu_i)
 * and the rows' steps; returns the largest step in (0, 2] keeping t, lam >= 0.  Predictor
 * (corrector = 0): stores dlam dt in rdir and the sums S1 = sum (lam dt + t dlam), S2 = sum dlam dt
 * (the complementarity after a step alpha is (S0 + alpha S1 + alpha^2 S2) / m); corrector: stores
 * dlam in rdir.  Writes the step of the command state after the input, dy_c = dx_c + ddu, into kdu
 * (the update repeats this recursion from it, bit for bit).
 */
static real forward(const block_t *B, sp_plan_workspace *w, real sm, int corrector, real *s1, real *s2)
{
    const int nx = B->nx, c = B->cmd;
    const real R = B->R[0];
    real dx[NXB], dy[NXB];
    real alpha = ONE + ONE, S1 = ZERO, S2 = ZERO;
    int i, a, j, sd;
    if (nx > NXB || c >= nx) {
        return ZERO;
    }
    for (a = 0; a < nx; ++a) {
        dx[a] = ZERO;
    }
    for (i = 0; i < N; ++i) {
        const real *K = &w->K[i * NXB];
        const real *x = &w->x[(i + 1) * NXB];
        real yc = w->kdu[i] + R * K[c] * dx[c];
        for (a = 0; a < nx; ++a) {
            if (a != c) {
                yc += K[a] * dx[a];
            }
            dy[a] = dx[a];
        }
        w->kdu[i] = yc;
        dy[c] = yc;
        mul_A(B, dy, dx);
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            const real delta = B->bsoft[j] ? INV_RHO : ZERO;
            for (sd = 0; sd < 2; ++sd) {
                const int r = i * NCB + 2 * j + sd;
                const real sg = sd ? ONE : -ONE;
                const real cv = sg * ((sd ? B->bhi[j] : B->blo[j]) - x[q]);
                const real t = w->t[r], lam = w->lam[r];
                const real gam = lam / (t + delta * lam);
                const real target = corrector ? sm - w->rdir[r] : ZERO;
                const real e = target / lam - cv - delta * lam;
                const real dlam = gam * (sg * dx[q] + e);
                const real dt = (cv + delta * lam - t) - sg * dx[q] + delta * dlam;
                if (dt < ZERO && alpha * dt < -t) {
                    alpha = -t / dt;
                }
                if (dlam < ZERO && alpha * dlam < -lam) {
                    alpha = -lam / dlam;
                }
                if (corrector) {
                    w->rdir[r] = dlam;
                } else {
                    w->rdir[r] = dlam * dt;
                    S1 += lam * dt + t * dlam;
                    S2 += dlam * dt;
                }
            }
        }
    }
    *s1 = S1;
    *s2 = S2;
    return alpha;
}

/* x_{i+1} = A (x_i + e_c du_i) from x_0 (already in x). */
static void simulate(const block_t *B, const real *du, real *x)
{
    const int nx = B->nx, c = B->cmd;
    real y[NXB];
    int i, a;
    if (nx > NXB || c >= nx) {
        return;
    }
    for (i = 0; i < N; ++i) {
        for (a = 0; a < nx; ++a) {
            y[a] = x[i * NXB + a];
        }
        y[c] += du[i * NU];
        mul_A(B, y, &x[(i + 1) * NXB]);
    }
}

/* Average complementarity and largest row residual |cv + delta lam - t| of the current iterate. */
static void rows_measure(const block_t *B, const sp_plan_workspace *w, real *mu, real *res_p)
{
    real acc = ZERO, rp = ZERO;
    int i, j, sd, m = 0;
    for (i = 1; i <= N; ++i) {
        const real *x = &w->x[i * NXB];
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            const real delta = B->bsoft[j] ? INV_RHO : ZERO;
            for (sd = 0; sd < 2; ++sd) {
                const int r = (i - 1) * NCB + 2 * j + sd;
                const real sg = sd ? ONE : -ONE;
                const real cv = sg * ((sd ? B->bhi[j] : B->blo[j]) - x[q]);
                const real res = absr(cv + delta * w->lam[r] - w->t[r]);
                if (!(res <= rp)) {
                    rp = res; /* NaN propagates */
                }
                acc += w->t[r] * w->lam[r];
                ++m;
            }
        }
    }
    *mu = m > 0 ? acc / (real)m : ZERO;
    *res_p = rp;
}

/*
 * Largest stationarity residual |R u_i + (A' nu_{i+1})_c| of the inputs, with the dynamics
 * multipliers nu_i = g_i + sum sg lam + A' nu_{i+1} (nu_{N+1} = 0), and its scale (the largest
 * magnitude of the stage gradients' linear and quadratic terms, at least 1).
 */
static void dual_residual(const block_t *B, const sp_plan_workspace *w, const real *wp, real *res_d, real *scale)
{
    const int nx = B->nx, c = B->cmd;
    const real R = B->R[0];
    real nu[NXB], ny[NXB];
    real rd = ZERO, sc = ONE;
    int i, a, j, sd;
    if (nx > NXB || c >= nx) {
        return;
    }
    for (a = 0; a < nx; ++a) {
        ny[a] = ZERO;
    }
    for (i = N; i >= 1; --i) {
        real res;
        stage_grad(B, w, wp, i, &w->x[i * NXB], nu, &sc);
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            for (sd = 0; sd < 2; ++sd) {
                const real lam = w->lam[(i - 1) * NCB + 2 * j + sd];
                nu[q] += sd ? lam : -lam;
            }
        }
        for (a = 0; a < nx; ++a) {
            nu[a] += ny[a];
        }
        mul_At(B, nu, ny);
        res = absr(R * w->du[(i - 1) * NU + B->input] + ny[c]);
        if (!(res <= rd)) {
            rd = res;
        }
    }
    *res_d = rd;
    *scale = sc;
}

/* Interior-point iterations on block b; returns the status and the iteration count in *iters. */
static int solve_block(int b, sp_plan_workspace *w, const real *xi0dev, const real *wp, int *iters)
{
    const block_t *B = &BLOCKS[b];
    const int nx = B->nx, c = B->cmd;
    real *du = &w->du[B->input];
    real dx[NXB], dy[NXB];
    int i, a, j, sd, it;
    real mu, res_p;
    if (nx > NXB || c >= nx) {
        *iters = 0;
        return SP_PLAN_ERR_NUMERIC; /* never: the tables are generated within these sizes */
    }
    /* first iterate: the states under the stabilizing feedback du_i = -L x_i (dynamically feasible,
     * back to hover instead of drifting out of the bounds); per bounded component both rows get
     * lam = MU0 / max(cv_lo, cv_hi, T0) (their gradients cancel: an optimal start stays optimal),
     * t = max(cv + delta lam, T0) with T0 = T0_FRACTION (hi - lo) (interior: t = cv + delta lam) */
    for (a = 0; a < nx; ++a) {
        w->x[a] = xi0dev[B->states[a]];
    }
    for (i = 0; i < N; ++i) {
        real u = ZERO;
        for (a = 0; a < nx; ++a) {
            u -= B->L[a] * w->x[i * NXB + a];
            dy[a] = w->x[i * NXB + a];
        }
        du[i * NU] = u;
        dy[c] += u;
        mul_A(B, dy, &w->x[(i + 1) * NXB]);
    }
    for (i = 1; i <= N; ++i) {
        for (j = 0; j < B->nbnd; ++j) {
            const int q = B->bidx[j];
            const real delta = B->bsoft[j] ? INV_RHO : ZERO;
            const real t0 = T0_FRACTION * (B->bhi[j] - B->blo[j]);
            const real clo = w->x[i * NXB + q] - B->blo[j], chi = B->bhi[j] - w->x[i * NXB + q];
            const real cmax = clo > chi ? clo : chi;
            const real lam = MU0 / (cmax > t0 ? cmax : t0);
            const int r = (i - 1) * NCB + 2 * j;
            w->lam[r] = lam;
            w->lam[r + 1] = lam;
            w->t[r] = clo + delta * lam > t0 ? clo + delta * lam : t0;
            w->t[r + 1] = chi + delta * lam > t0 ? chi + delta * lam : t0;
        }
    }
    rows_measure(B, w, &mu, &res_p);
    for (it = 0; it < SP_PLAN_MAX_ITER; ++it) {
        real mu_aff, sigma, sm, alpha, S1, S2;
        if (!isfinite(mu) || !isfinite(res_p)) {
            *iters = it;
            return SP_PLAN_ERR_NUMERIC;
        }
        /* the stationarity residual (a backward pass of its own) once the rows have converged */
        if (mu <= MU_TOL && res_p <= TOL * BND_SCALE) {
            real res_d = ZERO, scale = ONE;
            dual_residual(B, w, wp, &res_d, &scale);
            if (!isfinite(res_d)) {
                *iters = it;
                return SP_PLAN_ERR_NUMERIC;
            }
            if (res_d <= TOL * scale) {
                *iters = it;
                return SP_PLAN_OPTIMAL;
            }
        }
        /* predictor (affine): its complementarity after the largest step, sigma = (mu_aff / mu)^3 */
        if (!backward(B, w, wp, ZERO, 1)) {
            *iters = it;
            return SP_PLAN_ERR_NUMERIC;
        }
        alpha = forward(B, w, ZERO, 0, &S1, &S2);
        alpha = alpha < ONE ? alpha : ONE;
        mu_aff = mu + alpha * (S1 + alpha * S2) / (real)(N * 2 * B->nbnd);
        sigma = mu > ZERO ? mu_aff / mu : ZERO;
        sigma = sigma * sigma * sigma;
        /* corrector, centred no lower than a tenth of MU_TOL: below it the rows' lam / t grow
         * without bound and the Newton steps lose the accuracy the dual residual needs (float) */
        sm = sigma * mu > MU_FLOOR ? sigma * mu : MU_FLOOR;
        (void)backward(B, w, wp, sm, 0);
        alpha = forward(B, w, sm, 1, &S1, &S2);
        /* the full step when it keeps every t, lam positive; else a fraction of the largest step
         * alpha_b, from TAU (short steps) to TAU_MAX (steps near 1): alpha_b (TAU + (TAU_MAX - TAU) alpha_b) */
        alpha = alpha > ONE ? ONE : alpha * (TAU + (TAU_MAX - TAU) * alpha);
        /* update along the step (the forward recursion again, from the stored dy_c) */
        for (a = 0; a < nx; ++a) {
            dx[a] = ZERO;
        }
        for (i = 0; i < N; ++i) {
            real *x = &w->x[(i + 1) * NXB];
            for (a = 0; a < nx; ++a) {
                dy[a] = dx[a];
            }
            du[i * NU] += alpha * (w->kdu[i] - dx[c]);
            dy[c] = w->kdu[i];
            mul_A(B, dy, dx);
            for (j = 0; j < B->nbnd; ++j) {
                const int q = B->bidx[j];
                const real delta = B->bsoft[j] ? INV_RHO : ZERO;
                for (sd = 0; sd < 2; ++sd) {
                    const int r = i * NCB + 2 * j + sd;
                    const real sg = sd ? ONE : -ONE;
                    const real cv = sg * ((sd ? B->bhi[j] : B->blo[j]) - x[q]);
                    const real dlam = w->rdir[r];
                    const real dt = (cv + delta * w->lam[r] - w->t[r]) - sg * dx[q] + delta * dlam;
                    w->t[r] += alpha * dt;
                    w->lam[r] += alpha * dlam;
                }
            }
            for (a = 0; a < nx; ++a) {
                x[a] += alpha * dx[a];
            }
        }
        rows_measure(B, w, &mu, &res_p);
    }
    *iters = it;
    return SP_PLAN_ITER_LIMIT;
}

/* The checks of the arguments shared by the entry points: 0 or an error status. */
static int check_input(const sp_plan_workspace *w, const real *xi0, const real *wp, int n_wp)
{
    int k;
    if (w == 0 || xi0 == 0 || (n_wp > 0 && wp == 0)) {
        return SP_PLAN_ERR_NULL;
    }
    for (k = 0; k < NXA; ++k) {
        if (!isfinite(xi0[k])) {
            return SP_PLAN_ERR_INPUT;
        }
    }
    if (n_wp < 1 || n_wp > SP_PLAN_MAX_WP) {
        return SP_PLAN_ERR_WAYPOINTS;
    }
    for (k = 0; k < WP_STRIDE * n_wp; ++k) {
        if (!isfinite(wp[k])) {
            return SP_PLAN_ERR_WAYPOINTS;
        }
    }
    for (k = 1; k < n_wp; ++k) {
        if (!(wp[k * WP_STRIDE] > wp[(k - 1) * WP_STRIDE])) {
            return SP_PLAN_ERR_WAYPOINTS;
        }
    }
    return 0;
}

int sp_plan_solve_block(sp_plan_workspace *w, int b, const real xi0[NXA], const real *wp, int n_wp)
{
    int a, st, it = 0;
    real xi0dev[NXA];
    st = check_input(w, xi0, wp, n_wp);
    if (st != 0) {
        return st;
    }
    if (b < 0 || b >= NB) {
        return SP_PLAN_ERR_INPUT;
    }
    for (a = 0; a < NXA; ++a) {
        xi0dev[a] = xi0[a] - XI_HOVER[a];
    }
    time_weights(wp, n_wp, w->weight, w->wpk);
    st = solve_block(b, w, xi0dev, wp, &it);
    w->iterations[b] = it;
    return st;
}

int sp_plan_solve(sp_plan_workspace *w, const real xi0[NXA], const real *wp, int n_wp, sp_plan_output *out)
{
    int b, i, a, k, status = SP_PLAN_OPTIMAL, iters_max = 0;
    real xi0dev[NXA];
    if (out == 0) {
        return SP_PLAN_ERR_NULL;
    }
    k = check_input(w, xi0, wp, n_wp);
    if (k != 0) {
        return k;
    }
    for (a = 0; a < NXA; ++a) {
        xi0dev[a] = xi0[a] - XI_HOVER[a];
    }
    time_weights(wp, n_wp, w->weight, w->wpk);
    for (b = 0; b < NB; ++b) {
        int it = 0;
        const int st = solve_block(b, w, xi0dev, wp, &it);
        w->iterations[b] = it;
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
    /* write the plan: each block's states simulated from its inputs (within round-off of its final
     * iterate; exactly the dynamics of the inputs), absolute; the inputs, payload positions,
     * references, weights */
    for (b = 0; b < NB; ++b) {
        const block_t *B = &BLOCKS[b];
        for (a = 0; a < B->nx; ++a) {
            w->x[a] = xi0dev[B->states[a]];
        }
        simulate(B, &w->du[B->input], w->x);
        for (i = 0; i <= N; ++i) {
            for (a = 0; a < B->nx; ++a) {
                out->traj[i * NXA + B->states[a]] = w->x[i * NXB + a] + XI_HOVER[B->states[a]];
            }
        }
    }
    for (i = 0; i < N * NU; ++i) {
        out->du[i] = w->du[i];
    }
    for (i = 0; i <= N; ++i) {
        const real *r = &wp[(int)w->wpk[i] * WP_STRIDE + 1];
        for (k = 0; k < NP; ++k) {
            real acc = CY0[k];
            for (a = 0; a < NXA; ++a) {
                acc += CY_POS[k * NXA + a] * out->traj[i * NXA + a];
            }
            out->payload[i * NP + k] = acc;
            out->ref[i * NP + k] = r[k];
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
