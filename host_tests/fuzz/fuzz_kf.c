/*
 * libFuzzer harness for the Kalman filter: sp_kf_init, then a sequence of up to MAX_STEPS
 * sp_kf_step calls per input (the filter state carries across the calls of one input; every input
 * starts from a fresh sp_kf_init, so a run is deterministic).
 *
 * Input layout (see fuzz_common.h for fz_value):
 *   byte 0       bit 0: init from a decoded x0 (13 values around hover) instead of NULL
 *   per step     ctl byte: (ctl & 0x1f) == 0x1f passes a NULL pointer (s, w, u or y by ctl >> 5);
 *                dt: one byte d, d < 0xe0: then fz_value(0.01, 0.005), else one of 32 special dt values
 *                (0, -0, negative, DT_MAX, just above DT_MAX, MAX_GAP, just above MAX_GAP,
 *                denormal, NaN, Inf, gaps up to 1.2 MAX_GAP, ...);
 *                u: 3 fz_values around u_hover; mask byte (low 2 bits, or unknown bits when the
 *                high nibble is 0xf); y: 5 fz_values around the current estimate's x y z theta phi
 *                (scale 0.02 m, 0.01 rad: near the gate of estimator.R, outliers up to 10^31 times that).
 *
 * Invariants checked after every call (violation: message "FUZZ VIOLATION" and a trap):
 *   - the status is one of the enum, and the one the bad-input contract names for the input
 *     (ERR_NULL, ERR_DT, ERR_INPUT, ERR_MEAS; with several faults one of them; valid input, dt in
 *     (0, MAX_GAP]: OK or ERR_NUMERIC);
 *   - any status but OK: the state is byte-identical to the copy taken before the call;
 *   - OK: x and P finite, P exactly symmetric (the code symmetrizes by assigning one value to
 *     both entries), diagonal of P > 0; every counter is non-decreasing and, per group named in
 *     the mask, exactly one of n_used / n_gated grew by one (the others unchanged); the gate
 *     timeout: a gated group's gated_for grows by dt (held at estimator.gate_timeout), a use past
 *     the gate (n_forced) happens only once gated_for >= the timeout and keeps it, a normal use
 *     resets it to 0, an absent group's nonzero gated_for grows by dt too (held at the timeout),
 *     a zero one stays 0; n_forced <= n_used; n_split grows by one exactly when dt > DT_MAX (the
 *     step was predicted in sub-steps), else stays;
 *   - ERR_NUMERIC: the same status with a zeroed instead of a NaN-filled workspace (fuzz_common.h);
 *   - OK, differential: the same step with NaN in every absent group of y (y = NULL for mask 0)
 *     gives a byte-identical state ("an absent group may hold anything"); a group counted as
 *     gated gives the same x and P as the step without that group in the mask ("dropped exactly
 *     as if the group were absent").
 */
#include "sp_kf.h"

typedef sp_kf_real real;

#define FZ_COMPONENT "sp_kf"
#define FZ_IS_FLOAT (sizeof(real) == sizeof(float))
#define FZ_PRECISION (FZ_IS_FLOAT ? "float" : "double")
#include "fuzz_common.h"

static const char *const STATUS_NAMES[] = {"OK",       "ERR_NULL",    "ERR_DT", "ERR_INPUT",
                                           "ERR_MEAS", "ERR_NUMERIC", "GATED",  "FORCED"};
#define MAX_STEPS 48

/* estimator.gate_timeout [s], passed by host_tests/test_fuzz.py from manifest.json */
#ifndef FZ_GATE_TIMEOUT
#define FZ_GATE_TIMEOUT 0.5
#endif

static const int MEAS_IDX[SP_KF_NY] = {0, 1, 2, 10, 11}; /* x y z theta phi (sp_kf.h) */
static const unsigned int MEAS_BIT[SP_KF_NY] = {1U, 1U, 1U, 2U, 2U};

static sp_kf_state s, before, alt;
static sp_kf_workspace w;

/* gated_for after a step of dt, as the filter computes it: grows by dt, held at the timeout */
static real grown(real g, real dt)
{
    const real t = (real)FZ_GATE_TIMEOUT;
    return g + dt < t ? g + dt : t;
}

static real next_toward(real a, real b)
{
    if (FZ_IS_FLOAT) {
        return (real)nextafterf((float)a, (float)b);
    }
    return (real)nextafter((double)a, (double)b);
}

