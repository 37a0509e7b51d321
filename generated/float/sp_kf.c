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

#include <math.h>   /* isfinite (a macro; no libm call) */
#include <string.h> /* memcpy */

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
#define NBLK SP_KF_NBLK
#define NBM SP_KF_NBLK_MAX

/* what the table types and the code below rely on */
#if NX < 1 || NX > 255 || NU < 1 || NU > 255 || NY < 1 || NY > 255
#error "ENTRY_ROW, ENTRY_COL and MEAS_STATE are unsigned char: NX, NU and NY must be in 1..255"
#endif
#if NPRED > 0x7FFF || SP_KF_NSER < 1 || SP_KF_NSER > NPRED
#error "SER_OUT holds an entry in 15 bits: at most 32767 prediction entries"
#endif
#if SP_KF_ND > 65535
#error "D_START is unsigned short: at most 65535 entries of Ad - I"
#endif
#if NBLK < 1 || NBLK > NX || SP_KF_NBLK_MAX < 1 || SP_KF_NBLK_MAX > NX
#error "1..NX state blocks of 1..NX states"
#endif
#if NCHEB < 1 || NCHEB > 255
#error "SER_LEN is unsigned char: 1..255 Chebyshev terms per series"
#endif
#if NG < 1 || NG > 16
#error "the measurement mask is an unsigned int (at least 16 bits): 1..16 groups"
#endif
#if SP_KF_MAX_SPLIT < 1
#error "SP_KF_MAX_SPLIT must be >= 1"
#endif

/*
 * Zeros.  The covariance's block structure is used through its exact zeros, checked at run time,
 * so the filter computes the same P for any symmetric P it is given (sp_kf_init's P0 or one set
 * by the caller), and is fast for the P the configuration implies: with A, Q, P0 and R block
 * diagonal over the state blocks of A (the default: the x, y and z axes), P stays block diagonal
 * exactly (a product with a zero factor and a sum of zeros are zeros), and the work skipped below
 * is work on zeros:
 *   - the prediction skips a pair of blocks (a, b), a != b, whose part of P is all zero (its part
 *     of (I + D) P (I + D)^T is then zero too: D is block diagonal);
 *   - an update touches only the rows and columns where P h is nonzero (the others get a zero
 *     gain and keep their values).
 * A skipped result would have been +0 or -0, the value it keeps is one of the two: every result
 * is the same up to the sign of a zero.
 */

/*
 * The tabulated prediction at h (0 < h <= DT_MAX): w->f[e] = h sum_k c_{e,k} T_k(t),
 * t = CHEB_SCALE h - 1 in [-1, 1], T_k by the three-term recurrence (stable on [-1, 1]), each sum
 * from the smallest term up, once per distinct series (SER_LEN, SER_NOUT, SER_OUT, COEF).
 */
static void tabulate(sp_kf_workspace *w, real h)
{
    const real t = CHEB_SCALE * h - (real)1;
    const real *c = COEF;
    const unsigned short *out = SER_OUT;
    int q, k;
    w->cheb[0] = (real)1;
#if NCHEB > 1
    w->cheb[1] = t;
#endif
    for (k = 2; k < NCHEB; ++k) {
        w->cheb[k] = (real)2 * t * w->cheb[k - 1] - w->cheb[k - 2];
    }
    for (q = 0; q < SP_KF_NSER; ++q) {
        const real *tk = &w->cheb[SER_LEN[q]];
        const real *const end = c + SER_LEN[q];
        const unsigned short *const out_end = out + SER_NOUT[q];
        real acc = (real)0, v;
        while (c != end) {
            acc += *c++ * *--tk;
        }
        v = h * acc;
        for (; out != out_end; ++out) {
            w->f[*out & 0x7FFFU] = (*out & 0x8000U) != 0U ? -v : v;
        }
    }
}

/* 1 unless v is +-0 (a NaN counts as nonzero: it is never skipped); no == on reals, for PX4's
 * -Wfloat-equal */
static int nonzero(real v)
{
    return v < (real)0 || v > (real)0 || isnan(v);
}

/* 1 when the part of P in the rows of block a and the columns of block b is all zero */
static int pair_is_zero(const real *P, int a, int b)
{
    int l, q;
    for (l = BLK_START[a]; l < BLK_START[a + 1]; ++l) {
        const real *p = &P[BLK_STATE[l] * NX];
        for (q = BLK_START[b]; q < BLK_START[b + 1]; ++q) {
            if (nonzero(p[BLK_STATE[q]])) {
                return 0;
            }
        }
    }
    return 1;
}

