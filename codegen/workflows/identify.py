"""Identify the flight controller's response from a flight log: `python -m codegen identify`.

Model (the configuration's [fcu] section, per channel theta, phi, F):
    d(a)/dt = (K a_cmd(t - T) + b - a) / tau
with gain K, time constant tau, dead time T >= 0 and an offset b (a trim: nuisance, not written).
The logged set point is held from its sample to the next (zero-order hold, as the flight controller
holds it), so the model's response on the log's uniform grid is exact for any T (a fractional delay
splits one sample interval into two constant inputs): no discretization error enters the fit.

Fit: per channel, nonlinear least squares (scipy.optimize.least_squares, trust region) of the
simulated response to the measured one over (K, tau, b, a(0)) without delay and over
(K, tau, T, b, a(0)) with it, the delay started from the best whole sample of a grid. The response
error is weighted by a first-order low pass at the response's own bandwidth 1 / (tau + T) (from an
unweighted first pass): the fit then matches the response below that band, whose first-order term
is the mean response time tau + T, rather than the step edges, where a first-order-plus-delay
model cannot follow a higher-order loop (docs/identify.md: unweighted, tau + T came out 2-15 % long
on the MuJoCo plant; weighted, within 3.3 %).
Confidence interval: 95 %, +-1.96 standard errors from the Jacobian J_w of the weighted residual at
the solution, sandwich covariance (J_w'J_w)^-1 J_w' L L' J_w (J_w'J_w)^-1 s^2 n / n_eff (L the weight
filter, s^2 = RSS / (n - p) of the unweighted error, n_eff = n (1 - rho) / (1 + rho) for the error's
lag-one autocorrelation rho: model error is correlated, white noise gives n_eff = n).
Delay test: the delay is kept if delay / stderr exceeds the one-sided 99.9 % normal quantile (3.09),
a Wald test of T = 0 (a zero delay sits on its bound with a zero estimate).

Logs (read_log):
- CSV: a header line naming the columns t [s], theta_cmd, phi_cmd [rad], F_cmd [N], theta, phi
  [rad], F [N] (any order, other columns ignored); the model's sign conventions (theta > 0 tilts the
  thrust forward, phi > 0 to the right).
- PX4 ULog (pyulog): vehicle_attitude_setpoint.q_d and .thrust_body, vehicle_attitude.q,
  esc_status.esc[i].esc_rpm (i < esc_count) and, if logged, hover_thrust_estimate.hover_thrust
  (fields and commits in codegen/sim/flightlog.py's docstring). Attitude: theta = -pitch,
  phi = roll of the quaternion's ZYX Euler angles (the model frame of
  firmware_module/adapter/sp_adapter.h at the vehicle's own heading: R_M = D Ry(pitch) Rx(roll) D =
  Ry(-pitch) Rx(roll)). Thrust command: F_cmd = throttle / hover_throttle x F_hover with throttle =
  -thrust_body[2] (sp_adapter.h's map); hover_throttle from hover_thrust_estimate (valid samples),
  else the log's mean throttle. Measured thrust: a propeller's thrust is k_f rpm^2, so
  F = sum rpm_i^2 / mean(sum rpm_i^2) x mean(F_cmd): k_f is not in the log, and the scale is fixed by
  the mean thrust equalling the mean command (true when the flight controller's static thrust gain
  is one). From a ULog K_F therefore measures the incremental gain about that mean, not PX4's
  thrust scaling. F_hover = (m_u + m_l + m_c) g of --config.
  All topics are put on one uniform grid at the attitude's median rate over the time all cover:
  set points held (the last sample at or before), measurements interpolated linearly.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..generator import config as cfgmod

CHANNELS = ("theta", "phi", "F")
UNITS = {"theta": "rad", "phi": "rad", "F": "N"}
CSV_COLUMNS = ("t", "theta_cmd", "phi_cmd", "F_cmd", "theta", "phi", "F")
#: a CSV's columns of the UAV's measured position [m] (model frame, z up): identify --payload's
POSITION_COLUMNS = ("x", "y", "z")
#: shortest log [s] and fewest samples identify accepts: 2 s is ten time constants of the slowest
#: attitude loop the default configuration expects (tau 0.2 s), 100 samples five per parameter and more
MIN_DURATION = 2.0
MIN_SAMPLES = 100
#: a sampling interval longer than GAP_FACTOR x the median (and than GAP_MIN) is a gap
GAP_FACTOR = 5.0
GAP_MIN = 0.05               # [s]
#: a channel is excited if its set point's standard deviation is at least EXCITATION x the
#: measurement's noise (estimated from successive differences) and above the floor below
EXCITATION = 3.0
EXCITATION_FLOOR = {"theta": 1e-3, "phi": 1e-3, "F": 1e-3}   # [rad], [rad], [N]
#: one-sided level of the test that keeps a delay: delay / stderr > its normal quantile (3.09)
DELAY_TEST_LEVEL = 0.999
#: corner of the residual's weight, times the response's own bandwidth 1 / (tau + delay) of an
#: unweighted first pass (docs/identify.md: why the fit weights the response below its bandwidth)
WEIGHT_BANDWIDTH = 1.0
DELAY_MAX = 0.3              # [s] largest delay searched
Z95 = 1.959963984540054      # two-sided 95 % normal quantile


class LogError(ValueError):
    """The log cannot be identified from; the message names what is missing or wrong."""


@dataclass
class Signals:
    t: np.ndarray            # [s] uniform, from 0
    cmd: np.ndarray          # (n, 3)
    meas: np.ndarray         # (n, 3)
    source: str
    notes: list = field(default_factory=list)
    pos: np.ndarray | None = None    # (n, 3) the UAV's measured position [m], model frame (z up), if logged


# ------------------------------------------------------------------ reading

def _check_time(name: str, t: np.ndarray):
    if len(t) < 2:
        raise LogError(f"{name}: {len(t)} sample(s); identify needs at least {MIN_SAMPLES}")
    if not np.all(np.isfinite(t)):
        raise LogError(f"{name}: time is NaN or infinite at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        raise LogError(f"{name}: time not increasing at t = {t[k] - t[0]:.3f} s (sample {k + 1})")
    med = float(np.median(d))
    big = d > max(GAP_FACTOR * med, GAP_MIN)
    if np.any(big):
        k = int(np.flatnonzero(big)[0])
        raise LogError(f"{name}: gap of {d[k]:.3f} s at t = {t[k] - t[0]:.3f} s (median interval {med:.4f} s); "
                       "identify needs a continuous log (cut it at the gap)")


def _check_finite(what: str, t: np.ndarray, x: np.ndarray):
    bad = ~np.isfinite(x)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise LogError(f"{what}: NaN or infinite value at t = {t[k] - t[0]:.3f} s (sample {k})")


def _columns(channels) -> tuple:
    """The CSV columns a fit of `channels` needs: t, then each channel's set point and measurement."""
    return ("t",) + tuple(c for ch in CHANNELS if ch in channels for c in (f"{ch}_cmd", ch))


