"""Closed loop on the reference plant with the generated filter, MPC and planner (through cffi).

Per loop step (10 ms nominal; optionally jittered): the plant (RK4 at 1 kHz or finer) advances
under the commands applied (optionally delayed by a command latency); the sensors are sampled;
the filter predicts with the measured interval and the command sent, then updates; the MPC is fed
the estimate (or, for ground-truth runs, the true state), the command sent last and the reference
for its stages 1..N.  With a planner (mission mode) the reference comes from the current plan:
every planning period (1 s) the planner starts from the MPC's predicted state at t + t_plan and
its plan replaces the current one at t + t_plan (the simulated computation time).  A failed
planner solve (any status but OPTIMAL / ITER_LIMIT) replaces nothing: the MPC keeps tracking the
previous plan in time, and past that plan's last waypoint it holds that waypoint (hover thrust).
Without a planner the reference is a given function of time (used by tests and the MPC benchmark).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..generator.config import Config
from ..generator import Problem, derive
from ..host.handles import KalmanFilter, Mpc, Planner
from ..generator import render_to_dir
from .plant import Plant
from .sensors import SensorModel


def step_reference(waypoints: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Zero-order hold of timed payload waypoints (rows t, x, y, z)."""
    from .metrics import zoh_reference
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 4:
        raise ValueError("waypoints: expected rows of t, x, y, z")
    return lambda times: zoh_reference(wp, np.atleast_1d(times))


def square_waypoints(spacing: float, steps: int = 8, side: float = 5.0, z: float = -2.0) -> np.ndarray:
    """The square trajectory (as committed in codegen/trajectories/square_dt*.csv)."""
    moves = [(side, 0.0), (0.0, side), (-side, 0.0), (0.0, -side)]
    pts = [(0.0, 0.0)]
    for k in range(steps):
        dx, dy = moves[k % 4]
        pts.append((pts[-1][0] + dx, pts[-1][1] + dy))
    return np.array([[spacing * (i + 1), x, y, z] for i, (x, y) in enumerate(pts)])


def with_hold(waypoints: np.ndarray, until: float, period: float = 1.0) -> np.ndarray:
    """The waypoints followed by the last position repeated every `period` seconds until `until`
    (the planner's weights fade after the last waypoint; the hold keeps the payload there)."""
    wp = np.asarray(waypoints, dtype=float)
    t = wp[-1, 0] + period
    extra = []
    while t <= until:
        extra.append([t, *wp[-1, 1:4]])
        t += period
    return np.vstack([wp, extra]) if extra else wp


@dataclass
class Plan:
    """A plan handed to the MPC: payload position and command per planner stage from t_start."""
    t_start: float
    ts: float
    payload: np.ndarray   # (N+1) x 3
    u: np.ndarray         # (N+1) x 3
    hold_t: float = np.inf                 # [s] time of the last waypoint within the plan's horizon
    hold: np.ndarray | None = None         # [payload position (3); hover command (3)] held after hold_t

    def reference(self, times: np.ndarray) -> np.ndarray:
        """(len(times) x 6) [payload position; u], linear in time between stages, held at the start;
        from hold_t on (only reached when replanning failed) the last waypoint with the steady-state command
        (hover, or under the disturbance the plan started from)."""
        times = np.asarray(times)
        s = np.clip((times - self.t_start) / self.ts, 0.0, self.payload.shape[0] - 1.0)
        i0 = np.floor(s).astype(int)
        i1 = np.minimum(i0 + 1, self.payload.shape[0] - 1)
        a = (s - i0)[:, None]
        both = np.hstack([self.payload, self.u])
        out = (1 - a) * both[i0] + a * both[i1]
        if self.hold is not None:
            out[times >= self.hold_t] = self.hold
        return out