/*
 * The part of P <- (I + D) P (I + D)^T in the rows of block a and the columns of block b (a <= b),
 * in place, both triangles; D = Ad - I is block diagonal over the state blocks of A (its entries
 * pair states of one block: D_a, D_b), so this part is (I + D_a) P_ab (I + D_b)^T and needs no
 * other part of P:
 *   M = P_ab (gathered),  T = M + D_a M,  P_ab = T + T D_b^T   (for a == b: its upper triangle,
 *   written to both).  Each sum runs over D's entries in table order (by row, then column).
 */
static void predict_pair(real *P, sp_kf_workspace *w, int a, int b)
{
    const int fa = BLK_START[a], na = BLK_START[a + 1] - BLK_START[a];
    const int fb = BLK_START[b], nb = BLK_START[b + 1] - BLK_START[b];
    real *M = w->M, *T = w->T;
    int l, q, e;

    for (l = 0; l < na; ++l) {
        const real *p = &P[BLK_STATE[fa + l] * NX];
        for (q = 0; q < nb; ++q) {
            M[l * NBM + q] = p[BLK_STATE[fb + q]];
        }
    }
    /* T = M + D_a M: row l of T gains d times row D_LCOL[e] of M */
    for (l = 0; l < na; ++l) {
        const int r = BLK_STATE[fa + l];
        real *t = &T[l * NBM];
        for (q = 0; q < nb; ++q) {
            t[q] = M[l * NBM + q];
        }
        for (e = D_START[r]; e < D_START[r + 1]; ++e) {
            const real d = w->f[e];
            const real *mr = &M[D_LCOL[e] * NBM];
            for (q = 0; q < nb; ++q) {
                t[q] += d * mr[q];
            }
        }
    }
    /* P_ab = T + T D_b^T: entry (l, q) gains d_jc T_lc over the entries of D's row j (state q) */
    for (l = 0; l < na; ++l) {
        const int i = BLK_STATE[fa + l];
        const real *t = &T[l * NBM];
        for (q = (a == b) ? l : 0; q < nb; ++q) {
            const int j = BLK_STATE[fb + q];
            real acc = t[q];
            for (e = D_START[j]; e < D_START[j + 1]; ++e) {
                acc += w->f[e] * t[D_LCOL[e]];
            }
            P[i * NX + j] = acc;
            P[j * NX + i] = acc;
        }
    }
}

/*
 * One prediction step over the h tabulated in w->f, in place, with D = Ad - I:
 *   x <- x + D (x - x_hover) + Bd du,
 *   P <- (I + D) P (I + D)^T + Qd     (P symmetric, both triangles, before and after).
 * D is applied pair of state blocks by pair of state blocks (predict_pair), skipping all-zero
 * pairs off the diagonal; Bd and Qd are entry lists.
 */
static void predict(real *x, real *P, sp_kf_workspace *w, const real du[NU])
{
    real *dx = w->dx, *change = w->change;
    int i, e, a, b;

    for (i = 0; i < NX; ++i) {
        dx[i] = x[i] - sp_kf_x_hover[i];
    }
    for (i = 0; i < NX; ++i) { /* D dx by rows */
        real acc = (real)0;
        for (e = D_START[i]; e < D_START[i + 1]; ++e) {
            acc += w->f[e] * dx[ENTRY_COL[e]];
        }
        change[i] = acc;
    }
    for (e = ND; e < ND + NBD; ++e) {
        change[ENTRY_ROW[e]] += w->f[e] * du[ENTRY_COL[e]];
    }
    for (i = 0; i < NX; ++i) {
        x[i] += change[i];
    }

    for (a = 0; a < NBLK; ++a) {
        for (b = a; b < NBLK; ++b) {
            if (b == a || !pair_is_zero(P, a, b)) {
                predict_pair(P, w, a, b);
            }
        }
    }
    for (e = ND + NBD; e < NPRED; ++e) {
        real *p = &P[ENTRY_ROW[e] * NX + ENTRY_COL[e]];
        *p += w->f[e];
        P[ENTRY_COL[e] * NX + ENTRY_ROW[e]] = *p;
    }
}

/*
 * The mismatch guard's step (sp_kf.h), on the committed state: the window takes the update's NIS
 * over its m rows (none: predict only, the window as it was), then the evidence, then the
 * persistence clocks (each held at GUARD_PERSIST: bounded, and equal to it once reached).
 */
