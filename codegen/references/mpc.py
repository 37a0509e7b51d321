"""Independent reference for the MPC: the sparse, stage-wise problem written from the configuration
and the continuous model, solved by DAQP (the `daqp` package).

Nothing here comes from the generator's tables or its condensing (codegen.generator.discrete,
mpc.py, model.linearize, the manifest): the Jacobians are taken here with CasADi from the model's
f(x, u), the hover point is computed from the configuration (and checked to be an equilibrium of
f), the zero-order hold is the matrix exponential of the augmented generator below, and the
problem keeps every stage's state, input and slack as a variable with the dynamics as equality
constraints (shared/notes/model-and-conventions.md, "MPC cost, as used everywhere"; the header of
templates/sp_mpc.h.j2).

Problem (deviation variables xi = [x; u] - xi_h, xi_h = [x_hover; u_hover]; the last command u
is part of the state, the input is its increment du):

    minimise   sum_{n=1..N} 1/2 (y_n - r_n)' W (y_n - r_n) + sum_{n=0..N-1} 1/2 du_n' R du_n
               + sum_{n=1..N} sum_{k in (vx, vy, vz)} 1/2 rho s_{n,k}^2
    over       xi_1..xi_N, du_0..du_{N-1}, s_1..s_N >= 0 (one slack per velocity row)
    subject to xi_{n+1} = Aa xi_n + Ba du_n,  xi_0 = [x; u_last] - xi_h,
               lo <= u_n <= hi                          (n = 1..N; tilt, tilt, thrust: hard)
               -v_max - s_{n,k} <= v_{n,k} <= v_max + s_{n,k}   (n = 1..N: soft)
    with       y_n = [s_uav + l (-theta_l, phi_l, -1); u]_n  (linearized payload position; command)
               W = diag(mpc.output_weights), R = diag(mpc.input_rate_weights), rho = mpc.slack_weight,
               lo/hi = (-tilt, -tilt, thrust_bounds[0] F0) / (tilt, tilt, thrust_bounds[1] F0),
               F0 = (m_u + m_l + m_c) g (m_c: the cable's mass, model.cable_mass).

The soft rows are two-sided with one slack each, as the C treats them (an active soft member sits
at bound + lambda / rho: the 1/rho on the diagonal of its dual Hessian), i.e. a penalty
1/2 rho dist(v, [-v_max, v_max])^2 per row.

Discretization: xi' = Ac xi + Bc du_c with Ac = [[A, B], [0, 0]] is the continuous augmented
system with the command held; expm(Ac ts) = [[Ad, Bd], [0, I]] = Aa, and an increment du applied
at the start of the step moves the command for the whole step, so Ba = Aa[:, 13:16] = [Bd; I].

Solver: the problem splits into independent sub-problems (connected components of the coupling
graph of states, inputs, weights and constraint rows; at hover the x, y and z axes); each is
handed to daqp.solve in its sparse form (all xi_n, du_n, s_n of its component as variables; the
dynamics as equality constraints, sense 5).  The stage-wise Hessian is only positive
semidefinite (unweighted states), so DAQP runs its proximal-point iterations (eps_prox > 0),
which converge to the exact solution of the semidefinite problem.  The matrices of each
sub-problem are built once per configuration (class MpcReference); a solve builds only the linear
cost term and the right-hand side of the first stage's dynamics rows.  DAQP factorizes on every
call (about 12 ms for a 400-variable component, 35 ms a step in all); its daqp.Model update path
was slower here (0.3 s a step) and, with the proximal iterations, stopped at its iteration limit,
so it is not used.

Disturbance (estimator.disturbance = "split"): the state estimate is [x (13); d (3)], d a
constant force on the vehicle [N] held over the horizon: dx/dt = f(x, u) + Bw S d with Bw =
df_dist/dw at hover (CasADi, here) and S the split map of codegen/references/disturbance.py (the
horizontal force shared in the drag ratio, the vertical one on the UAV).  The prediction is the
exact hold of the continuous system with d as an input, xi_{n+1} = Aa xi_n + Ba du_n + Ed d,
Ed = [int_0^ts expm(A s) ds Bw S; 0] (one more column block of the same matrix exponential);
the dynamics' equality rows get Ed d on their right-hand side, nothing else changes.

State order (13): x y z theta_l phi_l vx vy vz dtheta_l dphi_l theta phi F; input (3): theta_cmd
phi_cmd F_cmd (shared/notes/model-and-conventions.md).  Units: m, rad, m/s, rad/s, N, s.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import daqp
import numpy as np
import scipy.linalg
from scipy.sparse.csgraph import connected_components

from ..generator import model as mdl
from ..generator.config import Config

NX, NU = 13, 3
NXA = NX + NU
VEL = (5, 6, 7)            # vx vy vz in the state
F_STATE = 12               # collective thrust F in the state
CMD = (13, 14, 15)         # theta_cmd phi_cmd F_cmd in the augmented state
INF = 1e30                 # DAQP's infinity

#: DAQP settings.  primal_tol 1e-12 (absolute, on constraint values up to ~100 N) and dual_tol
#: 1e-14 are tighter than the generated solver's 1e-9 relative, so the reference is the exact
#: optimum to the comparison's resolution.  eps_prox 1e-6 turns on DAQP's proximal-point outer
#: iterations for the semidefinite stage-wise Hessian (measured on 20 random states: the du
#: sequence agrees to 7.9e-13 with a solve of the same problem made positive definite by adding
#: 1/2 |E z - e|^2, zero on the feasible set, to the cost).
DAQP_SETTINGS = {"primal_tol": 1e-12, "dual_tol": 1e-14, "eps_prox": 1e-6, "iter_limit": 100000}


@dataclass(frozen=True)
class Solution:
    u_cmd: np.ndarray      # (3) command to send, u_last + du_0 (absolute) [rad, rad, N]
    du: np.ndarray         # (N, 3) increments du_0..du_{N-1}
    traj: np.ndarray       # (N + 1, 16) predicted [x; u] at stages 0..N (absolute)
    slack: np.ndarray      # (N, 3) slack of the velocity rows of stages 1..N [m/s]
    cost: float            # optimal cost (the constant terms included)
    iterations: int        # DAQP iterations, all sub-problems


@dataclass(frozen=True)
class _Sub:
    """One independent sub-problem: its augmented states S, inputs K, velocity rows V and the
    DAQP data that do not depend on the instance."""
    S: np.ndarray          # augmented-state indices (ascending)
    K: np.ndarray          # input indices
    V: np.ndarray          # velocity state indices in S
    nv: int                # variables: per stage [du_{n-1}[K]; xi_n[S]; s_n[V]]
    H: np.ndarray          # (nv, nv)
    A: np.ndarray          # (rows, nv): dynamics (N |S|), then the velocity rows (upper, lower)
    lb: np.ndarray         # (nv) simple bounds
    ub: np.ndarray
    bl_rows: np.ndarray    # (rows) bounds of A's rows; the first N|S| (dynamics) set per instance
    bu_rows: np.ndarray
    sense: np.ndarray      # (nv + rows) int32
    i_du: np.ndarray       # (N, |K|) variable index of du_{n}[K]
    i_xi: np.ndarray       # (N, |S|) variable index of xi_{n+1}[S]
    i_s: np.ndarray        # (N, |V|) variable index of s_{n+1}[V]
    f_xi: np.ndarray       # (N |S| x N*6) linear cost from the reference, f[i_xi] += f_xi @ (q - r)
    outputs: np.ndarray    # output rows (of 6) weighted in this sub-problem
    Aa_S: np.ndarray       # Aa[S, S]


class MpcReference:
    """The sparse MPC problem of one configuration; solve() is one MPC step (cold)."""

    def __init__(self, cfg: Config, disturbance: str | None = None):
        """disturbance: None (the configuration's estimator.disturbance), "none" or "split"."""
        m = cfg.mpc
        self.cfg = cfg
        self.N = int(m.horizon)
        self.ts = float(m.sampling_time)
        p = cfg.model
        self.F0 = (p.uav_mass + p.payload_mass + p.cable_mass) * p.gravity
        # hover: everything at rest, F = F0, command (0, 0, F0 / K_F)
        self.x_hover = np.zeros(NX)
        self.x_hover[F_STATE] = self.F0
        self.u_hover = np.array([0.0, 0.0, self.F0 / cfg.fcu.gain[2]])
        self.xi_hover = np.concatenate([self.x_hover, self.u_hover])
        model = mdl.derive_from_config(cfg)
        f = model.f
        resid = np.abs(np.array(f(self.x_hover, self.u_hover), dtype=float)).max()
        if resid > 1e-9 * self.F0:
            raise ValueError(f"hover point is not an equilibrium of the model (|f| = {resid:.3g})")
        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
        jac = ca.Function("hover_jacobians", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
        A, B = (np.array(v, dtype=float) for v in jac(self.x_hover, self.u_hover))
        self.A, self.B = A, B
        self.disturbance = disturbance or getattr(cfg.estimator, "disturbance", "none")
        if self.disturbance == "split":
            from .disturbance import split_map
            w = ca.SX.sym("w", 6)
            jw = ca.Function("jw", [x, u, w], [ca.jacobian(model.f_dist(x, u, w), w)])
            Bw = np.array(jw(self.x_hover, self.u_hover, np.zeros(6)), dtype=float)
            Bw[np.abs(Bw) < 1e-12 * np.abs(Bw).max()] = 0.0      # CasADi's round-off where it is exactly 0
            self.G = Bw @ split_map(cfg)
        elif self.disturbance == "none":
            self.G = np.zeros((NX, 0))
        else:
            raise ValueError(f"disturbance: expected 'none' or 'split', got {self.disturbance!r}")
        self.nd = self.G.shape[1]
        Ac = np.zeros((NXA + self.nd, NXA + self.nd))
        Ac[:NX, :NX], Ac[:NX, NX:NXA], Ac[:NX, NXA:] = A, B, self.G
        E = scipy.linalg.expm(Ac * self.ts)
        self.Aa = E[:NXA, :NXA].copy()
        self.Aa[NX:, :NX] = 0.0          # exact: the command block of expm is [0, I]
        self.Aa[NX:, NX:] = np.eye(NU)
        self.Ba = self.Aa[:, NX:].copy()
        self.Ed = np.zeros((NXA, self.nd))
        self.Ed[:NX] = E[:NX, NXA:]      # the command rows stay zero
        l = p.cable_length
        self.Cy = np.zeros((6, NXA))
        self.Cy[0:3, 0:3] = np.eye(3)
        self.Cy[0, 3], self.Cy[1, 4] = -l, l        # x_l = x - l theta_l, y_l = y + l phi_l
        self.Cy[3:6, NX:] = np.eye(NU)
        self.cy = np.array([0.0, 0.0, -l, 0.0, 0.0, 0.0])
        self.W = np.asarray(m.output_weights, float)
        self.R = np.asarray(m.input_rate_weights, float)
        self.rho = float(m.slack_weight)
        self.v_max = float(m.velocity_bound)
        self.u_lo = np.array([-m.tilt_bound, -m.tilt_bound, m.thrust_bounds[0] * self.F0])
        self.u_hi = np.array([m.tilt_bound, m.tilt_bound, m.thrust_bounds[1] * self.F0])
        self.subs = [self._sub(S, K) for S, K in self._components()]

    # ---- structure ---------------------------------------------------------------------------
    def _components(self):
        """Groups of (augmented states, inputs) that nothing couples across: the dynamics
        (nonzeros of Aa, Ba), the weighted outputs (nonzeros of Cy rows with W > 0); R is
        diagonal and every constraint row holds one state (and its own slack)."""
        n = NXA + NU
        adj = np.zeros((n, n), bool)
        adj[:NXA, :NXA] |= self.Aa != 0.0
        adj[:NXA, NXA:] |= self.Ba != 0.0
        for r in np.flatnonzero(self.W > 0.0):
            nz = np.flatnonzero(self.Cy[r])
            adj[np.ix_(nz, nz)] = True
        ncomp, lab = connected_components(adj | adj.T, directed=False)
        out = []
        for c in range(ncomp):
            S = np.flatnonzero(lab[:NXA] == c)
            K = np.flatnonzero(lab[NXA:] == c)
            out.append((S, K))
        # nothing couples two groups (checked, not assumed)
        for a, (S, K) in enumerate(out):
            others = np.setdiff1d(np.arange(NXA), S)
            assert not np.any(self.Aa[np.ix_(S, others)]) and not np.any(self.Ba[np.ix_(others, K)])
        return out

    def _sub(self, S, K) -> _Sub:
        N = self.N
        V = np.array([v for v in VEL if v in S], dtype=int)
        C = np.array([c for c in CMD if c in S], dtype=int)
        nS, nK, nV = S.size, K.size, V.size
        per = nK + nS + nV
        nv = N * per
        base = np.arange(N)[:, None] * per
        i_du = base + np.arange(nK)
        i_xi = base + nK + np.arange(nS)
        i_s = base + nK + nS + np.arange(nV)
        H = np.zeros((nv, nv))
        outputs = np.array([r for r in np.flatnonzero(self.W > 0.0)
                            if set(np.flatnonzero(self.Cy[r])) <= set(S)], dtype=int)
        Cs = self.Cy[np.ix_(outputs, S)]                 # (no, nS)
        Q = Cs.T @ np.diag(self.W[outputs]) @ Cs
        for n in range(N):
            H[np.ix_(i_xi[n], i_xi[n])] = Q
            H[i_du[n], i_du[n]] = self.R[K]
            H[i_s[n], i_s[n]] = self.rho
        # f[i_xi[n]] = Cs' W (Cy xi_h + cy - r_n)[outputs] per stage
        f_xi = np.kron(np.eye(N), Cs.T @ np.diag(self.W[outputs]))     # (N nS, N no)
        Aa_S = self.Aa[np.ix_(S, S)]
        Ba_SK = self.Ba[np.ix_(S, K)]
        dyn = np.zeros((N * nS, nv))                     # xi_{n+1} - Aa xi_n - Ba du_n = 0
        for n in range(N):
            rows = slice(n * nS, (n + 1) * nS)
            dyn[rows, i_xi[n]] = np.eye(nS)
            dyn[np.ix_(range(n * nS, (n + 1) * nS), i_du[n])] = -Ba_SK
            if n > 0:
                dyn[np.ix_(range(n * nS, (n + 1) * nS), i_xi[n - 1])] = -Aa_S
        vel = np.zeros((2 * N * nV, nv))                 # v - s <= v_max, v + s >= -v_max
        pos = {int(s): j for j, s in enumerate(S)}
        for n in range(N):
            for j, v in enumerate(V):
                r = n * nV + j
                vel[r, i_xi[n, pos[int(v)]]] = 1.0
                vel[r, i_s[n, j]] = -1.0
                vel[N * nV + r, i_xi[n, pos[int(v)]]] = 1.0
                vel[N * nV + r, i_s[n, j]] = 1.0
        xh = self.xi_hover
        vh = np.tile(xh[V], N)
        bu_rows = np.concatenate([np.zeros(N * nS), self.v_max - vh, np.full(N * nV, INF)])
        bl_rows = np.concatenate([np.zeros(N * nS), np.full(N * nV, -INF), -self.v_max - vh])
        lb, ub = np.full(nv, -INF), np.full(nv, INF)
        for c in C:
            k = c - NX
            idx = i_xi[:, pos[int(c)]]
            lb[idx], ub[idx] = self.u_lo[k] - xh[c], self.u_hi[k] - xh[c]
        lb[i_s.ravel()] = 0.0
        sense = np.concatenate([np.zeros(nv), np.full(N * nS, 5), np.zeros(2 * N * nV)]).astype(np.int32)
        return _Sub(S, K, V, nv, H, np.vstack([dyn, vel]), lb, ub, bl_rows, bu_rows, sense,
                    i_du, i_xi, i_s, f_xi, outputs, Aa_S)

    # ---- solve -----------------------------------------------------------------------------------
    def solve(self, x, u_last, ref) -> Solution:
        """One MPC step: state x (13, or 13 + 3 with the disturbance d last), command sent last
        u_last (3), reference ref (N x 6: payload x_l y_l z_l [m], theta_cmd phi_cmd [rad], F_cmd
        [N] for stages 1..N)."""
        N = self.N
        ref = np.asarray(ref, float).reshape(N, 6)
        x, d = self._split(x)
        xi0 = np.concatenate([x, np.asarray(u_last, float)]) - self.xi_hover
        ed = self.Ed @ d
        xi = np.zeros((N + 1, NXA))
        xi[0] = xi0
        du = np.zeros((N, NU))
        slack = np.zeros((N, NU))
        y_h = self.Cy @ self.xi_hover + self.cy
        iters = 0
        for sb in self.subs:
            f = np.zeros(sb.nv)
            off = (y_h[sb.outputs][None, :] - ref[:, sb.outputs]).ravel()
            f[sb.i_xi.ravel()] = sb.f_xi @ off
            e0 = sb.Aa_S @ xi0[sb.S]
            bu = sb.bu_rows.copy()
            bl = sb.bl_rows.copy()
            nS = sb.S.size
            bu[:N * nS] = bl[:N * nS] = np.tile(ed[sb.S], N)     # every stage's rows: + Ed d
            bu[:nS] += e0
            bl[:nS] += e0
            z, _, flag, info = daqp.solve(sb.H, f, sb.A, np.concatenate([sb.ub, bu]),
                                             np.concatenate([sb.lb, bl]), sb.sense.copy(), **DAQP_SETTINGS)
            if flag != 1:
                raise RuntimeError(f"DAQP failed on the sparse MPC problem (exit flag {flag})")
            iters += int(info["iterations"])
            du[:, sb.K] = z[sb.i_du]
            xi[1:, sb.S] = z[sb.i_xi]
            slack[:, sb.V - VEL[0]] = z[sb.i_s]
        traj = xi + self.xi_hover
        return Solution(traj[1, NX:].copy(), du, traj, slack,
                        self.objective(np.concatenate([x, d]), u_last, ref, du), iters)

    def _split(self, x):
        """(x (13), d (nd)) of a state estimate: 13 entries (d = 0) or 13 + nd."""
        x = np.asarray(x, float).ravel()
        if x.size == NX:
            return x, np.zeros(self.nd)
        if x.size != NX + self.nd:
            raise ValueError(f"x: expected {NX} or {NX + self.nd} entries, got {x.size}")
        return x[:NX], x[NX:]

    def rollout(self, x, u_last, du) -> np.ndarray:
        """Absolute trajectory (N + 1, 16) of the increments du (N, 3) under the reference's model
        (x: 13 entries, or 13 + nd with the disturbance)."""
        x, d = self._split(x)
        ed = self.Ed @ d
        xi = np.concatenate([x, np.asarray(u_last, float)]) - self.xi_hover
        out = [xi]
        for dd in np.asarray(du, float).reshape(-1, NU):
            xi = self.Aa @ xi + self.Ba @ dd + ed
            out.append(xi)
        return np.array(out) + self.xi_hover

    def objective(self, x, u_last, ref, du) -> float:
        """The exact cost of the increments du (N, 3), the optimal slacks implied (each velocity
        row pays 1/2 rho dist(v, [-v_max, v_max])^2)."""
        traj = self.rollout(x, u_last, du)
        e = traj[1:] @ self.Cy.T + self.cy - np.asarray(ref, float).reshape(self.N, 6)
        viol = np.maximum(np.abs(traj[1:, list(VEL)]) - self.v_max, 0.0)
        du = np.asarray(du, float).reshape(-1, NU)
        return float(0.5 * np.sum(self.W * e * e) + 0.5 * np.sum(self.R * du * du)
                     + 0.5 * self.rho * np.sum(viol * viol))

    def max_violation(self, traj) -> float:
        """Largest excess of the commands u_1..u_N over their hard bounds (0 when inside)."""
        u = np.asarray(traj)[1:, NX:]
        return float(max(0.0, np.max(u - self.u_hi), np.max(self.u_lo - u)))