def read_csv(path: Path, channels=CHANNELS) -> Signals:
    """A CSV log; only the columns of `channels` are required (the others, if absent, are NaN)."""
    path = Path(path)
    text = cfgmod.read_text(path, LogError, encoding="utf-8-sig",        # a spreadsheet's byte-order mark dropped
                            expected="a PX4 ULog (it has no ULog header) or a CSV text file")
    lines = text.splitlines()
    header = lines[0].strip() if lines else ""
    names = [h.strip() for h in header.split(",")] if header else []
    need = _columns(channels)
    missing = [c for c in need if c not in names]
    if missing:
        named = ", ".join(names)
        named = named if len(named) <= 80 else named[:77] + "..."
        raise LogError(f"{path.name}: missing column(s) {', '.join(missing)} (the header names "
                       f"{named or 'nothing'}; needed for --channels {','.join(channels)}: {', '.join(need)})")
    if not any(ln.strip() for ln in lines[1:]):
        raise LogError(f"{path.name}: no data below the header")
    try:
        data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise LogError(f"{path.name}: not a numeric CSV below its header ({exc})") from None
    if data.shape[1] != len(names):
        raise LogError(f"{path.name}: {data.shape[1]} values a row, the header names {len(names)}")
    col = {n: data[:, i] for i, n in enumerate(names)}
    t = col["t"]
    _check_time(f"{path.name}: column t", t)
    for c in need[1:]:
        _check_finite(f"{path.name}: column {c}", t, col[c])
        _check_range(f"{path.name}: column {c}", t, col[c], c.removesuffix("_cmd"))
    absent = np.full_like(t, np.nan)
    cmd = np.column_stack([col.get(f"{ch}_cmd", absent) for ch in CHANNELS])
    meas = np.column_stack([col.get(ch, absent) for ch in CHANNELS])
    pos = None
    if all(c in col for c in POSITION_COLUMNS):
        pos = np.column_stack([col[c] for c in POSITION_COLUMNS])
        _check_finite(f"{path.name}: columns {','.join(POSITION_COLUMNS)}", t, pos.sum(axis=1))
    return _uniform(Signals(t=t, cmd=cmd, meas=meas, source=f"CSV {path.name}", pos=pos))


#: [N] largest thrust a CSV log may hold (a meganewton: no multirotor; larger values overflow the fit)
MAX_THRUST = 1e6


