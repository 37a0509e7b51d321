"""Independent numpy implementation of the filter, built from the configuration and the model,
never from the generator's tables: its own CasADi Jacobians of the model's f at the hover point
computed here from the masses, the exact zero-order hold per step by scipy's expm (Van Loan
for the process noise), the innovation gate per group with its timeout, block update, Joseph
form.  A loop interval longer than estimator.dt_max is one exact hold over the whole interval
(what the C's sub-steps compose to); one longer than estimator.max_gap is rejected.

The mismatch guard (Guard): the statistic as sp_kf.h states it, from the configuration's
estimator.guard_* and this filter's own innovations (NIS = e' S^-1 e of the rows it used)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg

from ..generator import config as config_mod
from ..generator.config import Config
from ..generator.model import derive_from_config

# the filter's interface (sp_kf.h): state and measurement order, the two groups and their bits
STATE = ("x", "y", "z", "theta_l", "phi_l", "vx", "vy", "vz", "dtheta_l", "dphi_l", "theta", "phi", "F")
MEASURED = ("x", "y", "z", "theta", "phi")
GROUP_OF = {"x": 1, "y": 1, "z": 1, "theta": 2, "phi": 2}   # SP_KF_MEAS_POSITION = 1, _ATTITUDE = 2


def _config(source) -> Config:
    """A Config from a Config or a manifest (its "config" entry: the configuration's values)."""
    if isinstance(source, Config):
        return source
    return config_mod.from_dict(source["config"])


def hover(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Hover with the payload at rest: every state 0 but the thrust F = (m_u + m_l + m_c) g (the
    cable's mass m_c too: the thrust carries the whole vehicle), held by
    the command F_cmd = F / K_F (the flight controller's lag has unit gain K_F on F)."""
    m = cfg.model
    F0 = (m.uav_mass + m.payload_mass + m.cable_mass) * m.gravity
    x = np.zeros(len(STATE))
    x[STATE.index("F")] = F0
    return x, np.array([0.0, 0.0, F0 / cfg.fcu.gain[2]])


def jacobians(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """A = df/dx, B = df/du of the model's f at hover, by CasADi's automatic differentiation."""
    f = derive_from_config(cfg).f
    x, u = ca.SX.sym("x", len(STATE)), ca.SX.sym("u", 3)
    jac = ca.Function("ref_jacobians", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    xh, uh = hover(cfg)
    A, B = jac(xh, uh)
    return np.array(A, dtype=float), np.array(B, dtype=float)


def exact_hold(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, h: float):
    """(D, Bd, Qd) of the exact zero-order hold over h: D = expm(A h) - I, computed as A Phi1
    with Phi1 = int_0^h expm(A s) ds from expm([[A, I, B], [0, 0, 0]] h) (accurate relative to
    its size for tiny h), Bd = Phi1 B, and Qd = int_0^h expm(A s) Qc expm(A s)' ds by Van Loan,
    expm([[-A, Qc], [0, A']] h) = [[., F12], [0, F22]], Qd = F22' F12."""
    n, m = B.shape
    M = np.zeros((2 * n + m, 2 * n + m))
    M[:n, :n] = A
    M[:n, n:2 * n] = np.eye(n)
    M[:n, 2 * n:] = B
    E = scipy.linalg.expm(M * h)
    phi1, Bd = E[:n, n:2 * n], E[:n, 2 * n:]
    V = np.zeros((2 * n, 2 * n))
    V[:n, :n] = -A
    V[:n, n:] = Qc
    V[n:, n:] = A.T
    F = scipy.linalg.expm(V * h)
    Qd = F[n:, n:].T @ F[:n, n:]
    return A @ phi1, Bd, 0.5 * (Qd + Qd.T)


#: an update's NIS enters the guard's window at most this much per row (sp_kf.h states it)
GUARD_NIS_CAP = 100.0


class Guard:
    """The mismatch guard of sp_kf.h, from the configuration: W_nis <- a W_nis + min(NIS, cap m),
    W_dof <- a W_dof + m on an update of m rows (a = 1 - 1/guard_window); NIS evidence when
    W_dof >= guard_window x (the smallest group's rows) and W_nis > guard_nis_bound W_dof; mass
    evidence (with a d_z state) when (|d_z| - tol m_l g)^2 > chi2 P_dz with |d_z| beyond the band;
    declared after guard_persistence [s] of evidence in a row, cleared after as long without.
    `decay` and `with_r` make the wrong variants the tests show it catches."""

    def __init__(self, cfg: Config, decay: float | None = None):
        e, m = cfg.estimator, cfg.model
        self.a = 1.0 - 1.0 / e.guard_window if decay is None else decay
        sizes = {}
        for g in GROUP_OF.values():
            sizes[g] = sizes.get(g, 0) + 1
        self.dof_min = e.guard_window * min(sizes.values())
        self.bound, self.persist = e.guard_nis_bound, e.guard_persistence
        self.band = e.guard_mass_tolerance * m.payload_mass * m.gravity
        self.chi2 = e.guard_mass_chi2
        self.scale = -1.0 / (m.gravity * m.payload_mass)
        self.nis = self.dof = self.on = self.off = 0.0
        self.evidence, self.mismatch, self.fired = 0, False, 0

    def step(self, dt: float, nis: float, m: int, x: np.ndarray, P: np.ndarray):
        if m > 0:
            self.nis = self.a * self.nis + min(nis, GUARD_NIS_CAP * m)
            self.dof = self.a * self.dof + m
        ev = 1 if (self.dof >= self.dof_min and self.nis > self.bound * self.dof) else 0
        if len(x) > len(STATE):                      # d_x d_y d_z follow the model's states
            iz = len(STATE) + 2
            excess = abs(x[iz]) - self.band
            if excess > 0.0 and excess * excess > self.chi2 * P[iz, iz]:
                ev |= 2
        self.evidence = ev
        if ev:
            self.off, self.on = 0.0, min(self.on + dt, self.persist)
            if not self.mismatch and self.on >= self.persist:
                self.mismatch, self.fired = True, self.fired + 1
        else:
            self.on, self.off = 0.0, min(self.off + dt, self.persist)
            if self.mismatch and self.off >= self.persist:
                self.mismatch = False

    @property
    def ratio(self) -> float:
        return self.nis / self.dof if self.dof > 0.0 else 0.0

    def mass_error(self, x: np.ndarray) -> float:
        return self.scale * float(x[len(STATE) + 2]) if len(x) > len(STATE) else 0.0


class NumpyKF:
    """The filter in numpy (double).  step() returns "OK" or "ERR_DT" (then nothing changed)."""

    def __init__(self, source):
        cfg = _config(source)
        est = cfg.estimator
        self.cfg = cfg
        self.A, self.B = jacobians(cfg)
        self.xh, self.uh = hover(cfg)
        self.Q = np.array(est.Q)
        self.Qc = self.Q / est.q_nominal_dt
        self.R = np.array(est.R)
        self.P0 = np.array(est.P0)
        self.dt_max, self.max_gap = est.dt_max, est.max_gap
        self.meas_idx = np.array([STATE.index(n) for n in MEASURED])
        self.groups = np.array([GROUP_OF[n] for n in MEASURED])
        self.gate = {1: est.gate_position, 2: est.gate_attitude}
        self.gate_timeout = est.gate_timeout
        self.gated_for = {1: 0.0, 2: 0.0}      # [s] since each group was first gated and not used
        self.n_used, self.n_gated, self.n_forced = [0, 0], [0, 0], [0, 0]
        self.n_split = 0                        # steps longer than dt_max
        self.x = self.xh.copy()
        self.P = self.P0.copy()
        self.guard = Guard(cfg)
        self.guard_with_r = True                # False: the wrong variant with S = H P- H^T (no R)
        self.nis = 0.0                          # the last update's NIS (0 without rows)

    def predict(self, dt: float, u) -> tuple[np.ndarray, np.ndarray]:
        """x- and P- over dt (one exact hold), without changing the filter."""
        D, Bd, Qd = exact_hold(self.A, self.B, self.Qc, dt)
        x = self.x + (D @ (self.x - self.xh) + Bd @ (np.asarray(u, dtype=float) - self.uh))
        Ad = np.eye(len(self.x)) + D
        return x, Ad @ self.P @ Ad.T + Qd

    def step(self, dt, u, y, mask) -> str:
        if not (np.isfinite(dt) and 0.0 < dt <= self.max_gap):
            return "ERR_DT"
        n = self.A.shape[0]
        x, P = self.predict(dt, u)
        y = np.asarray(y, dtype=float) if y is not None else np.zeros(len(MEASURED))
        keep = []
        for g in (1, 2):
            gr = np.flatnonzero((self.groups == g) & (mask & g != 0))
            if gr.size == 0:
                if self.gated_for[g] > 0.0:          # the time since first gated runs on
                    self.gated_for[g] = min(self.gated_for[g] + dt, self.gate_timeout)
                continue
            e = y[gr] - x[self.meas_idx[gr]]
            Sg = P[np.ix_(self.meas_idx[gr], self.meas_idx[gr])] + self.R[np.ix_(gr, gr)]
            inside = float(e @ np.linalg.solve(Sg, e)) <= self.gate[g]
            if inside or self.gated_for[g] >= self.gate_timeout:
                keep.extend(gr.tolist())
                self.n_used[g - 1] += 1
                if inside:
                    self.gated_for[g] = 0.0
                else:
                    self.n_forced[g - 1] += 1
            else:
                self.n_gated[g - 1] += 1
                self.gated_for[g] = min(self.gated_for[g] + dt, self.gate_timeout)
        rows = np.array(sorted(keep), dtype=int)
        self.nis = 0.0
        if rows.size:
            H = np.zeros((rows.size, n))
            H[np.arange(rows.size), self.meas_idx[rows]] = 1.0
            Rh = self.R[np.ix_(rows, rows)]
            S = H @ P @ H.T + Rh
            e = y[rows] - H @ x
            self.nis = float(e @ np.linalg.solve(S if self.guard_with_r else H @ P @ H.T, e))
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (y[rows] - H @ x)
            IKH = np.eye(n) - K @ H
            P = IKH @ P @ IKH.T + K @ Rh @ K.T
        self.x, self.P = x, 0.5 * (P + P.T)
        if dt > self.dt_max:
            self.n_split += 1
        self.n_rows = int(rows.size)             # the rows the update used (the guard's degrees of freedom)
        self.guard.step(dt, self.nis, self.n_rows, self.x, self.P)
        return "OK"


def random_sequence(source, steps: int, seed: int, dt_range=(0.002, 0.05), scale: float = 1.0,
                    gap_fraction: float = 0.0):
    """Inputs for a long filter run: varying dt, commands near hover, measurements of a slowly
    moving truth with noise, and about 20 % of steps with a group dropped (all four masks occur).
    At scale 1 the truth (0.05 per step) moves far faster than the default Q admits, so the gate
    drops and, after its timeout, forces groups often; scale ~ sqrt(R / 10) makes it gate-free.
    gap_fraction of the steps get a loop gap instead, dt uniform in (dt_max, max_gap]."""
    cfg = _config(source)
    rng = np.random.default_rng(seed)
    _, uh = hover(cfg)
    dts = rng.uniform(*dt_range, steps)
    us = uh + rng.normal(0.0, 1.0, (steps, 3)) * np.array([0.1, 0.1, 2.0]) * scale
    truth = np.cumsum(rng.normal(0.0, 0.05 * scale, (steps, 5)), axis=0)
    ys = truth + rng.normal(0.0, 0.02 * scale, (steps, 5))
    masks = rng.choice([3, 3, 3, 3, 3, 3, 3, 1, 2, 0], steps)
    if gap_fraction > 0.0:
        gaps = rng.random(steps) < gap_fraction
        e = cfg.estimator
        dts[gaps] = rng.uniform(e.dt_max, e.max_gap, int(gaps.sum()))
    return dts, us, ys, masks
