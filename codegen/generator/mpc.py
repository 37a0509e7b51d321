"""Condensed incremental MPC: the QP, condensed at generation time, and the solver's tables.

Decision variable z = [du_0; ...; du_{N-1}] (3N).  With the augmented deviation state
xi_0 = [x - x_hover; u_last - u_hover] and the model of codegen.generator.discrete,

    xi_n = Phi_n xi_0 + Gamma_n z,                        n = 1..N
    e_n  = Cy (xi_n + xi_hover) + cy - r_n                (tracked-output error, r_n the reference)
    J    = sum_n 1/2 e_n' W e_n + sum_n 1/2 du_n' R du_n + sum_soft 1/2 rho s^2
         = 1/2 z' H z + f' z + const,     f = F_xi xi_0 + F_r r + f_0

Constraints (values v = a' z + c, in physical units):
  hard, n = 1..N, k in (theta_cmd, phi_cmd, F_cmd):  lo_k <= u_n,k = u_last,k + sum_{m<n} du_m,k <= hi_k
  soft, n = 1..N, k in (vx, vy, vz):  -v_max - s <= v_n,k <= v_max + s,  s >= 0, penalty 1/2 rho s^2.
The hard set constrains only the absolute command, which du_0 alone can always bring inside its
bounds, and every state constraint is soft: the QP is feasible for every state estimate and
every last command.

The dual active-set solver works on the least-distance form: with z = z_unc - H^-1 A_W' lambda,
the constraint values are v = v_unc - G[:, W] lambda with the dual Hessian G = A H^-1 A'
(+ 1/rho on the diagonal of soft constraints), constant and emitted (its lower triangle), one per
independent block of the QP (split_blocks: at hover the three command channels, the states they
drive and their rows decouple exactly).  The unconstrained optimum z_unc and the optimum for a
working set's multipliers (z = -H^-1 (f + A_W' lambda): the multipliers are linear costs on the
rows' states) are not products with condensed tables but the finite-horizon Riccati recursion of
each block (its gains are the tables): a backward pass for the costate, a forward pass that gives
du, the predicted trajectory and the row values at once.  The generator checks the recursion
against the condensed QP (riccati_matches_condensed).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import discrete, kf
from .numerics import matmul, mm, spd_inv, inv
from . import model as mdl
from .blocks import canonical_signs, components, mirror_of
from .config import Config
from .constants import (JACOBIAN_ZERO, MPC_GUARD_TOL, MPC_INPUT_MAX, MPC_MAX_ADDS, MPC_PIVOT_TOL,
                        MPC_PRIMAL_TOL)
from .names import VEL_IDX
from .literals import literal

PREFIX = "sp_mpc"
TEMPLATES = (("sp_mpc.h.j2", "sp_mpc.h"), ("sp_mpc_tables.h.j2", "sp_mpc_tables.h"))
VERBATIM = ("sp_mpc.c", "sp_linalg.h")   # plain C, copied as they are

NXA, NU, NYT = discrete.NXA, mdl.NU, discrete.NYT


@dataclass(frozen=True)
class Condensed:
    """The condensed QP of one controller (horizon N) in deviation variables."""
    N: int
    Phi: np.ndarray       # (16N x 16)   stacked xi_1..xi_N from xi_0
    Gamma: np.ndarray     # (16N x 3N)   stacked xi_1..xi_N from z
    H: np.ndarray         # (3N x 3N)
    F_xi: np.ndarray      # (3N x 16)    f = F_xi xi_0 + F_r r + f_0
    F_r: np.ndarray       # (3N x 6N)
    f_0: np.ndarray       # (3N)
    A: np.ndarray         # (nc x 3N)    hard rows first, then soft velocity rows
    A_xi: np.ndarray      # (nc x 16)    constraint value v = A z + A_xi xi_0 + a_0
    a_0: np.ndarray       # (nc)
    lo: np.ndarray        # (nc)         physical bounds
    hi: np.ndarray        # (nc)
    soft: np.ndarray      # (nc) bool
    rho: float            # slack weight
    xi_hover: np.ndarray  # (16)
    aug: discrete.Augmented
    W: np.ndarray         # (N x 6)      output weight of each stage 1..N
    R: np.ndarray         # (3)          input-rate weight
    Ed: np.ndarray = None     # (16 x nd)   xi_{n+1} = Aa xi_n + Ba du_n + Ed d (d constant; nd = 0: none)
    Phi_d: np.ndarray = None  # (16N x nd)  stacked xi_1..xi_N from d: sum_{k<n} Aa^k Ed
    F_d: np.ndarray = None    # (3N x nd)   f += F_d d
    A_d: np.ndarray = None    # (nc x nd)   v += A_d d (zero on the hard rows)
    Tu_d: np.ndarray = None   # (3 x nd)    the command target u_hover + Tu_d d (command_target_map)

    @property
    def nz(self) -> int:
        return self.H.shape[0]

    @property
    def nc(self) -> int:
        return self.A.shape[0]

    @property
    def nd(self) -> int:
        return 0 if self.Ed is None else self.Ed.shape[1]

    def _d(self, x) -> np.ndarray:
        """The disturbance part of a state x (13 + nd entries; a 13-entry x has d = 0)."""
        x = np.asarray(x, float)
        d = x[mdl.NX:]
        return d if d.size == self.nd else np.zeros(self.nd)

    def xi0(self, x, u_last) -> np.ndarray:
        """x: the model state (13), or the filter's [x; d] (13 + nd): its first 13 entries."""
        return np.concatenate([np.asarray(x, float)[:mdl.NX], np.asarray(u_last, float)]) - self.xi_hover

    def linear_term(self, x, u_last, ref) -> np.ndarray:
        """f for state x (13, or 13 + nd with the disturbance), last command (3) and reference ref (N x 6)."""
        f = matmul(self.F_xi, self.xi0(x, u_last)) + matmul(self.F_r, np.asarray(ref, float).ravel()) + self.f_0
        return f + matmul(self.F_d, self._d(x)) if self.nd else f

    def constraint_offset(self, x, u_last) -> np.ndarray:
        """c with v = A z + c."""
        c = matmul(self.A_xi, self.xi0(x, u_last)) + self.a_0
        return c + matmul(self.A_d, self._d(x)) if self.nd else c

    def qp(self, x, u_last, ref):
        """(H, f, A, lower, upper) with lower <= A z <= upper (the soft rows as hard ones; see
        slack_qp for the exact soft problem)."""
        c = self.constraint_offset(x, u_last)
        return self.H, self.linear_term(x, u_last, ref), self.A, self.lo - c, self.hi - c

    def slack_qp(self, x, u_last, ref):
        """The exact soft-constrained QP with one explicit slack s_i >= 0 per soft row:
        variables [z; s], lower <= A z - s <= ... written as two one-sided rows per soft row."""
        H, f, A, lo, hi = self.qp(x, u_last, ref)
        soft = np.flatnonzero(self.soft)
        ns, nz = soft.size, self.nz
        Hs = scipy.linalg.block_diag(H, self.rho * np.eye(ns))
        fs = np.concatenate([f, np.zeros(ns)])
        hard = np.flatnonzero(~self.soft)
        rows = [np.hstack([A[hard], np.zeros((hard.size, ns))]),
                np.hstack([A[soft], -np.eye(ns)]),          # a'z - s <= hi
                np.hstack([A[soft], np.eye(ns)]),           # a'z + s >= lo
                np.hstack([np.zeros((ns, nz)), np.eye(ns)])]  # s >= 0
        big = 1e20
        As = np.vstack(rows)
        ls = np.concatenate([lo[hard], np.full(ns, -big), lo[soft], np.zeros(ns)])
        us = np.concatenate([hi[hard], hi[soft], np.full(ns, big), np.full(ns, big)])
        return Hs, fs, As, ls, us

    def predict(self, x, u_last, z) -> np.ndarray:
        """Absolute augmented trajectory xi_0..xi_N ((N+1) x 16)."""
        xi0 = self.xi0(x, u_last)
        xs = matmul(self.Phi, xi0) + matmul(self.Gamma, np.asarray(z, float)) + (matmul(self.Phi_d, self._d(x)) if self.nd else 0.0)
        traj = np.vstack([xi0, xs.reshape(self.N, NXA)])
        return traj + self.xi_hover


