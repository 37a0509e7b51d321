"""Reference simulation (first part): the generated filter estimates the unmeasured swing on the
nonlinear plant under open-loop excitation."""
import numpy as np
import pytest

from codegen.sim import estimation
from codegen.sim.sensors import SensorModel

# Measured on the default configuration, 30 s, seed 0 (double): theta_l 0.014, phi_l 0.014 rad,
# rates 0.018 / 0.016 rad/s.  The bounds are ~3x that: low enough that a filter that lost the
# swing (RMSE of the swing itself, ~0.13 rad) fails, with room for other seeds and noise draws.
BOUNDS = {"theta_l": 0.04, "phi_l": 0.04, "dtheta_l": 0.06, "dphi_l": 0.06}


@pytest.mark.parametrize("precision", ["double", "float"])
def test_swing_estimation_error_is_bounded(default_cfg, tmp_path, precision):
    res = estimation.run(default_cfg, duration=30.0, precision=precision, seed=0, gen_dir=tmp_path)
    assert np.all(res.statuses == 0)
    assert np.all(np.isfinite(res.x_est))
    swing_rms = np.sqrt(np.mean(res.x_true[:, 3] ** 2))
    assert swing_rms > 0.08, "the excitation must actually swing the payload"
    for k, bound in BOUNDS.items():
        assert res.rmse[k] <= bound, (k, res.rmse[k])
    # the error does not grow: the last third is no worse than twice the first two thirds
    err = np.abs(res.x_est[:, 3] - res.x_true[:, 3])
    n = err.size
    assert np.sqrt(np.mean(err[2 * n // 3:] ** 2)) < 2 * np.sqrt(np.mean(err[: 2 * n // 3] ** 2))


def test_jitter_dropouts_and_bias_stay_bounded(default_cfg, tmp_path):
    sensors = SensorModel(seed=5, dropout_prob=0.3, pos_bias=(0.02, -0.02, 0.03), att_bias=(0.0, 0.0))
    res = estimation.run(default_cfg, duration=20.0, seed=5, jitter=(0.005, 0.02), sensors=sensors,
                         gen_dir=tmp_path)
    assert np.all(res.statuses == 0)
    # position bias shifts x, y, z but not the swing; dropouts and jitter cost a little accuracy
    for k, bound in BOUNDS.items():
        assert res.rmse[k] <= 1.5 * bound, (k, res.rmse[k])


def test_cli_simulate_writes_json_and_plot(tmp_path):
    import json
    import subprocess
    import sys
    out = tmp_path / "est.json"
    png = tmp_path / "est.png"
    res = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--duration", "5", "--json", str(out),
                          "--plot", str(png), "--gen-dir", str(tmp_path / "gen")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert set(data["est_rmse"]) == {"theta_l", "phi_l", "dtheta_l", "dphi_l"}
    assert png.stat().st_size > 10000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "theta_l" in res.stdout
