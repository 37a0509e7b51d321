"""The compiled PX4 module has flown (issue 13): the PayloadMpc class on the PX4 stand-in's runtime
(lock-step uORB, work queues, planner task, parameter store) with the harness's Commander
stand-in, flying the MuJoCo plant through PX4's topics at a heading of 0.7 rad
(codegen/sim/module_loop.py).

- The evaluation's missions through the module score within 0.5 pp Delta_RMSE of the same mission
  flown by the Python loop on the same plant and seed (the issue's bound; measured 0.01 and 0.02 pp).
- In-flight events on a hover mission (the reference holds still, so a jump is the event's):
  estimator resets of position and heading, position stale for 1 s and for longer than PMPC_HOLD_T,
  `payload_mpc stop` and `start`, the mode left and re-entered, PMPC_EN off; each with its expected
  transitions, no NaN, and the reference's largest step between engaged control steps.
"""
import numpy as np
import os

import pytest

from codegen.sim import module_loop as ml
from codegen.sim import waypoints as wpm
from codegen.workflows import simulate as ev

pytestmark = pytest.mark.slow

HOVER = np.array([[0.0, 0.0, 0.0, -2.0], [30.0, 0.0, 0.0, -2.0]])   # the payload held at the start point
STILL = 0.05    # [m] the issue's bound on a jump of the payload reference
#: [m] the reference's largest step between engaged control steps on the hover mission without events:
#: measured 0 (the plans hold the waypoint); the reference is compared in the world frame (the
#: harness undoes the estimator's frame offsets), so a reset the module did not follow would show
NO_EVENT_MAX_STEP = 0.005


def fly_hover(cfg, events, duration=9.0):
    rec, info = ml.fly(cfg, duration, waypoints=HOVER, plant="mujoco", precision="float", seed=0, events=events)
    assert np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.ref))
    return rec, info


def max_step(info, after=0.0, skip=()):
    """The largest step of the payload reference between consecutive engaged control steps from
    mission time `after` on, leaving out the windows `skip` [(t0, t1)]."""
    steps = [j for t, j in info["ref_jumps"] if t >= after and not any(a <= t <= b for a, b in skip)]
    return max(steps) if steps else 0.0


@pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                    reason="test_module_sanitizers flies the module under ASan + UBSan in the plain pass; the sanitized "
                           "pass runs the shorter flights of this file")
@pytest.mark.parametrize("trajectory, dt", [("square", 2.0), ("complex", 2.0)])
def test_missions_through_the_module_score_as_the_python_loop(default_cfg, trajectory, dt):
    wp = wpm.builtin(trajectory, dt)
    py = ev.run_case(default_cfg, wp, plant="mujoco", precision="float", seed=0)
    mod = ev.run_case(default_cfg, wp, plant="mujoco", precision="float", seed=0, through="module")
    assert abs(mod["delta_rmse_pct"] - py["delta_rmse_pct"]) <= 0.5, (mod["delta_rmse_pct"], py["delta_rmse_pct"])
    assert mod["finite"] and set(mod["solvers"]["mpc"]["status_counts"]) == {"0"}
    assert set(mod["solvers"]["planner"]["status_counts"]) == {"0"}
    m = mod["module"]
    assert [t["nav_state"] for t in m["transitions"]] == [2, 23] and m["commander"]["failsafes"] == 0
    assert m["commander"]["setpoint_type"] == 6 and m["plans_discarded"] == 0
    # the swing is estimated as well as in the Python loop (same filter, fed through PX4's topics):
    # measured within 1 % of the loop's RMSE; 10 % bounds it
    for k, v in py["est_rmse"].items():
        assert mod["est_rmse"][k] <= 1.1 * v, (k, mod["est_rmse"][k], v)


def test_hover_without_events(default_cfg):
    rec, info = fly_hover(default_cfg, [])
    assert max_step(info, after=0.1) <= NO_EVENT_MAX_STEP
    assert [t["nav_state"] for t in info["transitions"]] == [2, 23]


