"""Independent numpy implementation of the filter, written from the equations in the manifest
(not from the C): forward-Euler predict, innovation gate per group with its timeout, block update,
Joseph form."""
from __future__ import annotations

import numpy as np


class NumpyKF:
    def __init__(self, man: dict):
        self.A = np.array(man["A"])
        self.B = np.array(man["B"])
        self.xh = np.array(man["x_hover"])
        self.uh = np.array(man["u_hover"])
        est = man["config"]["estimator"]
        self.Q = np.array(est["Q"])
        self.R = np.array(est["R"])
        self.P0 = np.array(est["P0"])
        self.qdt = est["q_nominal_dt"]
        names = man["state_names"]
        self.meas_idx = np.array([names.index(n) for n in man["measurement_names"]])
        # position rows form group 1, attitude rows group 2
        self.groups = np.array([1 if n in ("x", "y", "z") else 2 for n in man["measurement_names"]])
        self.gate = {1: est["gate_position"], 2: est["gate_attitude"]}
        self.gate_timeout = est["gate_timeout"]
        self.gated_for = {1: 0.0, 2: 0.0}      # [s] since each group was first gated and not used
        self.n_used, self.n_gated, self.n_forced = [0, 0], [0, 0], [0, 0]
        self.x = self.xh.copy()
        self.P = self.P0.copy()

    def step(self, dt, u, y, mask):
        n = self.A.shape[0]
        Ad = np.eye(n) + dt * self.A
        x = self.x + dt * (self.A @ (self.x - self.xh) + self.B @ (np.asarray(u) - self.uh))
        P = Ad @ self.P @ Ad.T + self.Q * (dt / self.qdt)
        y = np.asarray(y, dtype=float)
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
        if rows.size:
            H = np.zeros((rows.size, n))
            H[np.arange(rows.size), self.meas_idx[rows]] = 1.0
            Rh = self.R[np.ix_(rows, rows)]
            S = H @ P @ H.T + Rh
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (np.asarray(y)[rows] - H @ x)
            IKH = np.eye(n) - K @ H
            P = IKH @ P @ IKH.T + K @ Rh @ K.T
            P = 0.5 * (P + P.T)
        self.x, self.P = x, P


def random_sequence(man: dict, steps: int, seed: int, dt_range=(0.002, 0.05), scale: float = 1.0):
    """Inputs for a long filter run: varying dt, commands near hover, measurements of a slowly
    moving truth with noise, and about 20 % of steps with a group dropped (all four masks occur).
    At scale 1 the truth (0.05 per step) moves far faster than the default Q admits, so the gate
    drops and, after its timeout, forces groups often; scale ~ sqrt(R / 10) makes it gate-free."""
    rng = np.random.default_rng(seed)
    uh = np.array(man["u_hover"])
    dts = rng.uniform(*dt_range, steps)
    us = uh + rng.normal(0.0, 1.0, (steps, 3)) * np.array([0.1, 0.1, 2.0]) * scale
    truth = np.cumsum(rng.normal(0.0, 0.05 * scale, (steps, 5)), axis=0)
    ys = truth + rng.normal(0.0, 0.02 * scale, (steps, 5))
    masks = rng.choice([3, 3, 3, 3, 3, 3, 3, 1, 2, 0], steps)
    return dts, us, ys, masks
