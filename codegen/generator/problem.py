"""The frozen problem: everything derived from one configuration (model, linearization, the
discretized augmented model, the filter's tables, the MPC's condensed QP and its blocks, the
planner's stage-wise problem), and its manifest.  Rendering is in render.py."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import __version__
from . import discrete, kf, mpc, planner
from . import model as mdl
from .config import Config


@dataclass(frozen=True)
class Problem:
    """Everything derived from one configuration (frozen; the single source for all outputs)."""
    cfg: Config
    model: mdl.PayloadModel
    A: np.ndarray                     # continuous Jacobian df/dx at hover (13 x 13)
    B: np.ndarray                     # continuous Jacobian df/du at hover (13 x 3)
    augmented: discrete.Augmented     # ZOH at the MPC's sampling time, [x; u] / du (MPC and planner)
    kf: kf.KfData                     # the filter's tables
    mpc_qp: mpc.Condensed             # the MPC's condensed QP
    mpc_blocks: list                  # its independent blocks (mpc.Block)
    planner: planner.PlannerProblem   # the planner's stage-wise problem and its blocks


def derive(cfg: Config) -> Problem:
    """Everything derived from cfg; its numbers come from numerics.py and elementwise arithmetic,
    the same bits on every machine."""
    model = mdl.derive_from_config(cfg)
    A, B = mdl.linearize(model)
    aug = discrete.augmented(A, B, cfg.mpc.sampling_time, cfg.model.cable_length)
    qp = mpc.build(cfg, aug, model)
    return Problem(cfg=cfg, model=model, A=A, B=B, augmented=aug, kf=kf.build(cfg, A, B, model),
                   mpc_qp=qp, mpc_blocks=mpc.split_blocks(qp), planner=planner.build(cfg, aug, model))


def _rows(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def manifest(p: Problem, precision: str, files: list[str]) -> dict:
    cfg = p.cfg
    return {
        "generator": "codegen",
        "generator_version": __version__,
        "config_name": cfg.name,
        "config_hash": cfg.digest(),
        "precision": precision,
        "dimensions": {
            "nx": mdl.NX, "nu": mdl.NU, "ny": mdl.NY, "nx_aug": discrete.NXA,
            "ny_tracked": discrete.NYT,
            "mpc_horizon": cfg.mpc.horizon, "planner_horizon": cfg.planner.horizon,
        },
        "state_names": list(mdl.STATE_NAMES),
        "state_units": list(mdl.STATE_UNITS),
        "input_names": list(mdl.INPUT_NAMES),
        "input_units": list(mdl.INPUT_UNITS),
        "measurement_names": list(mdl.MEASUREMENT_NAMES),
        "measurement_units": list(mdl.MEASUREMENT_UNITS),
        "tracked_output_names": list(discrete.OUTPUT_NAMES),
        "config": cfg.to_dict(),
        "x_hover": _rows(p.model.x_hover),
        "u_hover": _rows(p.model.u_hover),
        "A": _rows(p.A),
        "B": _rows(p.B),
        "mpc_sampling_time": cfg.mpc.sampling_time,
        "Ad": _rows(p.augmented.Ad),
        "Bd": _rows(p.augmented.Bd),
        "Cy": _rows(p.augmented.Cy),
        "cy": _rows(p.augmented.cy),
        "mpc_constraints": {"hard": int(np.sum(~p.mpc_qp.soft)), "soft": int(np.sum(p.mpc_qp.soft)),
                            "u_lo": _rows(p.mpc_qp.lo[:3]), "u_hi": _rows(p.mpc_qp.hi[:3]),
                            "velocity_bound": float(p.mpc_qp.hi[-1]), "slack_weight": p.mpc_qp.rho,
                            "blocks": [{"channels": [mdl.INPUT_NAMES[k] for k in b.channels],
                                        "variables": b.nz, "rows": b.nc} for b in p.mpc_blocks]},
        "kf_prediction": kf.manifest_entry(p.kf, precision),
        "memory": {"kf": kf.memory(p.kf, precision),
                   "mpc": mpc.memory(p.mpc_qp, p.mpc_blocks, cfg.mpc.working_set_capacity, precision),
                   "planner": planner.memory(p.planner, precision)},
        "planner_blocks": [{"states": [discrete.STATE_NAMES[s] for s in b.states],
                            "inputs": [mdl.INPUT_NAMES[k] for k in b.inputs]} for b in p.planner.blocks],
        "files": files,
    }