static void guard_step(sp_kf_state *s, real dt, real nis, int m)
{
    unsigned int ev = 0U;
    if (m > 0) {
        const real cap = GUARD_NIS_CAP * (real)m;
        s->guard_nis = GUARD_DECAY * s->guard_nis + (nis < cap ? nis : cap);
        s->guard_dof = GUARD_DECAY * s->guard_dof + (real)m;
    }
    if (s->guard_dof >= GUARD_DOF_MIN && s->guard_nis > GUARD_NIS_BOUND * s->guard_dof) {
        ev |= (unsigned int)SP_KF_GUARD_NIS;
    }
#ifdef SP_KF_IX_D_Z
    {
        const real dz = s->x[SP_KF_IX_D_Z];
        const real excess = (dz < (real)0 ? -dz : dz) - GUARD_MASS_BAND;
        if (excess > (real)0 && excess * excess > GUARD_MASS_CHI2 * s->P[SP_KF_IX_D_Z * NX + SP_KF_IX_D_Z]) {
            ev |= (unsigned int)SP_KF_GUARD_MASS;
        }
    }
#endif
    s->guard_evidence = ev;
    if (ev != 0U) {
        s->guard_off = (real)0;
        s->guard_on = s->guard_on + dt < GUARD_PERSIST ? s->guard_on + dt : GUARD_PERSIST;
        if (s->guard_mismatch == 0U && s->guard_on >= GUARD_PERSIST) {
            s->guard_mismatch = 1U;
            s->guard_fired += 1U;
        }
    } else {
        s->guard_on = (real)0;
        s->guard_off = s->guard_off + dt < GUARD_PERSIST ? s->guard_off + dt : GUARD_PERSIST;
        if (s->guard_mismatch != 0U && s->guard_off >= GUARD_PERSIST) {
            s->guard_mismatch = 0U;
        }
    }
}

