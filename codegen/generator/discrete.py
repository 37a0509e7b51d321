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
import scipy.linalg

from . import model as mdl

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
    e = scipy.linalg.expm(blk * ts)
    return e[:n, :n].copy(), e[:n, n:].copy()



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

