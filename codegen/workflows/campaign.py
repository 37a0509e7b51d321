"""The robustness campaign: N missions drawn from a specification (TOML), flown in closed loop
with the generated filter, MPC and planner, on a local process pool or a Dask cluster.

    python -m codegen campaign --spec FILE --out DIR [--scheduler ADDRESS] [--jobs N] [--missions N]
    python -m codegen campaign --report DIR

The specification (fields, units and defaults: codegen/campaigns/default.toml, docs/campaign.md)
gives the number of missions, a master seed, the generated code's configuration, the plant, the
build and distributions of the random quantities: a waypoint sequence, the plant's payload mass
and cable length (the generated code does not know them), steady wind, turbulence, the attitude
loop's gain, the cable's mass, the sensor noise, the command latency and position dropouts.

Seeding: mission i draws each quantity NAME from its own generator,
``default_rng(SeedSequence(seed, spawn_key=(i, crc32(NAME))))``: the ``crc32(NAME)``-th child of
``SeedSequence(seed).spawn(i + 1)[i]``, the mission's own sequence.  A mission's parameters
therefore depend on the master seed, i and the specification only: not on the other missions,
the order they finish in, the executor or the number of missions.

Nothing is lost: DIR/missions.jsonl begins with a header line (the normalized specification, its
digest, the configuration and the known solver statuses) and gets one JSON line per finished
mission, flushed and fsynced as it arrives.  Run again with the same DIR, the campaign skips
the missions recorded (a half-written last line, from a kill, is dropped) and refuses a
specification whose digest differs.  A mission that raises is recorded with the error, the last
frames of its traceback and its seed, and the campaign goes on.  The report (DIR/report.md,
DIR/summary.json, DIR/*.png) is computed from missions.jsonl alone (``--report DIR``).

Test hook: the environment variable SP_CAMPAIGN_RAISE (comma-separated mission indices) makes
those missions raise inside the worker (host_tests/test_campaign.py).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import sys
import tempfile
import time
import traceback
import zlib
from pathlib import Path

import numpy as np

from .._extras import check
from ..generator import config as cfgmod
from ..sim.metrics import FINAL_WINDOW, final_offset  # the definition simulate's JSON uses

FORMAT = 1
RAISE_ENV = "SP_CAMPAIGN_RAISE"
COMPONENTS = (("kf", "sp_kf.h", "sp_kf"), ("mpc", "sp_mpc.h", "sp_mpc"), ("planner", "sp_plan.h", "sp_plan"))


class SpecError(cfgmod.ConfigError):
    """An invalid campaign specification; the message names the field (section.key)."""


#: most missions of a campaign (campaign.missions, --missions): their draws are made before the first flies
MAX_MISSIONS = 1_000_000


class CampaignError(RuntimeError):
    """The output directory cannot take this campaign (another specification's results)."""


# ---------------------------------------------------------------------------------------------
# Specification

INF = math.inf


class Domain:
    """Where a random quantity's values must lie: (lo, hi) with open or closed ends."""

    def __init__(self, lo=-INF, hi=INF, lo_open=False, hi_open=False):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open

    def contains(self, v: float) -> bool:
        if v < self.lo or (self.lo_open and v == self.lo):
            return False
        return not (v > self.hi or (self.hi_open and v == self.hi))

    def text(self) -> str:
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"


#: the random quantities: section.key -> (domain, nominal value, unit, applies to the MuJoCo plant only)
QUANTITIES = {
    "plant.payload_mass_error": (Domain(-1.0, INF, lo_open=True), 0.0, "-", False),
    "plant.cable_length_error": (Domain(-1.0, INF, lo_open=True), 0.0, "-", False),
    "plant.wind_speed": (Domain(0.0), 0.0, "m/s", True),
    "plant.wind_direction": (Domain(), 0.0, "deg", True),
    "plant.turbulence": (Domain(0.0), 0.0, "m/s", True),
    "plant.attitude_gain": (Domain(0.0, INF, lo_open=True), None, "1/s", True),     # nominal: MujocoParams.k_att
    "plant.cable_mass": (Domain(0.0, INF, lo_open=True), None, "kg", True),         # nominal: MujocoParams.cable_mass
    "sensors.noise_scale": (Domain(0.0), 1.0, "-", False),
    "sensors.latency": (Domain(0.0, 0.5), 0.0, "s", False),
    "sensors.dropout_prob": (Domain(0.0, 1.0, hi_open=True), 0.0, "-", False),
}

CAMPAIGN_KEYS = {"missions", "seed", "config", "plant", "precision", "feedback", "hold", "divergence_offset",
                 "identify"}
WAYPOINT_KEYS = {"count", "spacing", "time_step", "step_xy", "step_z", "z_range", "tilt_margin"}
WAYPOINT_DEFAULTS = {"count": [2, 4], "spacing": [2.0, 3.0], "time_step": 0.5, "step_xy": [0.5, 3.0],
                     "step_z": [-1.0, 1.0], "z_range": [-4.0, 0.0], "tilt_margin": 0.6}
CAMPAIGN_DEFAULTS = {"seed": 0, "config": "default", "plant": "mujoco", "precision": "double",
                     "feedback": "estimated", "hold": 4.0, "divergence_offset": 1.0}


def _mujoco_nominal() -> dict:
    from ..sim.mujoco_plant import MujocoParams
    p = MujocoParams()
    return {"plant.attitude_gain": p.k_att, "plant.cable_mass": p.cable_mass}


def _turbulence_supported() -> bool:  # the MuJoCo plant takes a gust (codegen/sim/turbulence.py)
    import dataclasses
    from ..sim.mujoco_plant import MujocoParams
    return "gust" in {f.name for f in dataclasses.fields(MujocoParams)}


def _number(name, v) -> float:
    return cfgmod.number(name, v, SpecError)


def _integer(name, v, lo=None) -> int:
    return cfgmod.integer(name, v, lo, error=SpecError)


def _pair(name, v, elem=_number) -> tuple:
    if not isinstance(v, list) or len(v) != 2:
        raise SpecError(f"{name}: expected a list [lo, hi], got {v!r}")
    lo, hi = elem(f"{name}[0]", v[0]), elem(f"{name}[1]", v[1])
    if lo > hi:
        raise SpecError(f"{name}: need lo <= hi, got [{lo:g}, {hi:g}]")
    return lo, hi


def parse_distribution(name: str, v, domain: Domain) -> dict:
    """A number (constant), {uniform = [lo, hi]} or {normal = [mean, sigma], clip = [lo, hi]}
    (clip optional): the normalized form, after checking that every value it can give lies in
    the quantity's domain."""
    if isinstance(v, dict):
        kinds = [k for k in ("uniform", "normal") if k in v]
        extra = set(v) - {"uniform", "normal", "clip"}
        if extra:
            raise SpecError(f"{name}: unknown key {sorted(extra)[0]!r} (a distribution is {{uniform = [lo, hi]}} or "
                            "{normal = [mean, sigma], clip = [lo, hi]})")
        if len(kinds) != 1:
            raise SpecError(f"{name}: give exactly one of uniform = [lo, hi] and normal = [mean, sigma]")
        if kinds[0] == "uniform":
            if "clip" in v:
                raise SpecError(f"{name}.clip: applies to a normal distribution only")
            lo, hi = _pair(f"{name}.uniform", v["uniform"])
            d, support = {"uniform": [lo, hi]}, (lo, hi)
        else:
            raw = v["normal"]
            if not isinstance(raw, list) or len(raw) != 2:
                raise SpecError(f"{name}.normal: expected [mean, sigma], got {raw!r}")
            mean, sigma = _number(f"{name}.normal[0]", raw[0]), _number(f"{name}.normal[1]", raw[1])
            if sigma <= 0:
                raise SpecError(f"{name}.normal: sigma must be > 0, got {sigma:g}")
            d = {"normal": [mean, sigma]}
            support = (-INF, INF)
            if "clip" in v:
                support = _pair(f"{name}.clip", v["clip"])
                if not support[0] <= mean <= support[1]:
                    raise SpecError(f"{name}.clip: must contain the mean {mean:g}, got [{support[0]:g}, {support[1]:g}]")
                d["clip"] = list(support)
    else:
        c = _number(name, v)
        d, support = {"constant": c}, (c, c)
    for end in support:
        if not domain.contains(end):
            what = "unbounded: give clip = [lo, hi]" if math.isinf(end) else f"can give {end:g}"
            raise SpecError(f"{name}: values must lie in {domain.text()}, the distribution {what}")
    return d


def _is_nominal(d: dict, nominal: float) -> bool:
    return "constant" in d and d["constant"] == nominal


def _resolve_config(name: str, v, base: Path | None) -> Path | None:
    if not isinstance(v, str) or not v:
        raise SpecError(f"{name}: expected a configuration name or a path (string), got {v!r}")
    if "/" not in v and not v.endswith(".toml"):
        p = cfgmod.CONFIG_DIR / f"{v}.toml"
        if not p.exists():
            have = ", ".join(sorted(q.stem for q in cfgmod.CONFIG_DIR.glob("*.toml")))
            raise SpecError(f"{name}: no shipped configuration {v!r} (have: {have}; or give a path)")
        return p
    p = Path(v)
    return p if p.is_absolute() or base is None else (base / p)


def validate(raw: dict, base: Path | None = None) -> dict:
    """The normalized specification (every field present, distributions normalized); raises
    SpecError naming the first bad field.  base: the spec file's directory (relative config paths)."""
    if not isinstance(raw, dict):
        raise SpecError("specification: expected a table")
    unknown = set(raw) - {"campaign", "waypoints", "plant", "sensors"}
    if unknown:
        raise SpecError(f"{sorted(unknown)[0]}: unknown section (have: campaign, waypoints, plant, sensors)")
    for sec in raw:
        if not isinstance(raw[sec], dict):
            raise SpecError(f"{sec}: expected a table")
    c = dict(CAMPAIGN_DEFAULTS, **raw.get("campaign", {}))
    bad = set(c) - CAMPAIGN_KEYS
    if bad:
        raise SpecError(f"campaign.{sorted(bad)[0]}: unknown key (have: {', '.join(sorted(CAMPAIGN_KEYS))})")
    if "missions" not in c:
        raise SpecError("campaign.missions: required (number of missions)")
    out = {"campaign": {}, "waypoints": {}, "plant": {}, "sensors": {}}
    oc = out["campaign"]
    oc["missions"] = _integer("campaign.missions", c["missions"], 1)
    if oc["missions"] > MAX_MISSIONS:
        raise SpecError(f"campaign.missions: at most {MAX_MISSIONS}, got {oc['missions']}")
    oc["seed"] = _integer("campaign.seed", c["seed"], 0)
    cfg_path = _resolve_config("campaign.config", c["config"], base)
    oc["config"] = c["config"]
    for key, allowed in (("plant", ("mujoco", "rigid")), ("precision", ("double", "float")),
                         ("feedback", ("estimated", "ground-truth"))):
        if c[key] not in allowed:
            raise SpecError(f"campaign.{key}: expected one of {', '.join(map(repr, allowed))}, got {c[key]!r}")
        oc[key] = c[key]
    oc["hold"] = _number("campaign.hold", c["hold"])
    if oc["hold"] < FINAL_WINDOW:
        raise SpecError(f"campaign.hold: must be >= {FINAL_WINDOW:g} s (the final offset is measured over the last "
                        f"{FINAL_WINDOW:g} s, after the last waypoint), got {oc['hold']:g}")
    oc["divergence_offset"] = _number("campaign.divergence_offset", c["divergence_offset"])
    if oc["divergence_offset"] <= 0:
        raise SpecError(f"campaign.divergence_offset: must be > 0 m, got {oc['divergence_offset']:g}")
    ident = c.get("identify", False)
    if not isinstance(ident, bool):
        raise SpecError(f"campaign.identify: expected true or false, got {ident!r}")
    if ident:           # absent when false: a specification without it keeps the digest it had
        if oc["plant"] != "mujoco":
            raise SpecError("campaign.identify: identifies the payload on the mujoco plant only (campaign.plant = "
                            f"'mujoco'), got plant {oc['plant']!r}")
        oc["identify"] = True
    try:
        cfg = cfgmod.load(cfg_path)
    except cfgmod.ConfigError as exc:
        raise SpecError(f"campaign.config: {exc}") from None

    w = dict(WAYPOINT_DEFAULTS, **raw.get("waypoints", {}))
    bad = set(w) - WAYPOINT_KEYS
    if bad:
        raise SpecError(f"waypoints.{sorted(bad)[0]}: unknown key (have: {', '.join(sorted(WAYPOINT_KEYS))})")
    ow = out["waypoints"]
    ow["count"] = list(_pair("waypoints.count", w["count"], lambda n, v: _integer(n, v, 1)))
    ow["time_step"] = _number("waypoints.time_step", w["time_step"])
    if ow["time_step"] <= 0:
        raise SpecError(f"waypoints.time_step: must be > 0 s, got {ow['time_step']:g}")
    lo, hi = _pair("waypoints.spacing", w["spacing"])
    q = ow["time_step"]
    qlo, qhi = math.ceil(lo / q - 1e-9) * q, math.floor(hi / q + 1e-9) * q
    if lo <= 0 or qlo > qhi:
        raise SpecError(f"waypoints.spacing: need 0 < lo <= hi with a multiple of time_step ({q:g} s) in between, "
                        f"got [{lo:g}, {hi:g}]")
    ow["spacing"] = [lo, hi]
    ow["step_xy"] = list(_pair("waypoints.step_xy", w["step_xy"]))
    if ow["step_xy"][0] < 0:
        raise SpecError(f"waypoints.step_xy: lengths must be >= 0 m, got {ow['step_xy']}")
    ow["step_z"] = list(_pair("waypoints.step_z", w["step_z"]))
    ow["z_range"] = list(_pair("waypoints.z_range", w["z_range"]))
    z0 = -cfg.model.cable_length
    if not ow["z_range"][0] <= z0 <= ow["z_range"][1]:
        raise SpecError(f"waypoints.z_range: must contain the start altitude of the payload, {z0:g} m "
                        f"(minus the cable length), got {ow['z_range']}")
    ow["tilt_margin"] = _number("waypoints.tilt_margin", w["tilt_margin"])
    if not 0 < ow["tilt_margin"] <= 1:
        raise SpecError(f"waypoints.tilt_margin: must be in (0, 1], got {ow['tilt_margin']:g}")
    # the worst draw: the longest steps over the shortest spacing
    worst = max_use(cfg, ow["step_xy"][1], max(abs(ow["step_z"][0]), abs(ow["step_z"][1])), qlo)
    for what, use in worst.items():
        if use > ow["tilt_margin"] + 1e-12:
            raise SpecError(f"waypoints.step_xy/step_z/spacing: a step of {ow['step_xy'][1]:g} m horizontally, "
                            f"{max(map(abs, ow['step_z'])):g} m vertically in {qlo:g} s needs {use:.2f} of the "
                            f"{what} bound, above waypoints.tilt_margin = {ow['tilt_margin']:g} (see docs/campaign.md)")

    nominal = _mujoco_nominal()
    for qname, (domain, nom, _, mujoco_only) in QUANTITIES.items():
        sec, key = qname.split(".")
        given = raw.get(sec, {})
        nom = nominal.get(qname, nom)
        d = parse_distribution(qname, given[key], domain) if key in given else {"constant": nom}
        if oc["plant"] == "rigid" and mujoco_only and not _is_nominal(d, nom):
            raise SpecError(f"{qname}: applies to the mujoco plant only (campaign.plant = 'rigid'); leave it out")
        if qname == "plant.turbulence" and not _is_nominal(d, 0.0) and not _turbulence_supported():
            raise SpecError("plant.turbulence: this MuJoCo plant has no turbulence model (MujocoParams has no field "
                            "'turbulence'; codegen/sim/turbulence.py is another change of issue 16); leave it out or 0")
        out[sec][key] = d
    for sec in ("plant", "sensors"):
        bad = set(raw.get(sec, {})) - {q.split(".")[1] for q in QUANTITIES if q.startswith(sec + ".")}
        if bad:
            have = ", ".join(q.split(".")[1] for q in QUANTITIES if q.startswith(sec + "."))
            raise SpecError(f"{sec}.{sorted(bad)[0]}: unknown key (have: {have})")
    return out


def load_spec(path: str | Path) -> tuple[dict, cfgmod.Config]:
    """(normalized specification, the generated code's configuration) of a TOML file; an error
    names the file (unreadable, not text, not TOML, empty) or the field."""
    path = Path(path)
    raw = cfgmod.read_toml(path, SpecError)
    if not raw:
        raise SpecError(f"{path}: empty (no table); a specification has at least [campaign] with missions")
    spec = validate(raw, path.parent)
    return spec, config_of(spec, path.parent)


def config_of(spec: dict, base: Path | None = None) -> cfgmod.Config:
    return cfgmod.load(_resolve_config("campaign.config", spec["campaign"]["config"], base))


def digest(spec: dict, cfg: cfgmod.Config) -> str:
    """SHA-256 of the specification without its mission count (a campaign can be extended) and of
    the configuration's values: what decides every mission's parameters and flight."""
    s = json.loads(json.dumps(spec))
    s["campaign"].pop("missions")
    s["campaign"].pop("config")          # the values below stand for it, not the name or path
    blob = json.dumps({"format": FORMAT, "spec": s, "config": cfg.to_dict()}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


# ---------------------------------------------------------------------------------------------
# Feasible waypoint sequences

def max_use(cfg: cfgmod.Config, dxy: float, dz: float, T: float) -> dict:
    """The fraction of each bound a rest-to-rest move of dxy [m] horizontally and dz [m]
    vertically in T [s] needs, at its least demanding (bang-bang: accelerate for T/2, brake for
    T/2, peak acceleration 4 d / T^2, peak speed 2 d / T).

    - tilt: in steady acceleration a the UAV and the cable lean by atan(a / g) (the whole vehicle
      accelerates with the thrust's horizontal part), so a <= g tan(planner.tilt_bound);
    - thrust: vertical acceleration within the planner's thrust bounds (the MPC's, as ratios of
      hover: (lo - 1) g <= a_z <= (hi - 1) g), with the tilt's share of the thrust ignored;
    - velocity: the MPC's soft per-axis velocity bound.
    A sequence is *feasible* when every move needs at most `waypoints.tilt_margin` of each bound."""
    g = cfg.model.gravity
    lo, hi = cfg.mpc.thrust_bounds
    return {"tilt": 4.0 * dxy / T**2 / (g * math.tan(cfg.planner.tilt_bound)),
            "thrust": 4.0 * abs(dz) / T**2 / (g * min(1.0 - lo, hi - 1.0)),
            "velocity": 2.0 * max(dxy, abs(dz)) / T / cfg.mpc.velocity_bound}


def feasibility(wp: np.ndarray, cfg: cfgmod.Config, margin: float, start=None) -> float:
    """The largest fraction of any bound (max_use) a move of the sequence needs, from the start
    position (the payload below the UAV at the origin) at t = 0; feasible when <= margin."""
    start = np.array([0.0, 0.0, -cfg.model.cable_length]) if start is None else np.asarray(start)
    prev_t, prev = 0.0, start
    worst = 0.0
    for row in np.asarray(wp, dtype=float):
        d = row[1:4] - prev
        worst = max(worst, *max_use(cfg, float(np.hypot(d[0], d[1])), float(d[2]), float(row[0] - prev_t)).values())
        prev_t, prev = row[0], row[1:4]
    return worst


def _rng(seed: int, i: int, name: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i, zlib.crc32(name.encode()))))


