"""Fault scenarios (codegen/sim/faults.py) on a short mission: no NaN, every MPC solve OPTIMAL and
every filter step OK, the planner's statuses exactly the ones the scenario forces, the
payload passes every waypoint and the error stays bounded.  Bounds are from the measured runs
(seeds 1-4): they grow where the fault is a model error the loop cannot see (a cable 20 % longer
puts the payload 0.4 m lower than the controller believes; an attitude bias of 0.05 rad gives a
0.4 m steady offset)."""
import numpy as np
import pytest

from codegen.sim import closedloop as cl
from codegen.sim import faults

WP = np.array([[1.5, 0.0, 0.0, -2.0], [3.0, 3.0, 0.0, -2.0], [4.5, 3.0, 3.0, -2.0]])
DURATION = 8.0
# fault: (largest distance to a waypoint within 0.4 s of its time [m], swing estimation RMSE [rad]).
# Measured: the largest over seeds 1-4 (this test's loop with faults.fly_kwargs(fault, cfg, seed=s); the
# test flies seed 1); bounds about 1.5x the distance and 1.5-2.5x the RMSE.  The
# RMSE bounds (and, less, the distances) depend on the filter's prediction: they are left wider.
BOUNDS = {
    "gnss-dropout": (0.25, 0.04),    # measured 0.162 m, 0.0187 rad
    "outliers": (0.25, 0.03),        # 0.164 m, 0.0155 rad: every 5 m outlier gated (0.65 rad before the gate)
    "attitude-bias": (0.7, 0.05),    # 0.533 m, 0.0319 rad
    "mass-plus": (0.2, 0.05),        # 0.125 m, 0.0334 rad
    "mass-minus": (0.4, 0.05),       # 0.268 m, 0.0335 rad
    "length-plus": (0.55, 0.05),     # 0.389 m, 0.0325 rad
    "length-minus": (0.75, 0.06),    # 0.543 m, 0.0377 rad
    "gusts": (0.4, 0.07),            # 0.273 m, 0.0460 rad
    "latency": (0.25, 0.035),        # 0.146 m, 0.0160 rad
    "jitter": (0.25, 0.035),         # 0.163 m, 0.0172 rad
    "planner-failure": (0.25, 0.035),  # 0.150 m, 0.0155 rad (the last good plan, from t = 3.1 s, covers the mission)
}


def expected_planner_statuses(cfg, kwargs):
    """One plan at t = 0, then one per period handed over t_plan later (closedloop.fly); a plan fails
    with ERR_WAYPOINTS (4) exactly when the scenario's waypoint fault corrupts what it is handed."""
    period = 1.0 / cfg.planner.rate
    starts = [0.0] + [k * period + cfg.planner.t_plan for k in range(1, int(DURATION / period + 1e-9) + 1)]
    fault = kwargs.get("waypoint_fault")
    if fault is None:
        return [0] * len(starts)
    return [4 if np.isnan(fault(t, WP.copy())).any() else 0 for t in starts]


@pytest.mark.parametrize("fault", faults.NAMES)
def test_fault_scenario_stays_bounded(default_cfg, problem, gen_dirs, fault):
    kwargs = faults.fly_kwargs(fault, default_cfg, seed=1)
    rec = cl.fly(default_cfg, DURATION, waypoints=WP, problem=problem, gen_dir=gen_dirs["double"], **kwargs)
    for a in (rec.x_true, rec.x_est, rec.u, rec.payload):
        assert np.all(np.isfinite(a))
    # every MPC solve is OPTIMAL and every filter step OK (measured: all of them, in every scenario and
    # seeds 1-4; no constraint becomes active): an ITER_LIMIT, CYCLING, WORKSET_FULL or a rejected
    # filter step is a regression
    assert np.count_nonzero(rec.mpc_status != 0) == 0, np.unique(rec.mpc_status, return_counts=True)
    assert np.count_nonzero(rec.kf_status != 0) == 0, np.unique(rec.kf_status, return_counts=True)
    want = expected_planner_statuses(default_cfg, kwargs)
    assert list(rec.planner["status"]) == want
    if fault == "planner-failure":
        assert want.count(0) == 4 and want.count(4) == 5       # plans at 0, 1.1, 2.1, 3.1 s; failures from 4.1 s
    wp_err, est_bound = BOUNDS[fault]
    for tk, *p in WP:
        win = (rec.t > tk - 0.4) & (rec.t < tk + 0.4)
        assert np.linalg.norm(rec.payload[win] - p, axis=1).min() < wp_err, (fault, tk)
    assert np.sqrt(np.mean((rec.x_est[:, 3] - rec.x_true[:, 3]) ** 2)) < est_bound
    assert np.abs(rec.x_true[:, 3:5]).max() < 0.5          # no divergence of the swing (measured <= 0.355 rad)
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
