"""Payload configuration: TOML file -> validated, frozen dataclasses.

Every key of the schema below is required, except the few in OPTIONAL (each with its documented
default), and no other key is accepted.  Validation stops at the
first problem with a :class:`ConfigError` whose message is one line naming the field
(``section.key``) and what is wrong.  Nothing is written by the generator before validation passes.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import numerics
from .names import DISTURBANCE_MODELS, NX, NY

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "default.toml"


#: estimator.max_gap is at most this many estimator.dt_max (the filter's sub-steps per call)
MAX_GAP_STEPS = 100


class ConfigError(ValueError):
    """An invalid configuration; the message names the field."""


# ---------------------------------------------------------------------------------------------
# Field checkers.  Each takes (field_name, value) and returns the normalized value or raises.

def number(name, v, error=None) -> float:
    """A finite number (an int or a float, not a bool) as a float; else `error` (ConfigError by
    default) naming the field."""
    error = error or ConfigError
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise error(f"{name}: expected a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise error(f"{name}: must be finite, got {v!r}")
    return v


def integer(name, v, lo=None, hi=None, *, error=None, subject="", why_hi="") -> int:
    """An integer (not a bool) in [lo, hi] (either bound optional); else `error` (ConfigError by
    default) naming the field: "NAME: SUBJECT must be <= HI WHY_HI, got V"."""
    error = error or ConfigError
    if isinstance(v, bool) or not isinstance(v, int):
        raise error(f"{name}: expected an integer, got {v!r}")
    if lo is not None and v < lo:
        raise error(f"{name}: {subject}must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise error(f"{name}: {subject}must be <= {hi}{why_hi}, got {v}")
    return v


def _above(name, v, lo):
    v = number(name, v)
    if not v > lo:
        raise ConfigError(f"{name}: must be > {lo:g}, got {v!r}")
    return v


def positive(name, v):
    v = number(name, v)
    if v <= 0.0:
        raise ConfigError(f"{name}: must be > 0, got {v!r}")
    return v


def nonnegative(name, v):
    v = number(name, v)
    if v < 0.0:
        raise ConfigError(f"{name}: must be >= 0, got {v!r}")
    return v


def horizon(name, v):
    return integer(name, v, 1, 5000, subject="horizon ", why_hi=" (static memory)")


def count(name, v):
    return integer(name, v, 1)


def work_count(name, v):
    return integer(name, v, 1, 2**31 - 1, why_hi=" (a 32-bit counter on the target)")


def capacity(name, v):
    """One working-set capacity for every block (an integer), or one per command channel (theta_cmd,
    phi_cmd, F_cmd: a list of 3 integers; a block gets the sum over its channels)."""
    if isinstance(v, list):
        return vector(3, count)(name, v)
    return count(name, v)


def choice(*allowed):
    def check(name, v):
        if not isinstance(v, str) or v not in allowed:
            raise ConfigError(f"{name}: expected one of {', '.join(repr(a) for a in allowed)}, got {v!r}")
        return v
    return check


def vector(n, elem):
    def check(name, v):
        if not isinstance(v, list) or len(v) != n:
            raise ConfigError(f"{name}: expected a list of {n} numbers, got {v!r}")
        return tuple(elem(f"{name}[{i}]", x) for i, x in enumerate(v))
    return check


def angle_bound(name, v):
    v = positive(name, v)
    if v >= math.pi / 2:
        raise ConfigError(f"{name}: tilt bound must be < pi/2 rad, got {v!r}")
    return v


def thrust_ratio_bounds(name, v):
    lo, hi = vector(2, positive)(name, v)
    if not lo < 1.0 < hi:
        raise ConfigError(f"{name}: need lo < 1 < hi (hover must be feasible), got [{lo}, {hi}]")
    return (lo, hi)


def covariance(n):
    """A list of n positive numbers (diagonal) or an n x n symmetric positive definite matrix."""
    def check(name, v):
        if not isinstance(v, list) or len(v) != n:
            raise ConfigError(f"{name}: expected {n} diagonal entries or a {n}x{n} matrix, got {v!r}")
        if all(not isinstance(r, list) for r in v):
            d = [number(f"{name}[{i}]", x) for i, x in enumerate(v)]
            for i, x in enumerate(d):
                if x <= 0.0:
                    raise ConfigError(f"{name}[{i}]: covariance diagonal must be > 0, got {x!r}")
            m = np.diag(d)
        else:
            rows = []
            for i, r in enumerate(v):
                if not isinstance(r, list) or len(r) != n:
                    raise ConfigError(f"{name}[{i}]: expected a row of {n} numbers, got {r!r}")
                rows.append([number(f"{name}[{i}][{j}]", x) for j, x in enumerate(r)])
            m = np.array(rows)
            asym = np.abs(m - m.T).max()
            if asym > 1e-12 * max(1.0, np.abs(m).max()):
                raise ConfigError(f"{name}: covariance must be symmetric (max |M - M^T| = {asym:.3g})")
            try:     # decided by a factorization that gives the same answer on every machine
                numerics.cholesky(m)
            except numerics.LinAlgError as exc:
                raise ConfigError(f"{name}: covariance must be positive definite ({exc})") from None
        return tuple(tuple(float(x) for x in row) for row in m)
    return check


# ---------------------------------------------------------------------------------------------
# Schema: section -> key -> checker.  Order here is the order in the manifest.

SCHEMA = {
    "model": {
        "gravity": positive, "uav_mass": positive, "payload_mass": positive,
        "cable_length": positive, "uav_drag": nonnegative, "payload_drag": nonnegative,
        "cable_mass": nonnegative,
    },
    "fcu": {"gain": vector(3, positive), "tau": vector(3, positive)},
    "estimator": {
        "rate": positive, "q_nominal_dt": positive,
        "Q": covariance(NX), "R": covariance(NY), "P0": covariance(NX), "dt_max": positive,
        "max_gap": positive,
        "gate_position": positive, "gate_attitude": positive, "gate_timeout": positive,
        "disturbance": choice(*DISTURBANCE_MODELS), "disturbance_q": positive, "disturbance_p0": positive,
        "guard_window": lambda n, v: integer(n, v, 2, 100000, why_hi=" (updates)"),
        "guard_nis_bound": lambda n, v: _above(n, v, 1.0), "guard_mass_tolerance": positive,
        "guard_mass_chi2": positive, "guard_persistence": positive,
    },
    "mpc": {
        "rate": positive, "horizon": horizon, "sampling_time": positive,
        "output_weights": vector(6, nonnegative), "input_rate_weights": vector(3, positive),
        "slack_weight": positive, "velocity_bound": positive, "tilt_bound": angle_bound,
        "thrust_bounds": thrust_ratio_bounds, "max_iterations": count, "working_set_capacity": capacity, "max_work": work_count,
    },
    "planner": {
        "rate": positive, "horizon": horizon, "sampling_time": positive,
        "input_rate_weights": vector(3, positive), "tilt_bound": angle_bound,
        "sigma": positive, "max_waypoints": count, "t_plan": nonnegative, "max_iterations": count,
    },
}


#: Optional keys: section -> key -> default (checked like a given value).  The filter's disturbance
#: states (docs/notes/disturbance.md):
#:   estimator.disturbance = "none" (the paper's 13-state filter) | "split" (3 more states d_x d_y
#:     d_z [N]: a constant force on the vehicle, its horizontal part shared between the UAV and
#:     the payload in the drag ratio, the vertical part on the UAV; a random walk),
#:   estimator.disturbance_q [N^2/s]: the random walk's spectral density (Qc entry of each d),
#:   estimator.disturbance_p0 [N^2]: d's initial variance (P0 entry of each d).
#: While estimator.disturbance is "none" the other two have no effect, and none of the three is
#: in to_dict() (so neither in the digest nor in the manifest): a configuration without them
#: has the digest, and the generated code, it had before they existed.
#: model.cable_mass [kg]: the mass of a uniform rigid cable (generator/model.py), default 0 (the
#: paper's massless cable), at most model.payload_mass (CABLE_MASS_MAX_RATIO).  At 0 it is not in
#: to_dict() either: a configuration without it, or with 0, has the digest, the manifest and the
#: generated code it had before the field existed.
OPTIONAL = {"estimator": {"disturbance": "none", "disturbance_q": 1.0, "disturbance_p0": 1.0},
            "model": {"cable_mass": 0.0}}
DISTURBANCE_KEYS = tuple(OPTIONAL["estimator"])

#: The filter's mismatch guard (sp_kf.h; docs/reliability.md), optional keys of [estimator]:
#:   guard_window [updates]: N, the exponential window of the normalized innovations (weight
#:     1 - 1/N per update; its sums hold about N updates, its chi-squared equivalent 2 N - 1);
#:   guard_nis_bound [-]: the bound on the window's NIS per degree of freedom (a chi-squared
#:     quantile over its degrees of freedom; default.toml says which);
#:   guard_mass_tolerance [-]: the mass error, as a fraction of model.payload_mass, that the
#:     disturbance estimate d_z may imply (|d_z| / g) before it counts as evidence;
#:   guard_mass_chi2 [-]: and by how much: (|d_z| - band)^2 > guard_mass_chi2 P_dz;
#:   guard_persistence [s]: the evidence must hold this long to declare a mismatch (and be
#:     absent this long to clear it).
#: At their defaults they are not in to_dict() (so neither in the digest nor in the manifest): a
#: configuration has the digest it had before they existed.
GUARD_DEFAULTS = {"guard_window": 200, "guard_nis_bound": 4.0, "guard_mass_tolerance": 0.06,
                  "guard_mass_chi2": 1.0, "guard_persistence": 1.0}
OPTIONAL["estimator"].update(GUARD_DEFAULTS)

#: model.cable_mass is at most this times model.payload_mass: the model holds the cable straight
#: (a rigid rod), which a real cable is while the payload's weight tensions it along its whole
#: length; a cable heavier than what it carries swings as a chain, in shapes of its own.
CABLE_MASS_MAX_RATIO = 1.0


@dataclass(frozen=True)
class ModelParams:
    gravity: float
    uav_mass: float
    payload_mass: float
    cable_length: float
    uav_drag: float
    payload_drag: float
    cable_mass: float = 0.0         # [kg] uniform rigid cable (OPTIONAL)


@dataclass(frozen=True)
class FcuParams:
    gain: tuple
    tau: tuple


@dataclass(frozen=True)
class EstimatorParams:
    # the mismatch guard's fields (GUARD) come last, with their defaults
    rate: float
    q_nominal_dt: float
    Q: tuple
    R: tuple
    P0: tuple
    dt_max: float
    max_gap: float
    gate_position: float
    gate_attitude: float
    gate_timeout: float
    disturbance: str = "none"       # "none" | "split" (OPTIONAL)
    disturbance_q: float = 1.0      # [N^2/s] random-walk spectral density of each disturbance state
    disturbance_p0: float = 1.0     # [N^2] initial variance of each disturbance state
    guard_window: int = GUARD_DEFAULTS["guard_window"]                  # [updates] (GUARD)
    guard_nis_bound: float = GUARD_DEFAULTS["guard_nis_bound"]          # [-]
    guard_mass_tolerance: float = GUARD_DEFAULTS["guard_mass_tolerance"]  # [-] of model.payload_mass
    guard_mass_chi2: float = GUARD_DEFAULTS["guard_mass_chi2"]          # [-]
    guard_persistence: float = GUARD_DEFAULTS["guard_persistence"]      # [s]


@dataclass(frozen=True)
class MpcParams:
    rate: float
    horizon: int
    sampling_time: float
    output_weights: tuple
    input_rate_weights: tuple
    slack_weight: float
    velocity_bound: float
    tilt_bound: float
    thrust_bounds: tuple
    max_iterations: int
    working_set_capacity: int | tuple   # per block, or per command channel (theta, phi, F)
    max_work: int


@dataclass(frozen=True)
class PlannerParams:
    rate: float
    horizon: int
    sampling_time: float
    input_rate_weights: tuple
    tilt_bound: float
    sigma: float
    max_waypoints: int
    t_plan: float
    max_iterations: int


@dataclass(frozen=True)
class Config:
    model: ModelParams
    fcu: FcuParams
    estimator: EstimatorParams
    mpc: MpcParams
    planner: PlannerParams
    name: str = "default"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("name")
        _omit_guard_defaults(d["estimator"])
        if self.estimator.disturbance == "none":        # no effect then: not part of the values (OPTIONAL)
            for key in DISTURBANCE_KEYS:
                d["estimator"].pop(key)
        if self.model.cable_mass == 0.0:                # the massless cable: as before the field existed (OPTIONAL)
            d["model"].pop("cable_mass")
        return _lists(d)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the values (not of the file's text)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    def replace(self, **sections) -> "Config":
        return dataclasses.replace(self, **sections)

    @property
    def hover_thrust(self) -> float:
        m = self.model
        return (m.uav_mass + m.payload_mass + m.cable_mass) * m.gravity


def _omit_guard_defaults(est: dict):
    """The mismatch guard's keys at their defaults are not part of the values (GUARD_DEFAULTS)."""
    for key, v in GUARD_DEFAULTS.items():
        if est[key] == v:
            est.pop(key)