def condense(aug: discrete.Augmented, N: int, W, R, rho: float, v_max: float,
             u_lo, u_hi, xi_hover, Ed=None) -> Condensed:
    """W: the output weight (6), the same at every stage, or one row per stage 1..N (N x 6).
    Ed (16 x nd): the constant disturbance's input to the prediction (None: no disturbance)."""
    Aa, Ba, Cy, cy = aug.Aa, aug.Ba, aug.Cy, aug.cy
    W = np.asarray(W, float)
    Ws = np.tile(W, (N, 1)) if W.ndim == 1 else W.copy()
    if Ws.shape != (N, NYT):
        raise ValueError(f"W: expected {NYT} or {N} x {NYT} weights, got shape {W.shape}")
    nz = NU * N
    Phi = np.zeros((NXA * N, NXA))
    Gamma = np.zeros((NXA * N, nz))
    P = np.eye(NXA)
    powers = [np.eye(NXA)]
    for n in range(1, N + 1):
        P = matmul(Aa, P)
        powers.append(P)
        Phi[NXA * (n - 1):NXA * n] = P
    for n in range(1, N + 1):           # xi_n = sum_{m<n} Aa^{n-1-m} Ba du_m
        for m in range(n):
            Gamma[NXA * (n - 1):NXA * n, NU * m:NU * (m + 1)] = matmul(powers[n - 1 - m], Ba)
    Cbar = np.kron(np.eye(N), Cy)
    Rbar = np.kron(np.eye(N), np.diag(R))
    off = np.tile(matmul(Cy, xi_hover) + cy, N)           # output of the hover point
    CG = matmul(Cbar, Gamma)
    CGW = CG.T * Ws.ravel()[None, :]               # CG' Wbar, Wbar = diag(the stage weights)
    H = matmul(CGW, CG) + Rbar
    H = 0.5 * (H + H.T)
    F_xi = matmul(CGW, matmul(Cbar, Phi))
    F_r = -CGW
    f_0 = matmul(CGW, off)

    # constraints: hard on u_n (n = 1..N), soft on velocities of xi_n (n = 1..N)
    S = np.kron(np.tril(np.ones((N, N))), np.eye(NU))        # u_n - u_last = sum_{m<n} du_m
    A_h_xi = np.tile(np.hstack([np.zeros((NU, mdl.NX)), np.eye(NU)]), (N, 1))
    a_h_0 = np.tile(xi_hover[mdl.NX:], N)
    sel = np.zeros((len(VEL_IDX), NXA))
    sel[np.arange(len(VEL_IDX)), list(VEL_IDX)] = 1.0
    Sel = np.kron(np.eye(N), sel)
    A_v = matmul(Sel, Gamma)
    A_v_xi = matmul(Sel, Phi)
    a_v_0 = np.tile(xi_hover[list(VEL_IDX)], N)
    A = np.vstack([S, A_v])
    A_xi = np.vstack([A_h_xi, A_v_xi])
    a_0 = np.concatenate([a_h_0, a_v_0])
    lo = np.concatenate([np.tile(u_lo, N), np.full(len(VEL_IDX) * N, -v_max)])
    hi = np.concatenate([np.tile(u_hi, N), np.full(len(VEL_IDX) * N, v_max)])
    soft = np.concatenate([np.zeros(NU * N, bool), np.ones(len(VEL_IDX) * N, bool)])
    Ed = np.zeros((NXA, 0)) if Ed is None else np.asarray(Ed, float)
    Phi_d = np.zeros((NXA * N, Ed.shape[1]))
    acc = np.zeros_like(Ed)
    for n in range(1, N + 1):            # xi_n gets sum_{k<n} Aa^k Ed d
        acc = matmul(Aa, acc) + Ed
        Phi_d[NXA * (n - 1):NXA * n] = acc
    F_d = matmul(CGW, matmul(Cbar, Phi_d))
    A_d = np.vstack([np.zeros((S.shape[0], Ed.shape[1])), matmul(Sel, Phi_d)])
    return Condensed(N, Phi, Gamma, H, F_xi, F_r, f_0, A, A_xi, a_0, lo, hi, soft, float(rho),
                     np.asarray(xi_hover, float), aug, Ws, np.asarray(R, float).copy(), Ed, Phi_d, F_d, A_d)


def disturbance_prediction(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel):
    """Ed (16 x 3) of the prediction with the filter's disturbance d held over a step
    (int_0^ts expm(A s) ds G, G = the filter's disturbance input kf.disturbance_input: the force
    Jacobian times the split map; the command rows zero; discrete.disturbance), or None with
    estimator.disturbance = "none".  The exact zeros of A and G stay exact zeros (each d component
    in its axis's block)."""
    G = kf.disturbance_input(cfg, model)
    if G is None:
        return None
    return discrete.disturbance(model, G, aug.Cy[:3, :mdl.NX], aug.ts)[0]


def command_target_map(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel) -> np.ndarray:
    """Tu_d (3 x nd): the absolute steady-state command that holds the payload still under a
    constant d is u_hover + Tu_d d: the command part of discrete.disturbance's steady state (the
    continuous hover model with the payload's linearized position fixed; at hover u_s does not
    depend on the position held).  (3 x 0) with "none"."""
    G = kf.disturbance_input(cfg, model)
    if G is None:
        return np.zeros((NU, 0))
    T = discrete.disturbance(model, G, aug.Cy[:3, :mdl.NX], aug.ts)[1][mdl.NX:]
    T[np.abs(T) < JACOBIAN_ZERO * np.abs(T).max()] = 0.0     # the solve's round-off where it is exactly 0
    return T


def build(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel) -> Condensed:
    m = cfg.mpc
    F0 = cfg.hover_thrust
    u_lo = np.array([-m.tilt_bound, -m.tilt_bound, m.thrust_bounds[0] * F0])
    u_hi = np.array([m.tilt_bound, m.tilt_bound, m.thrust_bounds[1] * F0])
    xi_h = np.concatenate([model.x_hover, model.u_hover])
    c = condense(aug, m.horizon, m.output_weights, m.input_rate_weights, m.slack_weight,
                 m.velocity_bound, u_lo, u_hi, xi_h, disturbance_prediction(cfg, aug, model))
    return dataclasses.replace(c, Tu_d=command_target_map(cfg, aug, model))