def draw_waypoints(spec: dict, cfg: cfgmod.Config, i: int) -> np.ndarray:
    """Mission i's waypoints: the start position held for one spacing, then `count` moves, each
    after a spacing drawn uniformly (rounded to time_step) by a horizontal step of uniform length
    and direction and a uniform vertical step (kept within z_range)."""
    w = spec["waypoints"]
    rng = _rng(spec["campaign"]["seed"], i, "waypoints")
    q = w["time_step"]
    qlo, qhi = math.ceil(w["spacing"][0] / q - 1e-9), math.floor(w["spacing"][1] / q + 1e-9)
    n = int(rng.integers(w["count"][0], w["count"][1] + 1))
    pos = np.array([0.0, 0.0, -cfg.model.cable_length])
    t = q * int(rng.integers(qlo, qhi + 1))
    rows = [[t, *pos]]
    for _ in range(n):
        t += q * int(rng.integers(qlo, qhi + 1))
        r, a = rng.uniform(*w["step_xy"]), rng.uniform(0.0, 2.0 * math.pi)
        dz = rng.uniform(*w["step_z"])
        pos = pos + np.array([r * math.cos(a), r * math.sin(a), 0.0])
        pos[2] = float(np.clip(pos[2] + dz, *w["z_range"]))
        rows.append([t, *pos])
    return np.array(rows)


