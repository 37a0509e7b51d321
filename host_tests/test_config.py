"""Configuration loading and validation: every bad field stops with one line naming it; values
round-trip; the digest follows the values and not the file's formatting; overrides are validated
like the file; and what the default's estimator numbers are documented to imply holds."""
import dataclasses
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import scipy.linalg
import scipy.stats

from codegen.generator import config
from codegen.generator.config import ConfigError
from codegen.generator.names import MEASUREMENT_INDEX, NX, STATE_NAMES
from codegen.sim.sensors import SensorModel

ROOT = config.CONFIG_DIR.parent.parent


def raw_default():
    return tomllib.loads(config.DEFAULT_CONFIG.read_text())


def mutate(path, value):
    raw = raw_default()
    sec, key = path.split(".")
    if value is KeyError:
        del raw[sec][key]
    else:
        raw[sec][key] = value
    return raw


# ---- validation: each rule of the schema and of the cross checks, by the field it names ----

BAD = [
    ("model.payload_mass", -1.0, "must be > 0"),
    ("model.cable_length", 0.0, "must be > 0"),
    ("model.uav_mass", "3.5", "expected a number"),
    ("model.uav_mass", True, "expected a number"),             # a TOML boolean is not 1.0
    ("model.uav_drag", -0.1, "must be >= 0"),
    ("fcu.tau", [0.2, 0.0, 0.05], "fcu.tau[1]: must be > 0"),
    ("fcu.gain", [1.0, 1.0], "expected a list of 3"),
    ("fcu.gain", 1.0, "expected a list of 3"),
    ("mpc.horizon", 0, "horizon must be >= 1"),
    ("mpc.horizon", 5001, "horizon must be <= 5000"),
    ("planner.horizon", 2.5, "expected an integer"),
    ("planner.max_waypoints", 0, "must be >= 1"),
    ("mpc.max_work", 2**31, "must be <= 2147483647"),
    ("mpc.output_weights", [10.0, 10.0, -1.0, 0.0, 0.0, 0.05], "mpc.output_weights[2]: must be >= 0"),
    ("estimator.R", [10.0, 10.0, -1.0, 10.0, 10.0], "estimator.R[2]: covariance diagonal must be > 0"),
    ("estimator.R", [[1.0, 2.0, 0, 0, 0], [0.0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "must be symmetric"),
    ("estimator.R", [[1.0, 2.0, 0, 0, 0], [2.0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "must be positive definite"),
    ("estimator.R", [[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "estimator.R[1]: expected a row of 5"),
    ("estimator.R", [[1.0, 0, 0, 0, 0], [0, 1.0, "x", 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "estimator.R[1][2]: expected a number"),
    ("estimator.Q", [1.0] * 12, "expected 13 diagonal entries"),
    ("estimator.dt_max", 0.001, "must be >= the nominal interval"),
    ("estimator.max_gap", 0.05, "must be >= estimator.dt_max"),
    ("estimator.max_gap", 10.5, "must be <= 100 x estimator.dt_max"),
    ("estimator.max_gap", KeyError, "estimator.max_gap: missing key"),
    ("mpc.tilt_bound", 2.0, "tilt bound must be < pi/2"),
    ("mpc.thrust_bounds", [1.2, 2.0], "hover must be feasible"),
    ("mpc.thrust_bounds", [0.25, 0.9], "hover must be feasible"),
    ("mpc.working_set_capacity", 301, "must be <= 6 x mpc.horizon = 300"),
    ("planner.sampling_time", 0.1, "must equal mpc.sampling_time"),
    ("planner.t_plan", 1.0, "must be below the replanning interval"),
    ("model.payload_mass", float("nan"), "must be finite"),
    ("model.payload_mass", float("inf"), "must be finite"),
    ("model.payload_mass", KeyError, "model.payload_mass: missing key"),
    ("model.cable_mass", -0.01, "must be >= 0"),
    ("model.cable_mass", float("nan"), "must be finite"),
    ("model.cable_mass", float("inf"), "must be finite"),
    ("model.cable_mass", "0.1", "expected a number"),
    ("model.cable_mass", 1.5000001, "must be <= model.payload_mass = 1.5 kg"),
]


@pytest.mark.parametrize("path,value,msg", BAD, ids=[f"{p}={v!r}"[:40] for p, v, _ in BAD])
def test_bad_field_is_named(path, value, msg):
    with pytest.raises(ConfigError) as exc:
        config.from_dict(mutate(path, value))
    text = str(exc.value)
    assert text.startswith(path.split("[")[0]) and msg in text and "\n" not in text


def test_boundary_values_are_accepted():
    """The limits themselves pass (a strict check written as non-strict, or the reverse, fails
    here or in test_bad_field_is_named): drag 0, dt_max exactly 1/rate, a working set of exactly
    6 N rows, the largest horizon and work cap."""
    for path, value in (("model.uav_drag", 0.0), ("model.cable_mass", 0.0), ("model.cable_mass", 1.5),   # = payload_mass
                        ("estimator.dt_max", 0.01), ("mpc.working_set_capacity", 300),
                        ("mpc.max_work", 2**31 - 1), ("planner.t_plan", 0.0), ("mpc.horizon", 5000)):
        sec, key = path.split(".")
        assert getattr(getattr(config.from_dict(mutate(path, value)), sec), key) == value, path


def test_unknown_missing_and_malformed_sections():
    raw = raw_default()
    raw["model"]["payload_mas"] = 1.0
    with pytest.raises(ConfigError, match=r"^model\.payload_mas: unknown key$"):
        config.from_dict(raw)
    raw = raw_default()
    raw["extra"] = {}
    with pytest.raises(ConfigError, match=r"^extra: unknown section"):
        config.from_dict(raw)
    raw = raw_default()
    del raw["fcu"]
    with pytest.raises(ConfigError, match=r"^fcu: missing section$"):
        config.from_dict(raw)
    raw = raw_default()
    raw["planner"] = 1.0
    with pytest.raises(ConfigError, match=r"^planner: expected a table"):
        config.from_dict(raw)


def test_unreadable_and_invalid_toml_files_are_named(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read"):
        config.load(missing)
    broken = tmp_path / "broken.toml"
    broken.write_text("[model]\nuav_mass = = 3\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        config.load(broken)


# ---- round trips, the digest, overrides ----

def _toml_value(v):
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float) and v == int(v) and abs(v) < 1e15:
        return f"{v:.3f}"              # 100.0 as 100.000: the same value, other text
    return repr(v)


def reformatted_default() -> str:
    """The default configuration's values written differently: no comments, sections and keys in
    reverse order, floats with trailing zeros, integral floats written as integers where the schema
    takes a number (estimator.rate = 100), and every diagonal covariance as its full matrix."""
    raw = raw_default()
    raw["estimator"]["rate"] = 100
    for k in ("Q", "R", "P0"):
        raw["estimator"][k] = np.diag(raw["estimator"][k]).tolist()
    lines = []
    for sec in reversed(list(raw)):
        lines.append(f"[{sec}]")
        for key in reversed(list(raw[sec])):
            lines.append(f"{key} = {_toml_value(raw[sec][key])}")
        lines.append("")
    return "\n".join(lines)


def test_digest_tracks_values_not_formatting(tmp_path):
    default_cfg = config.load_default()    # the shipped file (conftest's default_cfg is its paper design)
    f = tmp_path / "other_name.toml"
    f.write_text(reformatted_default())
    assert f.read_text() != config.DEFAULT_CONFIG.read_text()
    other = config.load(f)
    assert other.name == "other_name" and default_cfg.name == "default"
    assert other.to_dict() == default_cfg.to_dict()
    assert other.digest() == default_cfg.digest()          # the file's name is not part of it either


def leaves(d, prefix=""):
    """(path, value) of every scalar of a config dict, paths as tuples of keys and indices."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from leaves(v, prefix + (k,) if prefix else (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from leaves(v, prefix + (i,))
    else:
        yield prefix, d


def test_digest_changes_with_every_value(default_cfg):
    """Each scalar of the configuration changed by the smallest step that keeps it valid (one
    ulp-scale relative step for a float, +1 for an integer) changes the digest: the digest covers
    every field losslessly.  planner.sampling_time must equal mpc.sampling_time, so the two move
    together (one case)."""
    base = default_cfg.to_dict()
    digests = {default_cfg.digest()}
    n = 0
    for path, v in leaves(base):
        if path == ("planner", "sampling_time"):
            continue
        if len(path) == 4 and path[3] < path[2]:
            continue                        # a covariance's lower triangle: moved with the upper one
        d = default_cfg.to_dict()
        node = d
        for k in path[:-1]:
            node = node[k]
        if isinstance(v, int):
            node[path[-1]] = v + 1
        else:
            new = v * (1.0 + 4 * 2.0**-52) if v != 0.0 else 5e-324
            node[path[-1]] = new
            if len(path) == 4 and path[0] == "estimator":   # a covariance entry: keep it symmetric
                d[path[0]][path[1]][path[3]][path[2]] = new
        if path == ("mpc", "sampling_time"):
            d["planner"]["sampling_time"] = node[path[-1]]
        digests.add(config.from_dict(d).digest())
        n += 1
    assert len(digests) == n + 1, "two different configurations share a digest"
    # 6 model, 6 fcu, the upper triangles of Q, P0 (91 each) and R (15), 6 estimator scalars, ...
    assert n == sum(1 for p, _ in leaves(base) if not (len(p) == 4 and p[3] < p[2])) - 1


@pytest.mark.parametrize("shipped", [True, False], ids=["shipped", "paper design"])
def test_round_trip_through_to_dict(default_cfg, shipped):
    default_cfg = config.load_default() if shipped else default_cfg
    back = config.from_dict(default_cfg.to_dict(), name=default_cfg.name)
    assert back == default_cfg and back.digest() == default_cfg.digest()
    with pytest.raises(dataclasses.FrozenInstanceError):
        default_cfg.model.payload_mass = 2.0                 # the validated values cannot be changed


def test_overrides_apply_and_are_validated():
    default_cfg = config.load_default()    # the shipped file
    cfg = config.load_default(payload_mass=0.5, cable_length=3.0)
    # an override is the same as editing the file, and changes nothing else
    edited = raw_default()
    edited["model"].update(payload_mass=0.5, cable_length=3.0)
    assert cfg == config.from_dict(edited, name="default")
    changed = [p for (p, a), (_, b) in zip(leaves(cfg.to_dict()), leaves(default_cfg.to_dict())) if a != b]
    assert changed == [("model", "payload_mass"), ("model", "cable_length")]
    assert cfg.hover_thrust == pytest.approx((3.5 + 0.5) * 9.81, rel=1e-15)
    with pytest.raises(ConfigError, match=r"^model\.cable_length: must be > 0"):
        config.load_default(cable_length=-2.0)
    with pytest.raises(ConfigError, match=r"^model\.payload_mass: must be finite"):
        config.load_default(payload_mass=float("nan"))


def test_cable_mass_is_optional_and_zero_is_the_massless_cable():
    """model.cable_mass: absent or 0 is the configuration it was before the field existed (to_dict
    without it, the same digest); any other value is in the values, the digest and the hover thrust
    (m_u + m_l + m_c) g; an override of the payload's mass below it names model.cable_mass."""
    raw = raw_default()
    absent = raw_default()
    del absent["model"]["cable_mass"]
    base = config.from_dict(absent)
    zero = config.from_dict(mutate("model.cable_mass", 0.0))
    assert base == zero and base.model.cable_mass == 0.0
    assert "cable_mass" not in zero.to_dict()["model"] and zero.digest() == base.digest()
    heavy = config.from_dict(mutate("model.cable_mass", 0.3))
    assert heavy.to_dict()["model"]["cable_mass"] == 0.3 and heavy.digest() != zero.digest()
    assert config.from_dict(heavy.to_dict()) == heavy
    m = raw["model"]
    assert heavy.hover_thrust == pytest.approx((m["uav_mass"] + m["payload_mass"] + 0.3) * m["gravity"], rel=1e-15)
    assert zero.hover_thrust == pytest.approx((m["uav_mass"] + m["payload_mass"]) * m["gravity"], rel=1e-15)
    with pytest.raises(ConfigError, match=r"^model\.cable_mass: must be <= model\.payload_mass = 0\.2 kg"):
        config.from_dict({**raw, "model": {**m, "cable_mass": 0.3, "payload_mass": 0.2}})


def test_cli_invalid_config_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    text = config.DEFAULT_CONFIG.read_text().replace("uav_mass = 3.5", "uav_mass = -3.5")
    assert text != config.DEFAULT_CONFIG.read_text()
    bad.write_text(text)
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "codegen", "generate", "--config", str(bad), "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2
    assert res.stderr.strip() == "error: model.uav_mass: must be > 0, got -3.5"
    assert not out.exists()
    res = subprocess.run([sys.executable, "-m", "codegen", "generate", "--out", str(out), "--payload-mass", "0"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "model.payload_mass: must be > 0" in res.stderr and not out.exists()


# ---- what the configured estimator values imply (default.toml's comments, the README) ----

def test_gate_thresholds_are_the_documented_chi_square_quantiles(default_cfg):
    """gate_position / gate_attitude are the 99.9 % quantiles of chi-square with 3 / 2 degrees of
    freedom (the sizes of the measurement groups), to the 4 significant digits written."""
    e = default_cfg.estimator
    assert e.gate_position == pytest.approx(scipy.stats.chi2.ppf(0.999, 3), abs=5e-3)     # 16.266
    assert e.gate_attitude == pytest.approx(scipy.stats.chi2.ppf(0.999, 2), abs=5e-3)     # 13.816


def test_measurement_noise_covers_the_simulated_sensor(default_cfg):
    """R is at least the simulated sensor's variance on every row and equals it on the noisiest
    (vertical position, 14 mm): the gate is never tighter than the noise it sees."""
    R = np.diag(np.array(default_cfg.estimator.R))
    var = SensorModel(seed=0).std ** 2
    assert np.all(R >= var * (1 - 1e-12))
    assert R.max() == pytest.approx(var.max(), rel=1e-12)


def _steady_state(problem, cfg):
    """Steady-state prior covariance and Kalman gain of the filter with cfg's Q, R at the
    nominal step (an independent construction: exact discretization by scipy, the discrete
    Riccati equation by scipy, C from the measurement indices)."""
    e = cfg.estimator
    Ad = scipy.linalg.expm(problem.A * e.q_nominal_dt)
    C = np.zeros((len(MEASUREMENT_INDEX), NX))
    C[np.arange(len(MEASUREMENT_INDEX)), list(MEASUREMENT_INDEX)] = 1.0
    Q, R = np.array(e.Q), np.array(e.R)
    P = scipy.linalg.solve_discrete_are(Ad.T, C.T, Q, R)
    S = C @ P @ C.T + R
    return P, P @ C.T @ np.linalg.inv(S), S


def test_default_estimator_is_the_paper_tuning_scaled(default_cfg, problem):
    """The default's Q, R, P0 are the paper's times one factor (plus the documented vz change), so
    the Kalman gains are the paper's; the scale only changes what the innovation gate sees: a
    5 m position outlier is far outside the default's position gate and inside the paper's
    (1.6 sigma with R = 10)."""
    paper = config.load(config.CONFIG_DIR / "paper.toml")
    assert paper.to_dict()["model"] == default_cfg.to_dict()["model"]     # the same plant: problem.A is both's
    vz = STATE_NAMES.index("vz")
    e, p = default_cfg.estimator, paper.estimator
    c = e.R[0][0] / p.R[0][0]
    paper_q = np.array(p.Q)
    paper_q[vz, vz] = e.Q[vz][vz] / c            # the one documented difference (1e5 -> 100)
    np.testing.assert_allclose(np.array(e.Q), c * paper_q, rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.array(e.R), c * np.array(p.R), rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.array(e.P0), c * np.array(p.P0), rtol=1e-12, atol=0)

    P_d, K_d, S_d = _steady_state(problem, default_cfg)
    same = paper.replace(estimator=dataclasses.replace(p, Q=tuple(map(tuple, paper_q))))
    P_s, K_s, S_s = _steady_state(problem, same)
    # a Riccati solution scales with (Q, R): the gains agree to the DARE's accuracy (measured
    # 3e-13 relative to the largest gain; 1e-9 leaves room for other LAPACK builds)
    np.testing.assert_allclose(K_d, K_s, rtol=0, atol=1e-9 * np.abs(K_s).max())
    np.testing.assert_allclose(P_d, c * P_s, rtol=0, atol=1e-9 * np.abs(c * P_s).max())
    # the paper's literal vz noise gives other gains (the comparison above can tell them apart)
    _, K_p, _ = _steady_state(problem, paper)
    assert np.abs(K_p - K_d).max() > 1e-3 * np.abs(K_d).max()
    # squared Mahalanobis distance of a 5 m offset on x alone, against the position gate
    d2_default = 25.0 / S_d[0, 0]
    d2_paper = 25.0 / S_s[0, 0]
    assert d2_default > 100 * e.gate_position
    assert d2_paper < e.gate_position
    assert math.isclose(d2_default, d2_paper / c, rel_tol=1e-9)
