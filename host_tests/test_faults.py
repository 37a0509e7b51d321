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
    "outliers": (0.4, 0.03),        # 0.16 m, 0.014 rad: every 5 m outlier gated (0.65 rad before the gate)
    "attitude-bias": (0.8, 0.05),   # 0.53 m, 0.032 rad
    "mass-plus": (0.4, 0.05),       # 0.13 m, 0.033 rad
    "mass-minus": (0.5, 0.05),      # 0.27 m, 0.033 rad
    "length-plus": (0.6, 0.05),     # 0.39 m, 0.033 rad
    "length-minus": (0.8, 0.06),    # 0.54 m, 0.038 rad
    "gusts": (0.5, 0.08),           # 0.27 m, 0.046 rad
    "latency": (0.4, 0.05),         # 0.15 m, 0.016 rad
    "jitter": (0.4, 0.05),          # 0.16 m, 0.017 rad
    "planner-failure": (0.4, 0.05),  # 0.15 m, 0.016 rad (the last good plan, from t = 3 s, covers the mission)
}


@pytest.mark.parametrize("fault", faults.NAMES)
def test_fault_scenario_stays_bounded(default_cfg, problem, gen_dirs, fault):
    rec = cl.fly(default_cfg, 8.0, waypoints=WP, problem=problem, gen_dir=gen_dirs["double"],
                 **faults.fly_kwargs(fault, default_cfg, seed=1))
    for a in (rec.x_true, rec.x_est, rec.u, rec.payload):
        assert np.all(np.isfinite(a))
    assert set(rec.mpc_status) <= {0, 1, 2, 3} and set(rec.kf_status) <= {0}
    assert set(rec.planner["status"]) <= ({0, 1, 4} if fault == "planner-failure" else {0, 1})
    wp_err, est_bound = BOUNDS[fault]
    for tk, *p in WP:
        win = (rec.t > tk - 0.4) & (rec.t < tk + 0.4)
        assert np.linalg.norm(rec.payload[win] - p, axis=1).min() < wp_err, (fault, tk)
    assert np.sqrt(np.mean((rec.x_est[:, 3] - rec.x_true[:, 3]) ** 2)) < est_bound
    assert np.abs(rec.x_true[:, 3:5]).max() < 1.0          # no divergence of the swing
    # the gate drops all 8 outliers (t = 0.5, 1.5, ... 7.5 s) and (nearly) nothing else: at a
    # 99.9 % threshold an occasional noise sample may be gated (measured with seed 1: none; seeds
    # 2-4 gate at most one position sample in a scenario), the attitude bias is gated for less than
    # the 0.5 s timeout at its onset (measured 11-16 samples over seeds 1-4); nothing is forced
    n_pos, n_att = rec.kf_gate["n_gated"]
    if fault == "outliers":
        assert 8 <= n_pos <= 10 and n_att <= 2, rec.kf_gate
    elif fault == "attitude-bias":
        assert n_pos <= 2 and 1 <= n_att < 50, rec.kf_gate
    else:
        assert n_pos <= 2 and n_att <= 2, rec.kf_gate
    assert rec.kf_gate["n_forced"] == [0, 0], rec.kf_gate


def test_unknown_fault_is_named(default_cfg):
    with pytest.raises(ValueError, match="fault: expected one of"):
        faults.fly_kwargs("wind-shear", default_cfg)


def test_planner_failure_keeps_the_last_plan_then_holds_its_last_waypoint(default_cfg, problem, gen_dirs):
    """Every replan after the first fails (malformed waypoints, ERR_WAYPOINTS): for 20 s the MPC's
    reference is the first plan at the same absolute times (shifted, not restarted), and from
    that plan's last waypoint on (t = 14.5 s, the last within its 15 s horizon) exactly that waypoint with hover
    thrust; the payload settles there (measured 6 mm) and nothing is NaN."""
    rec = cl.fly(default_cfg, 20.0, waypoints=WP, problem=problem, gen_dir=gen_dirs["double"],
                 waypoint_fault=faults.corrupt_waypoints_after(0.5))
    st = rec.planner["status"]
    assert st[0] == 0 and len(st) == 21 and set(st[1:]) == {4}          # 4: SP_PLAN_ERR_WAYPOINTS
    assert len(rec.plans) == 1
    plan = rec.plans[0]
    ts = default_cfg.mpc.sampling_time
    np.testing.assert_array_equal(rec.ref, plan.reference(rec.t + ts)[:, 0:3])   # stage 1 of each horizon
    assert plan.hold_t == pytest.approx(14.5)    # hold waypoints every 1 s after 4.5 s; horizon 15 s
    held = rec.t + ts >= plan.hold_t
    assert held.sum() > 400
    np.testing.assert_array_equal(rec.ref[held], np.tile(WP[-1, 1:], (held.sum(), 1)))
    assert np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.x_est))
    assert np.linalg.norm(rec.payload[rec.t > 17.0] - WP[-1, 1:], axis=1).max() < 0.03
