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
(+ 1/rho on the diagonal of soft constraints).  G, H^-1 and the maps from (xi_0, r) to
z_unc = -H^-1 f are constant and emitted as tables, one set per independent block of the QP
(split_blocks: at hover the three command channels and their rows decouple exactly).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import discrete
from . import model as mdl
from .blocks import components
from .config import Config
from .constants import (MPC_GUARD_TOL, MPC_INPUT_MAX, MPC_MAX_ADDS, MPC_PIVOT_TOL,
                        MPC_PRIMAL_TOL)
from .names import VEL_IDX
from .literals import literal

PREFIX = "sp_mpc"
TEMPLATES = (("sp_mpc.h.j2", "sp_mpc.h"), ("sp_mpc_tables.h.j2", "sp_mpc_tables.h"))
VERBATIM = ("sp_mpc.c", "sp_linalg.h")   # plain C, copied as they are

NXA, NU, NYT = discrete.NXA, mdl.NU, discrete.NYT
RCOLS_PAD = 4   # the C's zu product runs four reference columns per pass (checked there by #error)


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

    @property
    def nz(self) -> int:
        return self.H.shape[0]

    @property
    def nc(self) -> int:
        return self.A.shape[0]

    def xi0(self, x, u_last) -> np.ndarray:
        return np.concatenate([np.asarray(x, float), np.asarray(u_last, float)]) - self.xi_hover

    def linear_term(self, x, u_last, ref) -> np.ndarray:
        """f for state x (13), last command (3) and reference ref (N x 6)."""
        return self.F_xi @ self.xi0(x, u_last) + self.F_r @ np.asarray(ref, float).ravel() + self.f_0

    def constraint_offset(self, x, u_last) -> np.ndarray:
        """c with v = A z + c."""
        return self.A_xi @ self.xi0(x, u_last) + self.a_0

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
        traj = np.vstack([xi0, (self.Phi @ xi0 + self.Gamma @ z).reshape(self.N, NXA)])
        return traj + self.xi_hover


def condense(aug: discrete.Augmented, N: int, W, R, rho: float, v_max: float,
             u_lo, u_hi, xi_hover) -> Condensed:
    Aa, Ba, Cy, cy = aug.Aa, aug.Ba, aug.Cy, aug.cy
    nz = NU * N
    Phi = np.zeros((NXA * N, NXA))
    Gamma = np.zeros((NXA * N, nz))
    P = np.eye(NXA)
    powers = [np.eye(NXA)]
    for n in range(1, N + 1):
        P = Aa @ P
        powers.append(P)
        Phi[NXA * (n - 1):NXA * n] = P
    for n in range(1, N + 1):           # xi_n = sum_{m<n} Aa^{n-1-m} Ba du_m
        for m in range(n):
            Gamma[NXA * (n - 1):NXA * n, NU * m:NU * (m + 1)] = powers[n - 1 - m] @ Ba
    Cbar = np.kron(np.eye(N), Cy)
    Wbar = np.kron(np.eye(N), np.diag(W))
    Rbar = np.kron(np.eye(N), np.diag(R))
    off = np.tile(Cy @ xi_hover + cy, N)           # output of the hover point
    CG = Cbar @ Gamma
    H = CG.T @ Wbar @ CG + Rbar
    H = 0.5 * (H + H.T)
    F_xi = CG.T @ Wbar @ Cbar @ Phi
    F_r = -CG.T @ Wbar
    f_0 = CG.T @ Wbar @ off

    # constraints: hard on u_n (n = 1..N), soft on velocities of xi_n (n = 1..N)
    S = np.kron(np.tril(np.ones((N, N))), np.eye(NU))        # u_n - u_last = sum_{m<n} du_m
    A_h_xi = np.tile(np.hstack([np.zeros((NU, mdl.NX)), np.eye(NU)]), (N, 1))
    a_h_0 = np.tile(xi_hover[mdl.NX:], N)
    sel = np.zeros((len(VEL_IDX), NXA))
    sel[np.arange(len(VEL_IDX)), list(VEL_IDX)] = 1.0
    Sel = np.kron(np.eye(N), sel)
    A_v = Sel @ Gamma
    A_v_xi = Sel @ Phi
    a_v_0 = np.tile(xi_hover[list(VEL_IDX)], N)
    A = np.vstack([S, A_v])
    A_xi = np.vstack([A_h_xi, A_v_xi])
    a_0 = np.concatenate([a_h_0, a_v_0])
    lo = np.concatenate([np.tile(u_lo, N), np.full(len(VEL_IDX) * N, -v_max)])
    hi = np.concatenate([np.tile(u_hi, N), np.full(len(VEL_IDX) * N, v_max)])
    soft = np.concatenate([np.zeros(NU * N, bool), np.ones(len(VEL_IDX) * N, bool)])
    return Condensed(N, Phi, Gamma, H, F_xi, F_r, f_0, A, A_xi, a_0, lo, hi, soft, float(rho),
                     np.asarray(xi_hover, float), aug)


