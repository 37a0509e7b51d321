/*
 * sp_kf.c -- linear Kalman filter for a UAV with a cable-suspended payload (the equations are in
 * sp_kf.h).
 *
 * Plain C99, copied verbatim into the output by codegen: the configuration enters only through
 * the generated headers sp_kf.h (API, dimensions) and sp_kf_tables.h (constant tables).
 * No heap, no VLAs, no recursion; every loop is bounded by a dimension or a table size.
 */
#include "sp_kf.h"
#include "sp_kf_tables.h"

#include <math.h> /* isfinite (a macro; no libm call) */

typedef sp_kf_real real;
#include "sp_linalg.h"

#define NX SP_KF_NX
#define NU SP_KF_NU
#define NY SP_KF_NY
#define NG SP_KF_NG
#define ND SP_KF_ND
#define NBD SP_KF_NBD
#define NPRED SP_KF_NPRED
#define NCHEB SP_KF_NCHEB

/* what the table types and the code below rely on */
#if NX < 1 || NX > 255 || NU < 1 || NU > 255 || NY < 1 || NY > 255
#error "ENTRY_ROW, ENTRY_COL and MEAS_STATE are unsigned char: NX, NU and NY must be in 1..255"
#endif
#if SP_KF_NCOEF > 65535
#error "ENTRY_START is unsigned short: at most 65535 coefficients"
#endif
#if NCHEB < 1 || NCHEB > 255
#error "ENTRY_LEN is unsigned char: 1..255 Chebyshev terms per entry"
#endif
#if NG < 1 || NG > 16
#error "the measurement mask is an unsigned int (at least 16 bits): 1..16 groups"
#endif
#if SP_KF_MAX_SPLIT < 1
#error "SP_KF_MAX_SPLIT must be >= 1"
#endif

/* C = X Y^T for NX x NX row-major matrices. */
static void mul_abt(real *C, const real *X, const real *Y)
{
    int i, j, k;
    for (i = 0; i < NX; ++i) {
        for (j = 0; j < NX; ++j) {
            real acc = (real)0;
            for (k = 0; k < NX; ++k) {
                acc += X[i * NX + k] * Y[j * NX + k];
            }
            C[i * NX + j] = acc;
        }
    }
}

/* C = X Y for NX x NX row-major matrices. */
static void mul_ab(real *C, const real *X, const real *Y)
{
    int i, j, k;
    for (i = 0; i < NX; ++i) {
        for (j = 0; j < NX; ++j) {
            real acc = (real)0;
            for (k = 0; k < NX; ++k) {
                acc += X[i * NX + k] * Y[k * NX + j];
            }
            C[i * NX + j] = acc;
        }
    }
}

/* P = (P + P^T) / 2 in place. */
static void symmetrize(real *P)
{
    int i, j;
    for (i = 0; i < NX; ++i) {
        for (j = i + 1; j < NX; ++j) {
            real v = (real)0.5 * (P[i * NX + j] + P[j * NX + i]);
            P[i * NX + j] = v;
            P[j * NX + i] = v;
        }
    }
}

/*
 * The tabulated prediction at h (0 < h <= DT_MAX): w->f[e] = h sum_k COEF[ENTRY_START[e] + k]
 * T_k(t), t = CHEB_SCALE h - 1 in [-1, 1], T_k by the three-term recurrence (stable on [-1, 1]),
 * each sum from the smallest term up.
 */
static void tabulate(sp_kf_workspace *w, real h)
{
    const real t = CHEB_SCALE * h - (real)1;
    int e, k;
    w->cheb[0] = (real)1;
#if NCHEB > 1
    w->cheb[1] = t;
#endif
    for (k = 2; k < NCHEB; ++k) {
        w->cheb[k] = (real)2 * t * w->cheb[k - 1] - w->cheb[k - 2];
    }
    for (e = 0; e < NPRED; ++e) {
        const real *c = &COEF[ENTRY_START[e]];
        real acc = (real)0;
        for (k = (int)ENTRY_LEN[e] - 1; k >= 0; --k) {
            acc += c[k] * w->cheb[k];
        }
        w->f[e] = h * acc;
    }
}

