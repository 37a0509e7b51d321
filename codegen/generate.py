"""The generator pipeline: configuration -> model -> linearize/discretize -> tables -> manifest
-> rendered C.  Everything is computed and rendered in memory first; files are written only
when all of it succeeded, so an invalid configuration writes nothing."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__, augmented, emit, kf, mpc, planner
from . import model as mdl
from .config import Config


@dataclass(frozen=True)
class Problem:
    """Everything derived from one configuration (frozen; the single source for all outputs)."""
    cfg: Config
    model: mdl.PayloadModel
    A: np.ndarray
    B: np.ndarray
    mpc: augmented.Augmented
    kf: kf.KfData
    qp: mpc.Condensed
    qp_blocks: list
    plan: planner.PlannerProblem


def derive(cfg: Config) -> Problem:
    model = mdl.derive_from_config(cfg)
    A, B = mdl.linearize(model)
    aug = augmented.build(A, B, cfg.mpc.sampling_time, cfg.model.cable_length)
    qp = mpc.build(cfg, aug, model)
    return Problem(cfg=cfg, model=model, A=A, B=B, mpc=aug, kf=kf.build(cfg, A, B, model),
                   qp=qp, qp_blocks=mpc.split_blocks(qp), plan=planner.build(cfg, aug, model))


def _rows(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def manifest(p: Problem, precision: str) -> dict:
    cfg = p.cfg
    return {
        "generator": "codegen",
        "generator_version": __version__,
        "config_name": cfg.name,
        "config_hash": cfg.digest(),
        "precision": precision,
        "dimensions": {
            "nx": mdl.NX, "nu": mdl.NU, "ny": mdl.NY, "nx_aug": augmented.NXA,
            "ny_tracked": augmented.NYT,
            "mpc_horizon": cfg.mpc.horizon, "planner_horizon": cfg.planner.horizon,
        },
        "state_names": list(mdl.STATE_NAMES),
        "state_units": list(mdl.STATE_UNITS),
        "input_names": list(mdl.INPUT_NAMES),
        "input_units": list(mdl.INPUT_UNITS),
        "measurement_names": list(mdl.MEASUREMENT_NAMES),
        "measurement_units": list(mdl.MEASUREMENT_UNITS),
        "tracked_output_names": list(augmented.OUTPUT_NAMES),
        "config": cfg.to_dict(),
        "x_hover": _rows(p.model.x_hover),
        "u_hover": _rows(p.model.u_hover),
        "A": _rows(p.A),
        "B": _rows(p.B),
        "mpc_sampling_time": cfg.mpc.sampling_time,
        "Ad": _rows(p.mpc.Ad),
        "Bd": _rows(p.mpc.Bd),
        "Cy": _rows(p.mpc.Cy),
        "cy": _rows(p.mpc.cy),
        "mpc_constraints": {"hard": int(np.sum(~p.qp.soft)), "soft": int(np.sum(p.qp.soft)),
                            "u_lo": _rows(p.qp.lo[:3]), "u_hi": _rows(p.qp.hi[:3]),
                            "velocity_bound": float(p.qp.hi[-1]), "slack_weight": p.qp.rho,
                            "blocks": [{"channels": [mdl.INPUT_NAMES[k] for k in b.channels],
                                        "variables": b.nz, "rows": b.nc} for b in p.qp_blocks]},
        "memory": {"kf": kf.memory(precision), "mpc": mpc.memory(p.qp, p.qp_blocks, cfg.mpc.working_set_capacity, precision),
                   "planner": planner.memory(p.plan, precision)},
        "planner_blocks": [{"states": [augmented.STATE_NAMES[s] for s in b.states],
                            "inputs": [mdl.INPUT_NAMES[k] for k in b.inputs]} for b in p.plan.blocks],
        "files": [out for _, out in kf.TEMPLATES + mpc.TEMPLATES + planner.TEMPLATES],
    }


def render_all(p: Problem, precision: str) -> dict[str, str]:
    """File name -> text, for every generated file."""
    if precision not in emit.PRECISIONS:
        raise ValueError(f"precision: expected one of {emit.PRECISIONS}, got {precision!r}")
    env = emit.make_env(precision)
    base = emit.common_context(precision)
    base.update(version=__version__, config_hash=p.cfg.digest())
    files = {}
    ctx = dict(base, **kf.context(p.kf, precision))
    for tpl, out in kf.TEMPLATES:
        files[out] = emit.render(env, tpl, ctx)
    ctx = dict(base, **mpc.context(p.qp, p.qp_blocks, p.cfg.mpc.max_iterations,
                                        p.cfg.mpc.working_set_capacity, precision, p.cfg.mpc.max_work))
    for tpl, out in mpc.TEMPLATES:
        files[out] = emit.render(env, tpl, ctx)
    ctx = dict(base, **planner.context(p.plan, precision))
    for tpl, out in planner.TEMPLATES:
        files[out] = emit.render(env, tpl, ctx)
    files["manifest.json"] = json.dumps(manifest(p, precision), indent=1, sort_keys=False) + "\n"
    return files


def write(files: dict[str, str], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in sorted(files):
        path = out / name
        path.write_text(files[name])
        written.append(path)
    return written


def generate(cfg: Config, out: Path, precision: str = "double") -> list[Path]:
    files = render_all(derive(cfg), precision)
    return write(files, Path(out))
