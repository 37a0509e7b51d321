"""References that `verify --gen DIR` needs beyond the component references: the filter of either
estimator design (estimator.disturbance "none": the 13-state NumpyKF of kf.py; "split": the same
textbook filter on z = [x; d], d a constant force on the vehicle [N]), built from the
configuration and the model alone (CasADi Jacobians of f and f_dist at hover, the split map of
disturbance.py, the exact hold by scipy's expm / Van Loan), never from a generated table."""
from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg

from ..generator.config import Config
from ..generator.model import derive_from_config
from .disturbance import split_map
from .kf import STATE, NumpyKF, exact_hold, hover, jacobians

#: exact holds kept per filter (a flight's loop interval repeats; random intervals do not)
HOLD_CACHE = 64


def force_input(cfg: Config) -> np.ndarray:
    """G (13 x 3): how a constant force d on the vehicle [N] enters dx/dt at hover: CasADi's
    df_dist/dw at hover times the split of the force between the UAV and the payload."""
    model = derive_from_config(cfg)
    x, u, w = ca.SX.sym("x", len(STATE)), ca.SX.sym("u", 3), ca.SX.sym("w", 6)
    jw = ca.Function("verify_jw", [x, u, w], [ca.jacobian(model.f_dist(x, u, w), w)])
    xh, uh = hover(cfg)
    Bw = np.array(jw(xh, uh, np.zeros(6)), dtype=float)
    return Bw @ split_map(cfg)


class ReferenceFilter(NumpyKF):
    """The reference filter of cfg's design: NumpyKF for "none"; for "split" the state is
    [x (13); d (3)] with A_z = [[A, G], [0, 0]], B_z = [B; 0], Qc_z = blkdiag(Q / q_nominal_dt,
    disturbance_q I3), P0_z = blkdiag(P0, disturbance_p0 I3) and the same measurement rows."""

    def __init__(self, cfg: Config):
        super().__init__(cfg)
        e = cfg.estimator
        self.disturbance = getattr(e, "disturbance", "none")
        if self.disturbance == "split":
            A, B = jacobians(cfg)
            self.A = np.block([[A, force_input(cfg)], [np.zeros((3, 16))]])
            self.B = np.vstack([B, np.zeros((3, 3))])
            self.xh = np.concatenate([self.xh, np.zeros(3)])
            self.Qc = scipy.linalg.block_diag(np.array(e.Q) / e.q_nominal_dt, e.disturbance_q * np.eye(3))
            self.P0 = scipy.linalg.block_diag(np.array(e.P0), e.disturbance_p0 * np.eye(3))
            self.x, self.P = self.xh.copy(), self.P0.copy()
        elif self.disturbance != "none":
            raise ValueError(f"estimator.disturbance: no reference for {self.disturbance!r}")
        self._holds: dict[float, tuple] = {}

    def predict(self, dt: float, u) -> tuple[np.ndarray, np.ndarray]:
        """NumpyKF.predict with the exact hold of each interval computed once (the same matrix
        exponentials; a flight repeats its loop interval thousands of times)."""
        hold = self._holds.get(float(dt))
        if hold is None:
            if len(self._holds) >= HOLD_CACHE:
                self._holds.clear()
            hold = self._holds[float(dt)] = exact_hold(self.A, self.B, self.Qc, float(dt))
        D, Bd, Qd = hold
        x = self.x + (D @ (self.x - self.xh) + Bd @ (np.asarray(u, dtype=float) - self.uh))
        Ad = np.eye(len(self.x)) + D
        return x, Ad @ self.P @ Ad.T + Qd

    def reset(self, x=None, P=None):
        self.x = self.xh.copy() if x is None else np.asarray(x, dtype=float).copy()
        self.P = self.P0.copy() if P is None else np.asarray(P, dtype=float).copy()
        self.gated_for = {1: 0.0, 2: 0.0}
        self.n_used, self.n_gated, self.n_forced = [0, 0], [0, 0], [0, 0]
        self.n_split = 0
