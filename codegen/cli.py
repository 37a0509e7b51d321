"""Command line: python -m codegen {generate, simulate} ..."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import _extras
from .generator import config as cfgmod


def _add_config_args(p: argparse.ArgumentParser):
    p.add_argument("--config", type=Path, default=None,
                   help="payload configuration (TOML); default: the shipped codegen/configs/default.toml")
    p.add_argument("--payload-mass", type=float, default=None, metavar="KG", help="override model.payload_mass [kg]")
    p.add_argument("--cable-length", type=float, default=None, metavar="M", help="override model.cable_length [m]")


def _load(args) -> cfgmod.Config:
    return cfgmod.load(args.config, payload_mass=args.payload_mass, cable_length=args.cable_length)


def cmd_generate(args) -> int:
    from .generator import generate
    cfg = _load(args)
    precisions = ("double", "float") if args.precision == "both" else (args.precision,)
    for prec in precisions:
        out = args.out / prec if args.precision == "both" else args.out
        paths = generate(cfg, out, prec)
        print(f"generated {len(paths)} files ({prec}, config {cfg.name} {cfg.digest()[:12]}) in {out}")
    return 0


def cmd_simulate(args) -> int:
    cfg = _load(args)
    if args.trajectory is None and args.waypoints is None:
        from .sim import estimation
        return estimation.main(cfg, args)
    from .sim.waypoints import WaypointError
    from .tools import evaluation
    try:
        return evaluation.simulate_main(cfg, args)
    except WaypointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def cmd_evaluate(args) -> int:
    from .tools import evaluation
    return evaluation.evaluate_main(_load(args), args)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate the C code and manifest.json for a payload configuration")
    _add_config_args(g)
    g.add_argument("--out", type=Path, required=True, help="output directory")
    g.add_argument("--precision", choices=("double", "float", "both"), default="double",
                   help="floating-point type of the generated code; 'both' writes OUT/double and OUT/float")
    g.set_defaults(func=cmd_generate)

    s = sub.add_parser("simulate", help="fly the reference simulation with the generated code: a mission "
                       "(--trajectory / --waypoints: planner, MPC, filter in closed loop) or the open-loop "
                       "estimation excitation")
    _add_config_args(s)
    from .sim import estimation
    estimation.add_arguments(s)
    s.add_argument("--trajectory", choices=("square", "complex"), default=None, help="a committed trajectory")
    s.add_argument("--dt", type=float, default=2.0, help="waypoint spacing of the committed trajectory [s]")
    s.add_argument("--waypoints", type=Path, default=None, help="a waypoint file (CSV with columns t,x,y,z)")
    s.add_argument("--feedback", choices=("estimated", "ground-truth"), default="estimated")
    s.add_argument("--latency", type=float, default=0.0, metavar="S", help="command latency [s] (mission)")
    from .sim.faults import NAMES as FAULTS
    s.add_argument("--fault", choices=FAULTS, default=None, help="a fault scenario (see codegen/sim/faults.py)")
    s.add_argument("--plant", choices=("rigid", "mujoco"), default="rigid",
                   help="rigid: the controller's own nonlinear model; mujoco: 10-link cable, real attitude loop")
    s.add_argument("--plant-payload-mass", type=float, default=None, metavar="KG",
                   help="payload mass of the plant when it differs from the generated code's (mismatch)")
    s.add_argument("--plant-cable-length", type=float, default=None, metavar="M",
                   help="cable length of the plant when it differs from the generated code's (mismatch)")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("evaluate", help="reproduce the paper's Tables I-IV on the reference plant")
    _add_config_args(e)
    e.add_argument("--out", type=Path, required=True, help="output directory (report.md, results.json, figures)")
    e.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    e.add_argument("--plant", choices=("rigid", "mujoco", "both"), default="rigid",
                   help="plant(s) to evaluate on; 'both' adds a side-by-side table")
    e.set_defaults(func=cmd_evaluate)
    b = sub.add_parser("bench", help="benchmark a generated component against the anchor solvers")
    b.add_argument("component", choices=("mpc", "planner", "target", "soak"))
    b.add_argument("--duration", type=float, default=3600.0, help="soak: simulated flight time [s]")
    b.add_argument("--config", type=Path, default=None)
    b.add_argument("--reps", type=int, default=15, help="repetitions per instance (fastest kept)")
    b.add_argument("--opt", default="-O2", help="optimization flags for the generated C, e.g. '-O3 -march=native'")
    b.add_argument("--json", type=Path, default=None)
    b.set_defaults(func=cmd_bench)

    m = sub.add_parser("mutate", help="mutation testing of the solvers' plain C with universalmutator (hours; not in CI)")
    from .tools import mutate
    mutate.add_arguments(m)
    m.set_defaults(func=cmd_mutate)
    return ap


def cmd_mutate(args) -> int:
    from .tools import mutate
    return mutate.main(args)


def cmd_bench(args) -> int:
    if args.component == "target":
        from .tools import target
        return target.main(args)
    from .tools import bench
    return bench.main(args)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _extras.check_command(args)
        return args.func(args)
    except (cfgmod.ConfigError, _extras.MissingExtra) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