@dataclass
class LoopRecord:
    t: np.ndarray
    x_true: np.ndarray
    x_est: np.ndarray
    u: np.ndarray
    payload: np.ndarray
    ref: np.ndarray
    mpc_status: np.ndarray
    mpc_iterations: np.ndarray
    kf_status: np.ndarray
    mpc_time_us: np.ndarray
    kf_time_us: np.ndarray
    kf_P_trace: np.ndarray = None                       # trace of the filter covariance per step
    planner: dict = field(default_factory=dict)        # statuses, iterations, solve times [ms]
    kf_gate: dict = field(default_factory=dict)        # filter gate counters at the end [position, attitude]
    qp_instances: list = field(default_factory=list)   # (x_fb, u_last, ref) per step, if recorded
    plans: list = field(default_factory=list)          # every plan handed to the MPC (Plan), in order
    precision: dict = field(default_factory=dict)      # real type of each component flown (from the libraries)
    guard: dict = field(default_factory=dict)          # the filter's mismatch guard per step (guard_summary)


def _select_waypoints(wp: np.ndarray, t0: float, horizon: float, cap: int) -> np.ndarray:
    """The waypoints relative to a planning start t0 that matter for [t0, t0 + horizon]: from the
    last one at or before t0 - 1 s to the first beyond the horizon, at most `cap`."""
    rel = wp.copy()
    rel[:, 0] -= t0
    lo = max(0, int(np.searchsorted(rel[:, 0], -1.0, side="right")) - 1)
    hi = int(np.searchsorted(rel[:, 0], horizon + 1.0, side="right")) + 1
    return rel[lo:min(hi, len(rel), lo + cap)]