def draw_value(d: dict, rng: np.random.Generator) -> float:
    if "constant" in d:
        return float(d["constant"])
    if "uniform" in d:
        return float(rng.uniform(*d["uniform"]))
    v = float(rng.normal(*d["normal"]))
    return float(np.clip(v, *d["clip"])) if "clip" in d else v


def draw(spec: dict, cfg: cfgmod.Config, i: int) -> dict:
    """Mission i: its waypoints, parameters and simulation seed (from the master seed and i only)."""
    seed = spec["campaign"]["seed"]
    params = {}
    for qname in QUANTITIES:
        sec, key = qname.split(".")
        params[key] = draw_value(spec[sec][key], _rng(seed, i, qname))
    wp = draw_waypoints(spec, cfg, i)
    use = feasibility(wp, cfg, spec["waypoints"]["tilt_margin"])
    if use > spec["waypoints"]["tilt_margin"] + 1e-9:      # validate() bounds every draw; this checks it did
        raise AssertionError(f"mission {i}: drawn waypoints need {use:.3f} of a bound")
    return {"mission": i, "seed": [seed, i], "sim_seed": int(_rng(seed, i, "sim").integers(0, 2**31 - 1)),
            "params": params, "waypoints": wp.tolist(), "bound_use": use}


# ---------------------------------------------------------------------------------------------
# One mission (runs in a worker process)