/* one selector byte d: d < 0xe0: fz_value around 0.01 s; else a special dt */
static real decode_dt(fz_reader *r)
{
    const uint8_t d = fz_u8(r);
    const real dt_max = (real)SP_KF_DT_MAX;
    if (d < 0xe0) {
        return fz_value(r, 0.01, 0.005);
    }
    switch (d & 31) {
    case 0: return (real)0.0;
    case 1: return (real)-0.0;
    case 2: return (real)-0.01;
    case 3: return dt_max;
    case 4: return next_toward(dt_max, (real)1.0);
    case 5: return next_toward(dt_max, (real)0.0);
    case 6: return next_toward((real)0.0, (real)1.0);
    case 7: return FZ_IS_FLOAT ? (real)FLT_MIN : (real)DBL_MIN;
    case 8: return (real)NAN;
    case 9: return (real)INFINITY;
    case 10: return (real)-INFINITY;
    case 11: return (real)1e-9;
    case 12: return (real)0.05;
    case 13: return (real)(2.0 * SP_KF_DT_MAX);
    case 14: return (real)-1e30;
    case 15: return (real)1e30;
    case 16: return (real)SP_KF_MAX_GAP;
    case 17: return next_toward((real)SP_KF_MAX_GAP, (real)1e30);
    case 18: return next_toward((real)SP_KF_MAX_GAP, (real)0.0);
    case 19: return (real)(1.5 * SP_KF_DT_MAX);
    default: return (real)(0.0005 + 1.2 * SP_KF_MAX_GAP * (double)((d & 15) + 1) / 16.0); /* .. 1.2 MAX_GAP */
    }
}