def _lists(o):
    if isinstance(o, dict):
        return {k: _lists(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_lists(v) for v in o]
    return o


_CLASSES = {"model": ModelParams, "fcu": FcuParams, "estimator": EstimatorParams,
            "mpc": MpcParams, "planner": PlannerParams}


def from_dict(raw: dict, name: str = "config") -> Config:
    if not isinstance(raw, dict):
        raise ConfigError("configuration: expected a table")
    for section in raw:
        if section not in SCHEMA:
            raise ConfigError(f"{section}: unknown section (expected one of {', '.join(SCHEMA)})")
    sections = {}
    for section, fields in SCHEMA.items():
        if section not in raw:
            raise ConfigError(f"{section}: missing section")
        table = raw[section]
        if not isinstance(table, dict):
            raise ConfigError(f"{section}: expected a table, got {table!r}")
        for key in table:
            if key not in fields:
                raise ConfigError(f"{section}.{key}: unknown key")
        values = {}
        for key, check in fields.items():
            if key in table:
                values[key] = check(f"{section}.{key}", table[key])
            elif key in OPTIONAL.get(section, {}):
                values[key] = check(f"{section}.{key}", OPTIONAL[section][key])
            else:
                raise ConfigError(f"{section}.{key}: missing key")
        if section == "estimator" and values.get("disturbance") == "none":
            # validated, but without effect: held at their defaults, so that equal values compare equal
            values.update({k: OPTIONAL["estimator"][k] for k in DISTURBANCE_KEYS if k != "disturbance"})
        sections[section] = _CLASSES[section](**values)
    cfg = Config(**sections, name=name)
    _cross_checks(cfg)
    return cfg


def _cross_checks(cfg: Config):
    e, m, p = cfg.estimator, cfg.mpc, cfg.planner
    mod = cfg.model
    if mod.cable_mass > CABLE_MASS_MAX_RATIO * mod.payload_mass:
        raise ConfigError(f"model.cable_mass: must be <= model.payload_mass = {mod.payload_mass:g} kg (the model's cable "
                          f"is a rigid rod, held straight by the payload's weight), got {mod.cable_mass:g}")
    if e.dt_max < 1.0 / e.rate:
        raise ConfigError(f"estimator.dt_max: must be >= the nominal interval 1/rate = {1.0 / e.rate:g} s, got {e.dt_max:g}")
    if e.max_gap < e.dt_max:
        raise ConfigError(f"estimator.max_gap: must be >= estimator.dt_max = {e.dt_max:g} s, got {e.max_gap:g}")
    if e.max_gap > MAX_GAP_STEPS * e.dt_max:
        raise ConfigError(f"estimator.max_gap: must be <= {MAX_GAP_STEPS} x estimator.dt_max = "
                          f"{MAX_GAP_STEPS * e.dt_max:g} s (prediction sub-steps of one call, a bound on its time), "
                          f"got {e.max_gap:g}")
    if e.disturbance == "split" and not cfg.model.uav_drag + cfg.model.payload_drag > 0.0:
        raise ConfigError('estimator.disturbance: "split" shares a horizontal force between the UAV and the payload '
                          'in the drag ratio: needs model.uav_drag + model.payload_drag > 0')
    caps = m.working_set_capacity if isinstance(m.working_set_capacity, tuple) else (m.working_set_capacity,)
    for i, c in enumerate(caps):
        name = "mpc.working_set_capacity" + (f"[{i}]" if len(caps) > 1 else "")
        if c > 6 * m.horizon:
            raise ConfigError(f"{name}: must be <= 6 x mpc.horizon = {6 * m.horizon} (the number of "
                              f"constraint rows), got {c}")
        if c > 65535:
            raise ConfigError(f"{name}: must be <= 65535")
    if p.sampling_time != m.sampling_time:
        raise ConfigError("planner.sampling_time: must equal mpc.sampling_time (the planner's plan is the MPC's reference)")
    if p.t_plan >= 1.0 / p.rate:
        raise ConfigError(f"planner.t_plan: must be below the replanning interval 1/rate = {1.0 / p.rate:g} s, got {p.t_plan:g}")


def read_text(path: Path, error=None, *, encoding="utf-8", expected="TOML") -> str:
    """The text of a file (UTF-8; encoding "utf-8-sig" drops a byte-order mark); a file that cannot
    be read or is not text (a binary file) raises `error` (ConfigError by default) with one line
    naming the file, why, and what was `expected` there."""
    error = error or ConfigError
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file (byte 0x{raw[exc.start]:02x} at offset {exc.start} is not UTF-8); "
                    f"expected {expected}") from None


