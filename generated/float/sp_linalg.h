/*
 * sp_linalg.h -- small dense helpers shared by the generated components (plain C, included by
 * their .c files only).  The including file defines the typedef `real` (float or double) and the
 * constant ZERO first; every function here is static, so no symbol is exported.
 *
 * sp_ldl_factor and sp_ldl_solve are compiled only where SP_LINALG_LDL is defined before the include
 * (a static function that is not used would be a warning).  Their factor layout: an m x m matrix in row-major storage with row
 * stride `stride`; L strictly lower (unit diagonal implied), D on the diagonal.
 */
#ifndef SP_LINALG_H
#define SP_LINALG_H

#include <math.h> /* isfinite (a macro; no libm call) */

/* 1 when every one of v[0..n-1] is finite, else 0. */
static int sp_all_finite(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

#ifdef SP_LINALG_LDL
/*
 * In-place L D L' factorization of the symmetric m x m matrix S (lower triangle read).  Returns 0
 * unless every pivot is positive and finite (S symmetric positive definite).
 */
static int sp_ldl_factor(real *S, int m, int stride)
{
    int i, j, k;
    for (j = 0; j < m; ++j) {
        real d = S[j * stride + j];
        for (k = 0; k < j; ++k) {
            d -= S[j * stride + k] * S[j * stride + k] * S[k * stride + k];
        }
        if (!(d > ZERO) || !isfinite(d)) {
            return 0;
        }
        S[j * stride + j] = d;
        for (i = j + 1; i < m; ++i) {
            real v = S[i * stride + j];
            for (k = 0; k < j; ++k) {
                v -= S[i * stride + k] * S[j * stride + k] * S[k * stride + k];
            }
            S[i * stride + j] = v / d;
        }
    }
    return 1;
}

/* Solve (L D L') z = b in place (b has m entries) with the factor of sp_ldl_factor. */
static void sp_ldl_solve(const real *S, int m, int stride, real *b)
{
    int i, k;
    for (i = 0; i < m; ++i) {
        for (k = 0; k < i; ++k) {
            b[i] -= S[i * stride + k] * b[k];
        }
    }
    for (i = 0; i < m; ++i) {
        b[i] /= S[i * stride + i];
    }
    for (i = m - 1; i >= 0; --i) {
        for (k = i + 1; k < m; ++k) {
            b[i] -= S[k * stride + i] * b[k];
        }
    }
}
#endif /* SP_LINALG_LDL */

#endif /* SP_LINALG_H */