def sparse_products(M: np.ndarray, x: str, lit) -> list[str]:
    """Right-hand sides of y = M x, one per row, over the structural nonzeros of M only
    (rows with no nonzero give '0')."""
    rows = []
    for i in range(M.shape[0]):
        terms = [f"{lit(M[i, k])} * {x}[{k}]" for k in np.flatnonzero(M[i])]
        rows.append(" + ".join(terms) if terms else lit(0.0))
    return rows


@dataclass(frozen=True)
class Block:
    """One independent sub-QP: its command channels and the augmented states they drive, its
    variables and rows (global indices, ascending), the Riccati tables of its unconstrained
    optimum and its dual Hessian.  The condensed maps (Hinv, Z_xi, Z_r, z_0) are not emitted: the
    generator checks the Riccati recursion against them (riccati_matches_condensed)."""
    channels: tuple
    states: np.ndarray     # augmented-state indices of the block (ascending)
    vars: np.ndarray
    cons: np.ndarray
    Hinv: np.ndarray
    Z_xi: np.ndarray
    Z_r: np.ndarray
    z_0: np.ndarray
    r_cols: np.ndarray
    G: np.ndarray
    inv_norm: np.ndarray
    sign: np.ndarray       # (s) +-1: the block's states in its tables' coordinates are sign * xi[states]
    A: np.ndarray          # (s x s) the block's rows and columns of Aa, in those coordinates
    B: np.ndarray          # (s x m) and of Ba
    Cs: np.ndarray         # (6 x s) and of Cy
    K: np.ndarray          # (N, m, s) feedback: du_n = -K_n xi_n - k_n
    Kh: np.ndarray         # (N, s, m) A' P_{n+1} B (= K_n' (R + B' P_{n+1} B))
    Hdinv: np.ndarray      # (N, m, m) (R + B' P_{n+1} B)^-1
    outputs: tuple         # tracked outputs with a weight on the block's states
    streams: tuple         # local state index of each row stream: the m hard ones, then the soft ones
    axes: tuple            # velocity axes (index into VEL_IDX) of the soft streams
    bounds: np.ndarray     # (4 x len(streams)) hi, lo, hi_tol, lo_tol of each stream's rows, in the
                           # tables' coordinates (a stream of sign -1 has (-hi, -lo) of its rows)
    shifts: tuple          # (state, output) pairs: the state is an integrator (no other state
                           # depends on it, no row on it) with a unit weight in one tracked output;
                           # the C solves for it relative to the position where that output meets
                           # its reference at stage N (shift_origin)
    dsrc: int = -1         # the disturbance component in the block's dynamics (-1: none)
    dsign: float = 1.0     # the block's scalar disturbance is dsign * d[dsrc] (E's first nonzero > 0:
                           # mirror-image blocks share their Kd)
    E: np.ndarray = None   # (s) its input, in the tables' coordinates: x_{n+1} = A x_n + B du_n + E dv
    Kd: np.ndarray = None  # (N, m) du_n = -K_n x_n - k_n - Kd_n dv (disturbance_gains)
    Z_d: np.ndarray = None # (nz x nd) the condensed optimum's part in d, -H^-1 F_d (checked only)
    mirror: int = -1       # the earlier block whose tables this one takes (blocks.mirror_of), or -1
    structure: tuple = ()  # what mirror_of compares: the block's layout (exactly) ...
    data: tuple = ()       # ... and the arrays its tables are computed from (within MIRROR_TOL)

    nz = property(lambda self: self.vars.size, doc="the block's condensed variables (its du over the horizon)")
    nc = property(lambda self: self.cons.size, doc="the block's constraint rows")
    m = property(lambda self: len(self.channels), doc="the block's command channels")
    s = property(lambda self: self.states.size, doc="the block's states")


def _state_blocks(c: Condensed) -> list[tuple[list[int], list[int]]]:
    """(channels, states) of each independent block: the connected components of the graph on
    the augmented states and the command channels with an edge for every structural nonzero of
    Aa and Ba and between the states of every weighted tracked output (exact zeros decide)."""
    aug = c.aug
    edges = [(i, j) for i, j in zip(*np.nonzero(aug.Aa)) if i != j]
    edges += [(i, NXA + k) for i, k in zip(*np.nonzero(aug.Ba))]
    for o in range(NYT):
        if np.any(c.W[:, o] != 0.0):
            st = np.flatnonzero(aug.Cy[o])
            edges += [(st[0], j) for j in st[1:]]
    out = []
    for comp in components(NXA + NU, edges):
        chans = [v - NXA for v in comp if v >= NXA]
        states = [v for v in comp if v < NXA]
        if not chans:
            raise ValueError(f"augmented states {states} are driven by no command: the MPC's Riccati "
                             "blocks need every state in a block with a channel")
        out.append((chans, states))
    return out


def riccati(A, B, Qs, Rb):
    """Finite-horizon Riccati recursion of min sum_{n=1..N} 1/2 xi_n' Q_n xi_n + sum_{n<N} 1/2
    du_n' R du_n, xi_{n+1} = A xi_n + B du_n: (K, Kh, Hdinv) per stage n = 0..N-1 (Qs[n - 1] is
    stage n's Q)."""
    return _riccati(A, B, Qs, Rb)[:3]


def _riccati(A, B, Qs, Rb):
    """riccati's (K, Kh, Hdinv) and P_{n+1} of each stage n = 0..N-1 (N, s, s)."""
    N = len(Qs)
    s, m = B.shape
    K, Kh, Hdi = np.zeros((N, m, s)), np.zeros((N, s, m)), np.zeros((N, m, m))
    Ps = np.zeros((N, s, s))
    P = Qs[N - 1]
    for n in range(N - 1, -1, -1):
        Ps[n] = P
        Hd = Rb + mm(B.T, P, B)
        Hdi[n] = inv(0.5 * (Hd + Hd.T))
        Hdi[n] = 0.5 * (Hdi[n] + Hdi[n].T)
        K[n] = matmul(Hdi[n], mm(B.T, P, A))
        Kh[n] = mm(A.T, P, B)
        if n >= 1:
            P = Qs[n - 1] + mm(A.T, P, A) - matmul(Kh[n], K[n])
            P = 0.5 * (P + P.T)
    return K, Kh, Hdi, Ps


def disturbance_gains(A, B, E, Hdi, Kh, Ps) -> np.ndarray:
    """Kd (N, m): with the constant input E d in the dynamics (xi_{n+1} = A xi_n + B du_n + E d,
    d a scalar: d as a state of the block that nothing drives and nothing weighs), the optimum
    is du_n = -K_n xi_n - k_n - Kd_n d, K_n and k_n unchanged.  Kd_n is the costate recursion's
    part in d: with p~_{n+1} = p_{n+1} + P_{n+1} E d the recursion in p~ is the one without d,
    so kd_n = Hd_n^-1 B' (pd_{n+1} + P_{n+1} E), pd_n = A' (pd_{n+1} + P_{n+1} E) - Kh_n kd_n,
    pd_N = 0 (d carries no cost)."""
    N, m = Hdi.shape[0], B.shape[1]
    Kd = np.zeros((N, m))
    pd = np.zeros(A.shape[0])
    for n in range(N - 1, -1, -1):
        pt = pd + matmul(Ps[n], E)
        Kd[n] = matmul(Hdi[n], matmul(B.T, pt))
        pd = matmul(A.T, pt) - matmul(Kh[n], Kd[n])
    return Kd


