/*
 * Shared pieces of the libFuzzer harnesses (fuzz_kf.c, fuzz_mpc.c, fuzz_plan.c): a byte reader
 * that turns the fuzz input into numbers of the generated precision, and the violation report.
 *
 * Decoding (every harness reads its arguments from the input in order; bytes past the end read
 * as 0, so a short input decodes to "plausible" values and an empty one to hover):
 *
 *   fz_value(r, base, scale): one mode byte m, class m >> 5, e = m & 31:
 *     0..3  base + scale * s / 32768 * 2^((e & 7) - 3)   s: next 2 bytes, little-endian int16
 *           (a perturbation of up to 1/8 .. 16 times scale around base: mostly valid input)
 *     4     base exactly
 *     5     raw IEEE bit pattern of the precision (4 bytes float, 8 bytes double): NaN, Inf,
 *           denormals, huge and tiny values of either sign
 *     6     one of 32 special values (NaN, -NaN, signalling NaN, +-Inf, +-0, smallest denormal,
 *           smallest normal, largest finite, base +- 1 ulp, base +- 10^6 scale, ...)
 *     7     base + scale * s / 32768 * 10^e                   (e up to 31: far beyond any bound)
 *   So the byte sequence 00 00 00 is "base"; 00 ff 3f is "base + 0.0625 scale" (s = 16383,
 *   e = 0: factor 2^-3).
 *
 * All values are produced in double and converted to the generated precision explicitly
 * (out-of-range magnitudes become +-Inf), so the harness itself does no undefined conversion.
 */
#ifndef FUZZ_COMMON_H
#define FUZZ_COMMON_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct fz_reader {
    const uint8_t *p;
    size_t n, i;
} fz_reader;

static inline uint8_t fz_u8(fz_reader *r)
{
    return r->i < r->n ? r->p[r->i++] : (uint8_t)0;
}

static inline uint16_t fz_u16(fz_reader *r)
{
    const uint16_t lo = fz_u8(r);
    return (uint16_t)(lo | (uint16_t)(fz_u8(r) << 8));
}

static inline uint32_t fz_u32(fz_reader *r)
{
    const uint32_t lo = fz_u16(r);
    return lo | ((uint32_t)fz_u16(r) << 16);
}

static inline uint64_t fz_u64(fz_reader *r)
{
    const uint64_t lo = fz_u32(r);
    return lo | ((uint64_t)fz_u32(r) << 32);
}

static inline int fz_left(const fz_reader *r)
{
    return r->i < r->n;
}

static inline double fz_s16(fz_reader *r)
{
    return (double)(int16_t)fz_u16(r) / 32768.0;
}

/* double -> the generated precision (is_float) with explicit overflow to +-Inf; NaN stays NaN */
static inline double fz_round(double v, int is_float)
{
    if (is_float && isfinite(v)) {
        if (v > (double)FLT_MAX) {
            return INFINITY;
        }
        if (v < -(double)FLT_MAX) {
            return -INFINITY;
        }
        return (double)(float)v;
    }
    return v;
}

/*
 * The value of the mode described at the top, returned as a double holding a value exactly
 * representable in the generated precision (is_float: float32; else double), so that storing it
 * into the generated real type is exact.
 */
static inline double fz_value_raw(fz_reader *r, double base, double scale, int is_float)
{
    const uint8_t m = fz_u8(r);
    const int cls = m >> 5, e = m & 31;
    const double eps = is_float ? (double)FLT_EPSILON : DBL_EPSILON;
    const double vmax = is_float ? (double)FLT_MAX : DBL_MAX;
    const double vmin = is_float ? (double)FLT_MIN : DBL_MIN;
    const double vtrue_min = is_float ? (double)1.40129846e-45f : 4.9406564584124654e-324;
    const double b = fz_round(base, is_float);
    switch (cls) {
    case 4:
        return b;
    case 5:
        if (is_float) {
            const uint32_t bits = fz_u32(r);
            float f;
            memcpy(&f, &bits, sizeof f);
            return (double)f; /* float -> double is exact, NaN stays NaN */
        } else {
            const uint64_t bits = fz_u64(r);
            double d;
            memcpy(&d, &bits, sizeof d);
            return d;
        }
    case 6:
        switch (e) {
        case 0: return NAN;
        case 1: return -NAN;
        case 2: return INFINITY;
        case 3: return -INFINITY;
        case 4: return 0.0;
        case 5: return -0.0;
        case 6: return vtrue_min;
        case 7: return -vtrue_min;
        case 8: return vmin;
        case 9: return -vmin;
        case 10: return vmax;
        case 11: return -vmax;
        case 12: return b + fabs(b) * eps; /* about one ulp above / below base */
        case 13: return b - fabs(b) * eps;
        case 14: return 1.0 / eps;
        case 15: return -1.0 / eps;
        case 16: return sqrt(vmax);
        case 17: return -sqrt(vmax);
        case 18: return 2.0 * b;
        case 19: return -b;
        case 20: return 1.0;
        case 21: return -1.0;
        case 22: return vmax / 2.0;
        case 23: return -vmax / 4.0;
        case 24: return 1e-3;
        case 25: return 1e3;
        case 26: return b + 1e-6;
        case 27:
            if (is_float) { /* signalling NaN */
                const uint32_t bits = 0x7f800001U;
                float f;
                memcpy(&f, &bits, sizeof f);
                return (double)f;
            } else {
                const uint64_t bits = 0x7ff0000000000001ULL;
                double d;
                memcpy(&d, &bits, sizeof d);
                return d;
            }
        case 28: return b + scale;
        case 29: return b - scale;
        case 30: return b + 1e6 * scale;
        default: return b - 1e6 * scale;
        }
    case 7:
        return b + scale * fz_s16(r) * pow(10.0, (double)e);
    default: /* 0..3 */
        return b + scale * fz_s16(r) * ldexp(1.0, (e & 7) - 3);
    }
}

