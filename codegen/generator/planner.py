"""MPCC planner: the stage-wise QP over the augmented incremental model, split into independent
blocks, and the tables of its interior-point solver.

Stage i = 0..N at t_i = i ts.  With the waypoints (t_k, p_k) (payload position, time relative to
the planning start), stage i's output weight is w_i W with

    w_i = max_k exp(-(t_k - t_i)^2 / (2 sigma^2))

and its reference the waypoint attaining the max (the nearest in time; the first on ties), with
u reference (0, 0, hover thrust).  Cost: sum_{i=1..N} w_i/2 |y~_i - r_i|_W^2 + sum_{i<N} 1/2
du_i' R du_i + sum 1/2 rho s^2; hard bounds on the commands (tilt, thrust), soft per-axis velocity
bounds.  All constraints are bounds on single components of the augmented state, so the QP is a
linear-quadratic problem with box constraints, solved per block by a primal-dual interior-point
method with one Riccati factorization per iteration (Mehrotra predictor-corrector).

With estimator.disturbance = "split" the planner also takes the filter's disturbance d (3, a force
[N] on the vehicle, docs/notes/disturbance.md), held constant over the horizon: xi0 = [x (13);
d (3); u (3)] (SP_PLAN_NXA 19, SP_PLAN_NX 16, as the filter's state).  Each block's stage model
gains the affine term e_b = E_b d (E = the exact hold of G = force Jacobian x split map at ts,
restricted to the block's states), its command reference becomes the steady-state command under d,
u_s(d) = u_hover + Tu d (so the stage cost's linear term gains QD_b d), and its first iterate's
feedback acts on the deviation from the steady state under d, x - XS_b d.  (Tu, XS) solve the
continuous equilibrium A x + B u + G d = 0 with the payload at its reference (from the model's
Jacobians, nothing typed in).  The Newton steps of the interior point act on dynamically feasible
iterates, so e enters only the rollouts (first iterate, plan); the Riccati recursion, the step and
the dual residual are unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import discrete
from . import kf as kfmod
from . import model as mdl
from .blocks import components
from .config import Config
from .constants import (JACOBIAN_ZERO, PLAN_MU0, PLAN_MU0_SOFT, PLAN_MU_TOL, PLAN_ROUNDOFF_FACTOR, PLAN_START_STATE_WEIGHT, PLAN_STEP_FRACTION,
                        PLAN_STEP_FRACTION_MAX, PLAN_T0_FRACTION, PLAN_TOL, UNIT_ROUNDOFF)
from .names import VEL_IDX
from .literals import literal
from .numerics import matmul, mm, solve, solve_discrete_are

PREFIX = "sp_plan"
TEMPLATES = (("sp_plan.h.j2", "sp_plan.h"), ("sp_plan_tables.h.j2", "sp_plan_tables.h"))
VERBATIM = ("sp_plan.c", "sp_linalg.h")   # plain C, copied as they are
NP = 3   # tracked payload-position components (x_l, y_l, z_l)
NXA, NU = discrete.NXA, mdl.NU
CMD_IDX = discrete.CMD_IDX


@dataclass(frozen=True)
class PlanBlock:
    states: np.ndarray     # augmented-state indices of the block (ascending)
    inputs: np.ndarray     # input (du) indices
    A: np.ndarray          # (nx x nx)
    B: np.ndarray          # (nx x nu)
    Q: np.ndarray          # (nx x nx)  Cy' W Cy restricted
    q_const: np.ndarray    # (nx)       q_i = w_i (q_const + Q_pos p_k)
    Q_pos: np.ndarray      # (nx x NP)  -(Cy' W)[:, :NP]
    R: np.ndarray          # (nu)       diagonal
    bnd_idx: np.ndarray    # local state index of each bounded component
    bnd_lo: np.ndarray     # deviation bounds
    bnd_hi: np.ndarray
    bnd_soft: np.ndarray   # bool
    start_gain: np.ndarray  # (nx) the interior point's first iterate: du_i = -start_gain (x_i - XS d)
    E: np.ndarray | None = None    # (nx x ND) per-stage affine term e = E d of the dynamics (disturbance)
    XS: np.ndarray | None = None   # (nx x ND) steady state under d (deviation from hover, payload at the reference)
    QD: np.ndarray | None = None   # (nx x ND) the stage cost's linear term gains w_i QD d (command reference u_s(d))

    nx = property(lambda self: self.states.size, doc="the block's states")
    nu = property(lambda self: self.inputs.size, doc="the block's inputs")

    @property
    def cmd(self) -> int:
        """Local index of the command state that the block's input increments."""
        return int(np.flatnonzero(self.states == CMD_IDX[int(self.inputs[0])])[0])


