"""The open-loop (OL) baseline of the paper's evaluation: the same MPCC problem solved over the
whole sparse reference at once, by a planner that the same generator emits for a horizon that
covers the whole trajectory (not a second implementation)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..generator import config as cfgmod
from ..generator.config import Config
from ..generator import derive
from ..host.handles import Planner
from ..generator import render_to_dir
from .waypoints import WaypointError


class UnreachableError(WaypointError):
    """The open-loop planner found no plan through the waypoints; the message names the most
    demanding waypoint and the bound it needs most of."""


def ol_config(cfg: Config, waypoints: np.ndarray, tail: float = 3.0, n_user: int | None = None) -> Config:
    """cfg with the planner's horizon covering the last waypoint plus `tail` seconds and room for
    every waypoint.  A mission longer than the schema's largest horizon raises WaypointError
    naming the last of the first n_user waypoints (default all: the mission without its hold)."""
    ts = cfg.planner.sampling_time
    t_end = float(waypoints[-1, 0]) + tail
    n = max(int(math.ceil(t_end / ts)), 1)
    try:
        cfgmod.horizon("planner.horizon", n)
    except cfgmod.ConfigError as exc:
        t_last = float(waypoints[(n_user or len(waypoints)) - 1, 0])
        raise WaypointError(f"last waypoint at t = {t_last:g} s: the mission is too long for the open-loop baseline, "
                            f"which plans it whole at once, to t = {t_end:g} s in {n} steps of planner.sampling_time = "
                            f"{ts:g} s ({exc})") from None
    planner = dataclasses.replace(cfg.planner, horizon=n, max_waypoints=max(len(waypoints), 1))
    # the baseline is planned in still air, whatever the estimator: the paper's design (no
    # disturbance states), so one baseline serves every estimator.disturbance
    estimator = dataclasses.replace(cfg.estimator, disturbance="none")
    return dataclasses.replace(cfg, planner=planner, estimator=estimator)


def move_demands(cfg: Config, dxy: float, dz: float, T: float) -> dict:
    """What a rest-to-rest move of dxy [m] horizontally and dz [m] vertically in T [s] needs at its
    least demanding (bang-bang: accelerate for T/2, brake for T/2: peak acceleration 4 d / T^2,
    peak speed 2 d / T), against what the configuration allows: bound -> (needed, allowed, unit,
    what allows it).  tilt: a steady horizontal acceleration a leans the vehicle by atan(a / g),
    so a <= g tan(planner.tilt_bound); thrust: the vertical acceleration within mpc.thrust_bounds
    (ratios of hover: (lo - 1) g <= a_z <= (hi - 1) g; the tilt's share of the thrust ignored);
    speed: the MPC's per-axis velocity bound (soft)."""
    g = cfg.model.gravity
    lo, hi = cfg.mpc.thrust_bounds
    T = max(T, 1e-300)
    return {
        "tilt": (4.0 * dxy / T**2, g * math.tan(cfg.planner.tilt_bound), "m/s^2",
                 f"horizontal acceleration; g tan(planner.tilt_bound = {cfg.planner.tilt_bound:g} rad)"),
        "thrust": (4.0 * abs(dz) / T**2, g * ((hi - 1.0) if dz >= 0 else (1.0 - lo)), "m/s^2",
                   f"vertical acceleration {'up' if dz >= 0 else 'down'}; mpc.thrust_bounds = [{lo:g}, {hi:g}] x hover, "
                   f"{'(hi - 1) g' if dz >= 0 else '(1 - lo) g'}"),
        "speed": (2.0 * max(dxy, abs(dz)) / T, cfg.mpc.velocity_bound, "m/s", "peak speed; mpc.velocity_bound"),
    }


def hardest_move(cfg: Config, waypoints: np.ndarray, start=None) -> dict:
    """The move between successive waypoints (from the start position, the payload hanging below
    the UAV at the origin, at t = 0) that needs the largest fraction of a bound (move_demands)."""
    start = np.array([0.0, 0.0, -cfg.model.cable_length]) if start is None else np.asarray(start, dtype=float)
    prev_t, prev = 0.0, start
    worst = None
    for k, row in enumerate(np.asarray(waypoints, dtype=float)):
        d = [float(v) for v in row[1:4] - prev]
        T = float(row[0] - prev_t)
        for bound, (need, allow, unit, what) in move_demands(cfg, math.hypot(d[0], d[1]), d[2], T).items():
            use = need / allow if allow > 0 else math.inf
            if worst is None or use > worst["use"]:
                worst = {"index": k, "t": float(row[0]), "position": row[1:4].copy(), "from_t": prev_t,
                         "from": prev.copy(), "distance": math.hypot(*d), "duration": T, "bound": bound,
                         "needed": need, "allowed": allow, "unit": unit, "what": what, "use": use}
        prev_t, prev = float(row[0]), row[1:4]
    return worst


def _xyz(p) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in p) + ") m"


def unreachable_message(cfg: Config, waypoints: np.ndarray, status: str, n_user: int | None = None) -> str:
    """One line: the planner's status, the most demanding waypoint (k of M, counted from 1; time,
    position) and the bound it needs most of, with the numbers."""
    wp = np.asarray(waypoints, dtype=float)
    mission = wp[:n_user] if n_user else wp
    w = hardest_move(cfg, mission)
    frm = "the start" if w["index"] == 0 else f"waypoint {w['index']}"
    head = (f"the open-loop planner found no plan through the waypoints ({status}, planner.max_iterations = "
            f"{cfg.planner.max_iterations}); ")
    move = (f"waypoint {w['index'] + 1} of {len(mission)} (t = {w['t']:g} s, at {_xyz(w['position'])}) is {w['distance']:.4g} m from {frm} "
            f"{_xyz(w['from'])} in {w['duration']:.4g} s")
    if w["use"] > 1.0:
        return (head + move + f": a rest-to-rest move needs a {w['what'].split(';')[0]} of {w['needed']:.4g} {w['unit']}, "
                f"{w['use']:.3g} x the {w['bound']} bound {w['allowed']:.4g} {w['unit']} ({w['what'].split('; ', 1)[1]}); "
                "move it closer or later")
    return (head + f"no move needs more than a bound allows (the most demanding: {move}, "
            f"{100 * w['use']:.0f} % of the {w['bound']} bound {w['allowed']:.4g} {w['unit']})")


def plan_open_loop(cfg: Config, waypoints: np.ndarray, xi0=None, gen_dir: Path | None = None,
                   precision: str = "double", n_user: int | None = None) -> Planner:
    """Generate the long-horizon planner and solve once from xi0 (hover by default).  Returns the
    handle, whose .payload / .traj / .ref hold the OL plan at the planner's sampling time.
    A solve that does not end OPTIMAL raises UnreachableError naming the most demanding of the
    first n_user waypoints (default all; the rest are the hold appended after the mission)."""
    wp = np.asarray(waypoints, dtype=float)
    problem = derive(ol_config(cfg, wp, n_user=n_user))
    pl = Planner(render_to_dir(problem, precision, gen_dir))
    if xi0 is None:
        xi0 = np.concatenate([problem.model.x_hover, problem.model.u_hover])
    st, _ = pl.solve(xi0, wp)
    if st != 0:
        raise UnreachableError(unreachable_message(cfg, wp, pl.status_names[st], n_user))
    return pl