int sp_kf_guard(const sp_kf_state *s, sp_kf_guard_report *r)
{
    if (s == 0 || r == 0) {
        return SP_KF_ERR_NULL;
    }
    r->mismatch = s->guard_mismatch;
    r->evidence = s->guard_evidence;
    r->fired = s->guard_fired;
    r->nis_ratio = s->guard_dof > (real)0 ? s->guard_nis / s->guard_dof : (real)0;
    r->nis_bound = GUARD_NIS_BOUND;
#ifdef SP_KF_IX_D_Z
    r->mass_error = GUARD_MASS_SCALE * s->x[SP_KF_IX_D_Z];
#else
    r->mass_error = (real)0;
#endif
    r->mass_tolerance = GUARD_MASS_TOL;
    r->held_for = s->guard_on;
    return SP_KF_OK;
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
    s->guard_nis = (real)0;
    s->guard_dof = (real)0;
    s->guard_on = (real)0;
    s->guard_off = (real)0;
    s->guard_evidence = 0U;
    s->guard_mismatch = 0U;
    s->guard_fired = 0U;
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
    real *du, *P, nis = (real)0;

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
    P = w->P;
    memcpy(P, s->P, sizeof s->P);
    for (k = 0; k < n_sub; ++k) {
        predict(w->x, P, w, du);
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
                w->S[i * NY + j] = P[MEAS_STATE[gr[i]] * NX + MEAS_STATE[gr[j]]] + R[gr[i] * NY + gr[j]];
            }
            w->e[i] = y[gr[i]] - w->x[MEAS_STATE[gr[i]]];
        }
        if (!sp_ldl_factor(w->S, mg, NY)) {
            return SP_KF_ERR_NUMERIC;
        }
        for (i = 0; i < mg; ++i) {
            w->c[i] = w->e[i]; /* c as scratch for S_g^-1 e */
        }
        sp_ldl_solve(w->S, mg, NY, w->c);
        for (i = 0; i < mg; ++i) {
            d2 += w->e[i] * w->c[i];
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

    /* ---- the mismatch guard's NIS: e' S^-1 e over the used rows, S = H P- H^T + R_H joint ---- */
    if (m > 0) {
        for (i = 0; i < m; ++i) {
            for (j = 0; j < m; ++j) {
                w->S[i * NY + j] = P[MEAS_STATE[rows[i]] * NX + MEAS_STATE[rows[j]]] + R[rows[i] * NY + rows[j]];
            }
            w->e[i] = y[rows[i]] - w->x[MEAS_STATE[rows[i]]];
            w->c[i] = w->e[i];
        }
        if (!sp_ldl_factor(w->S, m, NY)) {
            return SP_KF_ERR_NUMERIC;
        }
        sp_ldl_solve(w->S, m, NY, w->c);
        for (i = 0; i < m; ++i) {
            nis += w->e[i] * w->c[i];
        }
        if (!isfinite(nis)) {
            return SP_KF_ERR_NUMERIC;
        }
    }

    if (m > 0) {
        /* ---- decorrelate: R_H = L D L^T (LDL^T of the used rows' noise), G = L^-1 in the strict
         *      lower triangle of S (unit diagonal implied), D on its diagonal.  The measurements
         *      G (y_H - H x) have the diagonal covariance D, and are used one after another.
         *      Uncorrelated rows give G = I: exact zeros, skipped (a diagonal R, the default, needs
         *      no factorization). ---- */
        real *S = w->S, *c = w->c, *kg = w->k;
        unsigned char nz[NX] = {0}; /* states where c != 0 (initialized for cppcheck's sake) */
#if SP_KF_R_DIAGONAL
        for (i = 0; i < m; ++i) { /* L = I, D = R_H: G = I */
            for (j = 0; j < i; ++j) {
                S[i * NY + j] = (real)0;
            }
            S[i * NY + i] = R[rows[i] * NY + rows[i]];
        }
#else
        for (i = 0; i < m; ++i) {
            for (j = 0; j <= i; ++j) {
                S[i * NY + j] = R[rows[i] * NY + rows[j]];
            }
        }
        if (!sp_ldl_factor(S, m, NY)) {
            return SP_KF_ERR_NUMERIC;
        }
        for (i = 1; i < m; ++i) {
            for (j = 0; j < i; ++j) { /* G_ij = -(L_ij + sum_{j<q<i} L_iq G_qj), in place by rising j */
                real acc = S[i * NY + j];
                for (k = j + 1; k < i; ++k) {
                    acc += S[i * NY + k] * S[k * NY + j];
                }
                S[i * NY + j] = -acc;
            }
        }
#endif
        /* ---- one scalar update per row i, in order: with h = H^T G^T e_i (e_s for an uncorrelated
         *      row s = MEAS_STATE[rows[i]]), r = D_i, c = P h, sv = h' c + r, gain kg = c / sv:
         *        x <- x + kg G_i (y_H - H x),
         *        P <- (I - kg h') P (I - kg h')' + r kg kg'         (the Joseph form)
         *           = P - kg c'   except   P h = r kg               (P's column s, from it).
         *      Why this evaluation of the Joseph form, and why it is as robust in float:
         *      - symmetry: one triangle is computed and written to both, so P is exactly symmetric;
         *      - the measured direction: when P_ss >> r (after a gap, or at start-up) the posterior
         *        column P h = r kg is orders of magnitude below the prior's, and P - kg c' would
         *        get it by cancellation (absolute error ~eps P_ss, relative eps P_ss / r: 1e-4 in
         *        float after a 1 s gap, which later updates carry into the other entries); the
         *        Joseph product avoids that through its small factor 1 - kg_s = r / sv, and so does
         *        r kg here (each entry to a few eps);
         *      - the other entries: P_ij - kg_i c_j is what the Joseph product computes too (its
         *        first factor, (I - kg h') P, has exactly these entries; the second factor only
         *        adds the rounding residual of kg), so it cancels where the Joseph form cancels
         *        (an entry of a state strongly correlated with s), with the same error ~eps |P_ij|;
         *      - the gain: the Joseph form is insensitive to first order to an error in kg, this
         *        evaluation is not, but kg's error is its own rounding, eps |kg|, which adds
         *        eps |kg_i c_j| <= eps sqrt(P_ii P_jj): the size of the evaluation's own rounding.
         *      Positive semidefiniteness thus fails only where it fails for the Joseph form, when
         *      the posterior has an eigenvalue within rounding of 0; it is checked over 10^6
         *      float steps with gaps and outliers (host_tests/test_kf.py).  Sequential scalar
         *      updates with decorrelated noise equal the joint update in exact arithmetic.
         *      Only the nz states where c != 0 are touched: elsewhere kg = 0. ---- */
        for (i = 0; i < m; ++i) {
            const int si = MEAS_STATE[rows[i]];
            const real r = S[i * NY + i];
            real z = y[rows[i]] - w->x[si], sv;
            int n = 0, mixed = 0, q, p;
            for (j = 0; j < NX; ++j) {
                c[j] = P[si * NX + j];
            }
            for (k = 0; k < i; ++k) {
                const real gik = S[i * NY + k];
                if (nonzero(gik)) {
                    const int sk = MEAS_STATE[rows[k]];
                    for (j = 0; j < NX; ++j) {
                        c[j] += gik * P[sk * NX + j];
                    }
                    z += gik * (y[rows[k]] - w->x[sk]);
                    mixed = 1;
                }
            }
            sv = c[si];
            for (k = 0; k < i; ++k) {
                const real gik = S[i * NY + k];
                if (nonzero(gik)) {
                    sv += gik * c[MEAS_STATE[rows[k]]];
                }
            }
            sv += r;
            if (!(sv > (real)0) || !isfinite(sv)) {
                return SP_KF_ERR_NUMERIC;
            }
            for (j = 0; j < NX; ++j) {
                if (nonzero(c[j])) {
                    nz[n++] = (unsigned char)j;
                    kg[j] = c[j] / sv;
                    w->x[j] += kg[j] * z;
                } else {
                    kg[j] = (real)0;
                }
            }
            for (q = 0; q < n; ++q) {
                const int a = nz[q];
                const real ka = kg[a];
                for (p = q; p < n; ++p) {
                    const int b = nz[p];
                    const real v = P[a * NX + b] - ka * c[b];
                    P[a * NX + b] = v;
                    P[b * NX + a] = v;
                }
            }
            /* column s: P e_s = r kg - sum_{k<i} G_ik P e_{s_k} (from P h = r kg, with the columns
             * just updated); for an uncorrelated row r kg, zero outside nz */
            if (!mixed) {
                for (q = 0; q < n; ++q) {
                    const int a = nz[q];
                    P[a * NX + si] = P[si * NX + a] = r * kg[a];
                }
            } else {
                for (j = 0; j < NX; ++j) {
                    c[j] = r * kg[j];
                }
                for (k = 0; k < i; ++k) {
                    const real gik = S[i * NY + k];
                    if (nonzero(gik)) {
                        const int sk = MEAS_STATE[rows[k]];
                        for (j = 0; j < NX; ++j) {
                            c[j] -= gik * P[sk * NX + j];
                        }
                    }
                }
                for (j = 0; j < NX; ++j) {
                    P[j * NX + si] = P[si * NX + j] = c[j];
                }
            }
        }
    }

    /* P is exactly symmetric: its upper triangle is all of it */
    if (!sp_all_finite(w->x, NX)) {
        return SP_KF_ERR_NUMERIC;
    }
    for (i = 0; i < NX; ++i) {
        if (!sp_all_finite(&P[i * NX + i], NX - i)) {
            return SP_KF_ERR_NUMERIC;
        }
    }
    /* commit */
    for (i = 0; i < NX; ++i) {
        s->x[i] = w->x[i];
    }
    memcpy(s->P, P, sizeof s->P);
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
    guard_step(s, dt, nis, m);
    return SP_KF_OK;
}

