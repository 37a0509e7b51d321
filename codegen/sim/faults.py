"""Fault scenarios for the closed loop (`simulate --fault NAME`, the evaluation's fault table).

| name | what |
|---|---|
| gnss-dropout | no position measurement for 2 s (t in [5, 7) s) |
| outliers | one position sample per second displaced by 5 m (random horizontal direction) |
| attitude-bias | +0.05 rad on the measured pitch and roll |
| mass-plus / mass-minus | plant payload mass +30 % / -30 % against the generated value |
| length-plus / length-minus | plant cable length +20 % / -20 % |
| gusts | 1 - cos gusts of 2 s every 5 s: up to 5 N on the UAV and 1.5 N on the payload, along (0.8, 0.6, 0) |
| latency | 20 ms command latency |
| jitter | loop interval drawn from [5, 20] ms |
| planner-failure | from t = 4 s every replan is handed a malformed waypoint list (NaN time) and fails: the MPC flies the last good plan, then holds its last waypoint |
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..generator.config import Config
from .sensors import SensorModel

NAMES = ("gnss-dropout", "outliers", "attitude-bias", "mass-plus", "mass-minus", "length-plus", "length-minus",
         "gusts", "latency", "jitter", "planner-failure")


@dataclasses.dataclass
class FaultySensors(SensorModel):
    dropout: tuple | None = None          # [t0, t1) without the position group [s]
    outlier_period: float | None = None   # [s] one displaced position sample per period
    outlier_size: float = 5.0             # [m]
    _next_outlier: float = 0.5

    def measure(self, x, t=None):
        y, mask = super().measure(x, t)
        if t is not None and self.dropout is not None and self.dropout[0] <= t < self.dropout[1]:
            mask &= ~1
        if t is not None and self.outlier_period is not None and t >= self._next_outlier:
            a = self.rng.uniform(0, 2 * np.pi)
            y[0:2] += self.outlier_size * np.array([np.cos(a), np.sin(a)])
            self._next_outlier += self.outlier_period
        return y, mask


def gust_force(t: float) -> np.ndarray:
    """[on UAV (3); on payload (3)] [N] at time t: 1 - cos pulses of 2 s starting every 5 s at t = 3 s."""
    ph = (t - 3.0) % 5.0
    if t < 3.0 or ph >= 2.0:
        return np.zeros(6)
    s = 0.5 * (1.0 - np.cos(np.pi * ph))       # 0 -> 1 -> 0 over the 2 s
    d = np.array([0.8, 0.6, 0.0])
    return np.concatenate([5.0 * s * d, 1.5 * s * d])


def corrupt_waypoints_after(t0: float):
    """A waypoint_fault for closedloop.fly: from t0 on the planner gets a NaN waypoint time."""
    def fault(t: float, wp: np.ndarray) -> np.ndarray:
        if t >= t0:
            wp[0, 0] = np.nan
        return wp
    return fault


def fly_kwargs(name: str, cfg: Config, seed: int = 0) -> dict:
    """Keyword arguments of closedloop.fly that realize the fault."""
    if name not in NAMES:
        raise ValueError(f"fault: expected one of {', '.join(NAMES)}, got {name!r}")
    m = cfg.model
    if name in ("mass-plus", "mass-minus", "length-plus", "length-minus"):
        f = {"mass-plus": ("payload_mass", 1.3), "mass-minus": ("payload_mass", 0.7),
             "length-plus": ("cable_length", 1.2), "length-minus": ("cable_length", 0.8)}[name]
        model = dataclasses.replace(m, **{f[0]: getattr(m, f[0]) * f[1]})
        return {"plant_cfg": dataclasses.replace(cfg, model=model)}
    if name == "gnss-dropout":
        return {"sensors": FaultySensors(seed=seed, dropout=(5.0, 7.0))}
    if name == "outliers":
        return {"sensors": FaultySensors(seed=seed, outlier_period=1.0)}
    if name == "attitude-bias":
        return {"sensors": SensorModel(seed=seed, att_bias=(0.05, 0.05))}
    if name == "gusts":
        return {"force": gust_force}
    if name == "latency":
        return {"latency": 0.02}
    if name == "planner-failure":
        return {"waypoint_fault": corrupt_waypoints_after(4.0)}
    return {"jitter": (0.005, 0.02)}
