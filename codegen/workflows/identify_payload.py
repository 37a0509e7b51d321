"""Identify the payload from one flight log: `python -m codegen identify --payload --log FILE`.

A grey-box prediction-error fit of the generator's own coupled model (generator/model.derive: the
CasADi model the code is generated from) to a log of the UAV's position, attitude and thrust
(a flight of the identification manoeuvre, codegen/trajectories/identify.csv; docs/identify.md).

What is fitted: the cable length l, the payload mass m_l (the UAV's mass, its drag and gravity
are the base configuration's: known), a thrust scale s (nuisance: a log's thrust is known only
relative to hover), and where the data supports them the payload's drag d_l and the cable's mass
m_c (model.cable_mass).  The [fcu] response comes from the same log (workflows/identify.identify).

The predictor.  The model's mechanics (its first ten states: position, swing, their rates) are
driven by the measured attitude and thrust (the log's theta, phi and F, averaged over each sample
interval, the thrust as s F / mean(F) (m_u + m_l + m_c) g), so the flight controller's response
does not enter this fit.  Three more states are a constant force on the UAV (a random walk of
spectral density Q_FORCE): the wind, a trim or an attitude bias, which a 20 s log with wind has
and a pure simulation of the model would integrate into metres of drift.  A Kalman predictor
corrects the nonlinear model (RK4 at the log's rate) with the measured UAV position: its gains
K_k are those of the time-varying Kalman filter of the model linearized at hover (model.linearize
and model.force_jacobian, from the initial covariance P0 below), so the initial state and the
initial force need no fitting.  The prediction errors e_k = y_k - C x_k|k-1, normalized by their
predicted covariance S_k, are the residual; scipy's least_squares (trust region, finite-difference
Jacobian) minimizes their sum of squares over the parameters.  Process noise: the measured
attitude's and thrust's noise (estimated from the log) through the input matrix, plus Q_ACCEL;
measurement noise: the position's (estimated from the log).

Intervals: 95 %, +-1.96 standard errors of the Gauss-Newton covariance s^2 (J'J)^-1 n / n_eff at
the solution (J the residual's Jacobian, s^2 = RSS / (n - p), n_eff = n (1 - rho) / (1 + rho) for
the residual's lag-one autocorrelation rho, as identify.py's [fcu] fit).  A drag or cable mass is
"supported" when its interval excludes zero and a likelihood-ratio test against the fit without it
(n_eff log(RSS_0 / RSS_1) against chi-squared(1) at 95 %) passes; otherwise it is fixed at the
base configuration's value (the drag) or 0 (the cable mass) and the fit is repeated without it.

A log whose swing (estimated with the base configuration's model) peaks below MIN_SWING is
refused with one line that names the amplitude reached and the amplitude missing.
"""
from __future__ import annotations

import dataclasses
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..generator import config as cfgmod
from ..generator import model as mdl
from . import identify as fcu_id
from .identify import LogError, Z95

#: [rad] smallest peak swing a log must reach (estimated with the base configuration's model): the
#: identification manoeuvre reaches 0.2 rad; a hover's noise alone gives a few mrad
MIN_SWING = 0.05
#: [s] the start of the log left out of the criterion while the predictor's initial covariance settles
BURN_IN = 1.0
#: [N^2/s] spectral density of the random walk of the force on the UAV (wind, trim): slow enough
#: not to follow a swing of 0.3-1 Hz, fast enough for gusts over seconds
Q_FORCE = 0.02
#: [(m/s^2)^2 s] spectral density of unmodelled accelerations of the UAV and the payload
Q_ACCEL = 1e-4
#: initial standard deviations of the predictor: position [m], swing [rad], velocity [m/s],
#: swing rate [rad/s], force [N]
P0_STD = (0.05, 0.05, 0.1, 0.1, 2.0)
#: the parameters and their bounds (the model's validity: a taut cable, a payload that hangs)
BOUNDS = {"cable_length": (0.1, 20.0), "payload_mass": (0.01, 50.0), "thrust_scale": (0.7, 1.3),
          "payload_drag": (0.0, 10.0), "cable_mass": (0.0, 50.0)}
UNITS = {"cable_length": "m", "payload_mass": "kg", "thrust_scale": "-", "payload_drag": "N s/m", "cable_mass": "kg"}
#: the parameters fitted only where the data supports them (module docstring)
OPTIONAL = ("payload_drag", "cable_mass")
#: [s] window of the Newey-West long-run covariance of the intervals: the longest swing period of
#: the cables studied (4 m: 3.4 s) and more, so the prediction errors' correlation over a swing counts
HAC_WINDOW = 4.0
#: the likelihood-ratio test's level
LR_LEVEL = 0.95
#: starting cable lengths of the coarse search [m] (the base's is added)
L_GRID = (0.5, 0.8, 1.2, 1.8, 2.7, 4.0, 6.0)


@dataclass
class Fit:
    names: tuple
    values: dict
    stderr: dict
    rss: float
    n: int
    n_eff: float
    rho: float
    fixed: dict
    stderr_white: dict = field(default_factory=dict)   # s^2 (J'J)^-1 n / n_eff: white prediction errors assumed

    def ci(self, name: str) -> tuple[float, float]:
        v, s = self.values[name], self.stderr.get(name, 0.0)
        return (v - Z95 * s, v + Z95 * s)


