"""Discretization: the exact zero-order hold, and the augmented incremental model and tracked
output shared by the MPC and the planner.

Augmented state xi = [x; u] (16) in deviation from hover, input du (3):

    xi_{n+1} = [[Ad, Bd], [0, I]] xi_n + [[Bd], [I]] du_n

with (Ad, Bd) the exact zero-order-hold discretization at the sampling time.  Tracked output
(6), affine in the absolute augmented state:

    y~ = [s_uav + l (-theta_l, phi_l, -1) ; u] = Cy [x; u] + cy,   cy = [0, 0, -l, 0, 0, 0]

(the linearized payload position, then the command).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import model as mdl
from .blocks import hold_patterns
from .numerics import expm, solve

NXA = mdl.NX + mdl.NU
NYT = 6
OUTPUT_NAMES = ("x_l", "y_l", "z_l", "theta_cmd", "phi_cmd", "F_cmd")
# names of the augmented state, and where the last command sits in it
STATE_NAMES = tuple(mdl.STATE_NAMES) + tuple(f"{n}_last" for n in mdl.INPUT_NAMES)
CMD_IDX = tuple(range(mdl.NX, NXA))


@dataclass(frozen=True)
class Augmented:
    Ad: np.ndarray   # 13 x 13
    Bd: np.ndarray   # 13 x 3
    Aa: np.ndarray   # 16 x 16
    Ba: np.ndarray   # 16 x 3
    Cy: np.ndarray   # 6 x 16
    cy: np.ndarray   # 6
    ts: float


def output_map(cable_length: float) -> tuple[np.ndarray, np.ndarray]:
    Cy = np.zeros((NYT, NXA))
    Cy[0:3, 0:3] = np.eye(3)
    Cy[0, 3] = -cable_length   # x_l = x - l theta_l
    Cy[1, 4] = cable_length    # y_l = y + l phi_l
    Cy[3:6, mdl.NX:NXA] = np.eye(mdl.NU)
    cy = np.array([0.0, 0.0, -cable_length, 0.0, 0.0, 0.0])
    return Cy, cy


def zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: expm([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]]."""
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    e = expm(blk * ts)
    Ad, Bd = e[:n, :n].copy(), e[:n, n:].copy()
    # the model's structure, exactly: no path in A's graph from state j (input k) to state i, a zero
    # (so a state that no state depends on, a zero column of A such as a position, keeps a unit
    # column once its diagonal is the exact 1 of exp(0))
    pa, pb = hold_patterns(A, B)
    Ad[~pa] = 0.0
    Bd[~pb] = 0.0
    for j in np.flatnonzero(~np.any(A != 0.0, axis=0)):
        Ad[j, j] = 1.0
    return Ad, Bd



def augmented(A: np.ndarray, B: np.ndarray, ts: float, cable_length: float) -> Augmented:
    """The augmented model [x; u] / du of the exact ZOH at ts, and the tracked-output map."""
    Ad, Bd = zoh(A, B, ts)
    nx, nu = B.shape
    Aa = np.zeros((nx + nu, nx + nu))
    Aa[:nx, :nx] = Ad
    Aa[:nx, nx:] = Bd
    Aa[nx:, nx:] = np.eye(nu)
    Ba = np.vstack([Bd, np.eye(nu)])
    Cy, cy = output_map(cable_length)
    return Augmented(Ad, Bd, Aa, Ba, Cy, cy, ts)


def disturbance(model: mdl.PayloadModel, G: np.ndarray, Cp: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant disturbance d (G: how it enters dx/dt, 13 x nd) as the MPC and the planner both
    predict it, exactly as computed (their round-off clean-ups are their own):
    E (16 x nd) = [int_0^ts expm(A s) ds G; 0], its hold over one sampling step of the augmented
    model; XS (16 x nd), the steady state [x_s; u_s] under d with the linearized payload position
    Cp x held (deviation from hover): [[A, B], [Cp, 0]] [x_s; u_s] = [-G d; 0]."""
    A, B = mdl.linearize(model)
    nd, nu, npos = G.shape[1], B.shape[1], Cp.shape[0]
    _, Gd = zoh(A, G, ts)
    E = np.vstack([Gd, np.zeros((nu, nd))])
    M = np.block([[A, B], [Cp, np.zeros((npos, nu))]])
    XS = solve(M, np.vstack([-G, np.zeros((npos, nd))]))
    return E, XS