@dataclass(frozen=True)
class PlannerProblem:
    N: int
    ts: float
    sigma: float
    rho: float
    max_waypoints: int
    max_iterations: int
    t_plan: float
    period: float
    xi_hover: np.ndarray
    Cy: np.ndarray
    cy: np.ndarray
    blocks: list
    nd: int = 0                        # disturbance inputs (0: none)
    Tu: np.ndarray | None = None       # (NU x nd) u_s(d) = u_hover + Tu d
    E: np.ndarray | None = None        # (NXA x nd) exact hold of the force input at ts (augmented, zero command rows)
    XS: np.ndarray | None = None       # (NXA x nd) steady state under d, deviation from hover

    @property
    def nxa_io(self) -> int:
        """Entries of xi0 and of a stage of the plan: [x (NX); d (nd); u (NU)]."""
        return NXA + self.nd

    def io_index(self, s: int) -> int:
        """Index in xi0 / a plan stage of augmented state s (the commands come after d)."""
        return s if s < mdl.NX else s + self.nd


def disturbance_model(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel):
    """(E (NXA x 3), XS (NXA x 3), Tu (NU x 3)) of estimator.disturbance, or None for "none".

    G = the filter's force input (kf.disturbance_input: CasADi's df_dist/dw at hover x split map);
    E = [int_0^ts expm(A s) ds G; 0], the exact hold at the planner's (= the MPC's) sampling time;
    the steady state under d with the payload at its reference solves the continuous equilibrium
    [[A, B], [Cp, 0]] [x_s; u_s] = [-G d; 0] (Cp: the linearized payload position), XS = [x_s; u_s]
    and Tu = u_s per unit of d.  Entries below JACOBIAN_ZERO of each table's largest are round-off of
    exact zeros (the axes decouple) and are set to 0."""
    G = kfmod.disturbance_input(cfg, model)
    if G is None:
        return None
    E, XS = discrete.disturbance(model, G, aug.Cy[:NP, :mdl.NX], aug.ts)   # as the MPC predicts it
    for T in (E, XS):
        T[np.abs(T) < JACOBIAN_ZERO * np.abs(T).max()] = 0.0
    return E, XS, XS[mdl.NX:].copy()


def build(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel, horizon: int | None = None,
          max_waypoints: int | None = None) -> PlannerProblem:
    p, m = cfg.planner, cfg.mpc
    xi_h = np.concatenate([model.x_hover, model.u_hover])
    W = np.diag(m.output_weights)
    CW = matmul(aug.Cy.T, W)
    Qfull = matmul(CW, aug.Cy)
    F0 = model.u_hover[2]
    r_u = np.array([0.0, 0.0, F0])
    q_const_full = matmul(CW, matmul(aug.Cy, xi_h) + aug.cy - np.concatenate([np.zeros(3), r_u]))
    Qpos_full = -CW[:, :NP]
    lo = np.full(NXA, -np.inf)
    hi = np.full(NXA, np.inf)
    soft = np.zeros(NXA, bool)
    lo[CMD_IDX[0]], hi[CMD_IDX[0]] = -p.tilt_bound, p.tilt_bound
    lo[CMD_IDX[1]], hi[CMD_IDX[1]] = -p.tilt_bound, p.tilt_bound
    lo[CMD_IDX[2]], hi[CMD_IDX[2]] = m.thrust_bounds[0] * cfg.hover_thrust, m.thrust_bounds[1] * cfg.hover_thrust
    for k in VEL_IDX:
        lo[k], hi[k], soft[k] = -m.velocity_bound, m.velocity_bound, True
    blocks = split(aug.Aa, aug.Ba, Qfull, CW)
    dist = disturbance_model(cfg, aug, model)
    E = XS = Tu = None
    if dist is not None:
        E, XS, Tu = dist
        QD = -matmul(CW[:, NP:], Tu)       # the command reference u_hover + Tu d: linear term -(Cy' W)[:, commands] Tu d
    out = []
    for states, inputs in blocks:
        check_block(aug.Aa, aug.Ba, states, inputs)
        bidx = [j for j, s in enumerate(states) if np.isfinite(hi[s])]
        extra = {} if dist is None else {"E": E[states], "XS": XS[states], "QD": QD[states]}
        out.append(PlanBlock(**extra,
            states=states, inputs=inputs, A=aug.Aa[np.ix_(states, states)], B=aug.Ba[np.ix_(states, inputs)],
            Q=Qfull[np.ix_(states, states)], q_const=q_const_full[states], Q_pos=Qpos_full[states],
            R=np.array(p.input_rate_weights)[inputs], bnd_idx=np.array(bidx, dtype=int),
            bnd_lo=lo[states[bidx]] - xi_h[states[bidx]], bnd_hi=hi[states[bidx]] - xi_h[states[bidx]],
            bnd_soft=soft[states[bidx]], start_gain=start_gain(aug.Aa[np.ix_(states, states)], states, inputs,
                                                               Qfull[np.ix_(states, states)],
                                                               np.array(p.input_rate_weights)[inputs])))
    return PlannerProblem(N=horizon or p.horizon, ts=p.sampling_time, sigma=p.sigma, rho=m.slack_weight,
                          max_waypoints=max_waypoints or p.max_waypoints, max_iterations=p.max_iterations,
                          t_plan=p.t_plan, period=1.0 / p.rate,
                          xi_hover=xi_h, Cy=aug.Cy, cy=aug.cy, blocks=out,
                          **({} if dist is None else {"nd": Tu.shape[1], "Tu": Tu, "E": E, "XS": XS}))


