"""One mission from the command line (`simulate --trajectory/--waypoints`): fly it on the chosen
plant and path (python, module, mavlink), score it against the open-loop plan, print, write its
JSON and plot.  run_case is the one mission that evaluate and campaign fly too."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .._extras import check
from ..generator import config as cfgmod
from ..sim import closedloop as cl
from ..sim import metrics
from ..sim import waypoints as wpmod
from ..sim.faults import fly_kwargs
from ..sim.openloop import plan_open_loop
from ..sim.plant import wind_force
from .generate import derive_checked

TAIL = 2.0          # [s] flown (and scored) after the last waypoint
SWING = {"theta_l": 3, "phi_l": 4, "dtheta_l": 8, "dphi_l": 9}

def _stats(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"median": float(np.median(a)), "max": float(np.max(a))} if a.size else {"median": None, "max": None}


def _counts(a) -> dict:
    return {str(int(k)): int(v) for k, v in zip(*np.unique(np.asarray(a, dtype=int), return_counts=True))}


def run_case(cfg: cfgmod.Config, wp: np.ndarray, *, feedback: str = "estimated", seed: int = 0,
             gen_dir: Path | None = None, ol_dir: Path | None = None, plant_cfg=None, jitter=None,
             latency: float = 0.0, keep: bool = False, plant: str = "rigid", precision: str = "double",
             duration: float | None = None, through: str = "python", events=None, mujoco_params=None,
             **fly_extra) -> dict:
    """One mission and its metrics (JSON-ready); with keep, also the records for plots.
    precision: the build flown (filter, MPC and planner); the open-loop baseline is always the
    double build (an offline reference, not flown), so rmse_ol is the same for both precisions.
    duration: flown (and scored) time [s]; default the last waypoint + TAIL.
    fly_extra goes to closedloop.fly (sensors, force: the fault scenarios of sim/faults.py);
    mujoco_params (sim/mujoco_plant.MujocoParams: wind, gust, cable mass, attitude gain) to the
    MuJoCo plant of every path."""
    duration = float(wp[-1, 0]) + TAIL if duration is None else float(duration)
    # the OL plan first (a mission it cannot plan stops before the flight: UnreachableError names
    # the waypoint); it sees the same waypoints as the closed loop's planner, hold waypoints included
    ol = plan_open_loop(cfg, cl.with_hold(wp, duration + 1.0), gen_dir=ol_dir, precision="double", n_user=len(wp))
    module_info = mavlink_info = None
    if through == "module":
        from ..sim import module_loop
        if plant_cfg is not None or jitter is not None or latency or fly_extra or feedback != "estimated":
            raise ValueError("--through module flies the default plant with the module's own filter only")
        rec, module_info = module_loop.fly(cfg, duration, waypoints=wp, seed=seed, plant=plant, precision=precision,
                                           gen_dir=gen_dir, events=events, mujoco_params=mujoco_params)
    elif through == "mavlink":
        from ..sim import mavlink_loop
        if plant_cfg is not None or jitter is not None or latency or feedback != "estimated":
            raise ValueError("--through mavlink flies the default plant with the companion's own filter only")
        rec, mavlink_info = mavlink_loop.fly(cfg, duration, waypoints=wp, seed=seed, plant=plant, precision=precision,
                                             gen_dir=gen_dir, events=events, mujoco_params=mujoco_params, **fly_extra)
    else:
        rec = cl.fly(cfg, duration, waypoints=wp, feedback=feedback, seed=seed, gen_dir=gen_dir,
                     plant_cfg=plant_cfg, jitter=jitter, latency=latency, plant=plant, precision=precision,
                     mujoco_params=mujoco_params, **fly_extra)
    out_plant = plant
    g = metrics.grid(cfg.planner.sampling_time, duration)
    out = tracking(wp, g, ol.payload[:len(g)], rec.t, rec.payload)
    out["final_offset_m"] = metrics.final_offset(rec.t, rec.payload, wp[-1, 1:4])
    out["est_rmse"] = {k: metrics.state_rmse(rec.x_true[:, i], rec.x_est[:, i]) for k, i in SWING.items()}
    if module_info is not None:
        out["module"] = {k: v for k, v in module_info.items() if k not in ("ref_jumps", "yaw_true", "log")}
    if mavlink_info is not None:
        out["link"] = mavlink_info["link"]
        out["mavlink"] = {k: v for k, v in mavlink_info.items() if k != "link"}
    out["finite"] = bool(np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)))
    # the filter's mismatch guard: verdict at the end, first declared [s] (None: never); the Python loop's filter
    out["guard"] = cl.guard_summary(rec.t, rec.guard) if getattr(rec, "guard", None) else None
    out["solvers"] = {
        "kf": {"status_counts": _counts(rec.kf_status), "time_us": _stats(rec.kf_time_us), **rec.kf_gate},
        "mpc": {"status_counts": _counts(rec.mpc_status), "iterations": _stats(rec.mpc_iterations),
                "time_us": _stats(rec.mpc_time_us)},
        "planner": {"status_counts": _counts(rec.planner["status"]), "iterations": _stats(rec.planner["iterations"]),
                    "time_ms": _stats(rec.planner["solve_ms"])},
    }
    out["feedback"] = feedback
    out["plant"] = out_plant
    out["precision"] = precision
    out["component_precision"] = rec.precision      # read off the loaded libraries
    out["ol_precision"] = "double"
    out["seed"] = seed
    out["latency_s"] = latency
    out["jitter_s"] = None if jitter is None else [float(v) for v in jitter]
    pm = (plant_cfg or cfg).model
    out["plant_model"] = {"payload_mass": pm.payload_mass, "cable_length": pm.cable_length}
    out["duration_s"] = duration
    out["steps"] = int(rec.t.size)
    out["rmse_sampling"] = (f"grid of {cfg.planner.sampling_time:g} s from 0 to the last waypoint + {TAIL:g} s, "
                            "zero-order-hold waypoints, payload position of the nonlinear plant")
    if keep:
        out["_rec"], out["_ol"], out["_grid"] = rec, (ol.payload.copy(), ol.weight.copy()), g
    return out


def tracking(wp, g, payload_ol, t, payload) -> dict:
    """metrics.tracking, with Delta_RMSE None (JSON null) where it is undefined: an open-loop plan
    on the reference all along (RMSE_OL = 0: a mission whose waypoints are all at the start)."""
    ref = metrics.zoh_reference(wp, g)
    r_ol = metrics.rmse(ref, payload_ol)
    if r_ol > 0.0:
        return metrics.tracking(wp, g, payload_ol, t, payload)
    return {"rmse_ol": r_ol, "rmse_exec": metrics.rmse(ref, metrics.resample(t, payload, g)), "delta_rmse_pct": None}


def _delta(res: dict) -> str:
    d = res["delta_rmse_pct"]
    return "undefined (RMSE OL plan 0: the open-loop plan is on the waypoints all along)" if d is None else f"{d:+.2f} %"


def load_trajectory(args) -> tuple[str, np.ndarray]:
    if args.waypoints is not None:
        return args.waypoints.stem, wpmod.load_csv(args.waypoints)
    if args.dt is None:            # a committed trajectory with its own times (holdout)
        return args.trajectory, wpmod.builtin(args.trajectory)
    return f"{args.trajectory}_dt{args.dt:g}", wpmod.builtin(args.trajectory, args.dt)


def mission_source(args) -> str:
    """The mission as the command line gave it, for error messages."""
    if args.waypoints is not None:
        return str(args.waypoints)
    return f"--trajectory {args.trajectory}" + ("" if args.dt is None else f" --dt {args.dt:g}")


def mpc_iterations_text(it_max) -> str:
    """The MPC's largest active-set iteration count of a flight, and what it means."""
    if it_max is None:
        return "no solve recorded"
    if it_max == 0:
        return ("active-set iterations max 0: the warm-started working set was optimal in every solve, no constraint "
                "entered or left it")
    return (f"active-set iterations max {it_max:.0f}: constraint rows added to or removed from the warm-started "
            "working set in the busiest solve")