def fly(cfg: Config, duration: float, *, reference: Callable[[np.ndarray], np.ndarray] | None = None,
        waypoints: np.ndarray | None = None, feedback: str = "estimated", precision: str = "double",
        seed: int = 0, problem: Problem | None = None, gen_dir: Path | None = None, record_qp: bool = False,
        sensors: SensorModel | None = None, plant_cfg: Config | None = None,
        jitter: tuple[float, float] | None = None, latency: float = 0.0, plant: str = "rigid",
        mujoco_params=None, force: Callable[[float], np.ndarray] | None = None,
        waypoint_fault: Callable[[float, np.ndarray], np.ndarray] | None = None) -> LoopRecord:
    """Fly `duration` seconds: with `waypoints` through the planner (mission), else tracking the
    reference function `reference(times) -> (len x 3)` payload positions directly.  plant: "rigid"
    (the controller's own nonlinear model, RK4) or "mujoco" (multi-link cable, real attitude loop).
    waypoint_fault(t, waypoints) -> waypoints corrupts what the planner is handed at time t.
    precision: the build ("double" or "float") of all three components flown: filter, MPC and
    planner come from one rendering in that precision (checked against each loaded library)."""
    if feedback not in ("estimated", "ground-truth"):
        raise ValueError(f"feedback: expected 'estimated' or 'ground-truth', got {feedback!r}")
    if (reference is None) == (waypoints is None):
        raise ValueError("give exactly one of reference and waypoints")
    if precision not in ("double", "float"):
        raise ValueError(f"precision: expected 'double' or 'float', got {precision!r}")
    problem = problem or derive(cfg)
    gen = render_to_dir(problem, precision, gen_dir)
    kf, mpc = KalmanFilter(gen), Mpc(gen)
    planner = Planner(gen) if waypoints is not None else None
    built = {"kf": kf.real, "mpc": mpc.real, **({"planner": planner.real} if planner is not None else {})}
    if set(built.values()) != {precision}:      # each handle reads its real type off the built library
        raise RuntimeError(f"asked for the {precision} build, loaded {built}")
    plant_model = problem.model if plant_cfg is None else derive(plant_cfg).model
    if plant == "rigid":
        plant = Plant(plant_model)
    elif plant == "mujoco":
        from .mujoco_plant import MujocoPlant
        plant = MujocoPlant(plant_model, mujoco_params)
    else:
        raise ValueError(f"plant: expected 'rigid' or 'mujoco', got {plant!r}")
    sensors = sensors or SensorModel(seed=seed)
    rng = np.random.default_rng(seed + 7)
    dt_nom = 1.0 / cfg.mpc.rate
    N, ts = cfg.mpc.horizon, cfg.mpc.sampling_time
    u_sent = problem.model.u_hover.copy()
    # estimator.disturbance: the filter's state gains d (nd entries, last); the MPC takes it whole,
    # the planner plans from [x; d; u]; where the loop holds a point, the command is the steady
    # state under d (sp_mpc_command_target), hover without it
    NXM = 13
    nd = len(kf.x) - NXM
    if mpc.nd != nd or (planner is not None and planner.nd != nd):
        raise RuntimeError(f"the filter estimates {nd} disturbances, the MPC takes {mpc.nd}"
                           + ("" if planner is None else f", the planner {planner.nd}"))

    def u_target(d):
        return mpc.command_target(d)[0] if nd else problem.model.u_hover.copy()
    pending_u: list[tuple[float, np.ndarray]] = []       # (time it takes effect, command)
    u_applied = u_sent.copy()
    stage_offsets = ts * np.arange(1, N + 1)

    # mission: plans from the planner; the first one from the initial state, available at once
    plan, pending_plan, next_plan_t = None, None, 0.0
    pstat = {"status": [], "iterations": [], "solve_ms": []}
    t_plan = cfg.planner.t_plan
    period = 1.0 / cfg.planner.rate
    if waypoints is not None:
        wp_all = with_hold(waypoints, duration + cfg.planner.horizon * ts + 2.0)

    def make_plan(xi0, t_start):
        horizon = cfg.planner.horizon * cfg.planner.sampling_time
        sel = _select_waypoints(wp_all, t_start, horizon, cfg.planner.max_waypoints)
        handed = sel if waypoint_fault is None else waypoint_fault(t_start, sel.copy())
        c0 = time.perf_counter()
        st, it = planner.solve(xi0, handed)
        pstat["solve_ms"].append((time.perf_counter() - c0) * 1e3)
        pstat["status"].append(st)
        pstat["iterations"].append(it)
        if st not in (0, 1):
            return None
        inside = np.flatnonzero(sel[:, 0] <= horizon)
        hold_t, hold = np.inf, None
        if inside.size:
            hold_t = t_start + float(sel[inside[-1], 0])
            hold = np.r_[sel[inside[-1], 1:4], u_target(xi0[NXM:NXM + nd])]
        return Plan(t_start, cfg.planner.sampling_time, planner.payload.copy(),
                    planner.traj[:, planner.nx:planner.nx + 3].copy(), hold_t, hold)

    rec = {k: [] for k in ("t", "x_true", "x_est", "u", "payload", "ref", "ms", "mi", "ks", "mt", "kt", "pt", "gd")}
    qps = []
    t = 0.0
    plans = []
    if planner is not None:
        plan = make_plan(np.concatenate([plant.x, kf.x[NXM:], u_sent]), 0.0)
        plans.append(plan)
        next_plan_t = period
    while t < duration - 1e-9:
        dt = dt_nom if jitter is None else float(rng.uniform(*jitter))
        # plant over [t, t + dt]: commands take effect `latency` after they were sent
        seg_t = t
        while pending_u and pending_u[0][0] < t + dt - 1e-12:
            t_eff, u_new = pending_u.pop(0)
            if t_eff > seg_t + 1e-12:
                plant.step(u_applied, t_eff - seg_t, None if force is None else force(seg_t))
                seg_t = t_eff
            u_applied = u_new
        if t + dt - seg_t > 1e-12:
            plant.step(u_applied, t + dt - seg_t, None if force is None else force(seg_t))
        t += dt
        y, mask = sensors.measure(plant.x, t)
        c0 = time.perf_counter()
        ks = kf.step(dt, u_sent, y, mask)
        c1 = time.perf_counter()
        # ground truth: the plant's state, with the filter's disturbance estimate (not a plant state)
        x_fb = kf.x if feedback == "estimated" else np.concatenate([plant.x, kf.x[NXM:]])
        times = t + stage_offsets
        if planner is not None:
            if pending_plan is not None and t >= pending_plan.t_start - 1e-9:
                plan, pending_plan = pending_plan, None
                plans.append(plan)
            ref = (plan.reference(times) if plan is not None
                   else np.tile(np.r_[plant.payload_position(), u_target(x_fb[NXM:])], (N, 1)))
        else:
            ref = np.zeros((N, 6))
            ref[:, 0:3] = reference(times)
            ref[:, 3:6] = u_target(x_fb[NXM:])
        if record_qp:
            qps.append((x_fb.copy(), u_sent.copy(), ref.copy()))
        c2 = time.perf_counter()
        u_cmd, traj, st, it = mpc.step(x_fb, u_sent, ref)
        c3 = time.perf_counter()
        if planner is not None and t >= next_plan_t - 1e-9:
            # start from the MPC's prediction at t + t_plan (linear between its stages)
            s = t_plan / ts
            i0 = min(int(np.floor(s)), N - 1)
            xi = traj[i0] + (s - i0) * (traj[i0 + 1] - traj[i0])     # [x; u]
            new = make_plan(np.concatenate([xi[:NXM], x_fb[NXM:], xi[NXM:]]), t + t_plan)
            if new is not None:
                pending_plan = new
            next_plan_t += period
        u_sent = u_cmd.copy()
        if latency > 0.0:
            pending_u.append((t + latency, u_sent.copy()))
        else:
            u_applied = u_sent.copy()
        for k, v in (("t", t), ("x_true", plant.x.copy()), ("x_est", kf.x), ("u", u_sent),
                     ("payload", plant.payload_position()), ("ref", ref[0, 0:3]),
                     ("ms", st), ("mi", it), ("ks", ks), ("mt", (c3 - c2) * 1e6), ("kt", (c1 - c0) * 1e6),
                     ("pt", float(np.trace(kf.P))), ("gd", kf.guard())):
            rec[k].append(v)
    return LoopRecord(np.array(rec["t"]), np.array(rec["x_true"]), np.array(rec["x_est"]), np.array(rec["u"]),
                      np.array(rec["payload"]), np.array(rec["ref"]), np.array(rec["ms"]), np.array(rec["mi"]),
                      np.array(rec["ks"]), np.array(rec["mt"]), np.array(rec["kt"]),
                      kf_P_trace=np.array(rec["pt"]), planner={k: np.array(v) for k, v in pstat.items()},
                      kf_gate={k: [int(v) for v in getattr(kf.state, k)] for k in ("n_used", "n_gated", "n_forced")},
                      qp_instances=qps, plans=[p for p in plans if p is not None], precision=built,
                      guard={k: np.array([g[k] for g in rec["gd"]]) for k in GUARD_SERIES})


#: the guard's per-step series in LoopRecord.guard (KalmanFilter.guard's keys)
GUARD_SERIES = ("mismatch", "evidence", "nis_ratio", "mass_error")


def guard_summary(t: np.ndarray, guard: dict) -> dict:
    """simulate's JSON entry: the verdict at the end, the time [s] it was first declared (None if
    never), the times it fired, and the statistics' largest values."""
    m = np.asarray(guard.get("mismatch", []), dtype=bool)
    first = np.flatnonzero(m)
    return {"mismatch": bool(m[-1]) if m.size else False,
            "first_fired_s": float(t[first[0]]) if first.size else None,
            "fired": int(np.count_nonzero(m[1:] & ~m[:-1]) + (1 if m.size and m[0] else 0)),
            "nis_ratio_max": float(np.max(guard["nis_ratio"])) if m.size else None,
            "mass_error_max": float(np.max(np.abs(guard["mass_error"]))) if m.size else None}


def run(cfg: Config, reference: Callable[[np.ndarray], np.ndarray], duration: float, **kw) -> LoopRecord:
    """The loop without a planner: the MPC tracks `reference` directly."""
    return fly(cfg, duration, reference=reference, **kw)