def check_block(Aa, Ba, states, inputs):
    """The solver's structure assumption: a block has one input du, and du increments the block's
    command state (the augmented model: B = the column of A at that state, exactly), so that
    x_{i+1} = A (x_i + e_cmd du_i).  Raises ValueError otherwise."""
    if inputs.size != 1:
        raise ValueError(f"planner block {list(states)}: {inputs.size} inputs; the planner's solver takes one per block")
    c = int(CMD_IDX[int(inputs[0])])
    if c not in states or not np.array_equal(Ba[states, inputs[0]], Aa[states, c]):
        raise ValueError(f"planner block {list(states)}: B is not the column of A at the command state {c}")


def start_gain(A, states, inputs, Q, R) -> np.ndarray:
    """A stabilizing feedback for the interior point's first iterate: the LQR gain of the block for
    its output cost plus PLAN_START_STATE_WEIGHT on every state (the output cost alone does not see every
    state), so that the first iterate returns to hover instead of drifting out of the bounds."""
    c = int(np.flatnonzero(states == CMD_IDX[int(inputs[0])])[0])
    B = A[:, [c]]
    Qs = Q + PLAN_START_STATE_WEIGHT * np.eye(A.shape[0])
    P = solve_discrete_are(A, B, Qs, np.diag(R))
    return solve(np.diag(R) + mm(B.T, P, B), mm(B.T, P, A)).ravel()


def split(Aa, Ba, Q, CW) -> list[tuple[np.ndarray, np.ndarray]]:
    """Connected components of the coupling graph of states and inputs: states coupled by Aa or
    Q or a shared tracked output, inputs by Ba.  Exact zeros decide (at hover the axes decouple)."""
    n, m = Ba.shape
    edges = list(zip(*np.nonzero(Aa))) + list(zip(*np.nonzero(Q)))
    for col in CW.T:
        nz = np.flatnonzero(col)
        edges += [(i, nz[0]) for i in nz[1:]]
    edges += [(i, n + k) for i, k in zip(*np.nonzero(Ba))]
    res = []
    for g in components(n + m, edges):
        states = np.array([v for v in g if v < n], dtype=int)
        inputs = np.array([v - n for v in g if v >= n], dtype=int)
        if states.size:
            res.append((states, inputs))
    return res


def wpidx_type(max_waypoints: int) -> str:
    """C type of a waypoint index."""
    return "unsigned char" if max_waypoints <= 256 else "unsigned short" if max_waypoints <= 65536 else "int"