def plot_case(res: dict, wp: np.ndarray, path: Path, title: str):
    check("sim", "matplotlib", what="plotting")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rec, (ol, _), g = res["_rec"], res["_ol"], res["_grid"]
    fig = plt.figure(figsize=(12, 8))
    ax = fig.add_subplot(2, 2, 1)
    ax.plot(wp[:, 1], wp[:, 2], "ks", label="waypoints")
    ax.plot(ol[:len(g), 0], ol[:len(g), 1], "C1--", label="OL plan")
    ax.plot(rec.payload[:, 0], rec.payload[:, 1], "C0", label="payload (flown)")
    ax.plot(rec.x_true[:, 0], rec.x_true[:, 1], "C2", lw=0.7, alpha=0.6, label="UAV")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.legend(fontsize=8)
    ax.set_title(title)
    ref = metrics.zoh_reference(wp, rec.t)
    for j, name in enumerate(("x", "y", "z")):
        ax = fig.add_subplot(4, 2, 2 + 2 * j)
        ax.plot(rec.t, ref[:, j], "k", lw=0.8, label="ZOH reference")
        ax.plot(g, ol[:len(g), j], "C1--", lw=1, label="OL plan")
        ax.plot(rec.t, rec.payload[:, j], "C0", lw=1, label="payload")
        ax.set_ylabel(f"{name}_l [m]")
        if j == 0:
            ax.legend(fontsize=7, loc="upper right")
    ax = fig.add_subplot(4, 2, 8)
    ax.plot(rec.t, rec.x_true[:, 3], "C3", lw=1, label="theta_l true")
    ax.plot(rec.t, rec.x_est[:, 3], "C3:", lw=1, label="theta_l est.")
    ax.plot(rec.t, rec.x_true[:, 4], "C4", lw=1, label="phi_l true")
    ax.plot(rec.t, rec.x_est[:, 4], "C4:", lw=1, label="phi_l est.")
    ax.set_ylabel("swing [rad]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=7, ncol=2)
    ax = fig.add_subplot(2, 2, 3)
    ax.axis("off")
    e = res["est_rmse"]
    ax.text(0, 0.95, "\n".join([
        f"RMSE OL plan   {res['rmse_ol']:.3f} m", f"RMSE executed  {res['rmse_exec']:.3f} m",
        f"Delta_RMSE     {_delta(res)}  ({res['feedback']} feedback)",
        f"est. RMSE theta_l {e['theta_l']:.3f} rad, phi_l {e['phi_l']:.3f} rad",
        f"          dtheta_l {e['dtheta_l']:.3f} rad/s, dphi_l {e['dphi_l']:.3f} rad/s",
        f"MPC  {res['solvers']['mpc']['time_us']['median']:.0f} us median (Python loop, cffi), statuses "
        f"{res['solvers']['mpc']['status_counts']}",
        f"planner {res['solvers']['planner']['time_ms']['median']:.1f} ms median, statuses "
        f"{res['solvers']['planner']['status_counts']}"]), family="monospace", va="top", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def public(res: dict) -> dict:
    return {k: v for k, v in res.items() if not k.startswith("_")}


def conditions(args, cfg, plant_cfg=None) -> tuple[dict, dict]:
    """The plant and sensor conditions of `simulate` (--wind, --turbulence, --cable-mass,
    --attitude-gain/--attitude-tau, --noise-scale; cli.check_conditions has checked them) as keyword
    arguments of run_case (mujoco_params; force on the rigid plant) and as their JSON record
    (the values in effect, defaults included). The sensors are scaled in main."""
    from ..sim.mujoco_plant import MujocoParams
    from ..sim.turbulence import DrydenGust
    wind = tuple(getattr(args, "wind", None) or (0.0, 0.0, 0.0))
    level = getattr(args, "turbulence", None)
    k_att = getattr(args, "k_att", None)
    cable_mass = getattr(args, "cable_mass", None)
    scale = getattr(args, "noise_scale", None)
    rec = {"wind_mps": [float(v) for v in wind], "wind_frame": "model world frame: x, y horizontal, z up",
           "turbulence": None, "noise_scale": 1.0 if scale is None else float(scale)}
    kw = {}
    if args.plant == "mujoco":
        dflt = MujocoParams()
        gust = None if level is None else DrydenGust(level, wind, dt=dflt.timestep, seed=args.seed)
        changed = {k: v for k, v in (("wind", wind if any(wind) else None), ("gust", gust),
                                     ("cable_mass", cable_mass), ("k_att", k_att)) if v is not None}
        if changed:
            kw["mujoco_params"] = MujocoParams(**changed)
        q = kw.get("mujoco_params", dflt)
        rec.update(cable_mass_kg=q.cable_mass, k_att_per_s=q.k_att, attitude_tau_s=1.0 / q.k_att)
    else:
        gust = None if level is None else DrydenGust(level, wind, dt=1.0 / cfg.mpc.rate, seed=args.seed)
        if any(wind) or gust is not None:
            kw["force"] = wind_force((plant_cfg or cfg).model, wind, gust)
        rec.update(cable_mass_kg=None, k_att_per_s=None, attitude_tau_s=None,
                   wind_applied_as="external force d_uav w on the UAV and d_l w on the payload, held over each loop "
                                   "step")
    if gust is not None:
        rec["turbulence"] = gust.describe()
    return kw, rec


def _json_array(o):
    """json.dumps's fallback: numpy arrays (--through mavlink's per-cycle record) as lists."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"Object of type {type(o).__name__} is not JSON serializable")


def plant_config(cfg, args):
    """The plant's configuration under --plant-payload-mass/--plant-cable-length (None without
    them): the generated code's configuration with the values given, validated by the schema."""
    if args.plant_payload_mass is None and args.plant_cable_length is None:
        return None
    opts = "/".join(f"{o} {v:g}" for o, v in (("--plant-payload-mass", args.plant_payload_mass),
                                                ("--plant-cable-length", args.plant_cable_length)) if v is not None)
    try:
        plant = cfgmod.load(args.config,
                            payload_mass=cfg.model.payload_mass if args.plant_payload_mass is None else args.plant_payload_mass,
                            cable_length=cfg.model.cable_length if args.plant_cable_length is None else args.plant_cable_length)
        derive_checked(plant, "the plant's configuration")      # as the loop derives it, before the flight
    except cfgmod.ConfigError as exc:
        raise cfgmod.ConfigError(f"{opts}: {exc}") from None
    return plant


def main(cfg, args, plant_cfg=None) -> int:
    """A mission from the command line (cli.py has refused every option that cannot apply to it);
    plant_cfg: the plant's configuration under --plant-payload-mass/--plant-cable-length."""
    name, wp = load_trajectory(args)
    t0 = time.time()
    extra = {}
    if args.fault is not None:
        extra = fly_kwargs(args.fault, cfg, args.seed)
        plant_cfg = extra.pop("plant_cfg", plant_cfg)
    cond_kw, cond = conditions(args, cfg, plant_cfg)
    extra.update(cond_kw)
    if getattr(args, "noise_scale", None) is not None:
        from ..sim.sensors import SensorModel, scaled
        extra["sensors"] = scaled(extra.get("sensors") or SensorModel(seed=args.seed), args.noise_scale)
    if args.jitter:
        extra["jitter"] = tuple(args.jitter)
    if args.latency is not None:
        extra["latency"] = args.latency
    if args.through == "mavlink":
        extra["lockstep"] = not args.realtime
    try:
        res = run_case(cfg, wp, feedback=args.feedback, seed=args.seed, gen_dir=args.gen_dir,
                       keep=args.plot is not None or getattr(args, "log", None) is not None, plant_cfg=plant_cfg, plant=args.plant, precision=args.precision,
                       duration=args.duration, through=args.through, **extra)
    except wpmod.WaypointError as exc:      # a mission the open-loop baseline cannot plan: name it
        raise wpmod.WaypointError(f"{mission_source(args)}: {exc}") from None
    res["fault"] = args.fault
    res["conditions"] = cond
    # what the generated code was generated from: the configuration and the command-line overrides
    res["config"] = {"name": cfg.name, "file": str(args.config) if args.config is not None else None,
                     "overrides": dict(getattr(args, "config_overrides", None) or {}), "digest": cfg.digest()}
    print(f"{name}: {len(wp)} waypoints, {res['duration_s']:.1f} s flown, {args.precision} build, {args.feedback} feedback, "
          f"{args.plant} plant, config {cfg.name} "
          f"(m_l {cfg.model.payload_mass:g} kg, l {cfg.model.cable_length:g} m), {time.time() - t0:.1f} s wall")
    if plant_cfg is not None:
        print(f"  plant: m_l {plant_cfg.model.payload_mass:g} kg, l {plant_cfg.model.cable_length:g} m (mismatch)")
    print(f"  RMSE OL plan {res['rmse_ol']:.3f} m, executed {res['rmse_exec']:.3f} m, Delta_RMSE {_delta(res)}")
    print(f"  final offset {100 * res['final_offset_m']:.2f} cm (mean distance of the payload from the last waypoint "
          f"over the last {metrics.FINAL_WINDOW:g} s)")
    if cond_kw or cond["noise_scale"] != 1.0:
        tb = cond["turbulence"]
        print(f"  conditions: wind {cond['wind_mps']} m/s" +
              ("" if tb is None else f", turbulence {tb['level']} (sigma_u {tb['sigma_u']:.2f}, sigma_w {tb['sigma_w']:.2f} m/s)") +
              ("" if cond["cable_mass_kg"] is None else f", cable {cond['cable_mass_kg']:g} kg, k_att {cond['k_att_per_s']:g} 1/s") +
              f", noise x{cond['noise_scale']:g}")
    if "module" in res:
        m = res["module"]
        print(f"  through the PX4 module: mode transitions {m['transitions']}, fallbacks {m['fallback_transitions']}, "
              f"plans {m['plans_committed']} committed / {m['plans_discarded']} dropped")
        for p in m["perf"]:
            print(f"    perf {p['name']}: {p['events']} events, CPU mean {p['cpu_mean_us']:.1f} us, max {p['cpu_max_us']:.1f} us")
    if "link" in res:
        lk, mv = res["link"], res["mavlink"]
        c = mv["companion"]
        lat = lk["latency_ms"]
        print(f"  over MAVLink ({'lock-step' if mv['lockstep'] else 'real time'}): {lk['vehicle_received'].get('SET_ATTITUDE_TARGET', 0)} "
              f"setpoints received by the vehicle, {lk['vehicle_sent'].get('ODOMETRY', 0)} ODOMETRY sent; latency position -> "
              f"setpoint median {lat['median']:.3f} ms, p99 {lat['p99']:.3f} ms; companion CPU {100 * c['cpu_fraction']:.1f} %; "
              f"dropped {lk['dropped']['vehicle_to_companion']} / {lk['dropped']['companion_to_vehicle']} (to / from the companion)")
    e = res["est_rmse"]
    print(f"  estimation RMSE: theta_l {e['theta_l']:.4f} rad, phi_l {e['phi_l']:.4f} rad, "
          f"dtheta_l {e['dtheta_l']:.4f} rad/s, dphi_l {e['dphi_l']:.4f} rad/s")
    s = res["solvers"]
    print(f"  statuses: kf {s['kf']['status_counts']}, mpc {s['mpc']['status_counts']} "
          f"({mpc_iterations_text(s['mpc']['iterations']['max'])}), planner {s['planner']['status_counts']} (iterations max "
          f"{s['planner']['iterations']['max']:.0f}, " +
          (f"{s['planner']['time_ms']['max']:.1f} ms max)" if s['planner']['time_ms']['max'] is not None
           else "solve times in the module's perf counters)"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(dict(public(res), trajectory=name), indent=1, default=_json_array) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        plot_case(res, wp, args.plot, f"{name}, {args.feedback} feedback, {args.precision}")
        print(f"wrote {args.plot}")
    if getattr(args, "log", None) is not None:      # what a vehicle logs (sim/flightlog.py), for identify
        from ..sim import flightlog
        from ..sim.sensors import SensorModel
        log = flightlog.from_loop(res["_rec"], cfg.hover_thrust, extra.get("sensors") or SensorModel(seed=args.seed),
                                  seed=args.seed)
        print(f"wrote {flightlog.save(log, args.log)} (the flight's log: {len(log.t)} samples)")
    ok = res["finite"] and set(s["mpc"]["status_counts"]) <= {"0", "1", "2", "3"}
    return 0 if ok else 1
