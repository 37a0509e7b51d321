"""Closed loop on the reference plant with the generated filter and MPC (through cffi).

Per 10 ms loop step: the plant (RK4, 1 kHz) advances under the command applied; the sensors are
sampled; the filter predicts with the measured interval and updates; the MPC is fed the estimate
(or, for ground-truth runs, the true state), the command sent last and the reference for its
stages 1..N, and its command is applied for the next interval.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config
from ..generate import Problem, derive
from ..handles import KalmanFilter, Mpc, generate_and_load
from .plant import Plant
from .sensors import SensorModel


def step_reference(waypoints: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Zero-order hold of timed payload waypoints (rows t, x, y, z): the waypoint whose time was
    reached last (the first one before it)."""
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 4:
        raise ValueError("waypoints: expected rows of t, x, y, z")

    def ref(times: np.ndarray) -> np.ndarray:
        k = np.searchsorted(wp[:, 0], np.asarray(times, dtype=float), side="right") - 1
        return wp[np.clip(k, 0, len(wp) - 1), 1:4]
    return ref


def square_waypoints(spacing: float, steps: int = 8, side: float = 5.0, z: float = -2.0) -> np.ndarray:
    """The square trajectory: 5 m steps alternating along x and y (x, y, -x, -y, ...), one
    waypoint every `spacing` seconds, payload altitude z (the payload hangs l below the UAV)."""
    moves = [(side, 0.0), (0.0, side), (-side, 0.0), (0.0, -side)]
    pts = [(0.0, 0.0)]
    for k in range(steps):
        dx, dy = moves[k % 4]
        pts.append((pts[-1][0] + dx, pts[-1][1] + dy))
    return np.array([[spacing * (i + 1), x, y, z] for i, (x, y) in enumerate(pts)])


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
    qp_instances: list = field(default_factory=list)   # (x_fb, u_last, ref) per step, if recorded


def run(cfg: Config, reference: Callable[[np.ndarray], np.ndarray], duration: float, *,
        feedback: str = "estimated", precision: str = "double", seed: int = 0,
        problem: Problem | None = None, gen_dir: Path | None = None, record_qp: bool = False,
        sensors: SensorModel | None = None) -> LoopRecord:
    if feedback not in ("estimated", "ground-truth"):
        raise ValueError(f"feedback: expected 'estimated' or 'ground-truth', got {feedback!r}")
    problem = problem or derive(cfg)
    gen = generate_and_load(problem, precision, gen_dir)
    kf = KalmanFilter(gen)
    mpc = Mpc(gen)
    plant = Plant(problem.model)
    sensors = sensors or SensorModel(seed=seed)
    dt = 1.0 / cfg.mpc.rate
    N, ts = cfg.mpc.horizon, cfg.mpc.sampling_time
    F0 = problem.model.u_hover[2]
    u_last = problem.model.u_hover.copy()
    stage_offsets = ts * np.arange(1, N + 1)

    rec = {k: [] for k in ("t", "x_true", "x_est", "u", "payload", "ref", "ms", "mi", "ks")}
    qps = []
    t = 0.0
    for _ in range(int(round(duration / dt))):
        plant.step(u_last, dt)
        t += dt
        y, mask = sensors.measure(plant.x)
        ks = kf.step(dt, u_last, y, mask)
        x_fb = kf.x if feedback == "estimated" else plant.x.copy()
        ref = np.zeros((N, 6))
        ref[:, 0:3] = reference(t + stage_offsets)
        ref[:, 5] = F0
        if record_qp:
            qps.append((x_fb.copy(), u_last.copy(), ref.copy()))
        u_cmd, _, st, it = mpc.step(x_fb, u_last, ref)
        u_last = u_cmd.copy()
        for k, v in (("t", t), ("x_true", plant.x.copy()), ("x_est", kf.x), ("u", u_last),
                     ("payload", plant.payload_position()), ("ref", reference(np.array([t]))[0]),
                     ("ms", st), ("mi", it), ("ks", ks)):
            rec[k].append(v)
    return LoopRecord(np.array(rec["t"]), np.array(rec["x_true"]), np.array(rec["x_est"]),
                      np.array(rec["u"]), np.array(rec["payload"]), np.array(rec["ref"]),
                      np.array(rec["ms"]), np.array(rec["mi"]), np.array(rec["ks"]), qps)