_PROBLEMS: dict = {}


def _problem(cfg):
    from ..generator import derive
    key = cfg.digest()
    if key not in _PROBLEMS:
        _PROBLEMS.clear()
        _PROBLEMS[key] = derive(cfg)
    return _PROBLEMS[key]


def _inputs(job: dict):
    from ..sim.sensors import SensorModel
    cfg = cfgmod.from_dict(job["cfg"], name=job["cfg_name"])
    p = job["params"]
    plant_cfg = None
    if p["payload_mass_error"] != 0.0 or p["cable_length_error"] != 0.0:
        raw = json.loads(json.dumps(job["cfg"]))
        raw["model"]["payload_mass"] *= 1.0 + p["payload_mass_error"]
        raw["model"]["cable_length"] *= 1.0 + p["cable_length_error"]
        plant_cfg = cfgmod.from_dict(raw, name=job["cfg_name"] + "-plant")
    from ..sim.sensors import scaled
    sensors = scaled(SensorModel(dropout_prob=p["dropout_prob"], seed=job["sim_seed"]), p["noise_scale"])
    extra = {"sensors": sensors}
    if job["plant"] == "mujoco":
        from ..sim.mujoco_plant import MujocoParams
        a = math.radians(p["wind_direction"])
        kw = {"k_att": p["attitude_gain"], "cable_mass": p["cable_mass"],
              "wind": (p["wind_speed"] * math.cos(a), p["wind_speed"] * math.sin(a), 0.0)}
        if p["turbulence"] != 0.0:   # Dryden, W20 [m/s], carried by the mean wind, seeded per mission
            from ..sim.turbulence import DrydenGust
            kw["gust"] = DrydenGust(p["turbulence"], kw["wind"], dt=MujocoParams().timestep, seed=job["sim_seed"])
        extra["mujoco_params"] = MujocoParams(**kw)
    return cfg, plant_cfg, extra


#: offset of the identification flight's simulation seed from the mission's (its own sensor noise)
IDENTIFY_SEED_OFFSET = 7919


def _identified(job: dict, cfg: cfgmod.Config, plant_cfg, extra: dict, work: Path):
    """campaign.identify: fly the identification manoeuvre (codegen/trajectories/identify.csv) with
    the configured code on the mission's plant (its drawn payload, cable, wind, attitude gain, noise,
    latency and dropouts), log it as a PX4 ULog, identify the payload from the log (workflows/
    identify_payload.identify_payload, on cfg with the cable's drawn mass, weighed, as the base) and
    return the identified configuration, the one the mission then flies, and the identification's
    record (estimates against the truth)."""
    import dataclasses
    from ..sim import flightlog
    from ..sim import waypoints as wpmod
    from . import identify_payload as idp
    from . import simulate
    truth = plant_cfg or cfg
    wp = wpmod.builtin("identify")
    wp[:, 3] += 2.0 - cfg.model.cable_length       # the manoeuvre is written for the payload 2 m below the UAV
    seed = job["sim_seed"] + IDENTIFY_SEED_OFFSET
    sensors = dataclasses.replace(extra["sensors"], seed=seed)
    kw = {k: v for k, v in extra.items() if k != "sensors"}
    res = simulate.run_case(cfg, wp, seed=seed, gen_dir=work / "id_loop", ol_dir=work / "id_ol", plant_cfg=plant_cfg,
                            latency=job["params"]["latency"], keep=True, plant=job["plant"],
                            precision=job["precision"], problem=_problem(cfg), sensors=sensors, **kw)
    log = flightlog.from_loop(res["_rec"], cfg.hover_thrust, sensors, seed=seed)
    path = flightlog.save(log, work / "identify.ulg")
    # the cable is weighed before it is flown (as the identification study assumes, docs/identify.md):
    # the base of the fit carries the drawn cable mass; the fit keeps it unless the log supports another
    weighed = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cable_mass=job["params"]["cable_mass"]))
    ident, rep = idp.identify_payload(path, weighed)
    m_true, m_id = truth.model, ident.model
    out = {"swing_peak_rad": rep.swing_peak, "supported": rep.supported,
           "cable_length": {"value": m_id.cable_length, "true": m_true.cable_length,
                            "rel_error": m_id.cable_length / m_true.cable_length - 1.0},
           "payload_mass": {"value": m_id.payload_mass, "true": m_true.payload_mass,
                            "rel_error": m_id.payload_mass / m_true.payload_mass - 1.0},
           "cable_mass": {"value": m_id.cable_mass, "true": job["params"]["cable_mass"]},
           "fcu": {"gain": list(ident.fcu.gain), "tau": list(ident.fcu.tau)}}
    for k in ("cable_length", "payload_mass"):
        if k in rep.fit.names:
            lo, hi = rep.fit.ci(k)
            out[k].update(ci95=[lo, hi], covered=bool(lo <= out[k]["true"] <= hi))
    return ident, out


