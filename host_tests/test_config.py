"""Configuration loading and validation: every bad field stops with one line naming it."""
import copy
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from codegen.generator import config
from codegen.generator.config import ConfigError

ROOT = config.CONFIG_DIR.parent.parent


def raw_default():
    return tomllib.loads(config.DEFAULT_CONFIG.read_text())


def test_default_has_paper_values(default_cfg):
    m, f, e = default_cfg.model, default_cfg.fcu, default_cfg.estimator
    assert (m.uav_mass, m.payload_mass, m.cable_length, m.uav_drag, m.payload_drag) == (3.5, 1.5, 2.0, 0.1, 0.1)
    assert f.gain == (1.0, 1.0, 1.0) and f.tau == (0.2, 0.2, 0.05)
    assert default_cfg.mpc.horizon == 50 and default_cfg.mpc.sampling_time == 0.05
    assert default_cfg.mpc.output_weights == (10.0, 10.0, 10000.0, 0.0, 0.0, 0.05)
    assert default_cfg.mpc.input_rate_weights == (100.0, 100.0, 5.0)
    assert default_cfg.planner.horizon == 300 and default_cfg.planner.input_rate_weights == (500.0, 500.0, 5.0)
    assert default_cfg.planner.sigma == 0.25 and default_cfg.planner.tilt_bound == 0.5
    # the deliberate differences from the paper (see default.toml): vz process noise 100 instead
    # of 1e5, and Q, R, P0 all multiplied by one factor c (same gains; the gate sees R = (14 mm)^2)
    paper = config.load(config.CONFIG_DIR / "paper.toml")
    c = 1.96e-5
    assert [paper.estimator.R[i][i] for i in range(5)] == [10.0] * 5
    np.testing.assert_allclose(np.array(e.R), c * np.array(paper.estimator.R), rtol=1e-15, atol=0)
    np.testing.assert_allclose(np.array(e.P0), c * np.array(paper.estimator.P0), rtol=1e-15, atol=0)
    q_paper = np.array(paper.estimator.Q)
    assert q_paper[7, 7] == 100000.0
    q_paper[7, 7] = 100.0
    np.testing.assert_allclose(np.array(e.Q), c * q_paper, rtol=1e-15, atol=0)
    assert paper.to_dict()["model"] == default_cfg.to_dict()["model"]


def mutate(path, value):
    raw = raw_default()
    sec, key = path.split(".")
    if value is KeyError:
        del raw[sec][key]
    else:
        raw[sec][key] = value
    return raw


BAD = [
    ("model.payload_mass", -1.0, "must be > 0"),
    ("model.cable_length", 0.0, "must be > 0"),
    ("model.uav_mass", "3.5", "expected a number"),
    ("fcu.tau", [0.2, 0.0, 0.05], "fcu.tau[1]: must be > 0"),
    ("fcu.gain", [1.0, 1.0], "expected a list of 3"),
    ("mpc.horizon", 0, "horizon must be >= 1"),
    ("planner.horizon", 2.5, "expected an integer"),
    ("estimator.R", [10.0, 10.0, -1.0, 10.0, 10.0], "estimator.R[2]: covariance diagonal must be > 0"),
    ("estimator.R", [[1.0, 2.0, 0, 0, 0], [0.0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "must be symmetric"),
    ("estimator.R", [[1.0, 2.0, 0, 0, 0], [2.0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0], [0, 0, 0, 1.0, 0], [0, 0, 0, 0, 1.0]],
     "must be positive definite"),
    ("estimator.Q", [1.0] * 12, "expected 13 diagonal entries"),
    ("estimator.dt_max", 0.001, "must be >= the nominal interval"),
    ("estimator.max_gap", 0.05, "must be >= estimator.dt_max"),
    ("estimator.max_gap", 10.5, "must be <= 100 x estimator.dt_max"),
    ("estimator.max_gap", KeyError, "estimator.max_gap: missing key"),
    ("mpc.tilt_bound", 2.0, "tilt bound must be < pi/2"),
    ("mpc.thrust_bounds", [1.2, 2.0], "hover must be feasible"),
    ("model.payload_mass", float("nan"), "must be finite"),
    ("model.payload_mass", KeyError, "model.payload_mass: missing key"),
]


@pytest.mark.parametrize("path,value,msg", BAD, ids=[f"{p}={v!r}"[:40] for p, v, _ in BAD])
def test_bad_field_is_named(path, value, msg):
    with pytest.raises(ConfigError) as exc:
        config.from_dict(mutate(path, value))
    text = str(exc.value)
    assert text.startswith(path.split("[")[0]) and msg in text and "\n" not in text


def test_unknown_key_and_section():
    raw = raw_default()
    raw["model"]["payload_mas"] = 1.0
    with pytest.raises(ConfigError, match=r"^model\.payload_mas: unknown key$"):
        config.from_dict(raw)
    raw = raw_default()
    raw["extra"] = {}
    with pytest.raises(ConfigError, match=r"^extra: unknown section"):
        config.from_dict(raw)


def test_overrides_apply_and_are_validated():
    cfg = config.load_default(payload_mass=0.5, cable_length=3.0)
    assert cfg.model.payload_mass == 0.5 and cfg.model.cable_length == 3.0
    with pytest.raises(ConfigError, match=r"^model\.cable_length: must be > 0"):
        config.load_default(cable_length=-2.0)


def test_digest_tracks_values_only(default_cfg):
    assert config.load_default().digest() == default_cfg.digest()
    assert config.load_default(payload_mass=1.0).digest() != default_cfg.digest()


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