def build(cfg: Config, aug: discrete.Augmented, model: mdl.PayloadModel) -> Condensed:
    m = cfg.mpc
    F0 = cfg.hover_thrust
    u_lo = np.array([-m.tilt_bound, -m.tilt_bound, m.thrust_bounds[0] * F0])
    u_hi = np.array([m.tilt_bound, m.tilt_bound, m.thrust_bounds[1] * F0])
    xi_h = np.concatenate([model.x_hover, model.u_hover])
    return condense(aug, m.horizon, m.output_weights, m.input_rate_weights, m.slack_weight,
                    m.velocity_bound, u_lo, u_hi, xi_h)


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
    """One independent sub-QP: its variables and rows (global indices, ascending) and tables."""
    channels: tuple
    vars: np.ndarray
    cons: np.ndarray
    Hinv: np.ndarray
    Z_xi: np.ndarray
    Z_r: np.ndarray
    z_0: np.ndarray
    r_cols: np.ndarray
    G: np.ndarray
    inv_norm: np.ndarray

    @property
    def nz(self) -> int:
        return self.vars.size

    @property
    def nc(self) -> int:
        return self.cons.size


def split_blocks(c: Condensed) -> list[Block]:
    """Group the command channels that H or a constraint row couples (exact zeros elsewhere:
    at hover the x, y and z axes decouple), and build each group's tables."""
    chan = np.arange(c.nz) % NU
    edges = []
    for a in range(NU):
        for b in range(a + 1, NU):
            if np.any(c.H[np.ix_(chan == a, chan == b)] != 0.0):
                edges.append((a, b))
    for i in range(c.nc):
        ks = sorted(set(chan[np.flatnonzero(c.A[i])]))
        edges += [(ks[0], k) for k in ks[1:]]
    blocks = []
    for chans in components(NU, edges):
        vars_ = np.flatnonzero(np.isin(chan, chans))
        rows = [i for i in range(c.nc) if np.isin(chan[np.flatnonzero(c.A[i])], chans).all()]
        cons = np.array(rows, dtype=int)
        Hb = c.H[np.ix_(vars_, vars_)]
        L = np.linalg.cholesky(Hb)
        Hinv = scipy.linalg.cho_solve((L, True), np.eye(vars_.size))
        Hinv = 0.5 * (Hinv + Hinv.T)
        Fr = c.F_r[vars_]
        used = np.flatnonzero(np.any(Fr != 0.0, axis=0))
        pad = (-used.size) % RCOLS_PAD  # the zu product runs RCOLS_PAD columns per pass
        Z_r = np.hstack([-Hinv @ Fr[:, used], np.zeros((vars_.size, pad))])
        r_cols = np.concatenate([used, np.zeros(pad, dtype=int)])
        Ab = c.A[np.ix_(cons, vars_)]
        G = Ab @ Hinv @ Ab.T
        G = 0.5 * (G + G.T)
        inv_norm = 1.0 / np.sqrt(np.diag(G).copy())
        G[np.diag_indices_from(G)] += np.where(c.soft[cons], 1.0 / c.rho, 0.0)
        blocks.append(Block(tuple(chans), vars_, cons, Hinv, -Hinv @ c.F_xi[vars_], Z_r,
                            -Hinv @ c.f_0[vars_], r_cols, G, inv_norm))
    # every row and variable belongs to exactly one block, and nothing couples two blocks
    assert sorted(np.concatenate([b.cons for b in blocks])) == list(range(c.nc))
    return blocks


