"""Fault scenarios (codegen/sim/faults.py) on a short mission: no NaN, every status known, the
payload passes every waypoint and the error stays bounded.  Bounds are from the measured runs
(seed 1): they grow where the fault is a model error the loop cannot see (a cable 20 % longer
puts the payload 0.4 m lower than the controller believes; an attitude bias of 0.05 rad gives a
0.4 m steady offset)."""
import numpy as np
import pytest

from codegen.sim import closedloop as cl
from codegen.sim import faults

WP = np.array([[1.5, 0.0, 0.0, -2.0], [3.0, 3.0, 0.0, -2.0], [4.5, 3.0, 3.0, -2.0]])
# fault: (largest distance to a waypoint within 0.4 s of its time [m], swing estimation RMSE [rad]);
# measured: see the evaluation report's fault table and the comments
BOUNDS = {
    "gnss-dropout": (0.4, 0.05),    # measured 0.16 m, 0.019 rad
    "outliers": (0.4, 1.0),         # 0.18 m, 0.65 rad: 5 m outliers reach the filter (no gating yet: issue 7)
    "attitude-bias": (0.8, 0.05),   # 0.53 m, 0.032 rad
    "mass-plus": (0.4, 0.05),       # 0.13 m, 0.033 rad
    "mass-minus": (0.5, 0.05),      # 0.27 m, 0.033 rad
    "length-plus": (0.6, 0.05),     # 0.39 m, 0.033 rad
    "length-minus": (0.8, 0.06),    # 0.54 m, 0.038 rad
    "gusts": (0.5, 0.08),           # 0.27 m, 0.046 rad
    "latency": (0.4, 0.05),         # 0.15 m, 0.016 rad
    "jitter": (0.4, 0.05),          # 0.16 m, 0.017 rad
}


@pytest.mark.parametrize("fault", faults.NAMES)
def test_fault_scenario_stays_bounded(default_cfg, problem, gen_dirs, fault):
    rec = cl.fly(default_cfg, 8.0, waypoints=WP, problem=problem, gen_dir=gen_dirs["double"],
                 **faults.fly_kwargs(fault, default_cfg, seed=1))
    for a in (rec.x_true, rec.x_est, rec.u, rec.payload):
        assert np.all(np.isfinite(a))
    assert set(rec.mpc_status) <= {0, 1, 2, 3} and set(rec.kf_status) <= {0} and set(rec.planner["status"]) <= {0, 1}
    wp_err, est_bound = BOUNDS[fault]
    for tk, *p in WP:
        win = (rec.t > tk - 0.4) & (rec.t < tk + 0.4)
        assert np.linalg.norm(rec.payload[win] - p, axis=1).min() < wp_err, (fault, tk)
    assert np.sqrt(np.mean((rec.x_est[:, 3] - rec.x_true[:, 3]) ** 2)) < est_bound
    assert np.abs(rec.x_true[:, 3:5]).max() < 1.0          # no divergence of the swing


def test_unknown_fault_is_named(default_cfg):
    with pytest.raises(ValueError, match="fault: expected one of"):
        faults.fly_kwargs("wind-shear", default_cfg)