def test_estimator_position_reset_moves_everything(default_cfg):
    """A 1.2 m reset of the estimator's frame at 3 s: the filter, the plan, the hover point and the
    waypoints move with it; the reference does not move in the world (the old module re-initialized
    the filter and kept the plan in the old frame: a 1.2 m jump)."""
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "pos_reset", [1.0, 0.5, -0.3])])
    assert info["resets_handled"] == 1 and info["plans_discarded"] <= 1
    assert max_step(info, after=0.1) <= STILL
    err = np.linalg.norm(rec.payload - HOVER[0, 1:4], axis=1)
    assert err[rec.t > 3.0].max() <= 0.05, err.max()   # measured 0.023 m (the hover noise)


def test_estimator_heading_reset_holds_the_physical_heading(default_cfg):
    """A 0.5 rad jump of the estimated heading: the module moves its held heading with it (as
    mc_pos_control moves its yaw set point), so the vehicle does not turn; the reference is still."""
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "heading_reset", 0.5)])
    assert info["resets_handled"] == 1
    assert max_step(info, after=0.1) <= STILL
    yaw = np.array([y for t, y in info["yaw_true"] if 2.5 <= t <= 4.0])
    assert np.abs(yaw - yaw[0]).max() <= 0.01, np.abs(yaw - yaw[0]).max()   # the true yaw command: measured 0


def test_position_stale_for_a_second_holds_the_plan_then_recovers(default_cfg):
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "pos_stale", 1.0)])
    fb = [(round(f["t"], 2), f["fallback"]) for f in info["fallback_transitions"] if f["t"] > 0]
    # HOLD_PLAN from the first stale sample; NORMAL after recover_time (1 s) of fresh data
    assert fb == [(3.0, 1), (5.0, 0)], fb
    assert info["commander"]["failsafes"] == 0
    assert max_step(info, after=0.1) <= STILL


def test_position_stale_beyond_hold_time_hovers_then_px4_takes_over(default_cfg):
    """Stale for 3 s > PMPC_HOLD_T (2 s): HOLD_PLAN, then HOVER; the mode then reports it cannot run
    (can_arm_and_run false: it has no position to fly on) and Commander falls back."""
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "pos_stale", 3.0)])
    fb = [(round(f["t"], 2), f["fallback"]) for f in info["fallback_transitions"] if f["t"] > 0]
    assert fb[:2] == [(3.0, 1), (5.01, 2)], fb
    assert info["commander"]["last_failsafe_reason"] == 2 and info["transitions"][-1]["nav_state"] == 4
    assert max_step(info, after=0.1) <= STILL


def test_stop_and_start_in_flight(default_cfg):
    """`payload_mpc stop` in flight unregisters the mode (Commander falls back to Hold) and waits for
    the planner task before the object is freed (the old module freed it under the running task);
    `start` registers again and the mode is re-entered."""
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "stop_start", 1.0)])
    assert [c["exit"] for c in info["commands"]] == [0, 0], info["commands"]
    assert info["commander"]["registrations"] == 2 and info["commander"]["unregistrations"] == 1
    assert info["commander"]["last_failsafe_reason"] == 4
    assert info["transitions"][-1] == {"t": 4.5, "engaged": 1, "nav_state": 23}
    assert max_step(info, after=0.1) <= STILL


def test_mode_left_and_reentered(default_cfg):
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "mode_cycle", 2.0)])
    assert [(t["t"], t["nav_state"]) for t in info["transitions"]][1:] == [(0.0, 23), (3.0, 2), (5.0, 23)]
    assert info["commander"]["failsafes"] == 0
    # on re-entry the reference moves from the estimated payload to the held waypoint, which the
    # position controller left 7 cm away, over the engagement ramp (0.5 s): measured 1.3 cm per step
    # (without the ramp one step of 9.0 cm)
    assert max_step(info, after=0.1) <= STILL


def test_enable_switched_off_hands_back_to_px4(default_cfg):
    """PMPC_EN off while engaged: the mode's arming-check reply says it cannot run and Commander
    falls back (the module keeps flying until it does: no gap in set points)."""
    rec, info = fly_hover(default_cfg, [ml.Event(3.0, "disable", 5.0)])
    assert info["commander"]["last_failsafe_reason"] == 2
    left = [t for t in info["transitions"] if t["nav_state"] == 4]
    assert left and 3.0 < left[0]["t"] <= 3.0 + 1.0 + 0.3 + 0.05   # parameter poll (1 s) + one arming check
    assert max_step(info, after=0.1) <= STILL