def memory(pp: PlannerProblem, precision: str) -> dict:
    """Static memory in bytes of the caller's workspace and output (checked against sizeof)."""
    r = 8 if precision == "double" else 4
    N = pp.N
    nb = len(pp.blocks)
    nx = max(b.nx for b in pp.blocks)
    nc = max(b.bnd_idx.size for b in pp.blocks) * 2
    wi = {"unsigned char": 1, "unsigned short": 2, "int": 4}[wpidx_type(pp.max_waypoints)]
    # the block being solved: x (N+1 nx), K (N nx), kdu (N), t, lam, rdir (N nc);
    # every block: du (N NU), weight (N+1), wpk (N+1 indices), iterations (nb ints)
    work = r * ((N + 1) * nx + N * nx + N + 3 * N * nc + N * NU + (N + 1)) + wi * (N + 1)
    work = -(-work // 4) * 4 + 4 * nb                         # the int array is 4-aligned
    work = -(-work // r) * r                                  # struct size: a multiple of its alignment
    if pp.nd:
        work += r * 2 * nx                                    # the block's e and QC + QD d
    # traj, du, payload, weight; status, iterations, n_waypoints, reserved; wpk (N+1 indices)
    out = r * ((N + 1) * pp.nxa_io + N * NU + (N + 1) * NP + (N + 1)) + 4 * 4 + wi * (N + 1)
    out = -(-out // r) * r                                    # struct size: a multiple of its alignment
    const = 0
    for b in pp.blocks:
        nbd = b.bnd_idx.size
        const += r * (2 * b.nx * b.nx + 2 * b.nx + NP * b.nx + b.nu + 6 * nbd + 3 * b.nx * pp.nd) + b.nx + 2 * nbd
    nio = pp.nxa_io
    const += r * (nio + NP * nio + NP + 12)   # XI_HOVER, CY_POS, CY0, twelve scalars
    if pp.nd:
        const += r * (NU * pp.nd + NU)        # TU_D, U_HOVER
    return {"const_bytes": const, "workspace_bytes": work, "output_bytes": out, "total_bytes": const + work + out}


def termination_tol(N: int, precision: str) -> float:
    """Relative tolerance of the residuals: PLAN_TOL, raised to the round-off floor of an N-stage
    recursion where that is larger (float at long horizons)."""
    return max(PLAN_TOL[precision], PLAN_ROUNDOFF_FACTOR * N * UNIT_ROUNDOFF[precision])


def context(pp: PlannerProblem, precision: str) -> dict:
    lit = lambda v: literal(v, precision)  # noqa: E731
    blocks = []
    _, shape_idx = shapes(pp)
    for b, shape in zip(pp.blocks, shape_idx):
        blocks.append({"nx": b.nx, "nu": b.nu, "nbnd": b.bnd_idx.size, "A": b.A, "Q": b.Q,
                       "q_const": b.q_const, "Q_pos": b.Q_pos, "R": b.R, "states": b.states, "cmd": b.cmd, "L": b.start_gain,
                       "shape": shape, "row_q": np.repeat(b.bnd_idx, 2), "row_sg": np.tile([-1.0, 1.0], b.bnd_idx.size),
                       "row_sgb": np.ravel(np.column_stack([-b.bnd_lo, b.bnd_hi])),
                       "row_delta": np.repeat(np.where(b.bnd_soft, 1.0 / pp.rho, 0.0), 2),
                       "input": int(b.inputs[0]),
                       "bnd_idx": b.bnd_idx, "bnd_lo": b.bnd_lo, "bnd_hi": b.bnd_hi,
                       "bnd_soft": b.bnd_soft.astype(int),
                       "names": ", ".join(discrete.STATE_NAMES[s] for s in b.states),
                       "io_states": [pp.io_index(int(s)) for s in b.states],
                       "E": b.E, "XS": b.XS, "QD": b.QD})
    io = [pp.io_index(s) for s in range(NXA)]
    xi_hover_io = np.zeros(pp.nxa_io)
    xi_hover_io[io] = pp.xi_hover
    Cy_pos_io = np.zeros((NP, pp.nxa_io))
    Cy_pos_io[:, io] = pp.Cy[:NP]
    return {
        "prefix": PREFIX, "PREFIX": PREFIX.upper(), "N": pp.N, "ts": lit(pp.ts), "ts_repr": repr(pp.ts),
        "nxa": pp.nxa_io, "nx": mdl.NX + pp.nd, "nu": NU, "nd": pp.nd, "id0": mdl.NX,
        "Tu": pp.Tu, "u_hover": pp.xi_hover[mdl.NX:], "nb": len(blocks), "blocks": blocks, "np": NP,
        "nxb": max(b.nx for b in pp.blocks), "wpidx": wpidx_type(pp.max_waypoints),
        "ncb": 2 * max(b.bnd_idx.size for b in pp.blocks),
        "max_wp": pp.max_waypoints, "max_iter": pp.max_iterations,
        "t_plan": lit(pp.t_plan), "period": lit(pp.period),
        "inv_two_sigma2": lit(1.0 / (2.0 * (pp.sigma * pp.sigma))), "sigma_repr": repr(pp.sigma),
        "kernels": kernels(pp), "xi_hover": xi_hover_io, "Cy_pos": Cy_pos_io, "cy_pos": pp.cy[:NP],
        "tol": lit(termination_tol(pp.N, precision)), "mu_tol": lit(PLAN_MU_TOL[precision]), "step_fraction": lit(PLAN_STEP_FRACTION),
        "step_fraction_max": lit(PLAN_STEP_FRACTION_MAX), "mu0": lit(PLAN_MU0), "mu0_soft": lit(PLAN_MU0_SOFT), "t0_fraction": lit(PLAN_T0_FRACTION), "exp": "exp" if precision == "double" else "expf",
        "bnd_scale": lit(max(1.0, max(float(np.abs(np.concatenate([b.bnd_lo, b.bnd_hi])).max()) for b in pp.blocks))),
    }


# ---- generated kernels ------------------------------------------------------------------------
# The stage-wise products of the interior point (A x, A' x, A' P A, the stage gradient, P += w Q, ...)
# as straight-line C over the nonzeros of each block's tables: one set per sparsity pattern (the
# x and y blocks share theirs), reading the values from the block's tables (entries that are
# exactly 1 in every block of the pattern are not multiplied).  P and Py are symmetric, stored in
# full NXB x NXB arrays of which only the upper triangle (row <= column) is read and written.

def shapes(pp: PlannerProblem) -> tuple[list, list]:
    """The blocks grouped by dimension, command state and sparsity of A (the x and y blocks share
    one group): per group the nonzero patterns its kernels cover (A's; the union over its blocks of
    Q's, QC's and QPOS's) and the entries of A that are exactly 1 in all its blocks; and each
    block's group index."""
    keys, groups, idx = [], [], []
    for b in pp.blocks:
        k = (b.nx, b.cmd, tuple((b.A != 0).ravel()))
        if k not in keys:
            keys.append(k)
            groups.append({"nx": b.nx, "cmd": b.cmd, "A": b.A != 0, "ones": b.A == 1.0, "Q": b.Q != 0,
                           "qc": b.q_const != 0, "qpos": b.Q_pos != 0})   # qc: QC's pattern, with QD's rows (QC + QD d)
        g = groups[keys.index(k)]
        g["ones"] = g["ones"] & (b.A == 1.0)
        g["Q"] = g["Q"] | (b.Q != 0)
        g["qc"] = g["qc"] | (b.q_const != 0) | (b.QD is not None and np.any(b.QD != 0, axis=1))
        g["qpos"] = g["qpos"] | (b.Q_pos != 0)
        idx.append(keys.index(k))
    return groups, idx


def _sum(terms: list[str]) -> str:
    return " + ".join(terms) if terms else "ZERO"


def _kernels_of_shape(s: int, g: dict) -> str:
    nx, ones, Anz, Qnz, qcnz, qpnz = g["nx"], g["ones"], g["A"], g["Q"], g["qc"], g["qpos"]

    def a(r, c, v):   # A[r][c] * v
        return v if ones[r, c] else f"A[{r * nx + c}] * {v}"

    P = lambda r, c: f"P[{min(r, c)} * NXB + {max(r, c)}]"   # noqa: E731
    out = [f"/* kernels of shape {s} ({nx} states, command state {g['cmd']}) */"]
    # y = A (x with its command entry replaced by xc), in place if y == x
    c = g["cmd"]
    xv = lambda k: "xc" if k == c else f"x[{k}]"   # noqa: E731
    body = [f"    const real y{r} = {_sum([a(r, k, xv(k)) for k in range(nx) if Anz[r, k]])};" for r in range(nx)]
    body += [f"    y[{r}] = y{r};" for r in range(nx)]
    out.append(f"static void step_{s}(const real *A, const real *x, real xc, real *y)\n{{\n" + "\n".join(body) + "\n}")
    # y = A' x
    body = [f"    y[{c}] = {_sum([a(r, c, f'x[{r}]') for r in range(nx) if Anz[r, c]])};" for c in range(nx)]
    out.append(f"static void mul_At_{s}(const real *A, const real *x, real *y)\n{{\n" + "\n".join(body) + "\n}")
    # Py = A' P A (upper triangles), through PA = P A
    need = {(r, c) for a_ in range(nx) for c in range(a_, nx) for r in range(nx) if Anz[r, a_]}
    body = []
    for (r, c) in sorted(need):
        body.append(f"    const real pa{r}_{c} = {_sum([a(k, c, P(r, k)) for k in range(nx) if Anz[k, c]])};")
    for a_ in range(nx):
        for c in range(a_, nx):
            terms = [f"pa{r}_{c}" if ones[r, a_] else f"A[{r * nx + a_}] * pa{r}_{c}" for r in range(nx) if Anz[r, a_]]
            body.append(f"    Py[{a_} * NXB + {c}] = {_sum(terms)};")
    out.append(f"static void congruence_{s}(const real *A, const real *P, real *Py)\n{{\n" + "\n".join(body) + "\n}")
    # P = P_y - P_y e_c e_c' P_y / pivot (the command row and column: P_y[c][.] G) + w Q (upper)
    c = g["cmd"]
    body = []
    for r in range(nx):
        for cc in range(r, nx):
            v = f"Py[{r} * NXB + {cc}] * G" if c in (r, cc) else f"Py[{r} * NXB + {cc}] + K[{r}] * {P(c, cc).replace('P[', 'Py[')}"
            if Qnz[r, cc]:
                v += f" + w * Q[{r * nx + cc}]"
            body.append(f"    P[{r} * NXB + {cc}] = {v};")
    out.append(f"static void downdate_{s}(const real *Py, const real *K, real G, const real *Q, real w, real *P)\n{{\n"
               "    (void)Q;\n    (void)w;\n" + "\n".join(body) + "\n}")
    # the gain: K = -P_y[c][.] / pivot, the pivot's inverse in the command slot
    body = [f"    K[{a_}] = -{P(c, a_).replace('P[', 'Py[')} * rinv;" for a_ in range(nx) if a_ != c] + [f"    K[{c}] = rinv;"]
    out.append(f"static void gain_{s}(const real *Py, real rinv, real *K)\n{{\n" + "\n".join(body) + "\n}")
    # the cost-to-go's linear term before the stage's terms: p = p_y + K s, command slot G p_y[c] - (1 - G) R u
    body = [f"    p[{a_}] = py[{a_}] + K[{a_}] * s;" for a_ in range(nx) if a_ != c]
    body.append(f"    p[{c}] = G * py[{c}] - (ONE - G) * Ru;")
    out.append(f"static void ptogo_{s}(const real *py, const real *K, real s, real G, real Ru, real *p)\n{{\n" + "\n".join(body) + "\n}")
    # the step of the command state after the input: k + G dx_c + sum_{a != c} K_a dx_a
    terms = ["k", f"G * dx[{c}]"] + [f"K[{a_}] * dx[{a_}]" for a_ in range(nx) if a_ != c]
    out.append(f"static real feedback_{s}(const real *K, real G, real k, const real *dx)\n{{\n    return {' + '.join(terms)};\n}}")
    # P += w Q (upper triangle)
    body = [f"    P[{r} * NXB + {c}] += w * Q[{r * nx + c}];" for r in range(nx) for c in range(r, nx) if Qnz[r, c]]
    out.append(f"static void add_wQ_{s}(const real *Q, real w, real *P)\n{{\n    (void)Q;\n    (void)w;\n    (void)P;\n"
               + "\n".join(body) + "\n}")
    # g = w (Q x) + w (QC + QPOS r); *scale raised to the largest magnitude of the two terms
    body = ["    (void)Q;", "    (void)QC;", "    (void)QPOS;", "    (void)ref;", "    (void)x;"]
    for r in range(nx):
        lin = [f"QC[{r}]"] * bool(qcnz[r]) + [f"QPOS[{r * NP + j}] * ref[{j}]" for j in range(NP) if qpnz[r, j]]
        qx = [f"Q[{r * nx + c}] * x[{c}]" for c in range(nx) if Qnz[r, c]]
        body.append(f"    lin[{r}] = w * ({_sum(lin)});" if lin else f"    lin[{r}] = ZERO;")
        body.append(f"    qx[{r}] = w * ({_sum(qx)});" if qx else f"    qx[{r}] = ZERO;")
    out.append(f"static void grad_{s}(const real *Q, const real *QC, const real *QPOS, real w, const real *ref, const real *x,\n"
               f"                   real *lin, real *qx)\n{{\n" + "\n".join(body) + "\n}")
    # g += w (Q x) + w (QC + QPOS r)
    body = ["    (void)Q;", "    (void)QC;", "    (void)QPOS;", "    (void)ref;", "    (void)x;"]
    for r in range(nx):
        lin = [f"QC[{r}]"] * bool(qcnz[r]) + [f"QPOS[{r * NP + j}] * ref[{j}]" for j in range(NP) if qpnz[r, j]]
        qx = [f"Q[{r * nx + c}] * x[{c}]" for c in range(nx) if Qnz[r, c]]
        t = [f"w * ({_sum(lin)})"] * bool(lin) + [f"w * ({_sum(qx)})"] * bool(qx)
        if t:
            body.append(f"    g[{r}] += {' + '.join(t)};")
    out.append(f"static void add_grad_{s}(const real *Q, const real *QC, const real *QPOS, real w, const real *ref, const real *x,\n"
               f"                       real *g)\n{{\n" + "\n".join(body) + "\n}")
    return "\n".join(out)


def kernels(pp: PlannerProblem) -> str:
    """The C of the generated kernels and their dispatch on the block's shape (sp_plan_tables.h)."""
    shp, _ = shapes(pp)
    parts = [_kernels_of_shape(s, g) for s, g in enumerate(shp)]
    # the last shape is the switch's default: every path through a dispatch writes the outputs
    cases = lambda call: "\n".join(f"    {'default' if s == len(shp) - 1 else f'case {s}'}:\n        {call.format(s=s)};\n        break;"  # noqa: E731
                                    for s in range(len(shp)))
    parts.append(f"""static void kern_mul_At(int shape, const real *A, const real *x, real *y)
{{
    switch (shape) {{
{cases("mul_At_{s}(A, x, y)")}
    }}
}}
static void kern_congruence(int shape, const real *A, const real *P, real *Py)
{{
    switch (shape) {{
{cases("congruence_{s}(A, P, Py)")}
    }}
}}
static void kern_downdate(int shape, const real *Py, const real *K, real G, const real *Q, real w, real *P)
{{
    switch (shape) {{
{cases("downdate_{s}(Py, K, G, Q, w, P)")}
    }}
}}
static void kern_step(int shape, const real *A, const real *x, real xc, real *y)
{{
    switch (shape) {{
{cases("step_{s}(A, x, xc, y)")}
    }}
}}
static void kern_gain(int shape, const real *Py, real rinv, real *K)
{{
    switch (shape) {{
{cases("gain_{s}(Py, rinv, K)")}
    }}
}}
static void kern_ptogo(int shape, const real *py, const real *K, real s, real G, real Ru, real *p)
{{
    switch (shape) {{
{cases("ptogo_{s}(py, K, s, G, Ru, p)")}
    }}
}}
static real kern_feedback(int shape, const real *K, real G, real k, const real *dx)
{{
    switch (shape) {{
{cases("return feedback_{s}(K, G, k, dx)")}
    }}
}}
static void kern_add_grad(int shape, const real *Q, const real *QC, const real *QPOS, real w, const real *ref, const real *x,
                          real *g)
{{
    switch (shape) {{
{cases("add_grad_{s}(Q, QC, QPOS, w, ref, x, g)")}
    }}
}}
static void kern_add_wQ(int shape, const real *Q, real w, real *P)
{{
    switch (shape) {{
{cases("add_wQ_{s}(Q, w, P)")}
    }}
}}
static void kern_grad(int shape, const real *Q, const real *QC, const real *QPOS, real w, const real *ref, const real *x,
                      real *lin, real *qx)
{{
    switch (shape) {{
{cases("grad_{s}(Q, QC, QPOS, w, ref, x, lin, qx)")}
    }}
}}""")
    return "\n\n".join(parts)