unsigned long sp_kf_const_bytes(void)
{
    return (unsigned long)(sizeof(sp_kf_x_hover) + sizeof(sp_kf_u_hover) + sizeof(CHEB_SCALE) + sizeof(MAX_GAP)
                           + sizeof(DT_MAX) + sizeof(ENTRY_ROW) + sizeof(ENTRY_COL)
                           + sizeof(SER_LEN) + sizeof(SER_NOUT) + sizeof(SER_OUT) + sizeof(D_START) + sizeof(D_LCOL) + sizeof(BLK_START) + sizeof(BLK_STATE) + sizeof(COEF) + sizeof(R) + sizeof(P0) + sizeof(MEAS_STATE)
                           + sizeof(MEAS_GROUP) + sizeof(GROUP_BIT) + sizeof(GATE) + sizeof(GATE_TIMEOUT)
                           + sizeof(GUARD_DECAY) + sizeof(GUARD_DOF_MIN) + sizeof(GUARD_NIS_BOUND) + sizeof(GUARD_NIS_CAP)
                           + sizeof(GUARD_MASS_BAND) + sizeof(GUARD_MASS_CHI2) + sizeof(GUARD_MASS_SCALE)
                           + sizeof(GUARD_MASS_TOL) + sizeof(GUARD_PERSIST));
}