def lq_solve(c: Condensed, b: Block, xi0, ref, lq=None, d=None):
    """The block's optimum by the Riccati recursion as the C computes it (in double): du (N x m)
    and the block's deviation states xi_1..xi_N (N x s).  lq: an extra linear cost on the row
    streams' states in the tables' coordinates (sign * state), (N x len(streams)) per stage
    1..N (the working set's multipliers).  d: the disturbance (nd; None: zero)."""
    aug, N = c.aug, c.N
    S = list(b.states)
    yh = matmul(aug.Cy, c.xi_hover) + aug.cy
    ref = np.asarray(ref, float).reshape(N, NYT)
    Cs = b.Cs

    def q(n):   # stage n = 1..N
        e = c.W[n - 1] * (yh - ref[n - 1])
        v = matmul(Cs.T, e)
        if lq is not None:
            for k, st in enumerate(b.streams):
                v[st] += lq[n - 1][k]
        return v

    # the shifted integrators: x_i = x''_i + c_i (translation-invariant: the optimum is the same)
    shift = np.zeros(b.s)
    for i, o in b.shifts:
        shift[i] = b.Cs[o, i] * (ref[N - 1, o] - yh[o])
    yh = yh + matmul(Cs, shift)
    p, kk = q(N), np.zeros((N, b.m))
    for n in range(N - 1, -1, -1):
        kk[n] = matmul(b.Hdinv[n], matmul(b.B.T, p))
        if n >= 1:
            p = matmul(b.A.T, p) - matmul(b.Kh[n], kk[n]) + q(n)
    x = b.sign * np.asarray(xi0, float)[S] - shift
    dv = b.dsign * float(d[b.dsrc]) if (b.dsrc >= 0 and d is not None) else 0.0
    du, xs = np.zeros((N, b.m)), np.zeros((N, b.s))
    for n in range(N):
        du[n] = -matmul(b.K[n], x) - kk[n] - (b.Kd[n] * dv if b.dsrc >= 0 else 0.0)
        x = matmul(b.A, x) + matmul(b.B, du[n]) + (b.E * dv if b.dsrc >= 0 else 0.0)
        xs[n] = b.sign * (x + shift)
    return du, xs


def shiftable(A: np.ndarray, Cs: np.ndarray, W: np.ndarray, streams) -> tuple:
    """(state, output) of the block's integrators that the C solves for relative to a reference
    point: column i of A is the unit vector e_i (x_i feeds only itself, with weight 1: adding a
    constant to it changes no other state), no row stream is on it, and exactly one tracked
    output with a weight has it, with coefficient +-1.  Solving relative to the reference keeps
    the costate small: the sum of the tracking errors of the stages, not of the positions (a
    float build with absolute positions rounds the feedforward of metres of reference)."""
    out = []
    weighted = [o for o in range(NYT) if np.any(W[:, o] != 0.0)]
    for i in range(A.shape[0]):
        e = np.zeros(A.shape[0])
        e[i] = 1.0
        if not np.array_equal(A[:, i], e) or i in streams:
            continue
        outs = [o for o in weighted if Cs[o, i] != 0.0]
        if len(outs) == 1 and abs(Cs[outs[0], i]) == 1.0 and not any(o == outs[0] for _, o in out):
            out.append((i, outs[0]))
    return tuple(out)


def _row_streams(b: Block) -> list[int]:
    """The stream of each block-local row."""
    nh = b.vars.size       # N m (the block's variables: m per stage)
    nvb = len(b.axes)
    return [r % b.m if r < nh else b.m + (r - nh) % nvb for r in range(b.nc)]