def _check_range(what: str, t: np.ndarray, x: np.ndarray, channel: str):
    """Tilt angles within +-pi/2 rad (a larger one is not a tilt: degrees given for radians?), a
    thrust in [0, MAX_THRUST] N."""
    if channel in ("theta", "phi"):
        bad = np.abs(x) > math.pi / 2
        why = "is beyond +-pi/2: a tilt angle in radians (degrees given?)"
        unit = "rad"
    else:
        bad = (x < 0) | (x > MAX_THRUST)
        why = f"is outside [0, {MAX_THRUST:g}] N: a total thrust in newtons"
        unit = "N"
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise LogError(f"{what}: {x[k]:.6g} {unit} at t = {t[k] - t[0]:.3f} s (sample {k}) {why}")


def _euler_tilt(q: np.ndarray):
    """theta = -pitch, phi = roll (ZYX Euler angles of a PX4 q, w x y z, FRD -> NED)."""
    n = np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = (q / n).T
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return -pitch, roll


def read_ulog(path: Path, hover_thrust_n: float, channels=CHANNELS, position: bool = False) -> Signals:
    from .._extras import check
    check("sim", "pyulog", what="identify --log FILE.ulg")
    from pyulog import ULog
    path = Path(path)
    try:
        ulog = ULog(str(path))
    except Exception as exc:    # pyulog raises plain exceptions on a malformed file
        raise LogError(f"{path.name}: not a readable ULog ({exc})") from None
    topics = {d.name: d for d in ulog.data_list if d.multi_id == 0}
    need = {"vehicle_attitude_setpoint": ("q_d[0]", "q_d[1]", "q_d[2]", "q_d[3]", "thrust_body[2]"),
            "vehicle_attitude": ("q[0]", "q[1]", "q[2]", "q[3]")}
    if "F" in channels:
        need["esc_status"] = ("esc_count", "esc[0].esc_rpm")
    notes = []
    for topic, fields in need.items():
        if topic not in topics:
            hint = (" (ESC rpm telemetry: the measured thrust; without it fit the attitude only: --channels theta,phi)"
                    if topic == "esc_status" else "")
            raise LogError(f"{path.name}: topic {topic} not in the log{hint}; logged: "
                           f"{', '.join(sorted(topics)) or 'none'}")
        absent = [f for f in fields if f not in topics[topic].data]
        if absent:
            raise LogError(f"{path.name}: {topic} has no field(s) {', '.join(absent)}")
    sp, att = topics["vehicle_attitude_setpoint"].data, topics["vehicle_attitude"].data
    t_sp, t_att = sp["timestamp"] * 1e-6, att["timestamp"] * 1e-6
    _check_time(f"{path.name}: vehicle_attitude_setpoint", t_sp)
    _check_time(f"{path.name}: vehicle_attitude", t_att)
    q_d = np.column_stack([sp[f"q_d[{i}]"] for i in range(4)]).astype(float)
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)]).astype(float)
    thr = -np.asarray(sp["thrust_body[2]"], dtype=float)
    _check_finite(f"{path.name}: vehicle_attitude_setpoint.q_d", t_sp, q_d.sum(axis=1))
    _check_finite(f"{path.name}: vehicle_attitude_setpoint.thrust_body[2]", t_sp, thr)
    _check_finite(f"{path.name}: vehicle_attitude.q", t_att, q.sum(axis=1))
    starts, ends = [t_sp[0], t_att[0]], [t_sp[-1], t_att[-1]]
    if "esc_status" in need:
        esc = topics["esc_status"].data
        t_esc = esc["timestamp"] * 1e-6
        _check_time(f"{path.name}: esc_status", t_esc)
        count = int(np.min(esc["esc_count"]))
        if count < 1:
            raise LogError(f"{path.name}: esc_status.esc_count is 0 (no ESC reports rpm)")
        absent = [f"esc[{i}].esc_rpm" for i in range(count) if f"esc[{i}].esc_rpm" not in esc]
        if absent:
            raise LogError(f"{path.name}: esc_status has no field(s) {', '.join(absent)}")
        rpm2 = sum(np.asarray(esc[f"esc[{i}].esc_rpm"], dtype=float) ** 2 for i in range(count))
        _check_finite(f"{path.name}: esc_status.esc_rpm", t_esc, rpm2)
        if not np.all(rpm2 > 0):
            raise LogError(f"{path.name}: esc_status.esc_rpm is 0 at t = "
                           f"{t_esc[int(np.flatnonzero(~(rpm2 > 0))[0])] - t_esc[0]:.3f} s "
                           "(ESC without rpm telemetry?)")
        starts.append(t_esc[0])
        ends.append(t_esc[-1])
    lp = None
    if position:
        if "vehicle_local_position" not in topics:
            raise LogError(f"{path.name}: topic vehicle_local_position not in the log (the UAV's position: identify "
                           f"--payload fits its motion); logged: {', '.join(sorted(topics)) or 'none'}")
        lp = topics["vehicle_local_position"].data
        absent = [f for f in ("x", "y", "z") if f not in lp]
        if absent:
            raise LogError(f"{path.name}: vehicle_local_position has no field(s) {', '.join(absent)}")
        t_lp = lp["timestamp_sample"] * 1e-6 if "timestamp_sample" in lp else lp["timestamp"] * 1e-6
        _check_time(f"{path.name}: vehicle_local_position", t_lp)
        ned = np.column_stack([lp[c] for c in ("x", "y", "z")]).astype(float)
        _check_finite(f"{path.name}: vehicle_local_position.x/y/z", t_lp, ned.sum(axis=1))
        starts.append(t_lp[0])
        ends.append(t_lp[-1])
    t0, t1 = max(starts), min(ends)
    dt = float(np.median(np.diff(t_att)))
    if not t1 - t0 > dt:
        raise LogError(f"{path.name}: the topics do not overlap in time")
    t = t0 + dt * np.arange(int(math.floor((t1 - t0) / dt + 1e-9)) + 1)

    def hold(ts, x):
        return x[np.clip(np.searchsorted(ts, t + 1e-9, side="right") - 1, 0, len(ts) - 1)]

    th_c, ph_c = _euler_tilt(hold(t_sp, q_d))
    th, ph = _euler_tilt(np.column_stack([np.interp(t, t_att, q[:, i]) for i in range(4)]))
    throttle = hold(t_sp, thr)
    hover_throttle = None
    if "hover_thrust_estimate" in topics and "hover_thrust" in topics["hover_thrust_estimate"].data:
        h = topics["hover_thrust_estimate"].data
        ok = np.asarray(h.get("valid", np.ones_like(h["hover_thrust"])), dtype=bool) & np.isfinite(h["hover_thrust"])
        ok &= np.asarray(h["hover_thrust"]) > 0
        if np.any(ok):
            hover_throttle = float(np.mean(np.asarray(h["hover_thrust"])[ok]))
            notes.append(f"hover throttle {hover_throttle:.4f} from hover_thrust_estimate")
    if hover_throttle is None:
        hover_throttle = float(np.mean(throttle))
        notes.append(f"hover throttle {hover_throttle:.4f}: the log's mean throttle (no valid hover_thrust_estimate)")
    F_cmd = throttle / hover_throttle * hover_thrust_n
    if "esc_status" in need:
        r = np.interp(t, t_esc, rpm2)
        F = r / np.mean(r) * np.mean(F_cmd)
        notes.append(f"measured thrust from {count} ESC rpm (F ~ sum rpm^2, scaled to the mean command)")
    else:
        F = np.full_like(t, np.nan)
    pos = None
    if lp is not None:      # NED (north, east, down) -> the model frame at heading 0 (x, y, z up)
        pos = np.column_stack([np.interp(t, t_lp, s * ned[:, i]) for i, s in enumerate((1.0, -1.0, -1.0))])
    sig = Signals(t=t - t0, cmd=np.column_stack([th_c, ph_c, F_cmd]), meas=np.column_stack([th, ph, F]),
                  source=f"ULog {path.name}", notes=notes, pos=pos)
    return sig