/*
 * One prediction step over the h tabulated in w->f, in place, with D = Ad - I:
 *   x <- x + D (x - x_hover) + Bd du,
 *   P <- (I + D) P (I + D)^T + Qd = T + T D^T with T = P + D P (upper triangle, then mirrored:
 *        P comes out exactly symmetric).
 * D, Bd and Qd are sparse (the entry lists of sp_kf_tables.h): the block structure of A costs
 * nothing here.
 */
static void predict(real *x, real *P, sp_kf_workspace *w, const real du[NU])
{
    real *dx = w->dx, *change = w->change, *T = w->T;
    int i, j, e;

    for (i = 0; i < NX; ++i) {
        dx[i] = x[i] - sp_kf_x_hover[i];
        change[i] = (real)0;
    }
    for (e = 0; e < ND; ++e) {
        change[ENTRY_ROW[e]] += w->f[e] * dx[ENTRY_COL[e]];
    }
    for (e = ND; e < ND + NBD; ++e) {
        change[ENTRY_ROW[e]] += w->f[e] * du[ENTRY_COL[e]];
    }
    for (i = 0; i < NX; ++i) {
        x[i] += change[i];
    }

    /* T = P + D P: row r of T gains d_rc times row c of P */
    for (i = 0; i < NX * NX; ++i) {
        T[i] = P[i];
    }
    for (e = 0; e < ND; ++e) {
        const real d = w->f[e];
        const int r = ENTRY_ROW[e], c = ENTRY_COL[e];
        for (j = 0; j < NX; ++j) {
            T[r * NX + j] += d * P[c * NX + j];
        }
    }
    /* P = T + T D^T on the upper triangle: column r gains d_rc times column c of T */
    for (i = 0; i < NX; ++i) {
        for (j = i; j < NX; ++j) {
            P[i * NX + j] = T[i * NX + j];
        }
    }
    for (e = 0; e < ND; ++e) {
        const real d = w->f[e];
        const int r = ENTRY_ROW[e], c = ENTRY_COL[e];
        for (i = 0; i <= r; ++i) {
            P[i * NX + r] += d * T[i * NX + c];
        }
    }
    for (e = ND + NBD; e < NPRED; ++e) {
        P[ENTRY_ROW[e] * NX + ENTRY_COL[e]] += w->f[e];
    }
    for (i = 0; i < NX; ++i) {
        for (j = i + 1; j < NX; ++j) {
            P[j * NX + i] = P[i * NX + j];
        }
    }
}

int sp_kf_init(sp_kf_state *s, const real *x0)
{
    int i, g;
    if (s == 0) {
        return SP_KF_ERR_NULL;
    }
    if (x0 != 0 && !sp_all_finite(x0, NX)) {
        return SP_KF_ERR_INPUT;
    }
    for (i = 0; i < NX; ++i) {
        s->x[i] = (x0 != 0) ? x0[i] : sp_kf_x_hover[i];
    }
    for (i = 0; i < NX * NX; ++i) {
        s->P[i] = P0[i];
    }
    for (g = 0; g < NG; ++g) {
        s->gated_for[g] = (real)0;
        s->n_used[g] = 0U;
        s->n_gated[g] = 0U;
        s->n_forced[g] = 0U;
    }
    s->n_split = 0U;
    return SP_KF_OK;
}

int sp_kf_translate(sp_kf_state *s, const real d[3])
{
    if (s == 0 || d == 0) {
        return SP_KF_ERR_NULL;
    }
    if (!sp_all_finite(d, 3)) {
        return SP_KF_ERR_INPUT;
    }
    s->x[IX_X] += d[0];
    s->x[IX_Y] += d[1];
    s->x[IX_Z] += d[2];
    return SP_KF_OK;
}