def row_response(c: Condensed, b: Block) -> np.ndarray:
    """A_b H_b^-1 A_b' by the Riccati recursion (in double, all columns at once): column j is
    minus the change of the block's row values when row j's state gets a unit linear cost (no
    tracking cost, xi_0 = 0), in the tables' coordinates (rows of a stream of sign -1 negated).  More accurate than the product with the condensed H^-1 (cond(H)
    ~ 7.5e4 amplifies the round-off of condensing), and consistent with the C's primal solve,
    which is the same recursion."""
    N, m, nstr = c.N, b.m, len(b.streams)
    nc = b.nc
    nh = N * m
    nvb = len(b.axes)
    # lq[n, k, j]: the linear cost of column j on stream k at stage n + 1
    lq = np.zeros((N, nstr, nc))
    for j in range(nc):
        if j < nh:
            lq[j // m, j % m, j] = 1.0
        else:
            lq[(j - nh) // nvb, m + (j - nh) % nvb, j] = 1.0
    st = np.array(b.streams)

    def q(n):   # stage n = 1..N: only the multipliers
        v = np.zeros((b.s, nc))
        np.add.at(v, st, lq[n - 1])
        return v

    p, kk = q(N), np.zeros((N, m, nc))
    for n in range(N - 1, -1, -1):
        kk[n] = matmul(b.Hdinv[n], matmul(b.B.T, p))
        if n >= 1:
            p = matmul(b.A.T, p) - matmul(b.Kh[n], kk[n]) + q(n)
    x = np.zeros((b.s, nc))
    rows = np.zeros((nc, nc))
    for n in range(N):
        d = -matmul(b.K[n], x) - kk[n]
        x = matmul(b.A, x) + matmul(b.B, d)
        for k in range(nstr):       # the rows of stage n + 1
            r = n * m + k if k < m else nh + n * nvb + (k - m)
            rows[r] = x[st[k]]
    return -rows


def riccati_matches_condensed(c: Condensed, b: Block, trials: int = 3) -> float:
    """Largest difference (relative to the largest |du|) between the Riccati optimum and the
    condensed one, -H^-1 f, on a few deterministic random (xi_0, r)."""
    rng = np.random.default_rng(12345)
    worst = 0.0
    for _ in range(trials):
        xi0 = rng.standard_normal(NXA)
        ref = rng.standard_normal((c.N, NYT)) + (matmul(c.aug.Cy, c.xi_hover) + c.aug.cy)
        d = rng.standard_normal(c.nd)
        du, _ = lq_solve(c, b, xi0, ref, d=d)
        zc = matmul(b.Z_xi, xi0) + matmul(b.Z_r, ref.ravel()[b.r_cols]) + b.z_0 + matmul(b.Z_d, d)
        worst = max(worst, float(np.abs(du.ravel() - zc).max() / max(np.abs(zc).max(), 1e-300)))
    return worst


#: the Riccati and the condensed optimum (and A H^-1 A') agree to round-off (measured at most
#: 1.2e-12 relative on the default configuration's blocks: the condensed solve on cond(H) ~ 7.5e4
#: in double); a wrong weight, stage or model shows as an O(1) difference
RICCATI_CHECK_TOL = 1e-6


def split_blocks(c: Condensed) -> list[Block]:
    """The independent blocks (at hover the x, y and z axes decouple) and each one's tables.

    A block whose model in its tables' coordinates (canonical_signs) is that of an earlier block
    within MIRROR_TOL (blocks.mirror_of: the x and y axes) takes that block's tables as they are:
    they are computed once, and the C holds them once.  The condensed maps (Hinv, Z_*) are the
    block's own: they only check the recursion."""
    chan = np.arange(c.nz) % NU
    N, NH = c.N, NU * c.N
    NV = len(VEL_IDX)
    blocks = []
    for chans, states in _state_blocks(c):
        vars_ = np.flatnonzero(np.isin(chan, chans))
        rows = [i for i in range(c.nc) if np.isin(chan[np.flatnonzero(c.A[i])], chans).all()]
        cons = np.array(rows, dtype=int)
        Hb = c.H[np.ix_(vars_, vars_)]
        if np.any(c.H[np.ix_(vars_, np.setdiff1d(np.arange(c.nz), vars_))] != 0.0):
            raise ValueError(f"channels {chans}: H couples them to other channels though the model does not")
        Hinv = spd_inv(Hb)
        Fr = c.F_r[vars_]
        used = np.flatnonzero(np.any(Fr != 0.0, axis=0))
        Z_r = -matmul(Hinv, Fr[:, used])
        Ab = c.A[np.ix_(cons, vars_)]
        G = mm(Ab, Hinv, Ab.T)
        G = 0.5 * (G + G.T)
        # the Riccati blocks: the block's part of the model and of the stage cost
        S = list(states)
        A, B = c.aug.Aa[np.ix_(S, S)], c.aug.Ba[np.ix_(S, chans)]
        D = canonical_signs(A, B)
        A, B = D[:, None] * A * D[None, :], D[:, None] * B
        Cs = c.aug.Cy[:, S] * D[None, :]
        # the disturbance components whose input reaches this block's states (each in one block)
        dcols = [j for j in range(c.nd) if np.any(c.Ed[S, j] != 0.0)]
        if len(dcols) > 1:
            raise ValueError(f"block {chans}: disturbances {dcols} both enter it: the C holds one per block")
        for j in dcols:
            if np.any(np.delete(c.Ed[:, j], S) != 0.0):
                raise ValueError(f"disturbance {j} enters more than one block of the MPC")
        dsrc, dsign, Eb = -1, 1.0, None
        if dcols:
            dsrc = dcols[0]
            Eb = D * c.Ed[S, dsrc]
            dsign = float(np.sign(Eb[np.flatnonzero(Eb)[0]]))
            Eb = dsign * Eb
        outputs = tuple(o for o in range(NYT) if np.any(c.W[:, o] != 0.0) and np.any(Cs[o] != 0.0))
        # row streams: block-local rows are the hard rows stage-major over the channels, then
        # the soft rows stage-major over the block's velocity axes (the C relies on this layout)
        axes = tuple(a for a in range(NV) if VEL_IDX[a] in S)
        want = [n * NU + k for n in range(N) for k in chans] + [NH + n * NV + a for n in range(N) for a in axes]
        if list(cons) != want:
            raise ValueError(f"block {chans}: rows {list(cons)[:8]}... are not the layout the C assumes")
        streams = tuple(S.index(mdl.NX + k) for k in chans) + tuple(S.index(VEL_IDX[a]) for a in axes)
        bounds = np.zeros((4, len(streams)))
        for k, st in enumerate(streams):
            rows = cons[k:N * len(chans):len(chans)] if k < len(chans) else cons[N * len(chans) + k - len(chans)::len(axes)]
            hi, lo = c.hi[rows], c.lo[rows]
            if np.any(hi != hi[0]) or np.any(lo != lo[0]):
                raise ValueError(f"block {chans}: the bounds of a row stream vary over the stages")
            bounds[:2, k] = (hi[0], lo[0]) if D[st] > 0 else (-lo[0], -hi[0])
        shifts = shiftable(A, Cs, c.W, streams)
        # what the block's tables are computed from: the same within MIRROR_TOL, the same tables
        # (block-local: the outputs by their position among the block's, the velocity axes by number)
        structure = (len(chans), len(S), len(outputs), streams, tuple((i, outputs.index(o)) for i, o in shifts),
                     len(axes), dsrc >= 0, tuple(bool(v) for v in c.soft[cons]))
        # (each output's weight enters as W_o Cs_o' Cs_o: an output of opposite sign, as y_l to x_l, is
        # the same cost)
        Co = Cs[list(outputs)]
        data = (A, B, Co[:, :, None] * Co[:, None, :], c.W[:, list(outputs)], c.R[chans], bounds) + \
            ((Eb,) if dsrc >= 0 else ())
        j = mirror_of([(blk.structure, blk.data, blk.mirror) for blk in blocks], structure, data)
        if j >= 0:
            m_ = blocks[j]
            A, B, bounds = m_.A, m_.B, m_.bounds      # (Cs stays the block's: its rows are its outputs)
            K, Kh, Hdi, Kd, Eb = m_.K, m_.Kh, m_.Hdinv, m_.Kd, m_.E
        else:
            Qs = [matmul(Cs.T * c.W[n][None, :], Cs) for n in range(N)]
            K, Kh, Hdi, Ps = _riccati(A, B, Qs, np.diag(c.R[chans]))
            Kd = disturbance_gains(A, B, Eb, Hdi, Kh, Ps) if dsrc >= 0 else None
        inv_norm = 1.0 / np.sqrt(np.diag(G).copy())
        G[np.diag_indices_from(G)] += np.where(c.soft[cons], 1.0 / c.rho, 0.0)
        b = Block(tuple(chans), np.array(S), vars_, cons, Hinv, -matmul(Hinv, c.F_xi[vars_]), Z_r,
                  -matmul(Hinv, c.f_0[vars_]), used, G, inv_norm, D, A, B, Cs, K, Kh, Hdi, outputs, streams, axes,
                  bounds, shifts, dsrc, dsign, Eb, Kd, -matmul(Hinv, c.F_d[vars_]), mirror=j,
                  structure=structure, data=data)
        err = riccati_matches_condensed(c, b)
        if not err <= RICCATI_CHECK_TOL:
            raise ValueError(f"block {chans}: the Riccati optimum differs from the condensed QP's by "
                             f"{err:.3g} (relative): the cost or the model differ between the two")
        # the dual Hessian from the recursion the C's primal solve uses (checked against the
        # condensed one, which it replaces: see row_response)
        E = D[np.array([streams[k] for k in _row_streams(b)])]   # the sign of each row
        G0 = E[:, None] * (G - np.diag(np.where(c.soft[cons], 1.0 / c.rho, 0.0))) * E[None, :]
        if j >= 0:
            Gr, inv_norm = blocks[j].G, blocks[j].inv_norm
            gerr = float(np.abs(Gr - np.diag(np.where(c.soft[cons], 1.0 / c.rho, 0.0)) - G0).max() / np.abs(G0).max())
        else:
            Gr = row_response(c, b)
            Gr = 0.5 * (Gr + Gr.T)
            gerr = float(np.abs(Gr - G0).max() / np.abs(G0).max())
            inv_norm = 1.0 / np.sqrt(np.diag(Gr).copy())
            Gr[np.diag_indices_from(Gr)] += np.where(c.soft[cons], 1.0 / c.rho, 0.0)
        if not gerr <= RICCATI_CHECK_TOL:
            raise ValueError(f"block {chans}: A H^-1 A' by the Riccati recursion differs from the condensed one by {gerr:.3g}")
        b = dataclasses.replace(b, G=Gr, inv_norm=inv_norm)
        blocks.append(b)
    # every row and variable belongs to exactly one block
    assert sorted(np.concatenate([b.cons for b in blocks])) == list(range(c.nc))
    assert sorted(np.concatenate([b.vars for b in blocks])) == list(range(c.nz))
    return blocks


def _lin(terms, lit) -> str:
    """C text of sum(coef * var) over (coef, var) pairs, without the zero coefficients
    (1 and -1 as the variable itself)."""
    parts = []
    for coef, var in terms:
        coef = float(coef)
        if coef == 0.0:
            continue
        mag = var if abs(coef) == 1.0 else f"{lit(abs(coef))} * {var}"
        parts.append(("-" if coef < 0 else "+", mag))
    if not parts:
        return lit(0.0)
    text = ("-" if parts[0][0] == "-" else "") + parts[0][1]
    for sign, mag in parts[1:]:
        text += f" {sign} {mag}"
    return text


def lq_code(c: Condensed, b: Block, idx: int, precision: str, names: dict) -> str:
    """The block's Riccati solve in C, unrolled over its states (the model's nonzeros as
    literals, the time-varying gains from the tables named in names: KF, KH, HDI, WQ), in the
    tables' coordinates (sign * state): see the comment emitted with it."""
    lit = lambda v: literal(v, precision)  # noqa: E731
    N, s, m = c.N, b.s, b.m
    S = list(b.states)
    aug = c.aug
    yh = matmul(aug.Cy, c.xi_hover) + aug.cy
    tol = MPC_PRIMAL_TOL[precision]
    nstr = len(b.streams)
    const_w = bool(np.all(c.W == c.W[0]))
    P = [f"p{i}" for i in range(s)]
    X = [f"x{i}" for i in range(s)]
    L = []
    a = L.append
    xi0_decl = "xi0[NXA + ND]" if c.nd else "xi0[NXA]"
    a(f"static unsigned int lq_block_{idx}(const real {xi0_decl}, const real *ref, const real *lq, real *z, real *traj, real *vu)")
    a("{")
    a("    const real *r = &ref[(N - 1) * NYT];")
    a(f"    real {', '.join(P)};")
    a(f"    real {', '.join(X)};")
    a("    real fin = ZERO;")
    a("    unsigned int flags = 0U;")
    a("    int n;")
    shifted = {o: i for i, o in b.shifts}
    for i, o in b.shifts:
        # c_i: the integrator's value (tables' coordinates) where output o meets its stage-N reference
        a(f"    const real cr{o} = ref[(N - 1) * NYT + {o}];")
        d = f"cr{o}" if yh[o] == 0.0 else (f"(cr{o} - {lit(yh[o])})" if yh[o] > 0 else f"(cr{o} + {lit(-yh[o])})")
        a(f"    const real c{i} = {'-' if b.Cs[o, i] < 0 else ''}{d};")
    dist = b.dsrc >= 0
    if dist:
        # the block's disturbance (constant over the horizon), in its tables' scaling
        a(f"    const real dv = {'-' if b.dsign < 0 else ''}xi0[NXA + {b.dsrc}];")

    def stage_cost(indent: str, wexpr):
        """declarations of e_o = W_o (yh_o - r_o) and the expressions q_i = sum_o Cs[o, i] e_o"""
        for o in b.outputs:
            w = wexpr(o)
            if o in shifted:   # yh_o + Cs[o, i] c_i = r_N,o
                a(f"{indent}const real e{o} = {w} * (cr{o} - r[{o}]);")
            elif yh[o] == 0.0:
                a(f"{indent}const real e{o} = -({w} * r[{o}]);")
            else:
                a(f"{indent}const real e{o} = {w} * ({lit(yh[o])} - r[{o}]);")
        return [_lin([(b.Cs[o, i], f"e{o}") for o in b.outputs], lit) for i in range(s)]

    def wexpr_at(n_expr):
        if const_w:
            return lambda o: lit(c.W[0, o])
        return lambda o: f"{names['WQ']}[({n_expr}) * NYT + {o}]"

    def add_lq(indent: str, n_expr: str):
        a(f"{indent}if (lq != 0) {{")
        a(f"{indent}    const real *l = &lq[({n_expr}) * {nstr}];")
        for k, st in enumerate(b.streams):
            a(f"{indent}    {P[st]} += l[{k}];")
        a(f"{indent}}}")

    # backward: the costate p_n of stage n, from p_N = q_N
    a("    /* backward: p_N = q_N; k_n = Hd_n^-1 B' p_{n+1} (kept in z); p_n = A' p_{n+1} - Kh_n k_n + q_n */")
    a("    {")
    qs = stage_cost("        ", wexpr_at("N - 1"))
    for i in range(s):
        a(f"        {P[i]} = {qs[i]};")
    a("    }")
    add_lq("    ", "N - 1")
    a("    for (n = N - 1; n >= 0; --n) {")
    a(f"        const real *h = &{names['HDI']}[n * {m * m}];")
    for j in range(m):
        a(f"        const real b{j} = {_lin([(b.B[i, j], P[i]) for i in range(s)], lit)};")
    for j in range(m):
        hk = " + ".join(f"h[{j * m + jj}] * b{jj}" for jj in range(m))
        a(f"        const real k{j} = {hk};")
    for j, ch in enumerate(b.channels):
        a(f"        z[n * NU + {ch}] = k{j};")
    a("        if (n == 0) {")
    a("            break;")
    a("        }")
    a("        {")
    a(f"            const real *kh = &{names['KH']}[n * {s * m}];")
    a("            r = &ref[(n - 1) * NYT];")
    a("            {")
    qs = stage_cost("                ", wexpr_at("n - 1"))
    for i in range(s):
        atp = _lin([(b.A[jj, i], P[jj]) for jj in range(s)], lit)
        khk = " + ".join(f"kh[{i * m + j}] * k{j}" for j in range(m))
        qterm = f" + ({qs[i]})" if qs[i] != lit(0.0) else ""
        a(f"                const real t{i} = {atp} - ({khk}){qterm};")
    for i in range(s):
        a(f"                {P[i]} = t{i};")
    a("            }")
    a("        }")
    add_lq("        ", "n - 1")
    a("    }")
    # forward: du_n = -K_n xi_n - k_n, xi_{n+1} = A xi_n + B du_n
    a("    /* forward: du_n = -K_n xi_n - k_n, xi_{n+1} = A xi_n + B du_n; the absolute states into traj,")
    a("     * the row values into vu, and the flags */")
    shifts = {i for i, _ in b.shifts}
    for i in range(s):
        a(f"    {X[i]} = {'-' if b.sign[i] < 0 else ''}xi0[{S[i]}]{f' - c{i}' if i in shifts else ''};")
    a("    for (n = 0; n < N; ++n) {")
    a(f"        const real *kf = &{names['KF']}[n * {m * s}];")
    if dist:
        a(f"        const real *kd = &{names['KD']}[n * {m}];")
    a("        real *row = &traj[(n + 1) * NXA];")
    for j, ch in enumerate(b.channels):
        kx = " + ".join(f"kf[{j * s + i}] * {X[i]}" for i in range(s))
        a(f"        const real d{j} = -({kx}) - z[n * NU + {ch}]{f' - kd[{j}] * dv' if dist else ''};")
    for i in range(s):
        ax = _lin([(b.A[i, jj], X[jj]) for jj in range(s)] + [(b.B[i, j], f"d{j}") for j in range(m)]
                  + ([(b.E[i], "dv")] if dist else []), lit)
        a(f"        const real y{i} = {ax};")
    # the absolute state (traj) and, for the rows, the value in the tables' coordinates
    absolute, decl = [], []
    for i in range(s):
        h = c.xi_hover[S[i]]
        e = f"(y{i} + c{i})" if i in shifts else f"y{i}"
        e = ("-" if b.sign[i] < 0 else "") + e + (f" + {lit(h)}" if h != 0.0 else "")
        if e == f"y{i}":
            absolute.append(e)
        else:
            decl.append(f"        const real a{i} = {e};")
            absolute.append(f"a{i}")
    rowval = {}
    for k, st in enumerate(b.streams):
        h = b.sign[st] * c.xi_hover[S[st]]
        if h == 0.0:
            rowval[k] = f"y{st}"
        elif b.sign[st] > 0:
            rowval[k] = absolute[st]
        else:
            decl.append(f"        const real v{k} = y{st} + {lit(h)};")
            rowval[k] = f"v{k}"
    L.extend(decl)
    for j, ch in enumerate(b.channels):
        a(f"        z[n * NU + {ch}] = d{j};")
    for i in range(s):
        a(f"        {X[i]} = y{i};")
    for i in range(s):
        a(f"        row[{S[i]}] = {absolute[i]};")
    a("        fin += " + " + ".join(f"({v} - {v})" for v in absolute) + ";")
    nh = N * m

    def beyond(v, h, l_):
        """C test of v > h || v < l_; for l_ = -h (as the literals print) the exact |v| > h"""
        if lit(l_) == lit(-h):
            return f"RABS({v}) > {lit(h)}"
        return f"{v} > {lit(h)} || {v} < {lit(l_)}"

    for k in range(nstr):
        hi, lo = b.bounds[0, k], b.bounds[1, k]
        hi_t, lo_t = hi + tol * (1.0 + abs(hi)), lo - tol * (1.0 + abs(lo))
        v = rowval[k]
        if k < m:
            a(f"        vu[n * {m} + {k}] = {v};")
            a(f"        if ({beyond(v, hi, lo)}) {{")
            a("            flags |= LQ_OUTSIDE;")
            a(f"            if ({beyond(v, hi_t, lo_t)}) {{")
            a("                flags |= LQ_VIOLATED;")
            a("            }")
            a("        }")
        else:
            a(f"        vu[{nh} + n * {len(b.axes)} + {k - m}] = {v};")
            a(f"        if ({beyond(v, hi_t, lo_t)}) {{")
            a("            flags |= LQ_VIOLATED;")
            a("        }")
    a("    }")
    a("    if (isnan(fin)) {   /* (v - v) is +0 for every finite v, NaN for an infinity or a NaN */")
    a("        flags |= LQ_NONFINITE;")
    a("    }")
    a("    return flags;")
    a("}")
    return "\n".join(L)


def _target_row(c: Condensed, k: int, lit) -> str:
    """C text of u_k = u_hover,k + sum_j Tu_d[k, j] d[j] (over Tu_d's nonzeros)."""
    uh = float(c.xi_hover[mdl.NX + k])
    terms = [(c.Tu_d[k, j], f"d[{j}]") for j in range(c.nd) if c.Tu_d[k, j] != 0.0]
    if not terms:
        return lit(uh)
    text = _lin(terms, lit)
    return text if uh == 0.0 else f"{lit(uh)} + ({text})"


def packed_lower(G: np.ndarray) -> np.ndarray:
    """The lower triangle of a symmetric matrix by rows: G[0, 0], G[1, 0..1], G[2, 0..2], ..."""
    return np.concatenate([G[i, :i + 1] for i in range(G.shape[0])])


def _stream_bounds(b: Block, precision: str) -> np.ndarray:
    """(4 x streams): hi, lo and the two widened by the primal tolerance (1 + |bound|)."""
    tol = MPC_PRIMAL_TOL[precision]
    hi, lo = b.bounds[0], b.bounds[1]
    return np.vstack([hi, lo, hi + tol * (1.0 + np.abs(hi)), lo - tol * (1.0 + np.abs(lo))])


#: the tables computed from a block's model (the rest are the configuration's bounds and weights)
COMPUTED_TABLES = ("KF", "KH", "HDI", "G", "INV_NORM", "KD")


def tables(c: Condensed, blocks: list[Block], precision: str) -> tuple[list[dict], list[dict]]:
    """The constant tables, each distinct one once (mirror-image blocks share theirs), and the
    name of each block's: ([{name, ctype, values, comment}], [{kind: name}] per block)."""
    lit = lambda v: literal(v, precision)  # noqa: E731
    out, seen, names = [], {}, []
    const_w = bool(np.all(c.W == c.W[0]))
    for i, b in enumerate(blocks):
        kinds = [("KF", "real", b.K.ravel(), f"K_n ({b.m} x {b.s}) per stage n = 0..N-1: du_n = -K_n xi_n - k_n"),
                 ("KH", "real", b.Kh.ravel(), f"Kh_n = A' P_{{n+1}} B ({b.s} x {b.m}) per stage"),
                 ("HDI", "real", b.Hdinv.ravel(), f"(R + B' P_{{n+1}} B)^-1 ({b.m} x {b.m}) per stage"),
                 ("G", "real", packed_lower(b.G), "dual Hessian A H^-1 A' + diag(1/rho on soft rows): its lower triangle by rows"),
                 ("INV_NORM", "real", b.inv_norm, "1 / ||row of A L^-T||: violations scaled to distances in the least-distance space"),
                 ("BOUNDS", "real", _stream_bounds(b, precision).ravel(),
                  f"per row stream: hi, lo, hi + tol (1 + |hi|), lo - tol (1 + |lo|) (tol {MPC_PRIMAL_TOL[precision]!r})")]
        if not const_w:
            kinds.append(("WQ", "real", c.W.ravel(), "output weight of each stage 1..N (N x NYT)"))
        if b.dsrc >= 0:
            kinds.append(("KD", "real", b.Kd.ravel(), f"Kd_n ({b.m}) per stage: du_n = -K_n xi_n - k_n - Kd_n dv, "
                          "dv the block's disturbance"))
        mine = {}
        root = b.mirror if b.mirror >= 0 else i
        for kind, ctype, values, comment in kinds:
            # computed tables are shared by the mirror decision (split_blocks), never by comparing
            # computed numbers; the configuration's own values (bounds, weights) by their literals
            key = (kind, root) if kind in COMPUTED_TABLES else (kind, tuple(lit(v) for v in values))
            if key not in seen:
                name = f"{kind}_{i}"
                seen[key] = name
                out.append({"name": name, "ctype": ctype, "values": values, "comment": comment,
                            "blocks": [i]})
            else:
                next(t for t in out if t["name"] == seen[key])["blocks"].append(i)
            mine[kind] = seen[key]
        names.append(mine)
    return out, names


def block_capacities(blocks: list[Block], nw_cap) -> list[int]:
    """Each block's working-set capacity: mpc.working_set_capacity, an integer (every block) or one
    per command channel (theta, phi, F: a block gets the sum over its channels), at most the
    block's rows."""
    if isinstance(nw_cap, (tuple, list)):
        return [min(sum(int(nw_cap[k]) for k in b.channels), b.nc) for b in blocks]
    return [min(int(nw_cap), b.nc) for b in blocks]


def _pool(caps: list[int]) -> tuple[list[int], list[int], int, int]:
    """Offsets of each block's members (woff) and strictly lower factor (loff) in the memory's
    pooled arrays, and the two totals (the factor's plus one, so that no array has length 0)."""
    woff, loff, nw, nl = [], [], 0, 0
    for c in caps:
        woff.append(nw)
        loff.append(nl)
        nw += c
        nl += c * (c - 1) // 2
    return woff, loff, nw, nl + 1


def context(c: Condensed, blocks: list[Block], max_iter: int, nw_cap, precision: str, max_work: int) -> dict:
    lit = lambda v: literal(v, precision)  # noqa: E731
    tol = MPC_PRIMAL_TOL[precision]
    tabs, names = tables(c, blocks, precision)
    NH, NV = NU * c.N, len(VEL_IDX)
    bctx = []
    row0 = 0
    caps = block_capacities(blocks, nw_cap)
    woff, loff, nw_total, lw_total = _pool(caps)
    for i, b in enumerate(blocks):
        grow0 = [int(k) for k in b.channels] + [NH + a for a in b.axes]
        bctx.append({"channels": ", ".join(("theta", "phi", "F")[k] for k in b.channels),
                     "states": ", ".join(str(int(v)) for v in b.states),
                     "signs": ", ".join("+" if v > 0 else "-" for v in b.sign),
                     "nz": b.nz, "nc": b.nc, "m": b.m, "s": b.s, "nh": c.N * b.m, "nvb": len(b.axes),
                     "nstr": len(b.streams), "row0": row0, "names": names[i],
                     "cap": caps[i], "woff": woff[i], "loff": loff[i],
                     "grow0": grow0, "stride": [NU] * b.m + [NV] * len(b.axes),
                     "ssign": [int(b.sign[st]) for st in b.streams],
                     "shifted": [str(int(b.states[i])) for i, _ in b.shifts],
                     "code": lq_code(c, b, i, precision, names[i])})
        row0 += b.nc
    ncb_max = max(b.nc for b in blocks)
    return {
        "prefix": PREFIX, "PREFIX": PREFIX.upper(),
        "nx": mdl.NX, "nd": c.nd, "nx_in": mdl.NX + c.nd, "nu": NU, "nxa": NXA, "nyt": NYT, "N": c.N, "ts": repr(c.aug.ts), "ts_literal": lit(c.aug.ts),
        "nz": c.nz, "nc": c.nc, "nc_hard": int(np.sum(~c.soft)), "nb": len(blocks),
        "nzb_max": max(b.nz for b in blocks), "ncb_max": ncb_max, "nwb": max(caps),
        "nw_total": nw_total, "lw_total": lw_total,
        "nstr_max": max(len(b.streams) for b in blocks), "tables": tabs,
        "max_iter": max_iter, "max_work": int(max_work), "max_adds": MPC_MAX_ADDS, "blocks": bctx, "xi_hover": c.xi_hover,
        "cy_x": [f"{r} + {lit(v)}" if v != 0.0 else r for r, v in zip(sparse_products(c.aug.Cy, "xi", lit), c.aug.cy)],
        "aa_x": sparse_products(c.aug.Aa, "xi", lit), "ba_du": sparse_products(c.aug.Ba, "du", lit),
        "ed_d": [(i, r) for i, r in enumerate(sparse_products(c.Ed, "dist", lit)) if np.any(c.Ed[i] != 0.0)],
        "target": [_target_row(c, k, lit) for k in range(NU)],
        "blocks_d": ", ".join(f"{('theta', 'phi', 'F')[b.channels[0]]}: d[{b.dsrc}]" for b in blocks if b.dsrc >= 0),
        "nv": NV, "hover_nz": [int(i) for i in np.flatnonzero(c.xi_hover)], "u_lo": c.lo[:NU], "u_hi": c.hi[:NU],
        "u_lo_tol": c.lo[:NU] - MPC_GUARD_TOL[precision] * (1.0 + np.abs(c.lo[:NU])),
        "u_hi_tol": c.hi[:NU] + MPC_GUARD_TOL[precision] * (1.0 + np.abs(c.hi[:NU])),
        "guard_tol": repr(MPC_GUARD_TOL[precision]), "input_max_literal": lit(MPC_INPUT_MAX),
        "primal_tol": repr(tol), "pivot_tol": lit(MPC_PIVOT_TOL[precision]),
    }


def memory(c: Condensed, blocks: list[Block], nw_cap, precision: str) -> dict:
    """Static memory in bytes, laid out as the C compiler does (checked against sizeof):
    const_bytes counts the tables (not the NB-entry descriptor of pointers to them)."""
    r = 8 if precision == "double" else 4
    NB = len(blocks)
    ncb = max(b.nc for b in blocks)
    caps = block_capacities(blocks, nw_cap)
    _, _, nw_total, lw_total = _pool(caps)
    nw = max(caps)
    nstr = max(len(b.streams) for b in blocks)

    def align(n, a):
        return (n + a - 1) // a * a

    tabs, _ = tables(c, blocks, precision)
    const = sum(r * len(t["values"]) for t in tabs)
    const += r * (NXA + 4 * NU + 4) + int(np.count_nonzero(c.xi_hover))   # XI_HOVER, U_LO, U_HI, U_LO_TOL, U_HI_TOL, scalars, HOVER_NZ
    # Lw, Dw (real), nw (int per block), widx (unsigned short), wup (unsigned char), pooled
    mem = align(r * (lw_total + nw_total) + 4 * NB + 2 * nw_total + nw_total, max(r, 4))
    work = align(r * (NXA + c.nd + c.nz + c.nc + ncb + c.N * nstr + nw_total + 2 * nw) + 2 * ncb, r)
    out = align(r * (NU + (c.N + 1) * NXA) + 4 * 4, r)   # + status, iterations, work, n_active
    return {"const_bytes": const, "memory_bytes": mem, "workspace_bytes": work, "output_bytes": out,
            "total_bytes": const + mem + work + out}