@dataclass
class PayloadReport:
    """What identify_payload found: the fits, the tests, the [fcu] result and notes (to_json)."""
    fit: Fit
    full: Fit
    supported: dict
    lr: dict
    fcu: dict
    swing_peak: float
    source: str
    notes: list = field(default_factory=list)
    duration: float = 0.0

    def to_json(self) -> dict:
        f = self.fit
        params = {k: {"value": f.values[k], "ci95": list(f.ci(k)), "stderr": f.stderr[k],
                      "stderr_white": f.stderr_white.get(k), "unit": UNITS[k]} for k in f.names}
        for k, v in f.fixed.items():
            params[k] = {"value": v, "ci95": None, "stderr": None, "unit": UNITS[k], "fixed": True}
        return {"source": self.source, "duration_s": self.duration, "notes": self.notes,
                "swing_peak_rad": self.swing_peak, "parameters": params,
                "supported": self.supported, "likelihood_ratio": self.lr,
                "interval_method": "Gauss-Newton sandwich (J'J)^-1 Omega (J'J)^-1 of the normalized prediction errors, "
                                   f"Omega the Newey-West long-run covariance of the score ({HAC_WINDOW:g} s Bartlett "
                                   "window), +-1.96 standard errors; stderr_white: s^2 (J'J)^-1 n / n_eff (white errors)",
                "residual": {"rss": f.rss, "n": f.n, "n_eff": f.n_eff, "lag1_autocorrelation": f.rho,
                             "s2": f.rss / max(f.n - len(f.names), 1)},
                "full_fit": {k: {"value": self.full.values[k], "ci95": list(self.full.ci(k))} for k in self.full.names},
                "fcu": self.fcu}


# ------------------------------------------------------------------ data

@dataclass
class Data:
    dt: float
    t: np.ndarray            # (n,) [s]
    v: np.ndarray            # (n-1, 3) theta, phi [rad], F / mean(F) [-] over each interval
    y: np.ndarray            # (n, 3) UAV position [m]
    r_pos: np.ndarray        # (3,) position noise variance [m^2]
    q_in: np.ndarray         # (3,) input noise variance: theta, phi [rad^2], F / mean(F) [-]


def data_of(sig) -> Data:
    if sig.pos is None:
        raise LogError(f"{sig.source}: no UAV position in the log (a CSV needs the columns x, y, z [m], model frame; "
                       "a ULog vehicle_local_position); identify --payload fits its motion")
    if not np.all(np.isfinite(sig.meas)):
        raise LogError(f"{sig.source}: the measured attitude and thrust (theta, phi, F) are needed for --payload")
    dt = float(sig.t[1] - sig.t[0])
    F = sig.meas[:, 2] / float(np.mean(sig.meas[:, 2]))
    a = np.column_stack([sig.meas[:, 0], sig.meas[:, 1], F])
    v = 0.5 * (a[1:] + a[:-1])
    r_pos = np.array([fcu_id.noise_std(sig.pos[:, i]) ** 2 for i in range(3)])
    q_in = np.array([fcu_id.noise_std(a[:, i]) ** 2 for i in range(3)]) / 2.0     # the average of two samples
    return Data(dt=dt, t=sig.t, v=v, y=sig.pos, r_pos=np.maximum(r_pos, 1e-10), q_in=np.maximum(q_in, 1e-12))


# ------------------------------------------------------------------ predictor

def _params(base: cfgmod.Config, values: dict) -> cfgmod.ModelParams:
    m = base.model
    keep = {k: values[k] for k in ("cable_length", "payload_mass", "payload_drag", "cable_mass") if k in values}
    return dataclasses.replace(m, **keep)


def _gains(model: mdl.PayloadModel, d: Data, n: int):
    """Time-varying Kalman gains K_k (n, 13, 3) and innovation covariances' inverse Cholesky factors
    (n, 3, 3) of the model linearized at hover, mechanics (10) + force on the UAV (3)."""
    from scipy.linalg import expm
    A, _ = mdl.linearize(model)
    Bw = mdl.force_jacobian(model)
    nm = 10
    Ac = np.zeros((13, 13))
    Ac[:nm, :nm] = A[:nm, :nm]
    Ac[:nm, nm:] = Bw[:nm, 0:3]
    Bc = np.zeros((13, 3))
    Bc[:nm, :] = A[:nm, 10:13]              # the attitude and thrust states act as inputs here
    Bc[:nm, 2] *= model.hover_thrust        # the input is F / hover
    M = np.zeros((16, 16))
    M[:13, :13], M[:13, 13:] = Ac * d.dt, Bc * d.dt
    E = expm(M)
    Ad, Bd = E[:13, :13], E[:13, 13:]
    Q = Bd @ np.diag(d.q_in) @ Bd.T
    Q[5:10, 5:10] += np.eye(5) * Q_ACCEL * d.dt
    Q[nm:, nm:] += np.eye(3) * Q_FORCE * d.dt
    C = np.zeros((3, 13))
    C[:, 0:3] = np.eye(3)
    R = np.diag(d.r_pos)
    p, sw, v, dsw, f = P0_STD
    P = np.diag(np.array([p] * 3 + [sw] * 2 + [v] * 3 + [dsw] * 2 + [f] * 3) ** 2)
    Ks = np.empty((n, 13, 3))
    Wi = np.empty((n, 3, 3))
    I = np.eye(13)
    for k in range(n):
        S = P[0:3, 0:3] + R
        Kf = np.linalg.solve(S, P[0:3, :]).T
        Ks[k] = Kf
        Wi[k] = np.linalg.inv(np.linalg.cholesky(S))
        P = (I - Kf @ C) @ P
        P = Ad @ P @ Ad.T + Q
        P = 0.5 * (P + P.T)
        if k % 50 == 49 and np.max(np.abs(Ks[k] - Ks[k - 49])) <= 1e-7 * np.max(np.abs(Ks[k])):
            Ks[k + 1:], Wi[k + 1:] = Ks[k], Wi[k]      # converged to the steady state
            break
    return Ks, Wi