def _uniform(sig: Signals) -> Signals:
    """Resample a slightly jittered time column onto a uniform grid (hold the set point, interpolate
    the measurement); a uniform one passes through unchanged."""
    t = sig.t - sig.t[0]
    dt = float(np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - dt)) <= 1e-6 * dt + 1e-9:
        return Signals(t=t, cmd=sig.cmd, meas=sig.meas, source=sig.source, notes=sig.notes, pos=sig.pos)
    grid = dt * np.arange(int(math.floor(t[-1] / dt + 1e-9)) + 1)
    idx = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, len(t) - 1)
    meas = np.column_stack([np.interp(grid, t, sig.meas[:, i]) for i in range(3)])
    pos = None if sig.pos is None else np.column_stack([np.interp(grid, t, sig.pos[:, i]) for i in range(3)])
    return Signals(t=grid, cmd=sig.cmd[idx], meas=meas, source=sig.source,
                   notes=sig.notes + [f"resampled to a uniform {dt:.4f} s grid"], pos=pos)


def read_log(path: Path, hover_thrust_n: float, channels=CHANNELS, position: bool = False) -> Signals:
    """The log's signals on a uniform grid; with position, the UAV's position too (a ULog's
    vehicle_local_position is then required; a CSV without x, y, z leaves Signals.pos None)."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(7)
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror})") from None
    sig = (read_ulog(path, hover_thrust_n, channels, position) if magic == b"ULog\x01\x12\x35"
           else read_csv(path, channels))
    duration = float(sig.t[-1] - sig.t[0])
    if duration < MIN_DURATION or len(sig.t) < MIN_SAMPLES:
        raise LogError(f"{path.name}: too short: {duration:.2f} s and {len(sig.t)} samples; identify needs at "
                       f"least {MIN_DURATION:g} s and {MIN_SAMPLES} samples")
    return sig


# ------------------------------------------------------------------ model and fit

def simulate(u: np.ndarray, dt: float, K: float, tau: float, delay: float, b: float, a0: float) -> np.ndarray:
    """Exact response a[k] at t_k of d(a)/dt = (K u(t - delay) + b - a)/tau for u held on
    [t_k, t_k+1), u(t) = u[0] before t_0, a(t_0) = a0."""
    from scipy.signal import lfilter
    m, f = divmod(delay / dt, 1.0)
    m = int(m)
    alpha = math.exp(-dt / tau)
    beta_late = 1.0 - math.exp(-(1.0 - f) * dt / tau)     # weight of u[j-m] (the last (1-f) dt)
    beta_early = (1.0 - alpha) - beta_late                 # weight of u[j-m-1] (the first f dt)
    v = K * u + b
    pad = np.concatenate([np.full(m + 1, v[0]), v])         # pad[i] = v[i - m - 1]
    drive = beta_late * pad[1:len(v) + 1] + beta_early * pad[0:len(v)]   # for the step j -> j+1
    # a[j+1] = alpha a[j] + drive[j]; a[0] = a0
    out, _ = lfilter([1.0], [1.0, -alpha], drive[:-1], zi=[alpha * a0])
    return np.concatenate([[a0], out])


@dataclass
class Fit:
    K: float
    tau: float
    delay: float
    b: float
    a0: float
    rss: float
    n: int
    n_eff: float
    rho: float
    stderr: dict
    with_delay: bool
    wc: float = 0.0          # [rad/s] corner of the residual's low-pass weight (0: unweighted)

    @property
    def rms(self) -> float:
        return math.sqrt(self.rss / self.n)

    def ci(self, name: str) -> tuple[float, float]:
        v = getattr(self, name)
        s = self.stderr.get(name, 0.0)
        return (v - Z95 * s, v + Z95 * s)


def _lowpass(x: np.ndarray, a: float, reverse: bool = False) -> np.ndarray:
    """First-order low pass (1 - a) / (1 - a z^-1) along axis 0 (reverse: its adjoint, L')."""
    from scipy.signal import lfilter
    if reverse:
        return lfilter([1.0 - a], [1.0, -a], x[::-1], axis=0)[::-1]
    return lfilter([1.0 - a], [1.0, -a], x, axis=0)


def _fit(u, y, dt, with_delay: bool, delay0: float = 0.0, wc: float | None = None) -> Fit:
    """Least squares of the (low-pass weighted, if wc [rad/s]) response error; standard errors from
    the sandwich covariance of the weighted estimator with white error of the unweighted residual's
    variance, inflated by n / n_eff for that residual's lag-one autocorrelation."""
    from scipy.optimize import least_squares
    span = float(np.std(u)) or 1.0
    names = ["K", "tau", "delay", "b", "a0"] if with_delay else ["K", "tau", "b", "a0"]
    a = math.exp(-wc * dt) if wc else 0.0

    def unpack(p):
        d = dict(zip(names, p))
        d.setdefault("delay", 0.0)
        return d

    def error(p):
        d = unpack(p)
        return simulate(u, dt, d["K"], d["tau"], d["delay"], d["b"], d["a0"]) - y

    def resid(p):
        return _lowpass(error(p), a) if wc else error(p)

    b_guess = float(np.mean(y) - np.mean(u))
    lo = {"K": 0.05, "tau": 0.2 * dt, "delay": 0.0, "b": -np.inf, "a0": -np.inf}
    hi = {"K": 20.0, "tau": 10.0, "delay": DELAY_MAX, "b": np.inf, "a0": np.inf}
    scale = {"K": 0.1, "tau": 0.01, "delay": 0.01, "b": 0.1 * span, "a0": 0.1 * span}
    best = None
    for tau0 in (0.02, 0.1, 0.5):
        x0 = {"K": 1.0, "tau": tau0, "delay": delay0, "b": b_guess, "a0": float(np.mean(y[:3]))}
        r = least_squares(resid, [x0[n] for n in names], bounds=([lo[n] for n in names], [hi[n] for n in names]),
                          x_scale=[scale[n] for n in names], method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if best is None or r.cost < best.cost:
            best = r
    e = error(best.x)
    n, p = len(e), len(names)
    ec = e - e.mean()
    rho = float(np.dot(ec[1:], ec[:-1]) / max(float(ec @ ec), 1e-300))
    rho = min(max(rho, 0.0), 0.99)
    n_eff = n * (1.0 - rho) / (1.0 + rho)
    rss = float(e @ e)
    s2 = rss / (n - p)                                 # per-sample error variance
    Jw = best.jac
    try:
        H = np.linalg.inv(Jw.T @ Jw)
        M = _lowpass(Jw, a, reverse=True) if wc else Jw     # L' J_w: J_w' (L L') J_w = M' M
        cov = s2 * (n / n_eff) * H @ (M.T @ M) @ H
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(p, np.inf)
    d = unpack(best.x)
    return Fit(K=d["K"], tau=d["tau"], delay=d["delay"], b=d["b"], a0=d["a0"], rss=rss, n=n, n_eff=n_eff, rho=rho,
               stderr=dict(zip(names, map(float, se))), with_delay=with_delay, wc=wc or 0.0)


@dataclass
class ChannelResult:
    name: str
    first_order: Fit
    with_delay: Fit
    z_delay: float           # delay / its standard error (Wald statistic)
    z_crit: float
    delay_kept: bool
    noise: float

    @property
    def chosen(self) -> Fit:
        return self.with_delay if self.delay_kept else self.first_order


def noise_std(y: np.ndarray) -> float:
    """White measurement noise estimated from second differences (a smooth signal's are ~0):
    var(y[k+1] - 2 y[k] + y[k-1]) = 6 sigma^2."""
    return float(np.std(np.diff(y, 2)) / math.sqrt(6.0))


def fit_channel(name: str, t: np.ndarray, u: np.ndarray, y: np.ndarray, weighted: bool = True) -> ChannelResult:
    from scipy.stats import norm
    dt = float(t[1] - t[0])
    sigma = noise_std(y)
    su = float(np.std(u))
    if su < max(EXCITATION * sigma, EXCITATION_FLOOR[name]) or np.ptp(u) == 0.0:
        raise LogError(f"{name}: no excitation: the set point {name}_cmd varies by {su:.3g} {UNITS[name]} (std), "
                       f"less than {EXCITATION:g} x the measurement noise ({sigma:.3g} {UNITS[name]}) or "
                       f"{EXCITATION_FLOOR[name]:g} {UNITS[name]}; fly steps or a multisine on it")

    def delay_start(f0):
        grid = np.arange(0.0, DELAY_MAX, dt)
        costs = [float(np.sum((simulate(u, dt, f0.K, f0.tau, d, f0.b, f0.a0) - y) ** 2)) for d in grid]
        return float(grid[int(np.argmin(costs))]) + 0.5 * dt

    # unweighted pass: the response's time scale, which sets the weight's band
    u0 = _fit(u, y, dt, with_delay=True, delay0=delay_start(_fit(u, y, dt, with_delay=False)))
    wc = WEIGHT_BANDWIDTH / (u0.tau + u0.delay) if weighted else None
    f0 = _fit(u, y, dt, with_delay=False, wc=wc)
    f1 = _fit(u, y, dt, with_delay=True, delay0=max(u0.delay, 0.5 * dt), wc=wc)
    se = f1.stderr.get("delay", math.inf)
    z = f1.delay / se if se > 0 else math.inf
    z_crit = float(norm.ppf(DELAY_TEST_LEVEL))
    return ChannelResult(name=name, first_order=f0, with_delay=f1, z_delay=float(z), z_crit=z_crit,
                         delay_kept=bool(z > z_crit), noise=sigma)


def identify(sig: Signals, channels=CHANNELS, weighted: bool = True) -> dict:
    out = {}
    for name in channels:
        i = CHANNELS.index(name)
        try:
            with np.errstate(all="ignore"):     # a fit on values out of any range: refused below, not warned
                r = fit_channel(name, sig.t, sig.cmd[:, i], sig.meas[:, i], weighted)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            if isinstance(exc, LogError):
                raise
            raise LogError(f"{name}: the fit failed on {sig.source} ({exc}); values out of range for "
                           f"{UNITS[name]}?") from None
        c = r.chosen
        if not all(math.isfinite(v) for v in (c.K, c.tau, c.delay, c.rss)):
            raise LogError(f"{name}: the fit on {sig.source} is not finite (K {c.K:g}, tau {c.tau:g} s, residual "
                           f"{c.rss:g}); values out of range for {UNITS[name]}?")
        out[name] = r
    return out


# ------------------------------------------------------------------ output

def _fmt(x):
    return f"{x:.4g}"


def fcu_toml(results: dict, sig: Signals, default_fcu) -> str:
    """The [fcu] section: fitted channels' K and tau; a channel not fitted keeps default_fcu's.
    The delay is no key of the schema (config.py refuses unknown keys): a comment."""
    gain, tau = list(default_fcu.gain), list(default_fcu.tau)
    delay = ["-"] * 3
    for name, r in results.items():
        i = CHANNELS.index(name)
        c = r.chosen
        gain[i], tau[i] = c.K, c.tau
        delay[i] = _fmt(c.delay) if r.delay_kept else "0"
    lines = [f"{IDENTIFIED}{sig.source} "
             f"({sig.t[-1]:.2f} s at {1.0 / (sig.t[1] - sig.t[0]):.4g} Hz)",
             "[fcu]",
             "# Flight controller as a first-order lag per channel: d(a)/dt = (K a_cmd - a) / tau",
             f"gain = [{', '.join(_fmt(g) for g in gain)}]    # K (theta, phi, F) [-]",
             f"tau = [{', '.join(_fmt(x) for x in tau)}]    # tau (theta, phi, F) [s]",
             f"# dead time fitted beside tau (not in the model; '-' = channel not fitted): "
             f"delay = [{', '.join(delay)}]  # [s]",
             "# tau + delay (the delay-free lag with the same mean response time): "
             f"[{', '.join(_fmt(results[n].chosen.tau + results[n].chosen.delay) if n in results else '-' for n in CHANNELS)}]"]
    return "\n".join(lines) + "\n"


def summary(results: dict) -> dict:
    out = {}
    for name, r in results.items():
        ch = {}
        for key, f in (("first_order", r.first_order), ("with_delay", r.with_delay)):
            ch[key] = {"K": f.K, "tau": f.tau, "delay": f.delay, "offset": f.b,
                       "ci95": {p: list(f.ci(p)) for p in (("K", "tau", "delay") if f.with_delay else ("K", "tau"))},
                       "rms_residual": f.rms, "n": f.n, "n_eff": f.n_eff, "residual_lag1_autocorrelation": f.rho}
        ch.update({"delay_kept": r.delay_kept, "delay_z": r.z_delay, "delay_z_critical": r.z_crit,
                   "weight_corner_rad_s": r.chosen.wc,
                   "noise_std": r.noise, "units": UNITS[name]})
        out[name] = ch
    return out


def plot(results: dict, sig: Signals, path: Path):
    from .._extras import check
    check("sim", "matplotlib", what="identify --plot")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(results)
    fig, axes = plt.subplots(2 * len(names), 1, figsize=(9, 3.2 * len(names)), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1] * len(names)})
    dt = float(sig.t[1] - sig.t[0])
    for k, name in enumerate(names):
        i = CHANNELS.index(name)
        r = results[name]
        c = r.chosen
        fit = simulate(sig.cmd[:, i], dt, c.K, c.tau, c.delay, c.b, c.a0)
        ax, ar = axes[2 * k], axes[2 * k + 1]
        ax.step(sig.t, sig.cmd[:, i], where="post", color="0.6", lw=1, label=f"{name}_cmd (set point)")
        ax.plot(sig.t, sig.meas[:, i], ".", ms=2, color="C0", label=f"{name} measured")
        label = f"fit K={c.K:.3f} tau={c.tau:.4f} s" + (f" delay={c.delay:.4f} s" if r.delay_kept else "")
        ax.plot(sig.t, fit, color="C3", lw=1.2, label=label)
        ax.set_ylabel(f"{name} [{UNITS[name]}]")
        ax.legend(loc="upper right", fontsize=7)
        ar.plot(sig.t, sig.meas[:, i] - fit, color="C2", lw=0.8)
        ar.set_ylabel("residual")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"identify: {sig.source}")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: how the provenance comments identify writes begin (fcu_toml) and end (main: the merged file's first line)
IDENTIFIED = "# identified by python -m codegen identify from "
MERGED = "(python -m codegen identify)"
_TABLE = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\"' -]+?)\s*\]\s*(#.*)?$")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _toml_text(raw: dict) -> str:
    """A configuration's tables as TOML (sections of scalars and lists: all the schema has)."""
    out = []
    for sec, table in raw.items():
        out += [f"[{sec}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()] + [""]
    return "\n".join(out)


def merged_config(base_path: Path, fcu_text: str, header: str) -> str:
    """The text of base_path's configuration with its [fcu] table replaced by fcu_text (which holds
    one [fcu] table and comments): base's other lines, comments included, byte for byte; the
    comments right above the next table (no blank line between) stay with it, and the provenance
    lines of an earlier identify give way to the new ones.  A base whose [fcu] is no plain table (inline
    or dotted keys) is written whole from its values.  Checked: the result parses to base's values
    with fcu_text's [fcu], and the configuration schema accepts it (ConfigError otherwise)."""
    import tomllib
    base_text = cfgmod.read_text(base_path)
    base = tomllib.loads(base_text)
    want = dict(base, fcu=tomllib.loads(fcu_text)["fcu"])
    lines = base_text.splitlines()
    heads = [i for i, ln in enumerate(lines) if _TABLE.match(ln)]
    start = next((i for i in heads if _TABLE.match(lines[i]).group(1).strip() == "fcu"), None)
    text = None
    if start is not None:
        end = next((i for i in heads if i > start), len(lines))
        if end < len(lines):                    # the comments right above the next table are that table's,
            while end > start + 1 and lines[end - 1].lstrip().startswith("#"):
                end -= 1
            while end > start + 1 and not lines[end - 1].strip():      # and so are the blank lines before
                end -= 1
        body = fcu_text.rstrip("\n").splitlines()
        gap = [""] if end < len(lines) and lines[end].strip() else []
        # a base written by identify before: its provenance lines give way to the new ones
        before = [ln for ln in lines[:start] if not ln.startswith(IDENTIFIED)
                  and not (ln.startswith("# ") and ln.endswith(MERGED))]
        text = "\n".join([header] + before + body + gap + lines[end:]) + "\n"
        try:
            if tomllib.loads(text) != want:
                text = None
        except tomllib.TOMLDecodeError:
            text = None
    if text is None:
        text = header + "\n" + _toml_text(want)
    cfgmod.from_dict(tomllib.loads(text), name=base_path.stem)
    return text


def parse_channels(text: str) -> tuple:
    ch = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in ch if c not in CHANNELS]
    if bad or not ch:
        raise LogError(f"--channels: expected a comma-separated subset of {','.join(CHANNELS)}, got {text!r}")
    return tuple(c for c in CHANNELS if c in ch)