def _status_names(counts: dict, known: dict) -> dict:
    return {known.get(str(k), f"UNKNOWN_{k}"): v for k, v in counts.items()}


def run_mission(job: dict) -> dict:
    """Fly one mission; never raises: a failure is returned as a record with status 'error'."""
    from . import simulate
    t0 = time.time()
    rec = {"kind": "mission", "mission": job["mission"], "seed": job["seed"], "sim_seed": job["sim_seed"],
           "params": job["params"], "waypoints": job["waypoints"]}
    timing = {"host": socket.gethostname(), "pid": os.getpid()}
    try:
        hook = os.environ.get(RAISE_ENV, "")
        if hook and job["mission"] in {int(s) for s in hook.split(",") if s.strip()}:
            raise RuntimeError(f"injected failure ({RAISE_ENV} names mission {job['mission']})")
        cfg, plant_cfg, extra = _inputs(job)
        wp = np.array(job["waypoints"])
        with tempfile.TemporaryDirectory(prefix="sp_campaign_") as d:
            if job.get("identify"):
                cfg, rec["identification"] = _identified(job, cfg, plant_cfg, extra, Path(d))
            res = simulate.run_case(cfg, wp, feedback=job["feedback"], seed=job["sim_seed"], gen_dir=Path(d) / "loop",
                                      ol_dir=Path(d) / "ol", plant_cfg=plant_cfg, latency=job["params"]["latency"],
                                      keep=True, plant=job["plant"], precision=job["precision"],
                                      duration=job["duration"], problem=_problem(cfg), **extra)
        r = res.pop("_rec")
        res.pop("_ol"), res.pop("_grid")
        solvers = res["solvers"]
        timing.update({f"{c}_{k}": solvers[c].pop(k) for c in ("kf", "mpc", "planner")
                       for k in ("time_us", "time_ms") if k in solvers[c]})
        known = job["known_status"]
        out = {"rmse_ol": res["rmse_ol"], "rmse_exec": res["rmse_exec"], "delta_rmse_pct": res["delta_rmse_pct"],
               "est_rmse": res["est_rmse"], "finite": res["finite"] and bool(np.all(np.isfinite(r.payload))),
               "final_offset_m": final_offset(r.t, r.payload, wp[-1, 1:4]),
               "duration_s": res["duration_s"], "steps": res["steps"], "plant_model": res["plant_model"],
               "guard": res.get("guard"),      # the filter's mismatch guard (simulate.run_case)
               "solvers": {c: dict(solvers[c], status_counts=_status_names(solvers[c]["status_counts"], known[c]))
                           for c in ("kf", "mpc", "planner")}}
        rec.update(status="ok", result=out)
    except Exception as exc:        # recorded, and the campaign goes on
        tb = traceback.extract_tb(exc.__traceback__)
        rec.update(status="error", error=f"{type(exc).__name__}: {exc}",
                   traceback=[f"{Path(f.filename).name}:{f.lineno} in {f.name}" for f in tb[-6:]])
    timing["wall_s"] = time.time() - t0
    rec["timing"] = timing
    return rec


# ---------------------------------------------------------------------------------------------
# The campaign: header, resume, executors

def known_statuses(cfg: cfgmod.Config, precision: str) -> dict:
    """{component: {code: name}} of the status enums of the headers generated for cfg."""
    import re
    from ..generator import derive
    from ..generator.render import render_all
    files = render_all(derive(cfg), precision)
    out = {}
    for comp, header, prefix in COMPONENTS:
        m = re.search(r"enum %s_status\s*\{(.*?)\};" % prefix, files[header], re.S)
        if m is None:
            raise RuntimeError(f"{header}: no enum {prefix}_status")
        body = re.sub(r"/\*.*?\*/", "", m.group(1), flags=re.S)
        out[comp] = {v: n for n, v in re.findall(r"%s_(\w+)\s*=\s*(\d+)" % prefix.upper(), body)}
    return out


def header(spec: dict, cfg: cfgmod.Config) -> dict:
    return {"kind": "campaign", "format": FORMAT, "digest": digest(spec, cfg), "spec": spec, "config_name": cfg.name,
            "config": cfg.to_dict(), "config_digest": cfg.digest(),
            "known_status": known_statuses(cfg, spec["campaign"]["precision"])}


def read_lines(path: Path) -> tuple[dict | None, list[dict]]:
    """(header, mission records) of a missions.jsonl; a half-written last line is left out."""
    if not path.exists():
        return None, []
    try:
        lines = path.read_bytes().decode("utf-8").split("\n")
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{path}: not a text file (byte at offset {exc.start} is not UTF-8); expected the JSON "
                            "lines a campaign writes") from None
    recs = []
    for k, ln in enumerate(lines):
        if not ln.strip():
            continue
        try:
            recs.append(json.loads(ln))
        except json.JSONDecodeError:
            if k == len(lines) - 1:       # the last line, cut by an interruption
                break
            raise CampaignError(f"{path}:{k + 1}: not a JSON line") from None
    if not recs:
        return None, []
    if not isinstance(recs[0], dict) or recs[0].get("kind") != "campaign":
        raise CampaignError(f"{path}: the first line is not a campaign header")
    return recs[0], [r for r in recs[1:] if isinstance(r, dict) and r.get("kind") == "mission"]