int sp_kf_step(sp_kf_state *s, sp_kf_workspace *w, real dt, const real u[NU], const real *y,
               unsigned int meas_mask)
{
    int i, j, k, m, g, n_sub;
    int rows[NY];
    unsigned int gated, forced;
    real *du;

    if (s == 0 || w == 0 || u == 0 || (meas_mask != 0U && y == 0)) {
        return SP_KF_ERR_NULL;
    }
    if (!isfinite(dt) || !(dt > (real)0) || dt > MAX_GAP) {
        return SP_KF_ERR_DT;
    }
    if (!sp_all_finite(u, NU)) {
        return SP_KF_ERR_INPUT;
    }
    if ((meas_mask & ~(unsigned int)SP_KF_MEAS_ALL) != 0U) {
        return SP_KF_ERR_MEAS;
    }
    /* rows of y that take part in the update */
    m = 0;
    for (i = 0; i < NY; ++i) {
        if ((meas_mask & MEAS_GROUP[i]) != 0U) {
            if (!isfinite(y[i])) {
                return SP_KF_ERR_MEAS;
            }
            rows[m++] = i;
        }
    }

    /* ---- predict over dt in n_sub equal sub-steps of at most DT_MAX: n_sub is the smallest n
     *      with dt <= n DT_MAX (<= MAX_SPLIT, since MAX_GAP <= MAX_SPLIT DT_MAX) ---- */
    n_sub = 1;
    while (n_sub < SP_KF_MAX_SPLIT && dt > (real)n_sub * DT_MAX) {
        ++n_sub;
    }
    tabulate(w, n_sub == 1 ? dt : dt / (real)n_sub);
    du = w->du;
    for (i = 0; i < NU; ++i) {
        du[i] = u[i] - sp_kf_u_hover[i];
    }
    for (i = 0; i < NX; ++i) {
        w->x[i] = s->x[i];
    }
    for (i = 0; i < NX * NX; ++i) {
        w->P[i] = s->P[i];
    }
    for (k = 0; k < n_sub; ++k) {
        predict(w->x, w->P, w, du);
    }

    /* ---- innovation gate per group: drop a group whose e' S^-1 e exceeds its threshold, unless
     *      the group has been dropped for GATE_TIMEOUT in a row (then it is used: no lock-out) ---- */
    gated = 0U;
    forced = 0U;
    for (g = 0; g < NG; ++g) {
        const unsigned int bit = GROUP_BIT[g];
        int mg = 0, gr[NY];
        real d2 = (real)0;
        for (i = 0; i < m; ++i) {
            if (MEAS_GROUP[rows[i]] == bit) {
                gr[mg++] = rows[i];
            }
        }
        if (mg == 0) {
            continue;
        }
        for (i = 0; i < mg; ++i) {
            for (j = 0; j < mg; ++j) {
                w->S[i * NY + j] = w->P[MEAS_STATE[gr[i]] * NX + MEAS_STATE[gr[j]]] + R[gr[i] * NY + gr[j]];
            }
            w->e[i] = y[gr[i]] - w->x[MEAS_STATE[gr[i]]];
        }
        if (!sp_ldl_factor(w->S, mg, NY)) {
            return SP_KF_ERR_NUMERIC;
        }
        for (i = 0; i < mg; ++i) {
            w->K[i] = w->e[i]; /* K's first column as scratch for S_g^-1 e */
        }
        sp_ldl_solve(w->S, mg, NY, w->K);
        for (i = 0; i < mg; ++i) {
            d2 += w->e[i] * w->K[i];
        }
        if (!(d2 <= GATE[g])) {
            if (s->gated_for[g] >= GATE_TIMEOUT) {
                forced |= bit;
            } else {
                gated |= bit;
            }
        }
    }
    if (gated != 0U) {
        k = 0;
        for (i = 0; i < m; ++i) {
            if ((MEAS_GROUP[rows[i]] & gated) == 0U) {
                rows[k++] = rows[i];
            }
        }
        m = k;
    }

    if (m > 0) {
        /* ---- S = H P- H^T + R_H (m x m) ---- */
        for (i = 0; i < m; ++i) {
            for (j = 0; j < m; ++j) {
                w->S[i * NY + j] = w->P[MEAS_STATE[rows[i]] * NX + MEAS_STATE[rows[j]]]
                                   + R[rows[i] * NY + rows[j]];
            }
        }
        if (!sp_ldl_factor(w->S, m, NY)) {
            return SP_KF_ERR_NUMERIC;
        }
        /* ---- K = P- H^T S^-1: row r of K solves S k = (P- H^T)[r]^T ---- */
        for (i = 0; i < NX; ++i) {
            for (j = 0; j < m; ++j) {
                w->K[i * NY + j] = w->P[i * NX + MEAS_STATE[rows[j]]];
            }
            sp_ldl_solve(w->S, m, NY, &w->K[i * NY]);
        }
        /* ---- x = x- + K (y_H - H x-) ---- */
        for (j = 0; j < m; ++j) {
            w->e[j] = y[rows[j]] - w->x[MEAS_STATE[rows[j]]];
        }
        for (i = 0; i < NX; ++i) {
            real acc = (real)0;
            for (j = 0; j < m; ++j) {
                acc += w->K[i * NY + j] * w->e[j];
            }
            w->x[i] += acc;
        }
        /* ---- Joseph form: P = (I - K H) P- (I - K H)^T + K R_H K^T ---- */
        for (i = 0; i < NX * NX; ++i) {
            w->IKH[i] = (real)0;
        }
        for (i = 0; i < NX; ++i) {
            w->IKH[i * NX + i] = (real)1;
            for (j = 0; j < m; ++j) {
                w->IKH[i * NX + MEAS_STATE[rows[j]]] -= w->K[i * NY + j];
            }
        }
        mul_ab(w->T, w->IKH, w->P);
        mul_abt(w->P, w->T, w->IKH);
        for (i = 0; i < NX; ++i) {
            for (j = 0; j < m; ++j) {
                /* e <- (R_H K^T)[:, i] */
                real acc = (real)0;
                for (k = 0; k < m; ++k) {
                    acc += R[rows[j] * NY + rows[k]] * w->K[i * NY + k];
                }
                w->e[j] = acc;
            }
            for (k = 0; k < NX; ++k) {
                real acc = (real)0;
                for (j = 0; j < m; ++j) {
                    acc += w->K[k * NY + j] * w->e[j];
                }
                w->P[k * NX + i] += acc;
            }
        }
        symmetrize(w->P);
    }

    if (!sp_all_finite(w->x, NX) || !sp_all_finite(w->P, NX * NX)) {
        return SP_KF_ERR_NUMERIC;
    }
    /* commit */
    for (i = 0; i < NX; ++i) {
        s->x[i] = w->x[i];
    }
    for (i = 0; i < NX * NX; ++i) {
        s->P[i] = w->P[i];
    }
    if (n_sub > 1) {
        s->n_split += 1U;
    }
    for (g = 0; g < NG; ++g) {
        const unsigned int bit = GROUP_BIT[g];
        const int present = (meas_mask & bit) != 0U;
        if (present && (gated & bit) == 0U) {
            s->n_used[g] += 1U;
            if ((forced & bit) != 0U) {
                s->n_forced[g] += 1U; /* gated_for stays >= GATE_TIMEOUT: open until back inside */
            } else {
                s->gated_for[g] = (real)0;
            }
        } else if (present || s->gated_for[g] > (real)0) {
            /* gated, or absent since it was gated: the clock runs on, held at the timeout */
            if (present) {
                s->n_gated[g] += 1U;
            }
            s->gated_for[g] = s->gated_for[g] + dt < GATE_TIMEOUT ? s->gated_for[g] + dt : GATE_TIMEOUT;
        }
    }
    return SP_KF_OK;
}

unsigned long sp_kf_const_bytes(void)
{
    return (unsigned long)(sizeof(sp_kf_x_hover) + sizeof(sp_kf_u_hover) + sizeof(CHEB_SCALE) + sizeof(MAX_GAP)
                           + sizeof(DT_MAX) + sizeof(ENTRY_ROW) + sizeof(ENTRY_COL) + sizeof(ENTRY_START)
                           + sizeof(ENTRY_LEN) + sizeof(COEF) + sizeof(R) + sizeof(P0) + sizeof(MEAS_STATE)
                           + sizeof(MEAS_GROUP) + sizeof(GROUP_BIT) + sizeof(GATE) + sizeof(GATE_TIMEOUT));
}