def main(args, cfg) -> int:
    """cfg: the configuration (its hover thrust scales a ULog's throttle; its [fcu] fills channels not fitted)."""
    if args.plot is not None:       # before the work, not after it
        from .._extras import check
        check("sim", "matplotlib", what="identify --plot")
    try:
        channels = parse_channels(args.channels)
        sig = read_log(args.log, cfg.hover_thrust, channels)
        results = identify(sig, channels)
    except LogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for note in sig.notes:
        print(f"note: {note}")
    for name, r in results.items():
        c = r.chosen
        lo, hi = c.ci("tau")
        klo, khi = c.ci("K")
        line = (f"{name}: K = {c.K:.4f} [{klo:.4f}, {khi:.4f}]  tau = {c.tau:.4f} s [{lo:.4f}, {hi:.4f}]")
        if r.delay_kept:
            dlo, dhi = c.ci("delay")
            line += f"  delay = {c.delay:.4f} s [{dlo:.4f}, {dhi:.4f}]"
        else:
            line += "  no delay"
        line += (f"  (rms residual {c.rms:.3g} {UNITS[name]}, noise {r.noise:.3g}; delay z = {r.z_delay:.3g} vs "
                 f"{r.z_crit:.3g}; first order alone: tau = {r.first_order.tau:.4f} s)")
        print(line)
    text = fcu_toml(results, sig, cfg.fcu)
    if args.out is not None and not getattr(args, "fcu_only", False):
        base = Path(args.config) if args.config is not None else _default_base()
        try:
            text = merged_config(base, text, f"# {base.name} with the [fcu] section identified from {sig.source} {MERGED}")
        except ValueError as exc:           # ConfigError: the merged configuration is refused
            print(f"error: --out {args.out}: the configuration {base} with the fitted [fcu] is not valid: {exc}",
                  file=sys.stderr)
            return 2
    if args.out is not None:
        _write(args.out, text)
        print(f"wrote {args.out} ({'the [fcu] section' if getattr(args, 'fcu_only', False) else 'a complete configuration'})")
    else:
        print(text, end="")
    if args.json is not None:
        _write(args.json, json.dumps({"source": sig.source, "notes": sig.notes, "duration_s": float(sig.t[-1]),
                                      "dt_s": float(sig.t[1] - sig.t[0]), "channels": summary(results)},
                                     indent=2) + "\n")
    if args.plot is not None:
        plot(results, sig, args.plot)
    return 0


def _default_base() -> Path:
    from ..generator.config import DEFAULT_CONFIG
    return DEFAULT_CONFIG


def _write(path: Path, text: str):
    """Write text to path whole or not at all (a temporary file beside it, then renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