def _prepare(path: Path, head: dict) -> set[int]:
    """Check (or write) the header; cut a half-written last line; the missions done."""
    if path.exists() and path.stat().st_size:
        old, recs = read_lines(path)
        if old is None or old.get("digest") != head["digest"]:
            raise CampaignError(f"{path}: written for another specification or configuration (digest "
                                f"{(old or {}).get('digest', '?')[:12]}, this one {head['digest'][:12]}); "
                                "give another --out")
        text = path.read_bytes()
        if not text.endswith(b"\n"):
            with open(path, "r+b") as f:
                f.truncate(text.rfind(b"\n") + 1)
        if old["spec"]["campaign"]["missions"] != head["spec"]["campaign"]["missions"]:
            # a campaign extended (or cut) by --missions: the header says so; rewritten whole, then renamed
            body = path.read_bytes().split(b"\n", 1)[1]
            tmp = path.with_suffix(".jsonl.tmp")
            with open(tmp, "wb") as f:
                f.write((json.dumps(head, sort_keys=True) + "\n").encode() + body)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        return {r["mission"] for r in recs}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        f.write(json.dumps(head, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return set()


def _pool_results(jobs: list[dict], workers: int):
    from concurrent.futures import ProcessPoolExecutor, as_completed
    pool = ProcessPoolExecutor(max_workers=workers)
    try:
        futs = {pool.submit(run_mission, j): j for j in jobs}
        for f in as_completed(futs):
            yield _result_or_lost(f, futs[f])
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask_results(jobs: list[dict], address):
    check_dask()
    from distributed import Client, as_completed
    client = address if isinstance(address, Client) else Client(address)
    try:
        futs = client.map(run_mission, jobs, pure=False, key=[f"mission-{j['mission']}-{j['seed'][0]}" for j in jobs])
        by_key = {f.key: j for f, j in zip(futs, jobs)}
        for f in as_completed(futs):
            yield _result_or_lost(f, by_key[f.key])
    finally:
        if not isinstance(address, Client):
            client.close()


def _result_or_lost(fut, job: dict) -> dict:
    """The mission's record, or an error record when its worker was lost (the mission raised
    nothing: run_mission catches everything)."""
    try:
        return fut.result()
    except Exception as exc:
        return {"kind": "mission", "mission": job["mission"], "seed": job["seed"], "sim_seed": job["sim_seed"],
                "params": job["params"], "waypoints": job["waypoints"], "status": "error",
                "error": f"executor: {type(exc).__name__}: {exc}", "traceback": [], "timing": {}}


def check_dask():
    check("campaign", "distributed", what="campaign --scheduler")


def run_campaign(spec: dict, cfg: cfgmod.Config, out: Path, *, scheduler=None, jobs: int | None = None,
                 progress: bool = True, max_new: int | None = None) -> dict:
    """Fly the missions of `spec` not yet in out/missions.jsonl, appending each as it finishes.
    scheduler: a Dask scheduler address (or a distributed.Client); else a local process pool of
    `jobs` processes (default: all cores).  max_new: stop after that many new missions (as an
    interruption would).  Returns counts and the wall time."""
    check("sim", "tqdm")
    from tqdm import tqdm
    out = Path(out)
    path = out / "missions.jsonl"
    head = header(spec, cfg)
    done = _prepare(path, head)
    n = spec["campaign"]["missions"]
    c = spec["campaign"]
    todo = []
    for i in range(n):
        if i in done:
            continue
        m = draw(spec, cfg, i)
        m.update(cfg=cfg.to_dict(), cfg_name=cfg.name, plant=c["plant"], precision=c["precision"],
                 feedback=c["feedback"], duration=m["waypoints"][-1][0] + c["hold"], known_status=head["known_status"],
                 identify=c.get("identify", False))
        todo.append(m)
    if max_new is not None:
        todo = todo[:max_new]
    workers = jobs or os.cpu_count() or 1
    t0 = time.time()
    stream = _dask_results(todo, scheduler) if scheduler is not None else _pool_results(todo, workers)
    flown = errors = 0
    bar = tqdm(total=n, initial=len(done & set(range(n))), desc="campaign", unit="mission", disable=not progress)
    with open(path, "a") as f:
        for rec in stream:
            f.write(json.dumps(rec, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
            flown += 1
            errors += rec["status"] == "error"
            bar.update(1)
            if rec["status"] == "error":
                bar.write(f"mission {rec['mission']} (seed {rec['seed']}): {rec['error']}")
    bar.close()
    return {"skipped": len(done & set(range(n))), "flown": flown, "errors": errors, "wall_s": time.time() - t0,
            "executor": "dask" if scheduler is not None else f"pool of {workers}"}


# ---------------------------------------------------------------------------------------------
# The report, from missions.jsonl alone

PCTS = (50, 90, 99)


def _pct(a) -> dict:
    a = np.asarray([v for v in a if v is not None], dtype=float)
    if not a.size:
        return {"n": 0, "p50": None, "p90": None, "p99": None, "max": None}
    fin = a[np.isfinite(a)]
    d = {"n": int(a.size), "non_finite": int(a.size - fin.size)}
    for p in PCTS:
        d[f"p{p}"] = float(np.percentile(fin, p)) if fin.size else None
    d["max"] = float(np.max(a))
    return d


METRICS = {  # summary key -> (label, unit, getter on a result)
    "rmse_exec": ("tracking RMSE, executed", "m", lambda r: r["rmse_exec"]),
    "rmse_ol": ("tracking RMSE, open-loop plan", "m", lambda r: r["rmse_ol"]),
    "delta_rmse_pct": ("Delta_RMSE", "%", lambda r: r["delta_rmse_pct"]),
    "final_offset_m": ("final offset (last 2 s)", "m", lambda r: r["final_offset_m"]),
    "est_rmse_theta_l": ("swing estimation RMSE theta_l", "rad", lambda r: r["est_rmse"]["theta_l"]),
    "est_rmse_phi_l": ("swing estimation RMSE phi_l", "rad", lambda r: r["est_rmse"]["phi_l"]),
    "est_rmse_dtheta_l": ("swing estimation RMSE dtheta_l", "rad/s", lambda r: r["est_rmse"]["dtheta_l"]),
    "est_rmse_dphi_l": ("swing estimation RMSE dphi_l", "rad/s", lambda r: r["est_rmse"]["dphi_l"]),
    "mpc_iterations_max": ("MPC iterations, most in a mission", "-", lambda r: r["solvers"]["mpc"]["iterations"]["max"]),
    "mpc_iterations_median": ("MPC iterations, median of a mission", "-",
                              lambda r: r["solvers"]["mpc"]["iterations"]["median"]),
    "planner_iterations_max": ("planner iterations, most in a mission", "-",
                               lambda r: r["solvers"]["planner"]["iterations"]["max"]),
}


#: the mismatch guard's detection deadline [s from the mission's start] (issue 25: "within 10 s")
GUARD_DEADLINE_S = 10.0


def guard_stats(res: list[dict]) -> dict | None:
    """The filter's mismatch guard over the missions (None when no record has it): the fraction
    that declared a mismatch at any time, the fraction that did within GUARD_DEADLINE_S, and the
    first declaration's percentiles [s] over those that did."""
    g = [r.get("guard") for r in res]
    if not g or any(v is None for v in g):
        return None
    first = [v["first_fired_s"] for v in g if v["first_fired_s"] is not None]
    return {"missions": len(g), "fired": len(first), "fired_fraction": len(first) / len(g),
            "fired_within_deadline_fraction": sum(1 for t in first if t <= GUARD_DEADLINE_S) / len(g),
            "deadline_s": GUARD_DEADLINE_S, "first_fired_s": _pct(first) if first else None,
            # each mission's largest NIS window per degree of freedom and largest |implied mass error|
            "nis_ratio_max": _pct([v["nis_ratio_max"] for v in g]),
            "mass_error_max": _pct([v["mass_error_max"] for v in g])}


def identification_stats(ok: list[dict]) -> dict | None:
    """campaign.identify: the identified length's and mass's relative errors (|value / true - 1|
    percentiles) and how often their 95 % intervals cover the truth; None for a campaign without it."""
    ids = [r["identification"] for r in ok if r.get("identification")]
    if not ids:
        return None
    out = {"missions": len(ids)}
    for k in ("cable_length", "payload_mass"):
        cov = [i[k]["covered"] for i in ids if "covered" in i[k]]
        out[k] = {"abs_rel_error": _pct([abs(i[k]["rel_error"]) for i in ids]),
                  "ci95_coverage": float(np.mean(cov)) if cov else None}
    return out


def summarize(head: dict, recs: list[dict]) -> dict:
    seen, uniq = set(), []
    for r in recs:
        if r["mission"] not in seen:
            seen.add(r["mission"])
            uniq.append(r)
    uniq.sort(key=lambda r: r["mission"])
    ok = [r for r in uniq if r["status"] == "ok"]
    err = [r for r in uniq if r["status"] != "ok"]
    res = [r["result"] for r in ok]
    div = head["spec"]["campaign"]["divergence_offset"]
    known = head["known_status"]
    status = {c: {} for c in known}
    for r in res:
        for c in known:
            for k, v in r["solvers"][c]["status_counts"].items():
                status[c][k] = status[c].get(k, 0) + v
    unknown = {c: sorted(k for k in status[c] if k not in known[c].values()) for c in known}
    nan = [r["mission"] for r in ok if not r["result"]["finite"] or not all(
        np.isfinite(g(r["result"])) for g in (lambda x: x["rmse_exec"], lambda x: x["final_offset_m"]))]
    nan += [r["mission"] for r in err if "finite" in r["error"]]
    diverged = sorted(set(nan) | {r["mission"] for r in ok if not r["result"]["final_offset_m"] <= div})
    walls = [r["timing"]["wall_s"] for r in uniq if r.get("timing", {}).get("wall_s") is not None]
    return {"missions_specified": head["spec"]["campaign"]["missions"], "missions_recorded": len(uniq),
            "ok": len(ok), "errors": len(err), "digest": head["digest"], "config": head["config_name"],
            "plant": head["spec"]["campaign"]["plant"], "precision": head["spec"]["campaign"]["precision"],
            "metrics": {k: _pct([g(r) for r in res]) for k, (_, _, g) in METRICS.items()},
            "status_counts": status, "known_status": known, "unknown_status": unknown,
            "every_status_known": not any(unknown.values()),
            "non_finite_missions": sorted(set(nan)), "diverged_missions": diverged,
            "divergence_offset_m": div,
            "mission_wall_s": _pct(walls), "mission_wall_s_sum": float(np.sum(walls)) if walls else 0.0,
            "guard": guard_stats(res),
            "identification": identification_stats(ok),
            "error_list": [{"mission": r["mission"], "seed": r["seed"], "error": r["error"],
                            "traceback": r.get("traceback", [])} for r in err]}


def _fmt(v, unit):
    if v is None:
        return "-"
    return f"{v:.0f}" if unit == "-" else (f"{v:+.2f}" if unit == "%" else f"{v:.4f}")


def _varying(head: dict) -> list[str]:
    return [q for q in QUANTITIES if "constant" not in head["spec"][q.split(".")[0]][q.split(".")[1]]]


def report_text(head: dict, s: dict) -> str:
    sp = head["spec"]
    c, w = sp["campaign"], sp["waypoints"]
    L = [f"# Robustness campaign ({s['missions_recorded']} of {s['missions_specified']} missions recorded)", "",
         f"Configuration `{head['config_name']}` ({head['config_digest'][:12]}), {c['plant']} plant, {c['precision']} build, "
         f"{c['feedback']} feedback, master seed {c['seed']}, specification digest {head['digest'][:12]}. Each mission: "
         f"{w['count'][0]}-{w['count'][1]} random moves after the start, {w['spacing'][0]:g}-{w['spacing'][1]:g} s apart "
         f"(multiples of {w['time_step']:g} s), steps of {w['step_xy'][0]:g}-{w['step_xy'][1]:g} m horizontally and "
         f"{w['step_z'][0]:g} to {w['step_z'][1]:g} m vertically, at most {w['tilt_margin']:g} of the tilt, thrust and "
         f"velocity bounds; flown until {c['hold']:g} s after the last waypoint.", "",
         "Drawn per mission:", ""]
    for q in QUANTITIES:
        sec, key = q.split(".")
        d = sp[sec][key]
        unit = QUANTITIES[q][2]
        if "constant" in d:
            txt = f"{d['constant']:g}"
        elif "uniform" in d:
            txt = f"uniform [{d['uniform'][0]:g}, {d['uniform'][1]:g}]"
        else:
            txt = f"normal (mean {d['normal'][0]:g}, sigma {d['normal'][1]:g})" + (
                f" clipped to [{d['clip'][0]:g}, {d['clip'][1]:g}]" if "clip" in d else "")
        L.append(f"- `{q}` [{unit}]: {txt}")
    L += ["", f"- missions flown: {s['ok']}, raised: {s['errors']}; non-finite (NaN/Inf): {len(s['non_finite_missions'])}; "
          f"diverged (non-finite, or final offset above {s['divergence_offset_m']:g} m): {len(s['diverged_missions'])}"
          + (f" (missions {', '.join(map(str, s['diverged_missions'][:20]))})" if s['diverged_missions'] else ""),
          f"- every solver status known (the enums of the generated sp_kf.h, sp_mpc.h, sp_plan.h): "
          f"{s['every_status_known']}", "",
          "## Percentiles over the missions", "",
          "| metric | unit | p50 | p90 | p99 | max |", "|---|---|---|---|---|---|"]
    for k, (label, unit, _) in METRICS.items():
        m = s["metrics"][k]
        L.append(f"| {label} | {unit} | " + " | ".join(_fmt(m[p], unit) for p in ("p50", "p90", "p99", "max")) + " |")
    g = s.get("guard")
    if g:
        ff = g["first_fired_s"]
        L += ["", "## Mismatch guard", "",
              f"- declared \"payload configuration does not match\": {g['fired']} of {g['missions']} missions "
              f"({100 * g['fired_fraction']:.0f} %), within {g['deadline_s']:g} s of the start in "
              f"{100 * g['fired_within_deadline_fraction']:.0f} %"
              + (f"; first declaration p50 {ff['p50']:.2f} s, p90 {ff['p90']:.2f} s, max {ff['max']:.2f} s" if ff else ""),
              f"- largest NIS window per degree of freedom in a mission: p50 {g['nis_ratio_max']['p50']:.2f}, "
              f"p99 {g['nis_ratio_max']['p99']:.2f}, max {g['nis_ratio_max']['max']:.2f}",
              f"- largest |payload-mass error| the disturbance estimate implies in a mission [fraction of the "
              f"configured mass]: p50 {g['mass_error_max']['p50']:.3f}, p99 {g['mass_error_max']['p99']:.3f}, "
              f"max {g['mass_error_max']['max']:.3f}"]
    idf = s.get("identification")
    if idf:
        L += ["", "## Identification (each mission's own identification flight)", "",
              "| parameter | abs. rel. error p50 | p90 | max | 95 % interval covers the truth |", "|---|---|---|---|---|"]
        for k, name in (("cable_length", "cable length"), ("payload_mass", "payload mass")):
            e, cov = idf[k]["abs_rel_error"], idf[k]["ci95_coverage"]
            L.append(f"| {name} | {100 * e['p50']:.2f} % | {100 * e['p90']:.2f} % | {100 * e['max']:.2f} % | "
                     + ("-" if cov is None else f"{100 * cov:.0f} %") + " |")
    L += ["", "## Solver statuses (summed over the missions: filter and MPC per loop step, planner per solve)", ""]
    for comp in s["status_counts"]:
        known = ", ".join(f"{n} = {v}" for v, n in sorted(s["known_status"][comp].items(), key=lambda kv: int(kv[0])))
        counts = ", ".join(f"{k} {v}" for k, v in sorted(s["status_counts"][comp].items(), key=lambda kv: -kv[1]))
        L.append(f"- {comp}: {counts or 'none'} (known: {known})")
    mw = s["mission_wall_s"]
    if mw["n"]:
        L += ["", f"Wall time per mission (one worker process): median {mw['p50']:.2f} s, p90 {mw['p90']:.2f} s, "
              f"max {mw['max']:.2f} s; {s['mission_wall_s_sum']:.0f} s of worker time in all."]
    if s["error_list"]:
        L += ["", "## Missions that raised", "", "| mission | seed | error | where |", "|---|---|---|---|"]
        for e in s["error_list"][:50]:
            L.append(f"| {e['mission']} | {e['seed']} | {e['error'][:160]} | {' < '.join(reversed(e['traceback'][-2:]))} |")
    L += ["", "Figures: `hist_metrics.png` (histograms), `cdf_metrics.png` (CDFs), `vs_parameters.png` (final offset and "
          "Delta_RMSE against each parameter drawn). All numbers in `summary.json`; per mission in `missions.jsonl`.", ""]
    return "\n".join(L)


def figures(head: dict, recs: list[dict], out: Path):
    check("sim", "matplotlib", what="the campaign's figures")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = sorted({r["mission"]: r for r in reversed(recs) if r["status"] == "ok"}.values(), key=lambda r: r["mission"])
    keys = ("rmse_exec", "delta_rmse_pct", "final_offset_m", "est_rmse_theta_l", "est_rmse_phi_l", "mpc_iterations_max")
    vals = {k: np.array([METRICS[k][2](r["result"]) for r in ok], dtype=float) for k in keys}
    for name, kind in (("hist_metrics.png", "hist"), ("cdf_metrics.png", "cdf")):
        fig, axes = plt.subplots(2, 3, figsize=(13, 7))
        for ax, k in zip(axes.flat, keys):
            v = vals[k][np.isfinite(vals[k])]
            label, unit, _ = METRICS[k]
            if v.size and kind == "hist":
                ax.hist(v, bins=min(40, max(5, v.size // 5)), color="C0")
                ax.set_ylabel("missions")
            elif v.size:
                ax.plot(np.sort(v), np.arange(1, v.size + 1) / v.size, "C0")
                ax.set_ylabel("fraction of missions")
                ax.grid(alpha=0.3)
            ax.set_xlabel(f"{label} [{unit}]")
        fig.suptitle(f"Campaign: {len(ok)} missions ({head['spec']['campaign']['plant']} plant)")
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
    var = _varying(head) or ["sensors.noise_scale"]
    cols = min(len(var), 5)
    blocks = -(-len(var) // cols)                  # two rows (final offset, Delta_RMSE) per block of parameters
    fig, axes = plt.subplots(2 * blocks, cols, figsize=(3.2 * cols + 1, 3.1 * 2 * blocks), squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    for n, q in enumerate(var):
        key = q.split(".")[1]
        b, j = divmod(n, cols)
        x = np.array([r["params"][key] for r in ok], dtype=float)
        for i, (k, lab) in enumerate((("final_offset_m", "final offset [m]"), ("delta_rmse_pct", "Delta_RMSE [%]"))):
            ax = axes[2 * b + i, j]
            ax.set_visible(True)
            ax.plot(x, vals[k], ".", ms=3, alpha=0.6)
            ax.set_xlabel(f"{key} [{QUANTITIES[q][2]}]")
            if j == 0:
                ax.set_ylabel(lab)
    fig.suptitle("Error against the parameters drawn")
    fig.tight_layout()
    fig.savefig(out / "vs_parameters.png", dpi=90)
    plt.close(fig)


def write_report(out: Path, plots: bool = True) -> dict:
    """DIR/report.md, DIR/summary.json and the figures, from DIR/missions.jsonl alone."""
    out = Path(out)
    head, recs = read_lines(out / "missions.jsonl")
    if head is None:
        raise CampaignError(f"{out / 'missions.jsonl'}: no campaign recorded there")
    s = summarize(head, recs)
    (out / "summary.json").write_text(json.dumps(s, indent=1, sort_keys=True) + "\n")
    (out / "report.md").write_text(report_text(head, s))
    if plots and s["ok"]:
        figures(head, recs, out)
    return s


def main(args) -> int:
    """The CLI: run (and report), or --report DIR only."""
    check("sim", "tqdm", "matplotlib", what="campaign")      # before a long run, not after it
    if args.report is not None:
        s = write_report(args.report)
        print((args.report / "report.md").read_text())
        print(f"wrote {args.report}/report.md, summary.json and figures")
    else:
        spec, cfg = load_spec(args.spec)
        if spec["campaign"]["plant"] == "mujoco":
            check("sim", "mujoco", what="campaign on the mujoco plant")
        if args.scheduler is not None:
            check_dask()
        if args.missions is not None:
            spec["campaign"]["missions"] = args.missions
        st = run_campaign(spec, cfg, args.out, scheduler=args.scheduler, jobs=args.jobs)
        print(f"campaign: {st['flown']} missions flown ({st['errors']} raised), {st['skipped']} done before, "
              f"{st['wall_s']:.1f} s on {st['executor']}", file=sys.stderr)
        s = write_report(args.out)
        print((args.out / "report.md").read_text())
        print(f"wrote {args.out}/missions.jsonl, report.md, summary.json and figures")
    bad = s["errors"] or s["diverged_missions"] or s["non_finite_missions"] or not s["every_status_known"]
    return 1 if bad else 0