def gains(base: cfgmod.Config, values: dict, d: Data):
    """The predictor's gains for the parameters `values` (_gains)."""
    return _gains(mdl.derive(_params(base, values), base.fcu), d, len(d.t))


def predict(base: cfgmod.Config, values: dict, d: Data, keep: bool = False, gain=None):
    """The normalized prediction errors (n x 3) of the parameters `values` (and, with keep, the
    corrected states (n x 13) and the raw prediction errors). gain: the predictor's gains
    (`gains`), by default those of `values` themselves."""
    import casadi as ca
    params = _params(base, values)
    model = mdl.derive(params, base.fcu)
    n = len(d.t)
    Ks, Wi = _gains(model, d, n) if gain is None else gain
    hover = model.hover_thrust * values.get("thrust_scale", 1.0)
    z = ca.SX.sym("z", 13)
    vin = ca.SX.sym("v", 3)
    yk = ca.SX.sym("y", 3)
    Kk = ca.SX.sym("K", 13, 3)
    zero3 = ca.SX.zeros(3)

    def rhs(zz):
        x13 = ca.vertcat(zz[0:10], vin[0], vin[1], vin[2] * hover)
        dx = model.f_dist(x13, ca.SX.zeros(3), ca.vertcat(zz[10:13], zero3))
        return ca.vertcat(dx[0:10], zero3)
    e = yk - z[0:3]
    zc = z + Kk @ e
    h = d.dt
    k1 = rhs(zc)
    k2 = rhs(zc + h / 2 * k1)
    k3 = rhs(zc + h / 2 * k2)
    k4 = rhs(zc + h * k3)
    zn = zc + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [z, ca.vertcat(vin, yk, ca.vec(Kk))], [zn, ca.vertcat(e, zc)])
    run = step.mapaccum("run", n - 1)
    z0 = np.zeros(13)
    z0[0:3] = d.y[0]
    inp = np.hstack([d.v, d.y[:-1], Ks[:-1].transpose(0, 2, 1).reshape(n - 1, 39)]).T
    _, out = run(z0, inp)
    out = np.array(out).T                         # (n - 1, 16): e_k, corrected state at k
    err = out[:, 0:3]
    res = np.einsum("kij,kj->ki", Wi[:-1], err)
    k0 = int(round(BURN_IN / d.dt))
    if keep:
        return res[k0:], out[:, 3:], err
    return res[k0:]


def _rho(res: np.ndarray) -> float:
    r = res - res.mean(axis=0)
    num = float(np.sum(r[1:] * r[:-1]))
    den = max(float(np.sum(r * r)), 1e-300)
    return min(max(num / den, 0.0), 0.99)


def fit(base: cfgmod.Config, d: Data, names: tuple, start: dict, fixed: dict) -> Fit:
    """Least squares of the normalized prediction errors over `names` from `start`; `fixed` the
    parameters held (values)."""
    from scipy.optimize import least_squares
    lo = [BOUNDS[k][0] for k in names]
    hi = [BOUNDS[k][1] for k in names]
    if "cable_mass" in names:                    # the schema's bound: at most the payload's mass
        hi[names.index("cable_mass")] = min(hi[names.index("cable_mass")], start["payload_mass"])

    gain = gains(base, dict(fixed, **start), d)     # one predictor for the whole fit (module docstring)

    def resid(p):
        vals = dict(fixed, **dict(zip(names, p)))
        return predict(base, vals, d, gain=gain).ravel()
    x0 = [min(max(start[k], lo[i] + 1e-6), hi[i] - 1e-6) for i, k in enumerate(names)]
    scale = [max(abs(v), 0.05) for v in x0]
    r = least_squares(resid, x0, bounds=(lo, hi), x_scale=scale, method="trf", diff_step=1e-4,
                      xtol=1e-6, ftol=1e-8, gtol=1e-8, max_nfev=40)
    res = r.fun.reshape(-1, 3)
    n, p = r.fun.size, len(names)
    rho = _rho(res)
    n_eff = n * (1.0 - rho) / (1.0 + rho)
    rss = float(r.fun @ r.fun)
    J = r.jac
    try:
        H = np.linalg.inv(J.T @ J)
        cov_white = rss / (n - p) * (n / n_eff) * H
        cov = H @ long_run(J, r.fun, round(HAC_WINDOW / d.dt)) @ H
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        se_white = np.sqrt(np.maximum(np.diag(cov_white), 0.0))
    except np.linalg.LinAlgError:
        se = se_white = np.full(p, np.inf)
    return Fit(names=tuple(names), values=dict(zip(names, map(float, r.x))), stderr=dict(zip(names, map(float, se))),
               rss=rss, n=n, n_eff=n_eff, rho=rho, fixed=dict(fixed),
               stderr_white=dict(zip(names, map(float, se_white))))


