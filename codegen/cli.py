"""Command line: python -m codegen {generate, verify, simulate, evaluate, bench, mutate, px4-build, identify, campaign} ...

Every error of the input (an argument, a file, a value, a mission that cannot be flown, an output
that cannot be written) ends the command with one line `error: ...` on stderr naming the input
and what is wrong, exit status 2, before anything is written."""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from . import _extras, package_version
from .generator import config as cfgmod
from .workflows import generate


class ArgumentParser(argparse.ArgumentParser):
    """An argument error is one line, `error: --opt: MESSAGE (usage: PROG --help)`, exit status 2:
    the usage only with --help (argparse prints some 20 lines of it before the message)."""

    def error(self, message):
        message = re.sub(r"^argument ([^:]+): ", r"\1: ", message)    # "--opt: ...", as every other error
        self.exit(2, f"error: {message} (usage: {self.prog} --help)\n")


def finite_float(text: str) -> float:
    """argparse type of every number option: a finite float (NaN and infinities refused)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _finite_floats(parser: argparse.ArgumentParser) -> None:
    """Give every float option of the parser and its subparsers (those the tools' add_arguments
    declare too) the type finite_float."""
    for action in parser._actions:
        if action.type is float:
            action.type = finite_float
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _finite_floats(sub)


#: the command-line overrides of the configuration: option, model key, unit (simulate's
#: --plant-payload-mass and --plant-cable-length set the same keys of the plant's configuration)
OVERRIDES = (("--payload-mass", "payload_mass", "kg"), ("--cable-length", "cable_length", "m"))


def _add_config_args(p: argparse.ArgumentParser):
    p.add_argument("--config", type=Path, default=None,
                   help="payload configuration (TOML); default: the shipped codegen/configs/default.toml")
    for opt, key, unit in OVERRIDES:
        p.add_argument(opt, type=float, default=None, metavar=unit.upper(), help=f"override model.{key} [{unit}]")


def _load(args) -> cfgmod.Config:
    """The configuration of --config with --payload-mass/--cable-length: an override's error names
    the option; a configuration with overrides is named with them ("default with --payload-mass 1"),
    and args.config_overrides holds them (model key -> value)."""
    over = {key: getattr(args, key) for _, key, _ in OVERRIDES if getattr(args, key, None) is not None}
    try:
        cfg = cfgmod.load(args.config, **over)
    except cfgmod.ConfigError as exc:
        for opt, key, _ in OVERRIDES:
            if key in over and str(exc).startswith(f"model.{key}:"):
                raise cfgmod.ConfigError(f"{opt} {over[key]:g}: {exc}") from None
        if re.match(r"^\w+: (unknown section|missing section|expected a table)", str(exc)):   # not a configuration
            raise cfgmod.ConfigError(f"{args.config or cfgmod.DEFAULT_CONFIG}: {exc}") from None
        raise
    args.config_overrides = over
    if over:
        cfg = cfg.replace(name=f"{cfg.name} with " + " ".join(f"{opt} {over[key]:.12g}" for opt, key, _ in OVERRIDES
                                                               if key in over))
    args.config_label = cfg.name
    return cfg


#: what each command writes: option -> "file" or "dir" (checked before the command starts)
OUTPUTS = {"generate": {"--out": "dir"}, "simulate": {"--json": "file", "--plot": "file", "--gen-dir": "dir",
                                                      "--log": "file"},
           "evaluate": {"--out": "dir"}, "bench": {"--json": "file"},
           "identify": {"--out": "file", "--json": "file", "--plot": "file"},
           "campaign": {"--out": "dir"}, "px4-build": {"--out": "dir", "--json": "file"}, "mutate": {"--out": "dir"},
           "verify": {"--junit": "file"}}


def output_problem(path: Path, kind: str) -> str | None:
    """Why `path` cannot be written as a `kind` ("file" or "dir"), or None: an existing path of the
    other kind, or not writable; a new one under a file or under a directory not writable."""
    p = Path(path)
    if p.exists():
        if kind == "dir" and not p.is_dir():
            return "exists and is not a directory"
        if kind == "file" and p.is_dir():
            return "is a directory (give a file name)"
        if not os.access(p, os.W_OK | (os.X_OK if kind == "dir" else 0)):
            return "not writable"
        return None
    anc = p.absolute().parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        return f"cannot be created: {anc} is not a directory"
    if not os.access(anc, os.W_OK | os.X_OK):
        return f"cannot be created: {anc} is not writable"
    return None


def check_outputs(args, error) -> None:
    """Refuse, before any work, an output option the command could not write (OUTPUTS)."""
    seen = {}
    for opt, kind in OUTPUTS.get(args.command, {}).items():
        path = getattr(args, opt[2:].replace("-", "_"), None)
        if path is None:
            continue
        why = output_problem(path, kind)
        if why:
            error(f"{opt} {path}: {why}")
        key = os.path.abspath(path)
        if key in seen:
            error(f"{opt} {path}: the same path as {seen[key]}")
        seen[key] = opt


def cmd_generate(args) -> int:
    from .workflows import generate
    cfg = _load(args)
    outs = generate.outputs(args.out, args.precision)
    if args.precision == "both":
        for out in outs.values():
            why = output_problem(out, "dir")
            if why:
                args.parser.error(f"--out {args.out}: {out} {why}")
    return generate.main(cfg, outs)


#: mission-only options of `simulate` (refused for the estimation run) and the attribute each sets
MISSION_ONLY = {"--dt": "dt", "--feedback": "feedback", "--latency": "latency", "--fault": "fault", "--through": "through",
                "--log": "log"}
#: what --through module cannot take: the module runs its own filter on PX4's topics, the plant is the
#: configuration's, and the loop's timing is PX4's (lock-step at the local position's 100 Hz)
NOT_THROUGH_MODULE = {"--feedback": "feedback", "--latency": "latency", "--fault": "fault", "--jitter": "jitter",
                      "--plant-payload-mass": "plant_payload_mass", "--plant-cable-length": "plant_cable_length"}


#: the plant and sensor conditions of a mission (issue 16; docs/conditions.md) and their attributes
CONDITIONS = {"--wind": "wind", "--turbulence": "turbulence", "--cable-mass": "cable_mass",
              "--attitude-gain": "attitude_gain", "--attitude-tau": "attitude_tau", "--noise-scale": "noise_scale"}
#: the conditions only the MuJoCo plant has (the rigid plant is the controller's model: the
#: configuration's rigid cable (model.cable_mass), first-order attitude response of its fcu section)
MUJOCO_ONLY = {"--cable-mass": "cable_mass", "--attitude-gain": "attitude_gain", "--attitude-tau": "attitude_tau"}


#: [m/s] largest wind component --wind takes, and largest W20 of --turbulence: beyond the strongest
#: gusts measured near the ground (113 m/s, Barrow Island 1996), no multirotor flies in it
MAX_WIND = 100.0
#: [s] longest simulated flight of simulate: the loop's records (about 40 numbers per 10 ms step)
#: stay in memory, and at an hour they take some 100 MB
MAX_SIM_DURATION = 3600.0
#: [s] shortest and longest loop interval of --jitter: the plant integrates at 1 kHz or finer, and a
#: control loop slower than 1 Hz is none
JITTER_RANGE = (1e-4, 1.0)
#: largest --noise-scale: beyond it the sensors' 7 mm / 3 mrad become metres and radians
MAX_NOISE_SCALE = 100.0
#: largest --seed: the seeds are numpy's, and the fault scenarios' draws are 32-bit
MAX_SEED = 2**32 - 1
#: most worker processes of --jobs (each a process with its own generated code)
MAX_JOBS = 256


def _parse_wind(text: str, error):
    parts = text.split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        error(f"--wind: expected three finite numbers VX,VY,VZ [m/s] (world frame, z up), got {text!r}")
    if max(abs(v) for v in vals) > MAX_WIND:
        error(f"--wind: each component at most {MAX_WIND:g} m/s in magnitude, got {text!r}")
    return tuple(vals)


def check_conditions(args, error) -> None:
    """The conditions (CONDITIONS) on a mission: values, and the plant and path each applies to.
    Leaves args.wind a tuple (or None) and args.k_att the attitude gain (or None)."""
    for opt, attr, lo in (("--cable-mass", "cable_mass", "> 0 kg"), ("--attitude-gain", "attitude_gain", "> 0 1/s"),
                          ("--attitude-tau", "attitude_tau", "> 0 s"), ("--noise-scale", "noise_scale", ">= 0")):
        v = getattr(args, attr)
        if v is not None and not (math.isfinite(v) and (v >= 0 if lo == ">= 0" else v > 0)):
            error(f"{opt}: must be finite and {lo}, got {v:g}")
    if args.attitude_gain is not None and args.attitude_tau is not None:
        error("--attitude-gain and --attitude-tau: give one (tau = 1 / K), not both")
    from .sim.mujoco_plant import MujocoParams
    k_rate = MujocoParams().k_rate
    if args.attitude_gain is not None and not args.attitude_gain < k_rate:
        error(f"--attitude-gain: must be below the MuJoCo plant's rate-loop gain {k_rate:g} 1/s (the attitude loop is "
              f"its outer loop), got {args.attitude_gain:g}")
    if args.attitude_tau is not None and not args.attitude_tau > 1.0 / k_rate:
        error(f"--attitude-tau: must be above the MuJoCo plant's rate-loop time constant {1.0 / k_rate:g} s (the "
              f"attitude loop is its outer loop), got {args.attitude_tau:g}")
    args.k_att = (args.attitude_gain if args.attitude_gain is not None
                  else None if args.attitude_tau is None else 1.0 / args.attitude_tau)
    if args.wind is not None:
        args.wind = _parse_wind(args.wind, error)
    if args.noise_scale is not None and args.noise_scale > MAX_NOISE_SCALE:
        error(f"--noise-scale: at most {MAX_NOISE_SCALE:g}, got {args.noise_scale:g}")
    if args.turbulence is not None:
        from .sim.turbulence import w20_of
        try:
            w20 = w20_of(args.turbulence)
        except ValueError as exc:
            error(f"--turbulence: {exc}")
        if w20 > MAX_WIND:
            error(f"--turbulence: W20 at most {MAX_WIND:g} m/s, got {args.turbulence!r}")
    plant = args.plant or "rigid"
    through = args.through or "python"
    if plant == "rigid":
        for opt, attr in MUJOCO_ONLY.items():
            if getattr(args, attr) is not None:
                error(f"{opt}: applies to --plant mujoco only (the rigid plant is the controller's model: the "
                      "configuration's cable (model.cable_mass) and first-order attitude response)")
        if through != "python":
            for opt in ("--wind", "--turbulence"):
                if getattr(args, opt[2:]) is not None:
                    error(f"{opt}: on the rigid plant the wind is an external force of the Python loop; with "
                          f"--through {through} use --plant mujoco")
        if args.fault == "gusts" and (args.wind is not None or args.turbulence is not None):
            error(f"{'--wind' if args.wind is not None else '--turbulence'}: on the rigid plant the wind is an "
                  "external force, which --fault gusts sets too; use --plant mujoco to combine them")
    if args.noise_scale is not None and through != "python":
        error(f"--noise-scale: cannot be combined with --through {through} (its sensors are the vehicle "
              "stand-in's own)")


def check_simulate(args, error) -> None:
    """Refuse, through error(message) (argparse: exit status 2), every option that cannot apply to
    the path it would reach; then fill in the defaults that depend on the path."""
    mission = args.trajectory is not None or args.waypoints is not None
    if args.trajectory is not None and args.waypoints is not None:
        error("--trajectory and --waypoints: give one mission, not both")
    if args.duration is not None and not 0 < args.duration <= MAX_SIM_DURATION:
        error(f"--duration: must be > 0 s and at most {MAX_SIM_DURATION:g} s, got {args.duration:g}")
    if args.jitter is not None:
        lo, hi = args.jitter
        if not 0 < lo <= hi:
            error(f"--jitter MIN MAX: need 0 < MIN <= MAX, got {lo:g} {hi:g}")
        if not (JITTER_RANGE[0] <= lo and hi <= JITTER_RANGE[1]):
            error(f"--jitter MIN MAX: the intervals must lie in [{JITTER_RANGE[0]:g}, {JITTER_RANGE[1]:g}] s, "
                  f"got {lo:g} {hi:g}")
    if not 0 <= args.seed <= MAX_SEED:
        error(f"--seed: must be in [0, {MAX_SEED}], got {args.seed}")
    if not mission:
        for opt, attr in {**MISSION_ONLY, **CONDITIONS}.items():
            if getattr(args, attr) is not None:
                error(f"{opt}: applies to a mission only (--trajectory or --waypoints); the open-loop "
                      "estimation run has no planner, MPC or feedback loop")
        if args.plant == "mujoco":
            error("--plant mujoco: the open-loop estimation run flies the rigid model only; use it with a mission "
                  "(--trajectory or --waypoints)")
        args.plant = "rigid"
        return
    from .sim.estimation import ESTIMATION_ONLY
    for opt in ESTIMATION_ONLY:
        if getattr(args, opt[2:].replace("-", "_")) is not None:
            error(f"{opt}: applies to the open-loop estimation run only, not to a mission (--trajectory/--waypoints)")
    if args.dt is not None and args.trajectory is None:
        error("--dt: sets the waypoint spacing of a committed --trajectory; a --waypoints file has its own times")
    from .sim.waypoints import committed
    spacings = committed().get(args.trajectory, ())
    if args.trajectory is not None:
        if args.dt is not None and not spacings:
            error(f"--dt: --trajectory {args.trajectory} has its own waypoint times; give no --dt")
        if args.dt is not None and args.dt not in spacings:
            error(f"--dt: --trajectory {args.trajectory} comes at dt {', '.join(f'{v:g}' for v in spacings)} s, "
                  f"got {args.dt:g}")
    if args.latency is not None and not 0 <= args.latency <= MAX_SIM_DURATION:
        error(f"--latency: must be >= 0 s and at most {MAX_SIM_DURATION:g} s, got {args.latency:g}")
    if args.fault is not None:
        from .sim.faults import fly_kwargs
        sets = fly_kwargs(args.fault, _load(args), args.seed)
        clash = [opt for opt, key, given in (
            ("--plant-payload-mass/--plant-cable-length", "plant_cfg",
             args.plant_payload_mass is not None or args.plant_cable_length is not None),
            ("--latency", "latency", args.latency is not None),
            ("--jitter", "jitter", args.jitter is not None)) if given and key in sets]
        if clash:
            error(f"{clash[0]}: cannot be combined with --fault {args.fault}, which sets the same thing")
    if args.through in ("module", "mavlink"):
        for opt, attr in NOT_THROUGH_MODULE.items():
            if getattr(args, attr) is not None:
                what = "the PX4 module" if args.through == "module" else "sp_companion"
                error(f"{opt}: cannot be combined with --through {args.through} ({what} flies its own filter on "
                      "PX4's estimate, on the configuration's plant, at PX4's timing)")
    if args.realtime and args.through != "mavlink":
        error("--realtime: applies to --through mavlink only (the other paths run on the simulation's clock)")
    if args.log is not None:
        if args.log.suffix.lower() not in (".ulg", ".csv"):
            error(f"--log {args.log}: the suffix sets the format: .ulg (PX4 ULog) or .csv, got "
                  f"{args.log.suffix or 'none'!r}")
        if args.through not in (None, "python"):
            error(f"--log: applies to --through python (the loop whose sensors it logs), not --through {args.through}")
    check_conditions(args, error)
    args.through = args.through or "python"
    args.dt = 2.0 if args.dt is None and spacings else args.dt
    args.feedback = args.feedback or "estimated"
    args.plant = args.plant or "rigid"


def cmd_simulate(args) -> int:
    check_simulate(args, args.parser.error)
    cfg = _load(args)
    from .workflows import simulate
    plant_cfg = simulate.plant_config(cfg, args)
    pm = (plant_cfg or cfg).model
    if getattr(args, "cable_mass", None) is not None and args.cable_mass > pm.uav_mass + pm.payload_mass:
        args.parser.error(f"--cable-mass: at most the vehicle's and payload's mass together, "
                          f"{pm.uav_mass + pm.payload_mass:g} kg (a cable that carries them), got {args.cable_mass:g}")
    if args.trajectory is None and args.waypoints is None:
        from .sim import estimation
        return estimation.main(cfg, args, plant_cfg)
    from .sim.mavlink_loop import CompanionError
    from .sim.module_loop import ModuleSimError
    from .sim.waypoints import WaypointError
    try:
        return simulate.main(cfg, args, plant_cfg)
    except (WaypointError, ModuleSimError, CompanionError) as exc:
        return _error(exc)


def _check_jobs(jobs, error) -> None:
    if jobs is not None and not 1 <= jobs <= MAX_JOBS:
        error(f"--jobs: need 1 to {MAX_JOBS} worker processes, got {jobs}")


def cmd_evaluate(args) -> int:
    _check_jobs(args.jobs, args.parser.error)
    from .workflows import evaluate as evaluation
    cfg = _load(args)
    generate.derive_checked(cfg, f"configuration {cfg.name}")      # here, not in each worker process after minutes
    return evaluation.evaluate_main(cfg, args)


def cmd_campaign(args) -> int:
    p = args.parser
    if args.report is not None:
        for opt in ("spec", "out", "scheduler", "jobs", "missions"):
            if getattr(args, opt) is not None:
                p.error(f"--{opt}: --report DIR regenerates a report from DIR/missions.jsonl; give it alone")
    elif args.spec is None or args.out is None:
        p.error("give --spec FILE and --out DIR (or --report DIR)")
    if args.report is not None and not (args.report / "missions.jsonl").is_file():
        p.error(f"--report {args.report}: no campaign there ({args.report / 'missions.jsonl'} is not a file)")
    _check_jobs(args.jobs, p.error)
    if args.jobs is not None and args.scheduler is not None:
        p.error("--jobs: sizes the local process pool; a --scheduler cluster has its own workers")
    from .workflows import campaign
    if args.missions is not None and not 1 <= args.missions <= campaign.MAX_MISSIONS:
        p.error(f"--missions: need 1 to {campaign.MAX_MISSIONS} missions, got {args.missions}")
    if args.spec is not None:           # here, not in every mission's worker
        _, cfg = campaign.load_spec(args.spec)
        generate.derive_checked(cfg, f"{args.spec}: campaign.config {cfg.name}")
    try:
        return campaign.main(args)
    except campaign.CampaignError as exc:
        return _error(exc)



def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="python -m codegen", description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                    help="print the package's version and exit")
    sub = ap.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate the C code and manifest.json for a payload configuration")
    _add_config_args(g)
    g.add_argument("--out", type=Path, required=True, help="output directory")
    g.add_argument("--precision", choices=("double", "float", "both"), default="double",
                   help="floating-point type of the generated code; 'both' writes OUT/double and OUT/float")
    g.set_defaults(func=cmd_generate, parser=g)

    s = sub.add_parser("simulate", help="fly the reference simulation with the generated code: a mission "
                       "(--trajectory / --waypoints: planner, MPC, filter in closed loop) or the open-loop "
                       "estimation excitation")
    _add_config_args(s)
    from .sim import estimation
    estimation.add_arguments(s)
    from .sim.waypoints import committed
    trajectories = committed()
    s.add_argument("--trajectory", choices=tuple(trajectories), default=None,
                   help="a committed trajectory (mission; codegen/trajectories/): " + ", ".join(
                       f"{k} (dt {', '.join(f'{v:g}' for v in dts)} s)" if dts else f"{k} (its own times)"
                       for k, dts in trajectories.items()))
    s.add_argument("--dt", type=float, default=None,
                   help="waypoint spacing of the committed --trajectory [s] (default 2; not for one with its own times)")
    s.add_argument("--waypoints", type=Path, default=None, help="a waypoint file (CSV with columns t,x,y,z) (mission)")
    s.add_argument("--feedback", choices=("estimated", "ground-truth"), default=None,
                   help="state fed to the MPC (mission only; default estimated)")
    s.add_argument("--latency", type=float, default=None, metavar="S", help="command latency [s] (mission only; default 0)")
    from .sim.faults import NAMES as FAULTS
    s.add_argument("--fault", choices=FAULTS, default=None,
                   help="a fault scenario (mission only; see codegen/sim/faults.py)")
    s.add_argument("--plant", choices=("rigid", "mujoco"), default=None,
                   help="rigid (default): the controller's own nonlinear model; mujoco (mission only): 10-link cable, "
                        "real attitude loop")
    for opt, key, unit in OVERRIDES:
        s.add_argument(f"--plant-{opt[2:]}", type=float, default=None, metavar=unit.upper(),
                       help=f"model.{key} [{unit}] of the plant when it differs from the generated code's (mismatch)")
    s.add_argument("--through", choices=("python", "module", "mavlink"), default=None,
                   help="python (default): the components through cffi in the Python loop; module (mission only): the "
                        "compiled PX4 module on the PX4 stand-in's runtime, as PX4 runs it (external mode, topics, "
                        "work queue and planner task; the JSON gains 'module'); mavlink (mission only): sp_companion "
                        "flies the test vehicle (codegen/sim/mavlink_vehicle.py) over MAVLink 2 on UDP, as separate "
                        "processes (the JSON gains 'mavlink' and 'link')")
    c = s.add_argument_group("plant and sensor conditions (mission only; docs/conditions.md)")
    c.add_argument("--wind", default=None, metavar="VX,VY,VZ",
                   help="steady wind [m/s] in the model's world frame (x, y horizontal, z up): on the MuJoCo plant in "
                        "its drag forces, on the rigid plant as the force of the model's linear drag")
    c.add_argument("--turbulence", default=None, metavar="LEVEL",
                   help="Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797 low-altitude model at 10 m AGL) added to the "
                        "wind: light, moderate, severe (W20 = 15 / 30 / 45 kt) or W20 in m/s; seeded by --seed")
    for opt, metavar, text in (
            ("--cable-mass", "KG", "total cable mass [kg] of the MuJoCo plant (default 0.05)"),
            ("--attitude-gain", "K", "attitude-loop gain [1/s] of the MuJoCo plant's flight controller (default 5)"),
            ("--attitude-tau", "S", "attitude-loop time constant [s] = 1 / --attitude-gain (give one of the two)"),
            ("--noise-scale", "S", "multiplies the sensor model's standard deviations (position and attitude)")):
        c.add_argument(opt, type=float, default=None, metavar=metavar, help=text)
    s.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="mission, --through python: write the flight as a PX4 ULog (FILE.ulg) or a CSV (FILE.csv) with "
                        "what a vehicle logs (commands, attitude, position, ESC rpm; no payload state), for identify")
    s.add_argument("--realtime", action="store_true",
                   help="--through mavlink only: fly in real time (default: lock-step on the vehicle's clock)")
    s.set_defaults(func=cmd_simulate, parser=s)

    e = sub.add_parser("evaluate", help="reproduce the paper's Tables I-IV on the reference plant")
    _add_config_args(e)
    e.add_argument("--out", type=Path, required=True, help="output directory (report.md, results.json, figures)")
    e.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    e.add_argument("--plant", choices=("rigid", "mujoco", "both"), default="rigid",
                   help="plant(s) to evaluate on; 'both' adds a side-by-side table")
    e.add_argument("--precision", choices=("double", "float", "both"), default="both",
                   help="build(s) flown; 'both' (default) flies every mission with each and adds a float-beside-double "
                        "table; the tables I-IV are from the double runs when there are any")
    e.set_defaults(func=cmd_evaluate, parser=e)
    b = sub.add_parser("bench", help="benchmark a generated component against the anchor solvers")
    b.add_argument("component", choices=("mpc", "planner", "target", "soak", "mavlink"))
    b.add_argument("--duration", type=float, default=None,
                   help="soak: simulated flight time [s] (default 3600); mavlink: real-time flight of sp_companion over "
                        "UDP [s] (default 600)")
    b.add_argument("--config", type=Path, default=None, help="payload configuration (TOML); default: the shipped one")
    b.add_argument("--reps", type=int, default=None,
                   help="mpc and planner only: repetitions per instance, fastest kept (default 15 for mpc, 7 for planner)")
    b.add_argument("--opt", default=None,
                   help="mpc and planner only: optimization flags for the generated host C (default '-O2'), "
                        "e.g. '-O3 -march=native'")
    b.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    b.set_defaults(func=cmd_bench, parser=b)

    m = sub.add_parser("mutate", help="mutation testing of the solvers' plain C with universalmutator (hours; not in CI)")
    from .devtools import mutate
    mutate.add_arguments(m)
    m.set_defaults(func=cmd_mutate, parser=m)

    x = sub.add_parser("px4-build", help="compile the PX4 module, adapter and generated code with PX4's flags "
                       "(NuttX Cortex-M7 with -Wframe-larger-than=STACK_MAX, px4_sitl); report frames and sizes")
    _add_config_args(x)
    from .devtools import px4_build
    px4_build.add_arguments(x)
    x.set_defaults(func=cmd_px4_build, parser=x)

    i = sub.add_parser("identify", help="fit the flight controller's response (gain, time constant, delay per "
                       "channel) to a PX4 ULog or a CSV log; print its [fcu] section, or write a configuration with it (--out)")
    i.add_argument("--log", type=Path, default=None, help="a PX4 ULog (.ulg) or a CSV (docs/identify.md); required "
                   "but with --study")
    i.add_argument("--payload", action="store_true",
                   help="identify the payload (cable length, payload mass, drag and cable mass where the log supports "
                        "them) and [fcu] from a flight of the identification manoeuvre: a grey-box prediction-error fit "
                        "of the generator's model; --out writes the complete configuration")
    i.add_argument("--study", type=int, default=None, metavar="N",
                   help="the payload identification's recovery study: N seeded MuJoCo flights of the manoeuvre, each "
                        "identified; --out names its JSON (resumed if it exists)")
    i.add_argument("--seed", type=int, default=0, help="--study: the draws' seed (default 0)")
    i.add_argument("--jobs", type=int, default=None, help="--study: worker processes (default 1)")
    i.add_argument("--out", type=Path, default=None,
                   help="write the configuration of --config (default: the shipped one) with the fitted [fcu] "
                        "section merged in, which generate --config OUT takes (default: print the [fcu] section)")
    i.add_argument("--fcu-only", action="store_true",
                   help="with --out: write only the [fcu] section (to merge by hand)")
    i.add_argument("--plot", type=Path, default=None, help="PNG: set point, measured, fitted and residual per channel")
    i.add_argument("--json", type=Path, default=None, help="write the fits, intervals and the delay test as JSON")
    i.add_argument("--channels", default="theta,phi,F", help="channels to fit (default theta,phi,F)")
    i.add_argument("--config", type=Path, default=None,
                   help="configuration whose hover thrust scales a ULog's throttle, whose [fcu] fills "
                        "channels not fitted, and which --out writes with the fitted [fcu]; default: the shipped one")
    i.set_defaults(func=cmd_identify, parser=i)

    c = sub.add_parser("campaign", help="robustness campaign: N seeded missions drawn from a specification, on a "
                       "local process pool or a Dask cluster; per-mission JSON lines, report, figures")
    c.add_argument("--spec", type=Path, default=None, help="campaign specification (TOML; e.g. codegen/campaigns/default.toml)")
    c.add_argument("--out", type=Path, default=None,
                   help="output directory (missions.jsonl, report.md, summary.json, *.png); an existing one resumes")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a dask.distributed scheduler (e.g. tcp://host:8786); default: a local process pool")
    c.add_argument("--jobs", type=int, default=None, help="local pool: worker processes (default: all cores)")
    c.add_argument("--missions", type=int, default=None, help="override campaign.missions of the specification")
    c.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="only regenerate DIR's report from DIR/missions.jsonl")
    c.set_defaults(func=cmd_campaign, parser=c)

    v = sub.add_parser("verify", help="check generated code (a directory generate wrote, either precision, or the "
                       "parent of its double/ and float/) against references built from the configuration in its "
                       "manifest: filter, MPC, planner and the closed loop; one line per check, exit status 1 on a failure")
    v.add_argument("--gen", type=Path, required=True, metavar="DIR", help="the generated directory")
    v.add_argument("--junit", type=Path, default=None, metavar="FILE", help="also write the checks as JUnit XML")
    v.set_defaults(func=cmd_verify, parser=v)
    _finite_floats(ap)
    return ap


def cmd_verify(args) -> int:
    _extras.check("bench", "daqp", what="verify")          # the MPC's reference solver
    from .workflows import verify
    return verify.main(args.gen, args.junit)


#: most draws of identify --study (each a MuJoCo flight and a fit, about 30 s)
MAX_STUDY = 100000


def cmd_identify(args) -> int:
    if args.study is not None:
        for opt, given in (("--log", args.log is not None), ("--payload", args.payload), ("--plot", args.plot is not None),
                           ("--json", args.json is not None), ("--fcu-only", args.fcu_only)):
            if given:
                args.parser.error(f"{opt}: --study flies its own logs and writes one JSON (--out)")
        if not 1 <= args.study <= MAX_STUDY:
            args.parser.error(f"--study: need 1 to {MAX_STUDY} draws, got {args.study}")
        if args.out is None:
            args.parser.error("--study: give --out FILE.json for the study's results")
        if not 0 <= args.seed <= MAX_SEED:
            args.parser.error(f"--seed: must be in [0, {MAX_SEED}], got {args.seed}")
        from .workflows import identify_payload
        _check_jobs(args.jobs, args.parser.error)
        identify_payload.study(args.study, args.out, seed=args.seed, base=cfgmod.load(args.config),
                               jobs=args.jobs or 1)
        return 0
    for opt, given in (("--jobs", args.jobs is not None), ("--seed", args.seed != 0)):
        if given:
            args.parser.error(f"{opt}: applies to --study only")
    if args.log is None:
        args.parser.error("--log: required (a PX4 ULog or a CSV), unless --study")
    if args.payload:
        if args.fcu_only:
            args.parser.error("--fcu-only: not with --payload (which writes the complete configuration)")
        if args.channels != "theta,phi,F":
            args.parser.error("--channels: not with --payload (which fits every channel it can)")
        if args.out is not None and os.path.abspath(args.out) == os.path.abspath(args.log):
            args.parser.error(f"--out {args.out}: the same file as --log")
        from .workflows import identify_payload
        return identify_payload.main(args, cfgmod.load(args.config))
    if args.fcu_only and args.out is None:
        args.parser.error("--fcu-only: applies to --out (without it the [fcu] section is printed)")
    if args.out is not None and os.path.abspath(args.out) == os.path.abspath(args.log):
        args.parser.error(f"--out {args.out}: the same file as --log")
    from .workflows import identify
    return identify.main(args, cfgmod.load(args.config))


#: source suffixes px4-build --extra compiles (C, then C++)
SOURCE_SUFFIXES = (".c", ".cc", ".cpp", ".cxx")


def cmd_px4_build(args) -> int:
    for src in args.extra:
        if not src.is_file():
            args.parser.error(f"--extra {src}: {'not a file' if src.exists() else 'no such file'}")
        if src.suffix not in SOURCE_SUFFIXES:
            args.parser.error(f"--extra {src}: not a C or C++ source (expected {', '.join(SOURCE_SUFFIXES)})")
    if args.gen is not None and not args.gen.is_dir():
        args.parser.error(f"--gen {args.gen}: {'not a directory' if args.gen.exists() else 'no such directory'}")
    if args.gen is not None:
        for opt in ("--config", "--payload-mass", "--cable-length"):
            if getattr(args, opt[2:].replace("-", "_")) is not None:
                args.parser.error(f"{opt}: --gen builds code generated already; give the configuration or --gen")
    from .devtools import px4_build
    return px4_build.main(args, lambda: _load(args))


def cmd_mutate(args) -> int:
    from .devtools import mutate
    return mutate.main(args)


#: the bench options and the components that use them (any other component refuses them)
BENCH_OPTIONS = {"--duration": ("soak", "mavlink"), "--reps": ("mpc", "planner"), "--opt": ("mpc", "planner")}


def check_bench(args, error) -> None:
    for opt, users in BENCH_OPTIONS.items():
        if getattr(args, opt[2:]) is not None and args.component not in users:
            error(f"{opt}: bench {args.component} does not use it (only bench {' and '.join(users)})")
    if args.duration is not None and not 0 < args.duration <= MAX_BENCH_DURATION:
        error(f"--duration: must be > 0 s and at most {MAX_BENCH_DURATION:g} s, got {args.duration:g}")
    if args.reps is not None and not 1 <= args.reps <= MAX_REPS:
        error(f"--reps: need 1 to {MAX_REPS} repetitions, got {args.reps}")
    if args.opt is not None:
        check_c_flags("--opt", args.opt, error)


def check_c_flags(opt: str, flags: str, error) -> None:
    """Refuse compiler flags the host C compiler does not take."""
    from .host import build as cbuild
    if not flags.split():
        error(f"{opt}: no flags given (e.g. {opt}='-O3 -march=native')")
    why = cbuild.flags_refused(flags.split())
    if why:
        error(f"{opt} {flags!r}: {why}")


#: [s] longest bench soak / mavlink flight (a day)
MAX_BENCH_DURATION = 86400.0
#: most repetitions per instance of bench mpc / planner (the fastest is kept: more add nothing)
MAX_REPS = 1000


def cmd_bench(args) -> int:
    check_bench(args, args.parser.error)
    if args.component == "target":
        from .devtools import target
        return target.main(args)
    if args.component == "mavlink":
        from .sim.mavlink_loop import CompanionError
        from .devtools import bench_mavlink
        try:
            return bench_mavlink.main(args)
        except CompanionError as exc:
            return _error(exc)
    from .devtools import bench
    return bench.main(args)


def _error(message) -> int:
    """One line `error: MESSAGE` on stderr (a message of several lines joined); the exit status of
    an input error."""
    text = " ".join(ln.strip() for ln in str(message).splitlines() if ln.strip())
    print(f"error: {text}", file=sys.stderr)
    return 2


def _input_errors() -> tuple:
    """The exceptions that are errors of the input, reported as one line."""
    from .sim.waypoints import WaypointError
    from .workflows.identify import LogError
    return (cfgmod.ConfigError, _extras.MissingExtra, WaypointError, LogError)


def main(argv=None) -> int:
    ap = build_parser()
    args, extra = ap.parse_known_args(argv)
    if extra:                       # named by the command's parser, whose --help lists the options
        getattr(args, "parser", ap).error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        check_outputs(args, args.parser.error)
        _extras.check_command(args)
        return args.func(args)
    except _input_errors() as exc:
        return _error(exc)
    except OSError as exc:          # a file the command could not read or write
        where = f"{exc.filename}: " if exc.filename else ""
        return _error(f"{where}{exc.strerror or exc}")
    except generate.GENERATOR_FAILURES as exc:
        if not generate.raised_by_generator(exc):
            raise
        label = getattr(args, "config_label", None) or (str(args.config) if getattr(args, "config", None) else "default")
        return _error(generate.generator_failure(f"configuration {label}", exc))
