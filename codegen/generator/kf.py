"""Kalman filter component: the data its templates need, and its static memory."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import model as mdl
from .config import Config
from .literals import literal
from .names import MEAS_GROUP_BITS, MEAS_GROUPS, MEAS_ROW_GROUP

PREFIX = "sp_kf"
TEMPLATES = (("sp_kf.h.j2", "sp_kf.h"), ("sp_kf.c.j2", "sp_kf.c"))



@dataclass(frozen=True)
class KfData:
    A: np.ndarray
    B: np.ndarray
    x_hover: np.ndarray
    u_hover: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P0: np.ndarray
    q_nominal_dt: float
    dt_max: float
    payload_mass: float
    cable_length: float
    gate: tuple          # chi-square thresholds (position group, attitude group)
    gate_timeout: float  # [s] a group gated this long in a row is used again


def build(cfg: Config, A: np.ndarray, B: np.ndarray, model: mdl.PayloadModel) -> KfData:
    e = cfg.estimator
    return KfData(A=A, B=B, x_hover=model.x_hover, u_hover=model.u_hover,
                  Q=np.array(e.Q), R=np.array(e.R), P0=np.array(e.P0),
                  q_nominal_dt=e.q_nominal_dt, dt_max=e.dt_max, payload_mass=cfg.model.payload_mass,
                  cable_length=cfg.model.cable_length, gate=(e.gate_position, e.gate_attitude),
                  gate_timeout=e.gate_timeout)


def context(d: KfData, precision: str) -> dict:
    return {
        "prefix": PREFIX, "PREFIX": PREFIX.upper(),
        "nx": mdl.NX, "nu": mdl.NU, "ny": mdl.NY,
        "A": d.A, "B": d.B, "x_hover": d.x_hover, "u_hover": d.u_hover,
        "Q": d.Q, "R": d.R, "P0": d.P0,
        "q_nominal_dt": repr(d.q_nominal_dt),
        "q_per_second_literal": literal(1.0 / d.q_nominal_dt, precision),
        "dt_max_literal": literal(d.dt_max, precision),
        "meas_index": list(mdl.MEASUREMENT_INDEX),
        "meas_group": list(MEAS_ROW_GROUP), "group_bits": list(MEAS_GROUP_BITS),
        "group_names": [name for name, _ in MEAS_GROUPS],
        "payload_mass": literal(d.payload_mass, precision), "cable_length": literal(d.cable_length, precision),
        "gate": list(d.gate),
        "gate_timeout_literal": literal(d.gate_timeout, precision), "gate_timeout": repr(d.gate_timeout),
    }


def memory(precision: str) -> dict:
    """Static memory in bytes: const tables, the caller's state and workspace structs."""
    r = 8 if precision == "double" else 4
    nx, nu, ny = mdl.NX, mdl.NU, mdl.NY
    const = r * (nx * nx + nx * nu + nx + nu + nx * nx + ny * ny + nx * nx + 5 + 2 + 1) + 2 * ny
    state = r * (nx + nx * nx + 2) + 4 * 6   # + gated_for (2 reals), the gate counters (6 x unsigned int)
    work = r * (nx + 3 * nx * nx + nx * ny + ny * ny + ny)
    return {"const_bytes": const, "state_bytes": state, "workspace_bytes": work,
            "total_bytes": const + state + work}
