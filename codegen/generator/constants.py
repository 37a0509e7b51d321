"""Solver tolerances and fixed constants of the generated C, in one place (per precision where
they differ).  Configuration values (weights, bounds, caps) are in the configuration instead."""
from __future__ import annotations

# ---- MPC (dual active-set solver) -----------------------------------------------------------
#: a row counts as satisfied within this tolerance, relative to max(1, |bound|)
MPC_PRIMAL_TOL = {"double": 1e-9, "float": 1e-5}
#: a pivot of the working-set factor below this, relative to the diagonal of G, is a vanishing pivot
MPC_PIVOT_TOL = {"double": 1e-12, "float": 1e-6}
#: an OPTIMAL sequence whose commands exceed a bound by more than this (relative to 1 + |bound|)
#: is reported as ERR_NUMERIC (it is clipped either way): beyond any physical resolution of a
#: command (float: 0.013 N on the 12 N thrust bound, 1.8e-3 rad on the tilt)
MPC_GUARD_TOL = {"double": 1e-6, "float": 1e-3}
#: largest accepted input magnitude (x, u_last, ref), any unit (float overflows from ~1e35)
MPC_INPUT_MAX = 1e8
#: cycling guard: additions of one constraint per solve
MPC_MAX_ADDS = 8

# ---- planner (primal-dual interior point) ---------------------------------------------------
#: relative termination tolerance of the residuals, at least PLAN_ROUNDOFF_FACTOR x N x the unit
#: roundoff: the dual residual is a recursion over the N stages and cannot get below about N u
#: (float at N = 300: 1.8e-4; below that floor the float planner took up to 59 iterations)
PLAN_TOL = {"double": 1e-10, "float": 2e-5}
PLAN_ROUNDOFF_FACTOR = 10
UNIT_ROUNDOFF = {"double": 2.0 ** -53, "float": 2.0 ** -24}
#: absolute tolerance on the average complementarity
PLAN_MU_TOL = {"double": 1e-13, "float": 1e-6}
#: fraction to the boundary of a step: alpha_b (F + (F_MAX - F) alpha_b^8) of the largest step alpha_b
#: to the boundary (F for short and medium steps, F_MAX near 1; the full step when alpha_b > 1 keeps
#: every slack and multiplier positive).  Measured on the 16 planner problems of the issue-15 notes
#: (seven mission solves, the committed missions, the test cases at N = 300), block-iterations in
#: double: F 0.95 216 (62 on the mission's seven), 0.93 222, 0.97 222, 0.9 227; alpha_b^16 222,
#: alpha_b^4 218, alpha_b 221 (F 0.99: 234); the earlier min(1, 0.995 alpha_b) 301 (with the start below)
PLAN_STEP_FRACTION = 0.95
PLAN_STEP_FRACTION_MAX = 1.0 - 1e-7
#: first iterate: per bounded component, lam = MU0 / max(cv_lo, cv_hi, T0) on both rows (MU0_SOFT
#: on the soft rows) and t = max(cv + lam / rho (soft rows), T0), T0 = T0_FRACTION x (hi - lo).
#: Measured (same problems, double, F 0.99): MU0 0.1 239 block-iterations, 61-63 on the mission's
#: seven; MU0 1 247 / 89, 0.03 257 / 61 (harder cases slower); T0_FRACTION 0.1 239, 0.25 239, 0.05
#: 248; a fixed T0 = 1 (the tilt rows, 1 rad wide, then start primal infeasible) 240 / 61.  MU0_SOFT
#: = MU0 / 100 (234): a soft row's complementarity after a full step is of second order (its slack
#: moves with its multiplier, delta dlam^2), and a block whose start is optimal (the z block at
#: hover) then converges in one iteration instead of two; 1e-4 x MU0 and 1e-6 x MU0 alike
PLAN_MU0 = 0.1
PLAN_MU0_SOFT = 1e-3
PLAN_T0_FRACTION = 0.1
#: the first iterate's inputs are du_i = -L x_i, L the LQR gain of the block for its output cost
#: plus this weight on every state (the output cost alone does not see every state): the first
#: iterate returns to hover instead of drifting out of the bounds (du = 0 took 301 block-
#: iterations, 115 on the mission; this 239 / 61)
PLAN_START_STATE_WEIGHT = 1e-2

# ---- filter (the exact prediction's tables, fitted at generation time) -------------------------
#: the accuracy each tabulated entry is fitted to over (0, dt_max], relative to the largest entry of
#: its block (D/h, Bd/h or Qd/h of one block) over the interval: the entry takes the fewest terms
#: that meet it on the check grid.  double 4e-15, about 3x the check's round-off floor (the error
#: with FIT_MAX_TERMS terms, where truncation is gone: the series evaluated in double against
#: numerics.expm), measured 7.1e-16 (D, Bd) and 1.4e-15 (Qd) on the default, paper and holdout
#: configurations, the same bits on every machine (numerics.py).  float 1e-8, below float32's
#: resolution (6e-8): the rounding of the coefficients to float dominates.
FIT_TOL = {"double": 4e-15, "float": 1e-8}
#: acceptance: an entry that cannot meet FIT_TOL within FIT_MAX_TERMS terms takes its most
#: accurate length, and the configuration is refused only when that is worse than this.  double
#: 2e-13 is 140x the round-off floor above, so that no configuration is refused for round-off (the
#: paper's configuration, whose Qd reached 8.6e-15 at best before the Van Loan integral was scaled,
#: was); float as FIT_TOL (7,000x the floor).
FIT_ACCEPT = {"double": 2e-13, "float": 1e-8}
#: Chebyshev nodes of the fit (the interpolant has FIT_NODES terms; entries use the first few)
FIT_NODES = 40
#: most terms an entry may use: a configuration whose prediction needs more is refused
FIT_MAX_TERMS = 32
#: points of the dense check grid: uniform on (0, dt_max], plus h / dt_max = 1e-8 .. 1e-2
CHECK_POINTS = 500

# ---- model ------------------------------------------------------------------------------------
#: Jacobian entries below this fraction of the largest are CasADi round-off of exact zeros
JACOBIAN_ZERO = 1e-13