def test_engagement_after_turning_in_position_mode(default_cfg):
    """3 s in Position mode while the vehicle turns 0.9 rad, then the mode is entered: the filter was
    fed the command PX4's controller flew, in a frame that did not turn with the vehicle (the old
    module fed it a hover command nobody flew and turned its frame with the yaw every step), so the
    swing is known at engagement, the vehicle keeps its heading and the payload stays near."""
    rec, info = ml.fly(default_cfg, 6.0, waypoints=HOVER, plant="mujoco", precision="float", seed=0, pre_roll=3.0,
                       pre_roll_yaw_rate=0.3)
    est, true = (np.array(v) for v in info["swing_at_engagement"])
    # measured 0.013 rad / 0.009 rad/s (the filter's noise level: the missions' swing RMSE is 0.04 rad)
    assert np.abs(est - true).max() <= 0.03, (est, true)
    yaw = np.array([y for t, y in info["yaw_true"]])
    assert np.abs(np.diff(yaw)).max() <= 0.3 * 0.01 + 1e-9       # no step beyond the turn rate's
    err = np.linalg.norm(rec.payload - HOVER[0, 1:4], axis=1)
    assert err.max() <= 0.12, err.max()                         # measured 0.080 m
    assert max_step(info, after=0.1) <= STILL


def test_hover_throttle_from_the_estimate(default_cfg):
    """The plant hovers at 0.42 throttle, PX4's MPC_THR_HOVER says 0.5: with PMPC_THR_HOV < 0 (the
    default) the module flies through hover_thrust_estimate (the old module's fixed 0.5 is the
    override PMPC_THR_HOV = 0.5: 0.21 m off, measured)."""
    rec, info = ml.fly(default_cfg, 6.0, waypoints=HOVER, plant="mujoco", precision="float", seed=0,
                       hover_throttle=0.42, mpc_thr_hover=0.5)
    assert abs(info["throttle"]["median"] - 0.42) <= 0.01, info["throttle"]   # measured 0.4235
    err = np.linalg.norm(rec.payload - HOVER[0, 1:4], axis=1)
    assert err.max() <= 0.05, err.max()                                        # measured 0.023 m
    rec, info = ml.fly(default_cfg, 6.0, waypoints=HOVER, plant="mujoco", precision="float", seed=0,
                       hover_throttle=0.42, mpc_thr_hover=0.5, params={"PMPC_THR_HOV": 0.5})
    assert np.linalg.norm(rec.payload - HOVER[0, 1:4], axis=1).max() > 0.1    # the wrong map shows


def test_throttle_limits_are_px4s(default_cfg):
    """MPC_THR_MAX bounds the set point's throttle (here below the hover throttle: the vehicle sinks,
    as PX4 would let it), not a literal of the module."""
    rec, info = ml.fly(default_cfg, 3.0, waypoints=HOVER, plant="mujoco", precision="float", seed=0,
                       params={"MPC_THR_MAX": 0.47})
    assert info["throttle"]["max"] <= np.float32(0.47) and info["throttle"]["median"] == pytest.approx(0.47, abs=1e-6)


def test_cli_through_module_json(tmp_path):
    """`simulate --through module` flies through the module: the JSON has simulate's keys and `module`."""
    import json
    import subprocess
    import sys
    out = tmp_path / "r.json"
    res = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--trajectory", "square", "--plant", "mujoco",
                          "--precision", "float", "--through", "module", "--duration", "3", "--json", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads(out.read_text())
    assert {"rmse_exec", "delta_rmse_pct", "est_rmse", "solvers", "module"} <= set(r)
    assert [t["nav_state"] for t in r["module"]["transitions"]] == [2, 23]
    assert {p["name"] for p in r["module"]["perf"]} >= {"payload_mpc: filter", "payload_mpc: mpc", "payload_mpc: planner"}
    assert r["precision"] == "float" and r["plant"] == "mujoco"