def long_run(J: np.ndarray, r: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West (Bartlett-weighted) long-run covariance of the score J' r summed per time step
    (J: 3n x p, r: 3n, three residuals a step): sum over lags |h| <= lags of (1 - |h| / (lags + 1))
    sum_k g_k g_(k+h)', g_k = J_k' r_k."""
    p = J.shape[1]
    g = (J * r[:, None]).reshape(-1, 3, p).sum(axis=1)          # (n, p)
    omega = g.T @ g
    for h in range(1, min(lags, len(g) - 1) + 1):
        c = g[h:].T @ g[:-h]
        omega += (1.0 - h / (lags + 1.0)) * (c + c.T)
    return omega


def swing_peak(base: cfgmod.Config, d: Data) -> float:
    """The peak swing [rad] the base configuration's model estimates from the log (after BURN_IN)."""
    m = base.model
    _, states, _ = predict(base, {"cable_length": m.cable_length, "payload_mass": m.payload_mass}, d, keep=True)
    k0 = int(round(BURN_IN / d.dt))
    sw = np.hypot(states[k0:, 3], states[k0:, 4])
    return float(np.max(sw)) if sw.size else 0.0


def _cost(base, d, vals) -> float:
    r = predict(base, vals, d)
    return float(np.sum(r * r))


def identify_payload(log: Path, base_cfg: cfgmod.Config, fit_optional: tuple = OPTIONAL,
                     fcu: bool = True) -> tuple[cfgmod.Config, PayloadReport]:
    """Identify the payload of the flight log `log` (a PX4 ULog or a CSV, docs/identify.md) on the
    base configuration `base_cfg` (whose UAV mass, drag, gravity and tuning are kept): the
    configuration with the identified model (and [fcu] from the same log) and the report.
    Raises LogError (one line) for a log it cannot identify from, a swing too small included."""
    from scipy.stats import chi2
    sig = fcu_id.read_log(Path(log), base_cfg.hover_thrust, position=True)
    d = data_of(sig)
    notes = list(sig.notes)
    peak = swing_peak(base_cfg, d)
    if peak < MIN_SWING:
        raise LogError(f"{Path(log).name}: the swing is not excited: it peaks at {peak:.3f} rad (estimated with the "
                       f"base configuration's model), the payload fit needs at least {MIN_SWING:g} rad "
                       f"({MIN_SWING - peak:.3f} rad more); fly the identification manoeuvre "
                       "(codegen/trajectories/identify.csv, docs/identify.md)")
    m = base_cfg.model
    # coarse search over the cable length (the swing frequency), the base's mass
    grid = sorted(set(L_GRID) | {m.cable_length})
    costs = [_cost(base_cfg, d, {"cable_length": L, "payload_mass": m.payload_mass}) for L in grid]
    l0 = grid[int(np.argmin(costs))]
    start = {"cable_length": l0, "payload_mass": m.payload_mass, "thrust_scale": 1.0,
             "payload_drag": m.payload_drag, "cable_mass": max(m.cable_mass, 0.02 * m.payload_mass)}
    core = ("cable_length", "payload_mass", "thrust_scale")
    opt = tuple(k for k in OPTIONAL if k in fit_optional)
    held = {"payload_drag": m.payload_drag, "cable_mass": m.cable_mass}   # the value of one not supported: the base's
    fits = {}

    def fit_of(free: tuple, frm: dict) -> Fit:
        key = tuple(sorted(free))
        if key not in fits:
            fits[key] = fit(base_cfg, d, core + free, frm, {k: held[k] for k in OPTIONAL if k not in free})
        return fits[key]
    start = {"cable_length": l0, "payload_mass": m.payload_mass, "thrust_scale": 1.0,
             "payload_drag": m.payload_drag, "cable_mass": max(m.cable_mass, 0.02 * m.payload_mass)}
    start.update(fit_of((), start).values)
    full = fit_of(opt, start)
    supported, lr = {}, {}
    crit = float(chi2.ppf(LR_LEVEL, 1))
    keep = []
    for k in opt:
        lo, hi = full.ci(k)
        sw = full.stderr_white.get(k, math.inf)
        lo_w, hi_w = full.values[k] - Z95 * sw, full.values[k] + Z95 * sw
        why = None
        if lo <= 0.0:
            why = f"its 95 % interval [{lo:.3g}, {hi:.3g}] {UNITS[k]} reaches 0"
        elif lo_w <= 0.0:       # a parameter is added only on evidence: the white-error interval (the wider) too
            why = f"its white-error 95 % interval [{lo_w:.3g}, {hi_w:.3g}] {UNITS[k]} reaches 0"
        elif k == "cable_mass" and full.values[k] > full.values["payload_mass"]:
            why = (f"the fit puts {full.values[k]:.3g} kg in the cable, more than the payload's "
                   f"{full.values['payload_mass']:.3g} kg (the model's cable is a rod the payload holds straight)")
        stat = None
        if why is None:         # the intervals exclude 0: the likelihood-ratio test decides (else it is not needed)
            others = tuple(x for x in opt if x != k)
            reduced = fit_of(others, dict(start, **{x: full.values[x] for x in others}))
            stat = float(full.n_eff * math.log(max(reduced.rss, 1e-300) / max(full.rss, 1e-300)))
            if not stat > crit:
                why = f"the likelihood-ratio statistic {stat:.2f} is below {crit:.2f}"
        ok = why is None
        lr[k] = {"statistic": stat, "critical": crit, "level": LR_LEVEL}
        supported[k] = ok
        if ok:
            keep.append(k)
        else:
            notes.append(f"{k}: not supported by the data ({why}); held at the base configuration's {held[k]:g} "
                         f"{UNITS[k]}")
    final = fit_of(tuple(keep), dict(start, **{x: full.values[x] for x in keep}))   # from the core fit
    fcu_res = {}
    new_fcu = base_cfg.fcu
    if fcu:
        try:
            fr = fcu_id.identify(sig)
            fcu_res = fcu_id.summary(fr)
            gain, tau = list(base_cfg.fcu.gain), list(base_cfg.fcu.tau)
            for name, r in fr.items():
                i = fcu_id.CHANNELS.index(name)
                gain[i], tau[i] = r.chosen.K, r.chosen.tau
            new_fcu = dataclasses.replace(base_cfg.fcu, gain=tuple(gain), tau=tuple(tau))
        except LogError as exc:
            notes.append(f"[fcu] not identified from this log ({exc}); the base configuration's kept")
    vals = dict(final.fixed, **final.values)
    model = _params(base_cfg, vals)
    # validated as generate reads a configuration (ConfigError: e.g. a cable heavier than the payload)
    cfg = cfgmod.from_dict(dataclasses.replace(base_cfg, model=model, fcu=new_fcu).to_dict(), name=base_cfg.name)
    report = PayloadReport(fit=final, full=full, supported=supported, lr=lr, fcu=fcu_res, swing_peak=peak,
                           source=sig.source, notes=notes, duration=float(sig.t[-1]))
    return cfg, report


# ------------------------------------------------------------------ the configuration written

#: the model keys identify --payload writes (the others are the base's)
MODEL_KEYS = ("payload_mass", "cable_length", "payload_drag", "cable_mass")


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def config_text(base_path: Path, cfg: cfgmod.Config, report: PayloadReport) -> str:
    """The base configuration's text with the identified [model] values and [fcu] section: the
    base's other lines, comments included, as they are (identify.merged_config); a model key the
    base does not have (cable_mass) added to its [model] table. Checked: parses to cfg's values
    and the schema accepts it (ConfigError otherwise)."""
    import tomllib
    base_text = cfgmod.read_text(base_path)
    raw = tomllib.loads(base_text)
    f = report.fit
    # an earlier identify --payload's comments give way to the new ones
    lines = [ln for ln in base_text.splitlines() if not _ANNOTATION.match(ln)]
    heads = [i for i, ln in enumerate(lines) if fcu_id._TABLE.match(ln)]
    start = next((i for i in heads if fcu_id._TABLE.match(lines[i]).group(1).strip() == "model"), None)
    new_model = {k: getattr(cfg.model, k) for k in MODEL_KEYS}
    if new_model["cable_mass"] == 0.0 and "cable_mass" not in raw.get("model", {}):
        new_model.pop("cable_mass")
    text = None
    if start is not None:
        end = next((i for i in heads if i > start), len(lines))
        done = set()
        above = []
        for i in range(start + 1, end):
            m = re.match(r"^(\s*)([A-Za-z_]+)(\s*=\s*)([^#]*?)(\s*)(#.*)?$", lines[i])
            if m and m.group(2) in new_model:
                k = m.group(2)
                width = len(m.group(4)) + len(m.group(5))
                value = _fmt(new_model[k])
                value = value.ljust(width - 1) + " " if m.group(6) else value
                lines[i] = f"{m.group(1)}{k}{m.group(3)}{value}{m.group(6) or ''}"
                above.append((i, f"{m.group(1)}# {_why(f, k)}"))
                done.add(k)
        for i, note in reversed(above):
            lines.insert(i, note)
            end += 1
        extra = [ln for k in new_model if k not in done
                 for ln in (f"# {_why(f, k)}", f"{k} = {_fmt(new_model[k])}    # [{UNITS[k]}]")]
        last = end
        while last > start + 1 and (not lines[last - 1].strip() or lines[last - 1].lstrip().startswith("#")):
            last -= 1
        lines[last:last] = extra
        text = "\n".join(lines) + "\n"
        try:
            got = tomllib.loads(text)
            want = dict(raw, model=dict(raw["model"], **{k: float(v) for k, v in
                                                         ((k, float(_fmt(v))) for k, v in new_model.items())}))
            if got != want:
                text = None
        except tomllib.TOMLDecodeError:
            text = None
    if text is None:
        want = dict(raw, model=dict(raw.get("model", {}), **{k: float(_fmt(v)) for k, v in new_model.items()}))
        text = fcu_id._toml_text(want)
    fcu_text = _fcu_section(cfg, report)
    header = (f"# {base_path.name} with [model] {', '.join(k for k in new_model)} and [fcu] identified by identify "
              f"--payload from {report.source} {fcu_id.MERGED}")
    tmp = _scratch(text)
    try:
        return fcu_id.merged_config(tmp, fcu_text, header)
    finally:
        tmp.unlink()


_ANNOTATION = re.compile(r"^\s*# (" + "|".join(MODEL_KEYS) + r"): (identified \(identify --payload\)|held at .*\(identify --payload)")


def _why(f: Fit, k: str) -> str:
    """The comment identify --payload puts above a model key it wrote."""
    if k in f.names:
        lo, hi = f.ci(k)
        sw = f.stderr_white.get(k, math.nan)
        return (f"{k}: identified (identify --payload), 95 % interval [{_fmt(lo)}, {_fmt(hi)}] {UNITS[k]} "
                f"(white-error [{_fmt(f.values[k] - Z95 * sw)}, {_fmt(f.values[k] + Z95 * sw)}])")
    return f"{k}: held at {_fmt(f.fixed[k])} {UNITS[k]} (identify --payload: the log does not support fitting it)"


def _scratch(text: str) -> Path:
    import tempfile
    fd, name = tempfile.mkstemp(suffix=".toml", prefix="sp_identify_")
    with open(fd, "w") as fh:
        fh.write(text)
    return Path(name)


def _fcu_section(cfg: cfgmod.Config, report: PayloadReport) -> str:
    g, t = cfg.fcu.gain, cfg.fcu.tau
    src = "identified from the same log" if report.fcu else "the base configuration's (not identified from the log)"
    return "\n".join(["[fcu]", f"# Flight controller as a first-order lag per channel: d(a)/dt = (K a_cmd - a) / tau; {src}",
                      f"gain = [{', '.join(_fmt(v) for v in g)}]    # K (theta, phi, F) [-]",
                      f"tau = [{', '.join(_fmt(v) for v in t)}]    # tau (theta, phi, F) [s]"]) + "\n"


def written_config(base_path: Path, cfg: cfgmod.Config, report: PayloadReport) -> tuple[str, cfgmod.Config]:
    """(the TOML text, the configuration it parses to, as generate reads it)."""
    import tomllib
    text = config_text(base_path, cfg, report)
    return text, cfgmod.from_dict(tomllib.loads(text), name=cfg.name)


# ------------------------------------------------------------------ the command

def _line(f: Fit, k: str) -> str:
    lo, hi = f.ci(k)
    sw = f.stderr_white.get(k, math.nan)
    return (f"{k} = {f.values[k]:.4g} {UNITS[k]} [{lo:.4g}, {hi:.4g}] (white-error "
            f"[{f.values[k] - Z95 * sw:.4g}, {f.values[k] + Z95 * sw:.4g}])")


def plot(report: PayloadReport, base: cfgmod.Config, cfg: cfgmod.Config, log: Path, path: Path):
    """Logged and fitted response: the UAV's position (logged, and the fitted model's one-step
    prediction), the prediction errors, and the swing the fitted model estimates."""
    from .._extras import check
    check("sim", "matplotlib", what="identify --payload --plot")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sig = fcu_id.read_log(Path(log), base.hover_thrust, position=True)
    d = data_of(sig)
    vals = dict(report.fit.fixed, **report.fit.values)
    _, states, err = predict(base, vals, d, keep=True)
    tp = d.t[:-1]
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    for j, name in enumerate(("x", "y", "z")):
        ax = axes[j]
        ax.plot(d.t, d.y[:, j], ".", ms=1.5, color="C0", label=f"{name} logged (UAV)")
        ax.plot(tp, d.y[:-1, j] - err[:, j], color="C3", lw=1, label=f"{name} predicted (fitted model)")
        ax.set_ylabel(f"{name} [m]")
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[3]
    for j, name in enumerate(("x", "y", "z")):
        ax.plot(tp, 1e3 * err[:, j], lw=0.6, label=f"e_{name}")
    ax.set_ylabel("prediction error [mm]")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    ax = axes[4]
    ax.plot(tp, states[:, 3], color="C3", lw=1, label="theta_l (fitted model's estimate)")
    ax.plot(tp, states[:, 4], color="C4", lw=1, label="phi_l")
    ax.set_ylabel("swing [rad]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=7, loc="upper right")
    f = report.fit
    fig.suptitle(f"identify --payload: {report.source}\n" + ", ".join(_line(f, k) for k in f.names[:2]), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(args, base: cfgmod.Config) -> int:
    """identify --payload --log FILE [--config BASE] [--out FILE] [--json FILE] [--plot FILE]."""
    import json
    if args.plot is not None:
        from .._extras import check
        check("sim", "matplotlib", what="identify --payload --plot")
    base_path = Path(args.config) if args.config is not None else fcu_id._default_base()
    try:
        cfg, report = identify_payload(args.log, base)
        text, cfg = written_config(base_path, cfg, report)
    except LogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:          # ConfigError: the identified configuration is refused by the schema
        print(f"error: --out {args.out}: the identified configuration is not valid: {exc}", file=sys.stderr)
        return 2
    for note in report.notes:
        print(f"note: {note}")
    f = report.fit
    print(f"swing peak {report.swing_peak:.3f} rad; {f.n} prediction errors, n_eff {f.n_eff:.0f}, "
          f"s^2 {f.rss / max(f.n - len(f.names), 1):.3f}")
    for k in f.names:
        print(_line(f, k))
    for k, v in f.fixed.items():
        print(f"{k} = {v:g} {UNITS[k]} (held)")
    for name, ch in report.fcu.items():
        c = ch["with_delay"] if ch["delay_kept"] else ch["first_order"]
        print(f"fcu {name}: K = {c['K']:.4f}, tau = {c['tau']:.4f} s")
    if args.out is not None:
        fcu_id._write(args.out, text)
        print(f"wrote {args.out} (a complete configuration)")
    else:
        print(text, end="")
    if args.json is not None:
        fcu_id._write(args.json, json.dumps(report.to_json(), indent=1) + "\n")
        print(f"wrote {args.json}")
    if args.plot is not None:
        plot(report, base, cfg, args.log, args.plot)
        print(f"wrote {args.plot}")
    return 0


# ------------------------------------------------------------------ the recovery study

#: the study's draws: payload mass, cable length, cable mass, wind speed (horizontal,
#: direction uniform), sensor noise scale; and the error of the configuration flown (the user's
#: guess before identification: the campaign's mass and length errors)
STUDY_RANGES = {"payload_mass": (0.3, 2.5), "cable_length": (0.8, 4.0), "cable_mass": (0.01, 0.3),
                "wind_speed": (0.0, 3.0), "noise_scale": (1.0, 3.0), "guess_mass_error": (-0.2, 0.2),
                "guess_length_error": (-0.1, 0.1)}
#: the study's targets: the length within 1 %, the mass within 5 %
TARGETS = {"cable_length": 0.01, "payload_mass": 0.05}


def study_draw(seed: int, i: int) -> dict:
    rng = np.random.default_rng([seed, i])
    p = {k: float(rng.uniform(*r)) for k, r in STUDY_RANGES.items()}
    p["wind_direction_deg"] = float(rng.uniform(0.0, 360.0))
    p["sim_seed"] = int(rng.integers(0, 2**31 - 1))
    return p


def study_one(base: cfgmod.Config, p: dict, workdir: Path, log_format: str = "ulg") -> dict:
    """One draw: fly the identification manoeuvre on MuJoCo with the true payload, log it, identify."""
    import time
    from ..sim import flightlog
    from ..sim import waypoints as wpmod
    from ..sim.mujoco_plant import MujocoParams
    from ..sim.sensors import SensorModel, scaled
    from . import simulate
    t0 = time.time()
    true_raw = base.to_dict()
    true_raw["model"].update(payload_mass=p["payload_mass"], cable_length=p["cable_length"])
    truth = cfgmod.from_dict(true_raw, name="truth")
    guess_raw = base.to_dict()
    guess_raw["model"].update(payload_mass=p["payload_mass"] * (1.0 + p["guess_mass_error"]),
                              cable_length=p["cable_length"] * (1.0 + p["guess_length_error"]),
                              cable_mass=p["cable_mass"])       # weighed: the study's assumption (docs/identify.md)
    guess = cfgmod.from_dict(guess_raw, name="guess")
    wp = wpmod.builtin("identify")
    wp[:, 3] += 2.0 - guess.model.cable_length          # the payload starts at rest below the UAV
    a = math.radians(p["wind_direction_deg"])
    mp = MujocoParams(cable_mass=p["cable_mass"],
                      wind=(p["wind_speed"] * math.cos(a), p["wind_speed"] * math.sin(a), 0.0))
    sensors = scaled(SensorModel(seed=p["sim_seed"]), p["noise_scale"])
    res = simulate.run_case(guess, wp, seed=p["sim_seed"], gen_dir=workdir / "gen", ol_dir=workdir / "ol",
                            plant_cfg=truth, keep=True, plant="mujoco", mujoco_params=mp, sensors=sensors)
    log = flightlog.from_loop(res["_rec"], guess.hover_thrust, sensors, seed=p["sim_seed"])
    path = flightlog.save(log, workdir / f"flight.{log_format}")
    t1 = time.time()
    rec = res["_rec"]
    out = {"draw": p, "flight_s": t1 - t0,
           "swing_true_peak_rad": float(np.max(np.hypot(rec.x_true[:, 3], rec.x_true[:, 4]))),
           # the manoeuvre's commands against the configuration's bounds (mpc.tilt_bound, mpc.thrust_bounds)
           "tilt_cmd_max_rad": float(np.max(np.abs(rec.u[:, 0:2]))),
           "thrust_cmd_hover": [float(np.min(rec.u[:, 2]) / guess.hover_thrust),
                                float(np.max(rec.u[:, 2]) / guess.hover_thrust)],
           "mpc_status_counts": res["solvers"]["mpc"]["status_counts"]}
    try:
        cfg, rep = identify_payload(path, guess, fcu=False)
    except LogError as exc:
        out.update(status="refused", error=str(exc), fit_s=time.time() - t1)
        return out
    f = rep.fit
    est = {}
    for k, tv in (("cable_length", p["cable_length"]), ("payload_mass", p["payload_mass"]),
                  ("cable_mass", p["cable_mass"])):
        if k in f.names:
            lo, hi = f.ci(k)
            sw = f.stderr_white[k]
            est[k] = {"value": f.values[k], "ci95": [lo, hi], "true": tv, "rel_error": f.values[k] / tv - 1.0,
                      "covered": bool(lo <= tv <= hi), "ci95_white": [f.values[k] - Z95 * sw, f.values[k] + Z95 * sw],
                      "covered_white": bool(abs(f.values[k] - tv) <= Z95 * sw)}
        else:
            est[k] = {"value": f.fixed[k], "ci95": None, "true": tv, "rel_error": f.fixed[k] / tv - 1.0,
                      "covered": None, "held": True}
    out.update(status="ok", estimates=est, supported=rep.supported, swing_peak_rad=rep.swing_peak,
               thrust_scale=f.values["thrust_scale"], s2=f.rss / max(f.n - len(f.names), 1), n_eff=f.n_eff,
               fit_s=time.time() - t1)
    return out


def study_summary(records: list) -> dict:
    ok = [r for r in records if r.get("status") == "ok"]
    out = {"draws": len(records), "identified": len(ok), "refused": sum(r.get("status") == "refused" for r in records),
           "failed": sum(r.get("status") == "error" for r in records)}
    for k, tol in TARGETS.items():
        e = np.array([abs(r["estimates"][k]["rel_error"]) for r in ok])
        cov = [r["estimates"][k]["covered"] for r in ok if r["estimates"][k]["covered"] is not None]
        cw = [r["estimates"][k]["covered_white"] for r in ok if "covered_white" in r["estimates"][k]]
        signed = np.array([r["estimates"][k]["rel_error"] for r in ok])
        out[k] = {"ci95_white_coverage": float(np.mean(cw)) if cw else None,
                  "rel_error_mean": float(np.mean(signed)) if signed.size else None,
                  "rel_error_std": float(np.std(signed)) if signed.size else None, "target_rel": tol, "within_target": int(np.sum(e <= tol)), "within_target_frac": float(np.mean(e <= tol)) if e.size else None,
                  "abs_rel_error_p50": float(np.percentile(e, 50)) if e.size else None,
                  "abs_rel_error_p90": float(np.percentile(e, 90)) if e.size else None,
                  "abs_rel_error_max": float(np.max(e)) if e.size else None,
                  "ci95_coverage": float(np.mean(cov)) if cov else None}
    flown = [r for r in records if "swing_true_peak_rad" in r]
    if flown:
        sw = np.array([r["swing_true_peak_rad"] for r in flown])
        out["manoeuvre"] = {"swing_peak_rad": {"min": float(sw.min()), "p50": float(np.median(sw)), "max": float(sw.max())},
                            "tilt_cmd_max_rad": float(max(r["tilt_cmd_max_rad"] for r in flown)),
                            "thrust_cmd_hover_min": float(min(r["thrust_cmd_hover"][0] for r in flown)),
                            "thrust_cmd_hover_max": float(max(r["thrust_cmd_hover"][1] for r in flown))}
    out["cable_mass_supported"] = int(sum(bool(r["supported"].get("cable_mass")) for r in ok))
    out["payload_drag_supported"] = int(sum(bool(r["supported"].get("payload_drag")) for r in ok))
    return out


def study(n: int, out: Path, seed: int = 0, base: cfgmod.Config | None = None, jobs: int = 1) -> dict:
    """The recovery study (docs/identify.md): n seeded draws (study_draw), each flown, logged as a
    ULog and identified; out: the JSON (rewritten after every draw, so a stopped study keeps its
    draws, and a study run again on it resumes: its summary recomputed from the records)."""
    import json
    base = base or cfgmod.load(None)
    out = Path(out)
    records = []
    if out.exists():                                  # resume: the draws already done are kept
        old = json.loads(out.read_text())
        if old.get("seed") == seed:
            records = old.get("records", [])[:n]
    todo = [(base, seed, i) for i in range(n) if i not in {r["index"] for r in records}]
    if jobs > 1:
        import multiprocessing
        pool = multiprocessing.get_context("spawn").Pool(jobs)
        results = pool.imap_unordered(_study_job, todo)
    else:
        pool, results = None, map(_study_job, todo)
    def save():
        _write_json(out, {"seed": seed, "n": n, "command": f"python -m codegen identify --study {n} --out {out}",
                          "ranges": STUDY_RANGES, "targets": TARGETS,
                          "plant": "MuJoCo, 10-link cable (sim/mujoco_plant.py)",
                          "summary": study_summary(records), "records": records})
    for r in results:
        i = r["index"]
        records.append(r)
        records.sort(key=lambda x: x["index"])
        save()
        e = r.get("estimates", {})
        print(f"draw {i}: {r['status']}" + ("" if not e else
              f"  l {e['cable_length']['rel_error']:+.4f} m_l {e['payload_mass']['rel_error']:+.4f}"), flush=True)
    if pool is not None:
        pool.close()
        pool.join()
    save()                  # a resumed study with nothing left to fly: its summary recomputed
    return study_summary(records)


def _study_job(job) -> dict:
    """One draw of the study (in a worker process): never raises, a failure is a record."""
    import tempfile
    import traceback
    base, seed, i = job
    p = study_draw(seed, i)
    with tempfile.TemporaryDirectory(prefix="sp_identify_study_") as tmp:
        try:
            r = study_one(base, p, Path(tmp))
        except Exception as exc:            # a draw that fails is recorded, not fatal to the study
            r = {"draw": p, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                 "trace": traceback.format_exc(limit=3)}
    r["index"] = i
    return r


def _write_json(path: Path, doc: dict):
    import json
    fcu_id._write(path, json.dumps(doc, indent=1) + "\n")