def context(c: Condensed, blocks: list[Block], max_iter: int, nw_cap: int, precision: str, max_work: int) -> dict:
    lit = lambda v: literal(v, precision)  # noqa: E731
    tol = MPC_PRIMAL_TOL[precision]
    bctx = []
    for b in blocks:
        hi, lo = c.hi[b.cons], c.lo[b.cons]
        bctx.append({"channels": ", ".join(("theta", "phi", "F")[k] for k in b.channels),
                     "nz": b.nz, "nc": b.nc, "nrw": b.r_cols.size, "Hinv": b.Hinv, "Z_xi": b.Z_xi,
                     "Z_r": b.Z_r, "z_0": b.z_0, "r_cols": b.r_cols, "G": b.G, "inv_norm": b.inv_norm,
                     "hi": hi, "lo": lo, "hi_tol": hi + tol * (1.0 + np.abs(hi)),
                     "lo_tol": lo - tol * (1.0 + np.abs(lo)), "vars": b.vars, "cons": b.cons})
    ncb_max = max(b.nc for b in blocks)
    return {
        "prefix": PREFIX, "PREFIX": PREFIX.upper(),
        "nx": mdl.NX, "nu": NU, "nxa": NXA, "nyt": NYT, "N": c.N, "ts": repr(c.aug.ts), "ts_literal": lit(c.aug.ts),
        "nz": c.nz, "nc": c.nc, "nc_hard": int(np.sum(~c.soft)), "nb": len(blocks),
        "nzb_max": max(b.nz for b in blocks), "ncb_max": ncb_max, "nwb": min(nw_cap, ncb_max),
        "max_iter": max_iter, "max_work": int(max_work), "max_adds": MPC_MAX_ADDS, "blocks": bctx, "xi_hover": c.xi_hover,
        "cy_x": [f"{r} + {lit(v)}" if v != 0.0 else r for r, v in zip(sparse_products(c.aug.Cy, "xi", lit), c.aug.cy)],
        "aa_x": sparse_products(c.aug.Aa, "xi", lit), "ba_du": sparse_products(c.aug.Ba, "du", lit),
        "aat_mu": sparse_products(c.aug.Aa.T, "mu", lit), "bat_mu": sparse_products(c.aug.Ba.T, "mu", lit),
        "vel_idx": list(VEL_IDX), "nv": len(VEL_IDX), "hover_nz": [int(i) for i in np.flatnonzero(c.xi_hover)], "rcols_pad": RCOLS_PAD, "u_lo": c.lo[:NU], "u_hi": c.hi[:NU],
        "u_lo_tol": c.lo[:NU] - MPC_GUARD_TOL[precision] * (1.0 + np.abs(c.lo[:NU])),
        "u_hi_tol": c.hi[:NU] + MPC_GUARD_TOL[precision] * (1.0 + np.abs(c.hi[:NU])),
        "guard_tol": repr(MPC_GUARD_TOL[precision]), "input_max_literal": lit(MPC_INPUT_MAX),
        "primal_tol": repr(tol), "pivot_tol": lit(MPC_PIVOT_TOL[precision]),
    }


def memory(c: Condensed, blocks: list[Block], nw_cap: int, precision: str) -> dict:
    """Static memory in bytes, laid out as the C compiler does (checked against sizeof):
    const_bytes counts the tables (not the NB-entry descriptor of pointers to them)."""
    r = 8 if precision == "double" else 4
    NB = len(blocks)
    nzb = max(b.nz for b in blocks)
    ncb = max(b.nc for b in blocks)
    nw = min(nw_cap, ncb)

    def align(n, a):
        return (n + a - 1) // a * a

    const = 0
    for b in blocks:
        const += r * (b.nz * b.nz + NXA * b.nz + b.r_cols.size * b.nz + b.nz + b.nc * b.nc + 5 * b.nc)
        const += 2 * (b.r_cols.size + b.nz + b.nc)
    const += r * (NXA + 4 * NU + 4) + len(VEL_IDX) + int(np.count_nonzero(c.xi_hover))   # XI_HOVER, U_LO, U_HI, U_LO_TOL, U_HI_TOL, scalars, VEL_IDX, HOVER_NZ
    block_mem = align(4 + 2 * nw + nw, r) + r * (nw * (nw - 1) // 2 + 1 + nw)
    mem = NB * block_mem
    work = align(r * (NXA + 3 * c.nz + c.nc + nzb + 2 * ncb + NB * nw + 2 * nw + NXA) + 2 * ncb, r)
    out = align(r * (NU + (c.N + 1) * NXA) + 4 * 4, r)   # + status, iterations, work, n_active
    return {"const_bytes": const, "memory_bytes": mem, "workspace_bytes": work, "output_bytes": out,
            "total_bytes": const + mem + work + out}
