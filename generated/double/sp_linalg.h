/*
 * sp_linalg.h -- small linear-algebra helpers shared by the generated components.
 * Plain C99, copied verbatim into the output by codegen.
 *
 * Every function is `static`: each including .c gets its own copy, on its own `real`, which it
 * must define before including this header, e.g.
 *     typedef sp_kf_real real;
 *     #include "sp_linalg.h"
 * (a file including it for two precisions is not supported).  Functions a file does not call
 * are marked unused for GCC and Clang, so -Wall -Werror stays clean.
 *
 * No heap, no recursion; every loop is bounded by its size arguments.
 */
#ifndef SP_LINALG_H
#define SP_LINALG_H

#include <math.h> /* isfinite (a macro; no libm call) */

#if defined(__GNUC__) || defined(__clang__)
#define SP_LINALG_MAYBE_UNUSED __attribute__((unused))
#else
#define SP_LINALG_MAYBE_UNUSED
#endif

/* 1 when all n entries of v are finite, else 0. */
static SP_LINALG_MAYBE_UNUSED int sp_all_finite(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

/*
 * In-place LDL^T factorization of the symmetric m x m matrix S (row-major, row stride `stride`,
 * only the lower triangle read): on return the strict lower triangle holds L (unit diagonal
 * implied) and the diagonal holds D.  Returns 1 when every pivot is positive and finite (S
 * positive definite), else 0 (S is then partly overwritten).
 */
static SP_LINALG_MAYBE_UNUSED int sp_ldl_factor(real *S, int m, int stride)
{
    int i, j, k;
    for (j = 0; j < m; ++j) {
        real d = S[j * stride + j];
        for (k = 0; k < j; ++k) {
            d -= S[j * stride + k] * S[j * stride + k] * S[k * stride + k];
        }
        if (!(d > (real)0) || !isfinite(d)) {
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

/* Solve (L D L^T) z = b in place (b has m entries), S as left by sp_ldl_factor. */
static SP_LINALG_MAYBE_UNUSED void sp_ldl_solve(const real *S, int m, int stride, real *b)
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

#endif /* SP_LINALG_H */