/*
 * The value of the mode described at the top, as a double that is exactly representable in the
 * generated precision (is_float: float32; else double), so that storing it into the generated
 * real type is exact.
 */
static inline double fz_value_p(fz_reader *r, double base, double scale, int is_float)
{
    return fz_round(fz_value_raw(r, base, scale, is_float), is_float);
}

/*
 * Status histogram, printed at exit ("fuzz-stats <component> <precision>: NAME=count ..."), so a
 * run shows that both accepted and rejected calls were reached.  The harness defines
 * FZ_COMPONENT and FZ_PRECISION before including this header.
 */
#define FZ_MAX_STATUS 8
static unsigned long fz_counts[FZ_MAX_STATUS + 1];
static const char *const *fz_names;
static int fz_n_names;

static void fz_print_stats(void)
{
    int i;
    fprintf(stderr, "fuzz-stats %s %s:", FZ_COMPONENT, FZ_PRECISION);
    for (i = 0; i < fz_n_names && i < FZ_MAX_STATUS; ++i) {
        fprintf(stderr, " %s=%lu", fz_names[i], fz_counts[i]);
    }
    fprintf(stderr, " other=%lu\n", fz_counts[FZ_MAX_STATUS]);
}

static inline void fz_count(int status, const char *const *names, int n_names)
{
    if (fz_names == 0) {
        fz_names = names;
        fz_n_names = n_names;
        atexit(fz_print_stats);
    }
    fz_counts[(status >= 0 && status < FZ_MAX_STATUS) ? status : FZ_MAX_STATUS] += 1UL;
}

/*
 * Workspace fill: before every call a harness fills the entry point's workspace with the byte
 * FZ_WS_FILL (default 0xff: NaN in float and double), since the headers declare its contents
 * meaningless between calls; this keeps a run deterministic (nothing carries over between inputs
 * through the workspace) and makes a read of stale workspace data visible.  A call that fails with a
 * status the input does not force (ERR_NUMERIC, the MPC's non-OPTIMAL statuses) is repeated from the
 * same state with a zeroed workspace and must give the same status and bytes.
 * FZ_WS_FILL -1 leaves the workspace as the previous call left it (static storage: carried across
 * the calls of an input and across inputs, as in firmware), to replay a stale-workspace finding.
 */
#ifndef FZ_WS_FILL
#define FZ_WS_FILL 0xff
#endif
#define FZ_FILL_WORKSPACE(p, n)              \
    do {                                     \
        if (FZ_WS_FILL >= 0) {               \
            memset((p), FZ_WS_FILL & 0xff, (n)); \
        }                                    \
    } while (0)

/* Violation: message to stderr (the harness names the call) and a trap, so libFuzzer saves the input. */
#define FZ_FAIL(...)                                                                           \
    do {                                                                                       \
        fprintf(stderr, "FUZZ VIOLATION [%s %s]: ", FZ_COMPONENT, FZ_PRECISION);                \
        fprintf(stderr, __VA_ARGS__);                                                          \
        fprintf(stderr, "\n");                                                                 \
        fflush(stderr);                                                                        \
        __builtin_trap();                                                                      \
    } while (0)

#define FZ_CHECK(cond, ...)       \
    do {                          \
        if (!(cond)) {            \
            FZ_FAIL(__VA_ARGS__); \
        }                         \
    } while (0)

/* The harness typedefs `real` (its component's real type) and defines FZ_IS_FLOAT before including
 * this header; these two use them. */
static inline real fz_value(fz_reader *r, double base, double scale)
{
    return (real)fz_value_p(r, base, scale, FZ_IS_FLOAT);
}

static inline int finite_n(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

#endif /* FUZZ_COMMON_H */