def read_toml(path: Path, error=None) -> dict:
    """The parsed TOML file; a file that cannot be read or parsed raises `error` (ConfigError by
    default) with one line naming the file and why."""
    error = error or ConfigError
    text = read_text(path, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None


def load(path: str | Path | None = None, *, payload_mass: float | None = None,
         cable_length: float | None = None) -> Config:
    """Read and validate a TOML configuration, then apply the command-line overrides.  A file
    without any section, or without one of the schema's, is named (empty, or cut short?); the
    fields' errors name the field (section.key)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    raw = copy.deepcopy(read_toml(path))
    sections = ", ".join(f"[{s}]" for s in SCHEMA)
    if not raw:
        raise ConfigError(f"{path}: empty (no table); a configuration has the sections {sections}")
    absent = [s for s in SCHEMA if s not in raw]
    if absent and all(s in SCHEMA and isinstance(t, dict) for s, t in raw.items()):
        raise ConfigError(f"{path}: no [{absent[0]}] section (a configuration has {sections}; the file cut short?)")
    if payload_mass is not None:
        raw.setdefault("model", {})["payload_mass"] = payload_mass
    if cable_length is not None:
        raw.setdefault("model", {})["cable_length"] = cable_length
    return from_dict(raw, name=path.stem)


def load_default(**overrides) -> Config:
    return load(DEFAULT_CONFIG, **overrides)