/* run one step from `from` into alt (copy) and return its status */
static int step_from(const sp_kf_state *from, real dt, const real *u, const real *y, unsigned int mask)
{
    memcpy(&alt, from, sizeof alt);
    FZ_FILL_WORKSPACE(&w, sizeof w);
    return sp_kf_step(&alt, &w, dt, u, y, mask);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fz_reader r = {data, size, 0};
    const uint8_t mode = fz_u8(&r);
    int k, i, j;

    FZ_CHECK(sp_kf_init(0, 0) == SP_KF_ERR_NULL, "sp_kf_init(NULL) is not ERR_NULL");
    memset(&s, 0x5a, sizeof s);
    FZ_CHECK(sp_kf_init(&s, 0) == SP_KF_OK, "sp_kf_init(s, NULL) failed");
    for (i = 0; i < SP_KF_NX; ++i) {
        FZ_CHECK(memcmp(&s.x[i], &sp_kf_x_hover[i], sizeof(real)) == 0, "init: x[%d] is not x_hover", i);
    }
    FZ_CHECK(s.n_used[0] == 0U && s.n_used[1] == 0U && s.n_gated[0] == 0U && s.n_gated[1] == 0U
                 && s.n_forced[0] == 0U && s.n_forced[1] == 0U && s.gated_for[0] == (real)0 && s.gated_for[1] == (real)0
                 && s.n_split == 0U,
             "init: counters not zero");
    if (mode & 1U) {
        real x0[SP_KF_NX];
        int st;
        for (i = 0; i < SP_KF_NX; ++i) {
            x0[i] = fz_value(&r, (double)sp_kf_x_hover[i], i < 3 ? 1.0 : (i == 12 ? 5.0 : 0.2));
        }
        memcpy(&before, &s, sizeof s);
        st = sp_kf_init(&s, x0);
        if (finite_n(x0, SP_KF_NX)) {
            FZ_CHECK(st == SP_KF_OK, "init with a finite x0 returned %d", st);
            FZ_CHECK(memcmp(s.x, x0, sizeof s.x) == 0, "init: x != x0");
            FZ_CHECK(memcmp(s.P, before.P, sizeof s.P) == 0, "init: P != P0");
        } else {
            FZ_CHECK(st == SP_KF_ERR_INPUT, "init with a non-finite x0 returned %d, expected ERR_INPUT", st);
            FZ_CHECK(memcmp(&s, &before, sizeof s) == 0, "init with a non-finite x0 modified the state");
        }
    }

    for (k = 0; k < MAX_STEPS && fz_left(&r); ++k) {
        const uint8_t ctl = fz_u8(&r);
        const int null_which = ((ctl & 0x1f) == 0x1f) ? 1 + (ctl >> 5) % 4 : 0; /* 1 s, 2 w, 3 u, 4 y */
        real dt, u[SP_KF_NU], y[SP_KF_NY];
        unsigned int mask;
        uint8_t mb;
        int st, bad_dt, bad_u, bad_meas, n_bad, expect_null;

        dt = decode_dt(&r);
        for (i = 0; i < SP_KF_NU; ++i) {
            u[i] = fz_value(&r, (double)sp_kf_u_hover[i], i == 2 ? 5.0 : 0.2);
        }
        mb = fz_u8(&r);
        mask = mb & 3U;
        if ((mb & 0xf0) == 0xf0) {
            mask = (mb & 0x0fU) | (1U << (fz_u8(&r) & 31));
        }
        for (i = 0; i < SP_KF_NY; ++i) {
            y[i] = fz_value(&r, (double)s.x[MEAS_IDX[i]], i < 3 ? 0.02 : 0.01); /* R: (14 mm)^2 */
        }

        bad_dt = !isfinite(dt) || !(dt > (real)0) || dt > (real)SP_KF_MAX_GAP;
        bad_u = !finite_n(u, SP_KF_NU);
        bad_meas = (mask & ~3U) != 0U;
        for (i = 0; i < SP_KF_NY; ++i) {
            if ((mask & MEAS_BIT[i]) && !isfinite(y[i])) {
                bad_meas = 1;
            }
        }
        n_bad = bad_dt + bad_u + bad_meas;
        expect_null = null_which == 1 || null_which == 2 || null_which == 3 || (null_which == 4 && mask != 0U);

        memcpy(&before, &s, sizeof s);
        FZ_FILL_WORKSPACE(&w, sizeof w);
        st = sp_kf_step(null_which == 1 ? 0 : &s, null_which == 2 ? 0 : &w, dt, null_which == 3 ? 0 : u,
                        null_which == 4 ? 0 : y, mask);
        FZ_CHECK(st >= SP_KF_OK && st <= SP_KF_ERR_NUMERIC, "step %d: status %d outside the enum", k, st);
        fz_count(st, STATUS_NAMES, 8);
        if (expect_null) {
            FZ_CHECK(st == SP_KF_ERR_NULL, "step %d: NULL argument %d gave status %d", k, null_which, st);
        } else if (n_bad == 1) {
            const int want = bad_dt ? SP_KF_ERR_DT : bad_u ? SP_KF_ERR_INPUT : SP_KF_ERR_MEAS;
            FZ_CHECK(st == want, "step %d: status %d, expected %d (dt %a, mask 0x%x)", k, st, want, (double)dt, mask);
        } else if (n_bad > 1) {
            FZ_CHECK((bad_dt && st == SP_KF_ERR_DT) || (bad_u && st == SP_KF_ERR_INPUT)
                         || (bad_meas && st == SP_KF_ERR_MEAS),
                     "step %d: status %d with several faults (dt %d, u %d, meas %d)", k, st, bad_dt, bad_u, bad_meas);
        } else {
            FZ_CHECK(st == SP_KF_OK || st == SP_KF_ERR_NUMERIC, "step %d: valid input gave status %d", k, st);
        }

        if (st != SP_KF_OK) {
            FZ_CHECK(memcmp(&s, &before, sizeof s) == 0, "step %d: status %d but the state changed", k, st);
            if (st == SP_KF_ERR_NUMERIC) { /* not forced by the input: the same with a zeroed workspace */
                int st2;
                memcpy(&alt, &before, sizeof alt);
                memset(&w, 0, sizeof w);
                st2 = sp_kf_step(&alt, &w, dt, u, y, mask);
                FZ_CHECK(st2 == st, "step %d: ERR_NUMERIC depends on the workspace contents (zeroed: %d)", k, st2);
            }
            continue;
        }

        /* ---- accepted step ---- */
        FZ_CHECK(finite_n(s.x, SP_KF_NX), "step %d: OK with a non-finite x", k);
        FZ_CHECK(finite_n(s.P, SP_KF_NX * SP_KF_NX), "step %d: OK with a non-finite P", k);
        for (i = 0; i < SP_KF_NX; ++i) {
            FZ_CHECK(s.P[i * SP_KF_NX + i] > (real)0, "step %d: P[%d][%d] = %a <= 0", k, i, i,
                     (double)s.P[i * SP_KF_NX + i]);
            for (j = i + 1; j < SP_KF_NX; ++j) {
                FZ_CHECK(s.P[i * SP_KF_NX + j] == s.P[j * SP_KF_NX + i], "step %d: P not symmetric at (%d, %d): %a vs %a",
                         k, i, j, (double)s.P[i * SP_KF_NX + j], (double)s.P[j * SP_KF_NX + i]);
            }
        }
        FZ_CHECK(s.n_split == before.n_split + (dt > (real)SP_KF_DT_MAX ? 1U : 0U),
                 "step %d: dt %a, n_split %u -> %u", k, (double)dt, before.n_split, s.n_split);
        for (i = 0; i < SP_KF_NG; ++i) {
            const unsigned int bit = 1U << i;
            const unsigned int du = s.n_used[i] - before.n_used[i], dg = s.n_gated[i] - before.n_gated[i];
            const unsigned int df = s.n_forced[i] - before.n_forced[i];
            FZ_CHECK(s.n_used[i] >= before.n_used[i] && s.n_gated[i] >= before.n_gated[i]
                         && s.n_forced[i] >= before.n_forced[i] && s.n_forced[i] <= s.n_used[i],
                     "step %d: a counter of group %d decreased (or n_forced > n_used)", k, i);
            FZ_CHECK(isfinite(s.gated_for[i]) && s.gated_for[i] >= (real)0, "step %d: gated_for[%d] = %a", k, i,
                     (double)s.gated_for[i]);
            if (mask & bit) {
                FZ_CHECK(du + dg == 1U && du <= 1U && dg <= 1U && df <= du,
                         "step %d: group %d in the mask, counters +%u used +%u gated +%u forced", k, i, du, dg, df);
                if (dg) { /* gated: the time out of the gate grows by dt, held at the timeout */
                    FZ_CHECK(s.gated_for[i] == grown(before.gated_for[i], dt), "step %d: gated, gated_for[%d] %a -> %a",
                             k, i, (double)before.gated_for[i], (double)s.gated_for[i]);
                } else if (df) { /* forced: only after the timeout, which stays open */
                    fz_count(7, STATUS_NAMES, 8);
                    FZ_CHECK(before.gated_for[i] >= (real)FZ_GATE_TIMEOUT && s.gated_for[i] == before.gated_for[i],
                             "step %d: forced use of group %d with gated_for %a -> %a", k, i, (double)before.gated_for[i],
                             (double)s.gated_for[i]);
                } else {
                    FZ_CHECK(s.gated_for[i] == (real)0, "step %d: used group %d, gated_for not reset", k, i);
                }
            } else {
                FZ_CHECK(du == 0U && dg == 0U && df == 0U, "step %d: group %d absent but its counters changed", k, i);
                FZ_CHECK(s.gated_for[i] == (before.gated_for[i] > (real)0 ? grown(before.gated_for[i], dt) : (real)0),
                         "step %d: group %d absent, gated_for %a -> %a", k, i, (double)before.gated_for[i],
                         (double)s.gated_for[i]);
            }
        }

        /* differential 1: garbage in the absent groups (or y = NULL for mask 0) changes nothing */
        if (null_which != 4) {
            real y2[SP_KF_NY];
            int st2;
            for (i = 0; i < SP_KF_NY; ++i) {
                y2[i] = (mask & MEAS_BIT[i]) ? y[i] : (real)NAN;
            }
            st2 = step_from(&before, dt, u, mask == 0U ? 0 : y2, mask);
            FZ_CHECK(st2 == SP_KF_OK && memcmp(&alt, &s, sizeof s) == 0,
                     "step %d: NaN in an absent group (mask 0x%x) changed the result (status %d)", k, mask, st2);
        }
        /* differential 2: a gated group acts exactly as if it were absent */
        for (i = 0; i < SP_KF_NG; ++i) {
            const unsigned int bit = 1U << i;
            if (s.n_gated[i] != before.n_gated[i]) {
                fz_count(6, STATUS_NAMES, 8);
                const int st2 = step_from(&before, dt, u, null_which == 4 ? 0 : y, mask & ~bit);
                FZ_CHECK(st2 == SP_KF_OK && memcmp(alt.x, s.x, sizeof s.x) == 0 && memcmp(alt.P, s.P, sizeof s.P) == 0,
                         "step %d: gated group %d differs from the step without it (status %d)", k, i, st2);
            }
        }
    }
    return 0;
}
